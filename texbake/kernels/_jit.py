"""numba, loaded without its BLAS probe.

When a process first compiles or loads a kernel, numba's array-math module probes for a
BLAS by importing ``scipy.linalg`` (0.1-0.6 s of every texbake process on the 2-core
machine), only to choose how ``np.correlate`` and ``np.convolve`` take inner products.
texbake's kernels call neither, so the probe is answered "no BLAS" before numba asks:
those two would use numba's plain loop, while ``np.dot`` and ``np.linalg`` still look for
the BLAS themselves if a kernel ever calls them.  Kernel modules import numba from here.
"""

import sys

import numba
import numba.np.linalg as _linalg

__all__ = ["numba"]


def _no_blas():
    raise ImportError("numba's BLAS probe is skipped by texbake")


if "numba.np.arraymath" not in sys.modules:
    _probe = _linalg.ensure_blas
    _linalg.ensure_blas = _no_blas
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        _linalg.ensure_blas = _probe
