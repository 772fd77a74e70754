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
if sys.argv[1] == "kernels":
    _jit.NUMPY_WAY_VALUES = -1
rng = np.random.default_rng(7)
digest = hashlib.sha256()
for size, channels in ((128, 4), (12, 3), (2, 1)):
    for level in mips.cube_mip_chain(rng.lognormal(0.0, 3.0, (6, size, size, channels)).astype(np.float32)):
        digest.update(level.tobytes())
print("DIGEST", digest.hexdigest(), len(mips._halve_cube.signatures) + len(mips._quarter_cube.signatures))
"""


def test_cube_mips_take_numpy_while_compiled_elsewhere_to_the_kernels_bits(tmp_path):
    """A cold cache: with another process compiling, or small levels (``_jit.NUMPY_WAY_VALUES``),
    nothing compiles here and the levels are the kernels' to the bit."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def run(mode):
        result = subprocess.run([sys.executable, "-c", MIPS, mode], capture_output=True, text=True, env=env,
                                timeout=300)
        assert result.returncode == 0, result.stderr[-2000:]
        return result.stdout.split("DIGEST", 1)[1].split()

    numpy_way, small, kernels = run("elsewhere"), run("here"), run("kernels")
    assert numpy_way[1] == small[1] == "0" and int(kernels[1]) >= 2
    assert numpy_way[0] == small[0] == kernels[0]


def test_big_levels_compile_whatever_another_process_does(monkeypatch):
    """numpy's temporaries are several times a level: past NUMPY_HALVING_VALUES the kernel runs."""
    monkeypatch.setattr(mips, "ready_here", lambda *args, **kwargs: False)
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


