"""While a first run's second process compiles the kernels (``_jit.compiled_elsewhere``), the
bake takes numpy's way to the same bits where a kernel has one and is not cached yet: the cube
mips here (the half floats in test_halves.py)."""

import os
import subprocess
import sys

import numpy as np

from texbake.kernels import mips

MIPS = """
import hashlib, sys
import numpy as np
from texbake.kernels import _jit, mips

_jit.compiled_elsewhere(sys.argv[1] == "elsewhere")
rng = np.random.default_rng(7)
digest = hashlib.sha256()
for size, channels in ((128, 4), (12, 3), (2, 1)):
    for level in mips.cube_mip_chain(rng.lognormal(0.0, 3.0, (6, size, size, channels)).astype(np.float32)):
        digest.update(level.tobytes())
print("DIGEST", digest.hexdigest(), len(mips._halve_cube.signatures) + len(mips._quarter_cube.signatures))
"""


def test_cube_mips_take_numpy_while_compiled_elsewhere_to_the_kernels_bits(tmp_path):
    """A cold cache: with another process compiling, nothing compiles here and the levels are
    the kernels' to the bit (a run without one compiles them)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def run(mode):
        result = subprocess.run([sys.executable, "-c", MIPS, mode], capture_output=True, text=True, env=env,
                                timeout=300)
        assert result.returncode == 0, result.stderr[-2000:]
        return result.stdout.split("DIGEST", 1)[1].split()

    numpy_way, kernels = run("elsewhere"), run("here")
    assert numpy_way[1] == "0" and int(kernels[1]) >= 2
    assert numpy_way[0] == kernels[0]


def test_big_levels_compile_whatever_another_process_does(monkeypatch):
    """numpy's temporaries are several times a level: past NUMPY_HALVING_VALUES the kernel runs."""
    monkeypatch.setattr(mips, "ready_here", lambda *args: False)
    small = np.zeros((6, 8, 8, 4), np.float32)
    big = np.zeros((6, 2, 2, mips.NUMPY_HALVING_VALUES // 24 + 1), np.float32)
    assert not mips._compiled_way(mips._halve_cube, (small,))
    assert mips._compiled_way(mips._halve_cube, (big,))


def test_numpy_halving_is_the_kernels_float64_means_to_the_bit():
    """The means carried to the next level, not only the stored float32 levels."""
    from texbake.kernels._tasks import run_tasks
    from texbake.kernels.sphere import texel_solid_angles

    rng = np.random.default_rng(3)
    for size, dtype in ((64, np.float32), (16, np.float64)):
        child = rng.lognormal(0.0, 3.0, (6, size, size, 3)).astype(dtype)
        omega = texel_solid_angles(size)
        mean = np.empty((6, size // 2, size // 2, 3))
        run_tasks(mips._halve_cube, 6 * (size // 2), child, omega, mean, np.empty(mean.shape, np.float32))
        np.testing.assert_array_equal(mips._halved(child, omega).view(np.uint64), mean.view(np.uint64))
