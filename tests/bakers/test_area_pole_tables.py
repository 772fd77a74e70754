"""The area filter's pole tables: the pixel weights of the pole faces' costliest texels, read
back instead of summed anew, give what the sums give (against bakes that tabulate nothing)."""

import numba
import numpy as np
import pytest

from texbake.bakers import cube
from texbake.kernels import resample


def _sunny_sky(row):
    """A real photograph at 1024 x 512 with a 3-pixel sun ``row`` rows from the zenith."""
    from helpers import real_panoramas

    pano = np.repeat(np.repeat(real_panoramas()["riverwalk_canarywharf"], 2, 0), 2, 1)
    pano[row - 1:row + 2, 516:519] = 1e5
    return pano


def _bake(pano, size, threads=None):
    spec = cube.CubeSpec(input="x", size=size, mips=False).validate()
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(threads or before)
        return cube.bake(spec, pano).levels[0]
    finally:
        numba.set_num_threads(before)


def _pole_entries():
    return [value for key, value in resample._TABLES.items() if key[0] == "pole"]


@pytest.mark.parametrize("row", [3, 12])
@pytest.mark.parametrize("size", [64, 128, 256])
def test_pole_tables_give_what_the_sums_give(monkeypatch, row, size):
    """Tabulated or summed, every texel within one float32 ulp (measured: the same bytes), on
    one thread and on two, with the tables built and with them read back."""
    pano = _sunny_sky(row)
    resample._TABLES.clear()
    built = _bake(pano, size, 1)
    tables = _pole_entries()
    assert tables
    slots, offsets, pixels, weights = tables[0]
    lengths = np.diff(offsets).reshape(-1, resample.POLE_KINDS)
    # every kind has texels to read: both first-pass splits and the refinement
    assert (lengths > 0).any(axis=0).all()
    read_back = _bake(pano, size, 2)
    with monkeypatch.context() as patch:
        patch.setattr(resample, "pole_tables", lambda *args: resample._NO_POLE_WEIGHTS)
        summed = _bake(pano, size, 1)
    resample._TABLES.clear()
    np.testing.assert_array_equal(built, read_back)
    np.testing.assert_array_max_ulp(built, summed, maxulp=1)
    assert np.isfinite(built).all()


def test_pole_weights_are_each_texels_partition_of_unity():
    """Positive weights summing to 1 per texel, each pixel once: a constant sky stays that
    constant within an ulp, as where texels are summed (float32 plans)."""
    height, width = 512, 1024
    pano = np.full((height, width, 3), 0.37, np.float32)
    resample._TABLES.clear()
    faces = _bake(pano, 128)
    slots, offsets, pixels, weights = _pole_entries()[0]
    resample._TABLES.clear()
    np.testing.assert_array_max_ulp(faces, np.full_like(faces, 0.37), maxulp=1)
    assert (weights > 0.0).all() and (pixels < height * width).all()
    for slot in np.flatnonzero(np.diff(offsets)):
        share = weights[offsets[slot]:offsets[slot + 1]]
        assert abs(share.sum() - 1.0) < 1e-12
        assert np.unique(pixels[offsets[slot]:offsets[slot + 1]]).size == share.size
        assert share.size <= resample.MAX_POLE_PIXELS
    assert offsets[-1] <= resample.MAX_POLE_TABLE_ENTRIES + resample.MAX_POLE_PIXELS
    # only the pole faces (+Y and -Y) hold any
    tabulated = slots != resample.POLE_NONE
    assert tabulated[2].any() and tabulated[3].any() and not tabulated[[0, 1, 4, 5]].any()


def test_pole_tables_only_where_the_tables_stay_in_memory():
    """Bigger faces' would be built for every band of every bake: none, and the bake sums."""
    size = 512
    assert not resample.keeps_area_tables(size)
    resample._TABLES.clear()
    _bake(np.full((512, 1024, 3), 1.0, np.float32), size)
    assert not _pole_entries()
