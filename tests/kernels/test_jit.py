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


def _scale_into(values, out, scale):
    for index in range(values.shape[0]):
        out[index] = values[index] * scale


def test_call_compiled_runs_the_entry_point_and_refuses_other_argument_types():
    """A kernel called through its machine code's address does what a direct call does; the
    key of other argument types makes the caller skip the call and say so."""
    import numba
    import numpy as np

    from texbake.kernels._jit import BORROWS_ARRAYS, call_compiled, entry_point

    scale_into = numba.njit(**BORROWS_ARRAYS)(_scale_into)

    @numba.njit
    def through(entry, values, out, scale):
        return call_compiled(entry[0], entry[1], (values, out, scale))

    values = np.arange(1.0, 6.0)
    entry = entry_point(scale_into, (numba.typeof(values), numba.typeof(values), numba.float64))
    out = np.zeros(5)
    assert through(entry, values, out, 2.5)
    assert out.tolist() == [2.5, 5.0, 7.5, 10.0, 12.5]

    # float32 arrays: another specialisation of the caller, whose key is not the entry's
    values32, out32 = values.astype(np.float32), np.zeros(5, np.float32)
    assert not through(entry, values32, out32, 2.5)
    assert not out32.any()


def test_a_prefetch_is_only_a_hint():
    """Nothing is read and nothing changes, whatever the index (the gather asks for cache lines
    of rows it has not reached, up to past a panorama's end); it types only for a flat array."""
    import numba
    import numpy as np
    import pytest

    from texbake.kernels._jit import prefetch

    @numba.njit
    def sum_with_hints(values, reach):
        total = 0.0
        for k in range(values.size):
            prefetch(values, np.uint64(k + reach))
            total += values[k]
        return total

    values = np.arange(1000, dtype=np.float32)
    before = values.copy()
    assert sum_with_hints(values, 0) == sum_with_hints(values, 1 << 40) == float(before.sum())
    np.testing.assert_array_equal(values, before)

    @numba.njit
    def on_a_grid(values):
        prefetch(values, 0)

    with pytest.raises(numba.TypingError):
        on_a_grid(np.zeros((2, 2)))
