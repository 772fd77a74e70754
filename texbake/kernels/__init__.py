"""Numerical kernels: arrays in, arrays out; no files, YAML or click.

Importing this package sets a default ``NUMBA_CACHE_DIR`` (a per-user cache
directory) so compiled kernels are reused across runs; farms can point every
worker at one shared place by setting the variable themselves.
"""

import os

os.environ.setdefault(
    "NUMBA_CACHE_DIR",
    os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "texbake", "numba"),
)
