"""What a cube bake holds at once: area-filter tables a band at a time, the mip chain without a
float64 copy of level 1, the panorama handed over and freed before the mips, and a whole
``texbake cube`` process within its decoded input plus output file plus 25%."""

import gc
import weakref

import numpy as np
import pytest

from helpers import peak_above_baseline
from texbake import conventions
from texbake.bakers import cube
from texbake.kernels import mips, resample, sphere


def _sunny_panorama(height, width, seed=0):
    rng = np.random.default_rng(seed)
    pano = (rng.random((height, width, 3), dtype=np.float32) * 4.0) ** 2
    pano[height // 2 - 2:height // 2 + 1, width // 3:width // 3 + 3] = 5e4  # a sun: the refinement runs
    pano[1, :] = 300.0  # bright rows at the pole
    return pano


@pytest.mark.parametrize("storage", ["ktx", "openexr"])
@pytest.mark.parametrize("height, size, yaw", [(128, 72, 20.0), (256, 40, 0.0), (1024, 136, 47.0)])
def test_banded_tables_make_the_same_faces_as_whole_ones(monkeypatch, storage, height, size, yaw):
    """One band a face and bands of 32 rows (the last one shorter: 72 = 32 + 32 + 8), bit for bit,
    with refinement, tall texels (1024 rows to 136 faces) and a yaw; and all six faces in one band
    alike, bit for bit on the faces banded bakes make from their own boxes, and on the side faces
    they make from another's (``side_face_turns``) to within the float32 rounding of the boxes'
    longitudes (a ten-thousandth of a pixel)."""
    pano = _sunny_panorama(height, 2 * height)
    if storage == "ktx":
        axes, coordinates = (conventions.FACE_U, conventions.FACE_V), (2.0 / size, 1.0 / size - 1.0, 1.0 / size)
    else:
        axes, coordinates = (conventions.EXR_FACE_U, conventions.EXR_FACE_V), conventions.exr_face_coordinates(size)
    args = (pano, size, sphere.PRESET_IDS["openexr"], conventions.yaw_matrix(yaw), conventions.FACE_MAJOR, *axes,
            *coordinates, "area")
    resample._TABLES.clear()
    assert resample.keeps_area_tables(size)  # all six faces in one band
    whole = resample.resample_faces(*args)
    resample._TABLES.clear()
    monkeypatch.setattr(resample, "MAX_KEPT_AREA_TABLE_BYTES", 0)
    monkeypatch.setattr(resample, "BAND_TABLE_BYTES", 1 << 40)
    assert resample.band_rows(size) == size
    per_face = resample.resample_faces(*args)
    resample._TABLES.clear()
    monkeypatch.setattr(resample, "BAND_TABLE_BYTES", resample.TABLE_BYTES_PER_TEXEL * size * resample.TILE)
    assert resample.band_rows(size) == resample.TILE
    banded = resample.resample_faces(*args)
    resample._TABLES.clear()
    assert np.array_equal(per_face, banded)
    turns = resample.side_face_turns(conventions.FACE_MAJOR, *axes, sphere.PRESET_IDS["openexr"])
    own = [face for face, (source, _) in enumerate(turns) if source == face]
    assert own == [0, 2, 3]
    assert np.array_equal(whole[own], per_face[own])
    np.testing.assert_allclose(per_face, whole, rtol=1e-4, atol=1e-4 * float(np.abs(whole).max()))


@pytest.mark.parametrize("storage", ["ktx", "openexr"])
@pytest.mark.parametrize("preset", conventions.LATLONG_PRESETS)
def test_side_faces_are_a_quarter_turn_of_the_first_in_longitude(storage, preset):
    """The turn ``side_face_turns`` names for a side face moves every direction of its source
    face onto it with the latitude unchanged and the longitude moved by the turn's u shift,
    by the presets' own mapping (``conventions``), not the kernels'."""
    axes = (conventions.FACE_U, conventions.FACE_V) if storage == "ktx" else (conventions.EXR_FACE_U,
                                                                             conventions.EXR_FACE_V)
    turns = resample.side_face_turns(conventions.FACE_MAJOR, *axes, sphere.PRESET_IDS[preset])
    assert [source for source, _ in turns] == [0, 0, 2, 3, 0, 0]
    to_uv = getattr(conventions, f"{preset}_dir_to_uv")
    a, b = np.meshgrid(np.linspace(-0.99, 0.99, 9), np.linspace(-0.99, 0.99, 9))

    def uv(face):
        d = (conventions.FACE_MAJOR[face][:, None, None] + a * axes[0][face][:, None, None]
             + b * axes[1][face][:, None, None])
        return to_uv(*d)

    for face, (source, shift) in enumerate(turns):
        assert shift in (0.0, 0.25, 0.5, 0.75) and (shift == 0.0) == (source == face)
        (u_face, v_face), (u_source, v_source) = uv(face), uv(source)
        np.testing.assert_allclose(v_face, v_source, atol=1e-12)
        moved = (u_source + shift - u_face + 0.5) % 1.0 - 0.5
        np.testing.assert_allclose(moved, 0.0, atol=1e-12)


@pytest.mark.parametrize("storage", ["ktx", "openexr", "transposed"])
@pytest.mark.parametrize("preset", conventions.LATLONG_PRESETS)
@pytest.mark.parametrize("size", [8, 9, 72])
def test_box_tables_mirror_half_of_each_face_onto_the_other(storage, preset, size):
    """Each texel's box is centred on the u of its centre's direction (by the presets' own mapping
    in ``conventions``, to float32), the half right of a face's middle column made as the mirror
    image of the left (``box_tables``): the same rows and width as its mirror texel; and faces
    whose u axis is not horizontal (the GL faces transposed) are not mirrored, but made whole."""
    if storage == "ktx":
        axes, coordinates = (conventions.FACE_U, conventions.FACE_V), (2.0 / size, 1.0 / size - 1.0, 1.0 / size)
    elif storage == "transposed":
        axes, coordinates = (conventions.FACE_V, conventions.FACE_U), (2.0 / size, 1.0 / size - 1.0, 1.0 / size)
    else:
        axes, coordinates = (conventions.EXR_FACE_U, conventions.EXR_FACE_V), conventions.exr_face_coordinates(size)
    assert resample.mirrors_faces(size, *coordinates[:2], axes[0]) == (storage != "transposed")
    scale, offset, half = coordinates
    height, width = 64, 128
    omega = np.empty((size, size))
    resample.sphere_texel_solid_angles(0, size, size, scale, offset, half, omega)
    resample._TABLES.clear()
    boxes = resample.box_tables(size, sphere.PRESET_IDS[preset], (height, width, 3), ("test", storage), (0, 6), 0,
                                size, conventions.FACE_MAJOR, *axes, scale, offset, half, lambda: omega)
    resample._TABLES.clear()
    grid = np.arange(size) * scale + offset
    b, a = np.meshgrid(grid, grid, indexing="ij")
    directions = (conventions.FACE_MAJOR[:, None, None, :] + a[None, :, :, None] * axes[0][:, None, None, :]
                  + b[None, :, :, None] * axes[1][:, None, None, :])
    u, _ = getattr(conventions, f"{preset}_dir_to_uv")(*np.moveaxis(directions, -1, 0))
    off_poles = np.abs(a) + np.abs(b) > 1e-9  # (a pole face's centre has no longitude)
    du = np.abs(boxes[..., 0] - u) % 1.0
    assert np.minimum(du, 1.0 - du)[:, off_poles].max() <= 1e-6
    if storage != "transposed":
        assert np.array_equal(boxes[:, :, ::-1, 1:], boxes[:, :, :, 1:])


def test_banded_bakes_build_the_boxes_of_three_faces(monkeypatch):
    """The four side faces share one face's boxes, so a banded bake builds (and stores) half of
    them: at 2048 faces 192 MB of boxes a size instead of 384 MB."""
    pano = _sunny_panorama(64, 128)
    size = 16
    args = (pano, size, sphere.PRESET_IDS["openexr"], np.eye(3), conventions.FACE_MAJOR, conventions.FACE_U,
            conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0, 1.0 / size, "area")
    monkeypatch.setattr(resample, "MAX_KEPT_AREA_TABLE_BYTES", 0)
    monkeypatch.setattr(resample, "BAND_TABLE_BYTES", 1 << 40)
    resample._TABLES.clear()
    before = resample.TABLE_COUNTS["built"]
    resample.resample_faces(*args)
    assert resample.TABLE_COUNTS["built"] - before == 3
    resample._TABLES.clear()


def test_band_rows_are_whole_tiles_of_about_the_band_budget():
    for size in (16, 64, 256, 1000, 1024, 2048, 4096, 16384):
        rows = resample.band_rows(size)
        assert rows == size or rows % resample.TILE == 0
        assert 1 <= rows <= size
        assert rows * size * resample.TABLE_BYTES_PER_TEXEL <= max(resample.BAND_TABLE_BYTES,
                                                                    resample.TILE * size * resample.TABLE_BYTES_PER_TEXEL)
    assert resample.band_rows(1024) == 256 and resample.band_rows(2048) == 128


def test_table_memory_is_bounded_least_recent_out_and_big_area_tables_are_not_kept(monkeypatch):
    resample._TABLES.clear()
    monkeypatch.setattr(resample, "MAX_CACHED_TABLE_BYTES", 3000)
    for key in range(4):
        resample._cached(("test", key), lambda: (np.zeros(1000, np.uint8),))
    assert [key for _, key in resample._TABLES] == [1, 2, 3]
    resample._cached(("test", 1), lambda: pytest.fail("kept, so not built again"))
    resample._cached(("test", 4), lambda: (np.zeros(1000, np.uint8),))
    assert [key for _, key in resample._TABLES] == [3, 1, 4]  # 2 was the least recently used
    resample._cached(("test", 5), lambda: (np.zeros(5000, np.uint8),))  # bigger than the budget
    resample._cached(("test", 6), lambda: (np.zeros(10, np.uint8),), keep=False)
    assert [key for _, key in resample._TABLES] == [3, 1, 4]
    resample._TABLES.clear()
    # all six faces' boxes and plan at 256 faces are 12 MiB and stay; at 512, 48 MiB, they do not
    assert resample.keeps_area_tables(256) and not resample.keeps_area_tables(512)


@pytest.mark.parametrize("size", [4, 12, 20, 64])
@pytest.mark.parametrize("channels", [3, 4])
def test_levels_one_and_two_in_one_pass_are_two_halvings(size, channels):
    rng = np.random.default_rng(size)
    faces = (rng.random((6, size, size, channels), dtype=np.float32) * 10.0) ** 3
    levels = mips.cube_mip_chain(faces)
    # two steps of the one-level kernel, each over float64 means of the level above
    mean_1 = np.empty((6, size // 2, size // 2, channels))
    stored_1 = np.empty(mean_1.shape, np.float32)
    mips._halve_cube(0, 6 * (size // 2), faces, sphere.texel_solid_angles(size), mean_1, stored_1)
    mean_2 = np.empty((6, size // 4, size // 4, channels))
    stored_2 = np.empty(mean_2.shape, np.float32)
    mips._halve_cube(0, 6 * (size // 4), mean_1, sphere.texel_solid_angles(size // 2), mean_2, stored_2)
    assert np.array_equal(levels[1], stored_1) and np.array_equal(levels[2], stored_2)
    mean_3 = np.empty((6, size // 8 or 1, size // 8 or 1, channels))
    if size >= 8 and size % 8 == 0:
        stored_3 = np.empty(mean_3.shape, np.float32)
        mips._halve_cube(0, 6 * (size // 8), mean_2, sphere.texel_solid_angles(size // 4), mean_3, stored_3)
        assert np.array_equal(levels[3], stored_3)
    assert [level.shape[1] for level in levels] == [max(1, size >> k) for k in range(len(levels))]


def test_a_handed_over_panorama_is_freed_before_the_mips(monkeypatch):
    pano = _sunny_panorama(64, 128)
    spec = cube.CubeSpec(input="sky.exr", size=16).validate()
    expected = cube.bake(spec, pano)
    seen = {}
    chain = mips.cube_mip_chain

    def watching(level0, *args):
        gc.collect()
        seen["alive"] = alive() is not None
        return chain(level0, *args)

    monkeypatch.setattr(mips, "cube_mip_chain", watching)
    handed = [pano.copy()]
    alive = weakref.ref(handed[0])
    texture = cube.bake(spec, handed)
    assert handed == [] and seen == {"alive": False}
    assert all(np.array_equal(a, b) for a, b in zip(texture.levels, expected.levels))
    # an array passed as such is the caller's: left alone
    cube.bake(spec, pano)
    assert pano.shape == (64, 128, 3)


def test_cube_process_peak_is_within_input_plus_output_plus_a_quarter(tmp_path):
    """4096 x 2048 half EXR -> 1024 faces, area + mips, rgba16f KTX2 (the default bake): the
    peak above the same command on a 16 x 8 panorama.  Measured 1.11x the decoded input (96 MiB)
    plus the file (64 MiB); before bands of tables and the hand-over it was 2.83x."""
    import OpenEXR

    def write(path, pano):
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     {"RGB": pano.astype(np.float16)}).write(str(path))

    pano = _sunny_panorama(256, 512, seed=3)
    big = np.repeat(np.repeat(pano, 8, 0), 8, 1)
    write(tmp_path / "tiny.exr", pano[::32, ::32])
    write(tmp_path / "big.exr", big)
    result, above_kib = peak_above_baseline(("cube", tmp_path / "tiny.exr", "-o", tmp_path / "tiny.ktx2"),
                                            ("cube", tmp_path / "big.exr", "-o", tmp_path / "big.ktx2"))
    assert "1024x1024 x6, 11 level(s), area" in result.stderr
    budget_kib = (big.astype(np.float32).nbytes + (tmp_path / "big.ktx2").stat().st_size) / 1024
    assert above_kib <= 1.25 * budget_kib, above_kib / budget_kib
