"""Kernel modules load numba without its BLAS probe, leave numba's BLAS lookup intact, and cache in texbake's folder."""

import os
import subprocess
import sys
from pathlib import Path

PROBE = """
import sys
from pathlib import Path
import numpy as np
from texbake.kernels import halves
halves.from_float16(np.ones(4, np.float16))  # loads (or compiles) a kernel: numba's registries are in
import numba.np.arraymath as arraymath
import numba.np.linalg as linalg
print(arraymath._HAVE_BLAS, "scipy.linalg" in sys.modules, linalg.ensure_blas.__name__)
"""


def test_no_scipy_linalg_import_and_the_probe_restored():
    result = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["False", "False", "ensure_blas"]


CACHE_PROBE = """
import numba  # first, as a library user's code may: numba reads NUMBA_CACHE_DIR now
from texbake.kernels import halves
print(halves._to_float_bits._cache._cache_path)
"""


def test_numba_imported_first_still_caches_in_texbakes_folder_not_beside_the_sources(tmp_path):
    env = {key: value for key, value in os.environ.items() if key != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    result = subprocess.run([sys.executable, "-c", CACHE_PROBE], capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    assert Path(result.stdout.strip()).is_relative_to(tmp_path / "texbake" / "numba")
