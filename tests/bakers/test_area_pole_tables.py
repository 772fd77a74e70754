"""The area filter's pole tables: the pixel weights of the pole faces' costliest texels, read
back instead of summed anew, give what the sums give (against bakes that tabulate nothing)."""

import numba
import numpy as np
import pytest

from texbake import conventions
from texbake.bakers import cube
from texbake.kernels import resample, sphere

from helpers import listed_weights


def _sunny_sky(row):
    """A real photograph at 1024 x 512 with a 3-pixel sun ``row`` rows from the zenith."""
    from helpers import real_panoramas

    pano = np.repeat(np.repeat(real_panoramas()["riverwalk_canarywharf"], 2, 0), 2, 1)
    pano[row - 1:row + 2, 516:519] = 1e5
    return pano


def _bake(pano, size, threads=None):
    """The default cube's faces; panoramas of other than three channels (which ``cube.bake``
    makes RGB) straight from ``resample_faces``, with the GL faces."""
    spec = cube.CubeSpec(input="x", size=size, mips=False).validate()
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(threads or before)
        if pano.shape[2] != 3:
            return resample.resample_faces(pano, size, sphere.PRESET_IDS["openexr"], np.eye(3),
                                           conventions.FACE_MAJOR, conventions.FACE_U, conventions.FACE_V,
                                           2.0 / size, 1.0 / size - 1.0, 1.0 / size, "area")
        return cube.bake(spec, pano).levels[0]
    finally:
        numba.set_num_threads(before)


def _pole_entries():
    return [value for key, value in resample._TABLES.items() if key[0] == "pole"]


@pytest.mark.parametrize("row", [3, 12])
@pytest.mark.parametrize("size", [64, 128, 256])
def test_pole_tables_change_no_byte(monkeypatch, row, size):
    """The texels the tables hold, read from them or listed anew by the kernel: the same bytes,
    on one thread and on two, as the first bake of a size (which does without them unless their
    builder is compiled) and a bake that tabulates nothing."""
    _assert_pole_tables_change_no_byte(monkeypatch, _sunny_sky(row), size)


@pytest.mark.parametrize("channels", [1, 4])
def test_pole_tables_change_no_byte_beside_rgb(monkeypatch, channels):
    """Other channel counts than three are baked three at a time (``resample_faces``): the
    tables give the sums' bytes for each group too."""
    rgb = _sunny_sky(3)
    pano = rgb[..., :1] if channels == 1 else np.concatenate([rgb, rgb[..., 1:2] * 0.5], axis=2)
    _assert_pole_tables_change_no_byte(monkeypatch, np.ascontiguousarray(pano), 128)


@pytest.mark.parametrize("size", [64, 128, 512])
def test_other_channel_counts_bake_as_groups_of_three(size):
    """The tile kernels read three channels; ``resample_faces`` bakes 1, 2, 4 or 5 in groups of
    three, the last channel repeated, with the refinement's tests over every channel: a channel
    that copies another gets its bytes (in another group, or padding its own), a group of zeros
    leaves the RGB bake's bytes, and a grey panorama bakes to the grey RGB bake's channel (the
    tests' magnitudes and threshold scale by three alike)."""
    rgb = _sunny_sky(12)
    rgb[200:203, 100:103] = 3e4  # a second sun, away from the pole
    resample._TABLES.clear()
    resample._POLE_ASKED.clear()
    plain = _bake(rgb, size)
    zeros = np.zeros_like(rgb[..., :2])
    with_zeros = _bake(np.ascontiguousarray(np.concatenate([rgb, zeros], axis=2)), size)
    np.testing.assert_array_equal(with_zeros[..., :3], plain)
    assert not with_zeros[..., 3:].any()
    # channels 3 and 4 copy green and red: their group is (green, red, red)
    copies = np.ascontiguousarray(np.concatenate([rgb, rgb[..., 1:2], rgb[..., :1]], axis=2))
    faces = _bake(copies, size)
    assert faces.shape == (6, size, size, 5)
    np.testing.assert_array_equal(faces[..., 3], faces[..., 1])
    np.testing.assert_array_equal(faces[..., 4], faces[..., 0])
    two = _bake(np.ascontiguousarray(np.repeat(rgb[..., 1:2], 2, axis=2)), size)
    np.testing.assert_array_equal(two[..., 1], two[..., 0])
    grey = np.ascontiguousarray(rgb[..., 1:2])
    np.testing.assert_array_equal(_bake(grey, size)[..., 0], _bake(np.repeat(grey, 3, axis=2), size)[..., 0])
    resample._TABLES.clear()
    assert np.isfinite(faces).all()