def _block_statistics(pano, numpy_way):
    from texbake.kernels import resample
    from texbake.kernels._tasks import run_tasks

    shape = (-(-pano.shape[0] // resample.BLOCK), -(-pano.shape[1] // resample.BLOCK))
    extremes = [np.empty(shape) for _ in range(3)]
    if numpy_way:
        resample._numpy_block_extremes(pano, *extremes)
    else:
        run_tasks(resample._block_extremes, shape[0], pano, *extremes, claims=True)
    # a threshold that flags some blocks and not others
    bright = float(np.median(extremes[0]))
    flags = np.empty(shape, np.bool_)
    if numpy_way:
        resample._numpy_block_flags(extremes[0], extremes[1], bright, flags)
    else:
        run_tasks(resample._block_flags, shape[0], extremes[0], extremes[1], bright, flags)
    return extremes, flags


def test_numpy_block_statistics_are_the_kernels_to_the_bit():
    """The area filter's block maxima, minima and sums, and the flags of concentrated blocks:
    real skies (a sun), and HDR noise of sizes that leave partial blocks, 1, 3 and 4 channels;
    and the statistics against a plain float64 computation of them."""
    from helpers import real_panoramas

    rng = np.random.default_rng(11)
    panoramas = list(real_panoramas().values())
    real = len(panoramas)
    panoramas += [rng.lognormal(0.0, 4.0, shape).astype(np.float32) * rng.choice([-1, 1], shape)
                  for shape in ((37, 61, 3), (20, 13, 4), (9, 8, 1), (1, 1, 3), (8, 16, 3))]
    for index, pano in enumerate(panoramas):
        (kernel, kernel_flags), (numpy, numpy_flags) = _block_statistics(pano, False), _block_statistics(pano, True)
        for ours, theirs in zip(numpy, kernel):
            np.testing.assert_array_equal(ours.view(np.uint64), theirs.view(np.uint64))
        np.testing.assert_array_equal(numpy_flags, kernel_flags)
        # and what they are: each block's extremes exactly, its sum as float64 sums it
        height, width = pano.shape[:2]
        rows, columns = kernel[0].shape
        magnitude = np.full((rows * 8, columns * 8), np.nan)
        magnitude[:height, :width] = np.abs(pano.astype(np.float64)).sum(axis=-1)
        blocks = magnitude.reshape(rows, 8, columns, 8).transpose(0, 2, 1, 3).reshape(rows, columns, 64)
        np.testing.assert_array_equal(kernel[0], np.nanmax(blocks, axis=-1))
        np.testing.assert_array_equal(kernel[1], np.nanmin(blocks, axis=-1))
        np.testing.assert_allclose(kernel[2], np.nansum(blocks, axis=-1), rtol=1e-13, atol=0)
        if index < real:
            assert 0 < kernel_flags.sum() < kernel_flags.size


def test_an_area_cube_baked_the_numpy_way_has_the_same_bytes(monkeypatch):
    """The whole filter, on a real sky with a sun, with both ways to the block statistics."""
    from helpers import real_panoramas

    from texbake.bakers import cube
    from texbake.kernels import _jit, resample

    pano = list(real_panoramas().values())[-1].copy()
    pano[40:42, 300:302] = 3e4
    spec = cube.CubeSpec(input="x", size=64, mips=False).validate()
    with monkeypatch.context() as patch:
        # the kernels even where no earlier test compiled them: an input this small would
        # otherwise take numpy's way here too, and the test compare numpy with itself
        patch.setattr(_jit, "NUMPY_WAY_VALUES", -1)
        compiled = cube.bake(spec, pano).levels[0]
    taken = []
    monkeypatch.setattr(resample, "ready_here", lambda kernel, *args, **kwargs: taken.append(kernel) and False)
    numpy_way = cube.bake(spec, pano).levels[0]
    assert taken == [resample._block_extremes, resample._block_flags]
    np.testing.assert_array_equal(numpy_way.view(np.uint32), compiled.view(np.uint32))


def test_a_process_baking_many_compiles_past_the_numpy_way_budget(monkeypatch):
    """Small inputs take numpy's way while the kernel is uncached, up to a budget of values a
    process: one that bakes many then runs the kernel (and caches it for the runs after)."""
    from texbake.kernels import _jit

    monkeypatch.setattr(_jit, "_NUMPY_WAY_SPENT", {})
    monkeypatch.setattr(_jit, "compiled_or_cached", lambda kernel, types: False)
    monkeypatch.setattr(_jit, "NUMPY_WAY_BUDGET", 10)
    kernel, argument = mips._halve_cube, np.zeros(3)
    assert [_jit.ready_here(kernel, argument, values=4) for _ in range(3)] == [False, False, True]
    assert _jit.ready_here(kernel, argument, values=_jit.NUMPY_WAY_VALUES + 1)  # big: compiled at once
    with _jit.kernels_for_every_size():
        assert _jit.ready_here(mips._quarter_cube, argument, values=1)
    assert not _jit.ready_here(mips._quarter_cube, argument, values=1)
    _jit.compiled_elsewhere(True)
    try:  # while another process compiles it, numpy's way whatever was spent
        assert not _jit.ready_here(kernel, argument, values=4)
    finally:
        _jit.compiled_elsewhere(False)


def test_the_second_process_leaves_the_half_floats_for_last(monkeypatch):
    """Its tiny bakes take numpy's way to the kernels ``numpy_way_for`` names, whatever the
    size, until they are cached (the bake takes that way to them meanwhile: compiling them
    first served only the runs after); any other kernel and outside the block, as before."""
    from texbake.kernels import _jit, halves

    cached = set()
    monkeypatch.setattr(_jit, "compiled_or_cached", lambda kernel, types: kernel in cached)
    argument = np.zeros(3)
    with _jit.kernels_for_every_size(), _jit.numpy_way_for(halves._to_half_bits, halves._to_float_bits):
        assert not _jit.ready_here(halves._to_half_bits, argument, values=1 << 30)
        assert not _jit.ready_here(halves._to_float_bits, argument, values=1)
        assert _jit.ready_here(mips._halve_cube, argument, values=1)
        cached.add(halves._to_half_bits)
        assert _jit.ready_here(halves._to_half_bits, argument, values=1)
    assert _jit.ready_here(halves._to_float_bits, argument, values=1 << 30)
