"""Kernel modules load numba without its BLAS probe, and leave numba's BLAS lookup intact."""

import subprocess
import sys

PROBE = """
import sys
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