def _assert_pole_tables_change_no_byte(monkeypatch, pano, size):
    resample._TABLES.clear()
    resample._POLE_ASKED.clear()
    first = _bake(pano, size, 1)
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
        listed = _bake(pano, size, 2)
    resample._TABLES.clear()
    for other in (first, read_back, listed):
        np.testing.assert_array_equal(built, other)
    assert np.isfinite(built).all()


def test_pole_weights_are_each_texels_partition_of_unity():
    """Each tabulated list ends in its weight sum and weighs its pixels positively, 1 in all;
    a constant sky stays that constant within an ulp, as where texels are summed (float32
    plans)."""
    height, width = 512, 1024
    pano = np.full((height, width, 3), 0.37, np.float32)
    resample._TABLES.clear()
    resample._POLE_ASKED.clear()
    _bake(pano, 128)
    faces = _bake(pano, 128)
    slots, offsets, pixels, weights = _pole_entries()[0]
    resample._TABLES.clear()
    np.testing.assert_array_max_ulp(faces, np.full_like(faces, 0.37), maxulp=1)
    assert (pixels < height * width).all()
    tabulated = np.flatnonzero(np.diff(offsets))
    assert (pixels[offsets[tabulated + 1] - 1] == resample.LIST_END).all()
    for slot in tabulated[::max(1, tabulated.size // 200)]:
        texel = listed_weights(pixels[offsets[slot]:offsets[slot + 1]], weights[offsets[slot]:offsets[slot + 1]])
        assert min(texel.values()) > 0.0
        assert abs(sum(texel.values()) - 1.0) < 1e-12
    assert np.diff(offsets).max() <= resample.MAX_LISTED_ENTRIES
    assert offsets[-1] <= resample.MAX_POLE_TABLE_ENTRIES + resample.MAX_LISTED_ENTRIES
    # only the pole faces (+Y and -Y) hold any
    held = slots != resample.POLE_NONE
    assert held[2].any() and held[3].any() and not held[[0, 1, 4, 5]].any()


def test_pole_tables_only_where_the_tables_stay_in_memory():
    """Bigger faces' would be built for every band of every bake: none, and the bake sums."""
    size = 512
    assert not resample.keeps_area_tables(size)
    resample._TABLES.clear()
    _bake(np.full((512, 1024, 3), 1.0, np.float32), size)
    assert not _pole_entries()


def test_pole_tables_load_from_the_table_store_without_their_builder(tmp_path, monkeypatch):
    """A later process reads the tables an earlier one saved, compiled builder or not."""
    from texbake.formats.tables import TableStore

    pano = _sunny_sky(12)
    resample.set_table_store(TableStore(tmp_path, salt="test"))
    try:
        resample._TABLES.clear()
        resample._POLE_ASKED.clear()
        _bake(pano, 128)
        built = _bake(pano, 128)
        assert _pole_entries()
        resample._TABLES.clear()
        with monkeypatch.context() as patch:
            patch.setattr(resample, "_pole_builder_ready", lambda key: False)
            loaded = resample.TABLE_COUNTS["loaded"]
            again = _bake(pano, 128)
            assert _pole_entries() and resample.TABLE_COUNTS["loaded"] > loaded
    finally:
        resample.set_table_store(None)
        resample._TABLES.clear()
    np.testing.assert_array_equal(built, again)


@pytest.mark.parametrize("kind", [resample.POLE_CONCENTRATED, resample.POLE_SMOOTH, resample.POLE_REFINED])
def test_the_kernel_reads_each_kind_from_the_tables(monkeypatch, kind):
    """A table with one weight of each of a kind's lists off by 1% moves those texels: the bakes
    above agree because the tables are read, not because they are passed over."""
    pano = _sunny_sky(3)
    resample._TABLES.clear()
    resample._POLE_ASKED.clear()
    _bake(pano, 128)
    built = _bake(pano, 128)
    slots, offsets, pixels, weights = _pole_entries()[0]
    broken = weights.copy()
    lists = np.flatnonzero(np.diff(offsets))
    lists = lists[lists % resample.POLE_KINDS == kind]
    broken[offsets[lists]] *= 1.01  # the first entry of each is a pixel's weight
    assert (pixels[offsets[lists]] >= 0).all()
    with monkeypatch.context() as patch:
        patch.setattr(resample, "pole_tables", lambda *args: (slots, offsets, pixels, broken))
        moved = _bake(pano, 128)
    resample._TABLES.clear()
    assert (moved != built).any()
