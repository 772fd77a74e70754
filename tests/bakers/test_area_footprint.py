"""The area filter's exact footprint refinement and its panorama reduction, against
independent computations: polygon clipping in plain Python, finite differences of the
conventions' lat-long map, exact band sums."""

import math

import numba
import numpy as np
import pytest

from texbake import conventions
from texbake.bakers import cube
from texbake.kernels import resample, sphere

#: The sums' weight list, empty: their values, not their weights.
NO_LIST = np.empty(0)


def _shim(name):
    from helpers import from_python

    return from_python(getattr(resample, name))


split_footprint_mean = _shim("_split_footprint_mean")
tall_footprint_mean = _shim("_tall_footprint_mean")


@pytest.fixture(autouse=True, scope="module")
def _helpers_linked():
    """The footprint sums call their helpers through cells a bake fills first (``_jit.linked``)."""
    resample.link_area_helpers()
    resample.link_tall_sums()


# inlined into their callers (numba inlines no call through *args): shims that name every argument
@numba.njit
def footprint_mean(pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c, acc, entries):
    return resample._footprint_mean(pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c, acc,
                                    entries)


@numba.njit
def footprint_window(pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c, window, weights):
    return resample._footprint_window(pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c,
                                      window, weights)


def energy_error(pano, faces):
    """Relative error of the first channel's energy of ``faces`` against ``pano``'s."""
    weights = sphere.latlong_pixel_solid_angles(*pano.shape[:2])
    truth = (pano[..., 0].astype(np.float64) * weights[:, None]).sum()
    energy = (faces[..., 0].astype(np.float64) * sphere.texel_solid_angles(faces.shape[1])[None]).sum()
    return energy / truth - 1.0


def area_energy_error(pano, size):
    """``energy_error`` of the default area cube of ``pano`` at ``size`` faces."""
    spec = cube.CubeSpec(input="x", size=size, filter="area").validate()
    return energy_error(pano, cube.bake(spec, pano).levels[0])


def listed_mean(pano, entries):
    """The mean a weight list (``resample._add_entry``) gives ``pano``."""
    from helpers import listed_weights

    count = int(entries[0])
    assert count > 0
    texel = listed_weights(entries[1:1 + 2 * count:2], entries[2:2 + 2 * count:2])
    flat = pano.reshape(-1, pano.shape[2]).astype(np.float64)
    return sum(weight * flat[pixel] for pixel, weight in texel.items())


def clip(polygon, keep):
    """Sutherland-Hodgman against one half-plane, ``keep(point) -> signed distance <= 0``."""
    out = []
    for k, p in enumerate(polygon):
        q = polygon[(k + 1) % len(polygon)]
        sp, sq = keep(p), keep(q)
        if sp <= 0:
            out.append(p)
        if (sp < 0 < sq) or (sq < 0 < sp):
            t = sp / (sp - sq)
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def shoelace(polygon):
    return 0.5 * abs(sum(p[0] * q[1] - q[0] * p[1] for p, q in zip(polygon, polygon[1:] + polygon[:1])))


def clipped_mean(pano, row_weight, corners):
    """Mean of ``pano`` over a convex polygon in pixel coordinates, each pixel weighted by its
    clipped area times its row's solid angle."""
    xs, ys = zip(*corners)
    total, acc = 0.0, np.zeros(pano.shape[2])
    for row in range(math.floor(min(ys)), math.floor(max(ys)) + 1):
        for col in range(math.floor(min(xs)), math.floor(max(xs)) + 1):
            cell = corners
            for keep in (lambda p: col - p[0], lambda p: p[0] - col - 1, lambda p: row - p[1],
                         lambda p: p[1] - row - 1):
                cell = clip(cell, keep) if cell else cell
            if len(cell) < 3:
                continue
            weight = shoelace(cell) * row_weight[row]
            acc += weight * pano[row, col % pano.shape[1]]
            total += weight
    return acc / total


def parallelogram(face, a, b, half, height, width):
    """The texel's footprint to first order, from central differences of the conventions' map."""
    def pixel(da, db):
        d = conventions.FACE_MAJOR[face] + (a + da) * conventions.FACE_U[face] + (b + db) * conventions.FACE_V[face]
        u, v = conventions.openexr_dir_to_uv(*d)
        return np.array([u * width, v * height])

    step = 1e-6
    centre = pixel(0.0, 0.0)
    jac_a = (pixel(step, 0.0) - pixel(-step, 0.0)) / (2 * step) * 2 * half
    jac_b = (pixel(0.0, step) - pixel(0.0, -step)) / (2 * step) * 2 * half
    for jac in (jac_a, jac_b):  # the short way round the u = 0/1 seam
        jac[0] -= width * round(jac[0] / width)
    return centre, [tuple(centre + sa * jac_a + sb * jac_b) for sa, sb in
                    ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5))]



def exact_corners(face, a, b, half, height, width, centre_x):
    """The texel's four corners mapped exactly (columns unwrapped around ``centre_x``)."""
    corners = []
    for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        d = (conventions.FACE_MAJOR[face] + (a + sa * half) * conventions.FACE_U[face]
             + (b + sb * half) * conventions.FACE_V[face])
        u, v = conventions.openexr_dir_to_uv(*d)
        x = u * width
        corners.append((x - width * round((x - centre_x) / width), v * height))
    return corners


def footprint(face, a, b, half, height, width):
    """The footprint the kernel integrates: the Jacobian parallelogram, or within QUAD_POLE_RATIO
    of its heights of a pole or near a cube corner (QUAD_CORNER) the quadrilateral through the
    exact corners."""
    centre, corners = parallelogram(face, a, b, half, height, width)
    reach_y = 0.5 * (max(y for _, y in corners) - min(y for _, y in corners))
    near_corner = abs(a) + half > resample.QUAD_CORNER and abs(b) + half > resample.QUAD_CORNER
    if min(centre[1], height - centre[1]) < resample.QUAD_POLE_RATIO * 2 * reach_y or near_corner:
        return centre, exact_corners(face, a, b, half, height, width, centre[0])
    return centre, corners

@pytest.mark.parametrize("face, a, b", [(4, 0.1, -0.3), (0, -0.83, 0.77), (2, 0.6, -0.55), (5, 0.97, 0.02),
                                        (3, -0.4, 0.9)])
def test_footprint_mean_is_the_exact_overlap_mean(face, a, b):
    rng = np.random.default_rng(face)
    height, width = 128, 256
    pano = rng.random((height, width, 3)).astype(np.float32) * np.float32(10.0)
    row_weight = sphere.latlong_row_bands(height)
    half = 1.0 / 48  # a texel of about 1.7 rows
    centre, corners = footprint(face, a, b, half, height, width)
    acc = np.empty(3)
    ok = footprint_mean(pano, row_weight, conventions.FACE_MAJOR.astype(np.float64),
                                  conventions.FACE_U.astype(np.float64), conventions.FACE_V.astype(np.float64),
                                  face, a, b, half, resample._u_sign(sphere.PRESET_IDS["openexr"]),
                                  float(centre[0]), float(centre[1]), acc, NO_LIST)
    assert ok
    np.testing.assert_allclose(acc, clipped_mean(pano.astype(np.float64), row_weight, corners), rtol=1e-6)
    # as a weight list, the same mean (the pole tables' weights come from it)
    entries = np.zeros(1 + 2 * 4096)
    assert footprint_mean(pano, row_weight, conventions.FACE_MAJOR.astype(np.float64),
                                    conventions.FACE_U.astype(np.float64), conventions.FACE_V.astype(np.float64),
                                    face, a, b, half, resample._u_sign(sphere.PRESET_IDS["openexr"]),
                                    float(centre[0]), float(centre[1]), np.empty(3), entries)
    np.testing.assert_allclose(listed_mean(pano, entries), acc, rtol=1e-12)
    # the sums are RGB's (the tile kernels'): two channels, or RGB with a one-value ``acc``,
    # decline and write nothing past ``acc``
    for channels, length in ((2, 2), (3, 1)):
        guard = np.full(4, 7.0)
        assert not footprint_mean(np.ascontiguousarray(pano[..., :channels]), row_weight, *_bases(), face, a, b, half,
                                  resample._u_sign(sphere.PRESET_IDS["openexr"]), float(centre[0]),
                                  float(centre[1]), guard[:length], NO_LIST)
        assert (guard[length:] == 7.0).all()


@pytest.mark.parametrize("face, a, b, quad", [(4, 0.1, -0.3, False), (0, -0.6, 0.2, False), (2, 0.6, -0.55, True),
                                              (2, 0.2, -0.3, True), (3, 0.3, 0.1, True), (1, 0.7, -0.8, True)])
def test_footprint_is_the_parallelogram_far_from_the_poles_and_the_exact_quadrilateral_near(face, a, b, quad):
    """At 1024 x 512 a texel of about 0.9 rows: within QUAD_POLE_RATIO of its heights of a pole
    (72 rows) or near a cube corner (both |a| and |b| past QUAD_CORNER) the kernel integrates the
    quadrilateral through its exact corners, elsewhere its Jacobian parallelogram; each against
    polygon clipping."""
    rng = np.random.default_rng(3)
    height, width = 512, 1024
    pano = rng.random((height, width, 3)).astype(np.float32)
    row_weight = sphere.latlong_row_bands(height)
    half = 1.0 / 192
    centre, corners = parallelogram(face, a, b, half, height, width)
    near = min(centre[1], height - centre[1]) < resample.QUAD_POLE_RATIO * 2 * 0.5 * (
        max(y for _, y in corners) - min(y for _, y in corners)) or (
        abs(a) + half > resample.QUAD_CORNER and abs(b) + half > resample.QUAD_CORNER)
    assert near == quad
    if quad:
        corners = exact_corners(face, a, b, half, height, width, centre[0])
    acc = np.empty(3)
    assert footprint_mean(pano, row_weight, *_bases(), face, a, b, half, resample._u_sign(sphere.PRESET_IDS["openexr"]),
                          float(centre[0]), float(centre[1]), acc, NO_LIST)
    np.testing.assert_allclose(acc, clipped_mean(pano.astype(np.float64), row_weight, corners), rtol=1e-6)


def _window_mean(pano, record, weights):
    """The window's weighted mean in plain numpy, from ``_footprint_window``'s record."""
    size = resample.FOOTPRINT_WINDOW
    row, col = divmod(int(record), pano.shape[1])
    block = pano[row:row + size, col:col + size].astype(np.float64)
    shares = weights.astype(np.float64).reshape(size, size)
    return (shares[..., None] * block).sum(axis=(0, 1)) / shares.sum()


@pytest.mark.parametrize("face, a, b", [(4, 0.1, -0.3), (0, -0.83, 0.77), (2, 0.6, -0.55), (5, 0.97, 0.02),
                                        (3, -0.4, 0.9)])
def test_footprint_window_weights_give_the_exact_overlap_mean(face, a, b):
    """The weights a refined texel keeps between bakes: over a sky with a sun in it, their mean
    is the clipped-polygon mean, as ``_footprint_mean``'s is."""
    rng = np.random.default_rng(face)
    height, width = 128, 256
    pano = np.exp(rng.normal(0.0, 3.0, (height, width, 3))).astype(np.float32)
    row_weight = sphere.latlong_row_bands(height)
    half = 1.0 / 48
    centre, corners = footprint(face, a, b, half, height, width)
    pano[int(centre[1]), int(centre[0]) % width] = 1e5  # a sun inside the footprint
    weights = np.full(resample.FOOTPRINT_WINDOW ** 2, np.nan, np.float32)
    record = footprint_window(pano, row_weight, *_bases(), face, a, b, half,
                                        resample._u_sign(sphere.PRESET_IDS["openexr"]), float(centre[0]),
                                        float(centre[1]), np.empty(resample.FOOTPRINT_WINDOW ** 2), weights)
    assert record < resample.FOOTPRINT_GENERAL
    assert (weights >= 0).all() and abs(weights.sum() - 1.0) < 1e-6
    np.testing.assert_allclose(_window_mean(pano, record, weights),
                               clipped_mean(pano.astype(np.float64), row_weight, corners), rtol=1e-6)


def test_footprint_window_declines_what_it_cannot_hold():
    """Near a pole it says so (the sub-texels take over); a footprint wider than the window or
    across the u = 0/1 seam is left to ``_footprint_mean``."""
    height, width = 128, 256
    pano = np.ones((height, width, 1), np.float32)
    row_weight = sphere.latlong_row_bands(height)
    scratch, weights = np.empty(resample.FOOTPRINT_WINDOW ** 2), np.empty(resample.FOOTPRINT_WINDOW ** 2, np.float32)
    u_sign = resample._u_sign(sphere.PRESET_IDS["openexr"])

    def record(face, a, b, half):
        centre, _ = parallelogram(face, a, b, half, height, width)
        return footprint_window(pano, row_weight, *_bases(), face, a, b, half, u_sign, float(centre[0]),
                                          float(centre[1]), scratch, weights)

    assert record(2, 0.05, 0.0, 1.0 / 48) == resample.FOOTPRINT_POLE
    assert record(4, 0.1, -0.3, 1.0 / 16) == resample.FOOTPRINT_GENERAL  # about 5 rows tall
    # the -Z face's centre is u = 0 in the openexr preset: its footprint straddles the seam
    assert record(5, 0.0, 0.0, 1.0 / 48) == resample.FOOTPRINT_GENERAL
    assert record(4, 0.1, -0.3, 1.0 / 48) < resample.FOOTPRINT_GENERAL


def _real_sky_with_a_sun():
    """The second real photograph at 2048 x 1024 (pixels repeated) with a 3 x 3 sun of 5e4."""
    from texbake.bench import real_skies

    skies = real_skies()
    if not skies:
        pytest.skip("needs data/real (a source checkout)")
    pano = np.repeat(np.repeat(list(skies.values())[1], 2, 0), 2, 1)
    pano[100:103, 300:303] = 5e4
    return pano


@pytest.mark.parametrize("size", [128, 256])
def test_kept_footprints_change_no_byte(monkeypatch, size):
    """A real sky with a sun: the first bake fills the footprint windows, the second reads
    them; both equal a bake that keeps none, on one thread and on two."""
    import numba

    pano = _real_sky_with_a_sun()

    def bake():
        return cube.bake(cube.CubeSpec(input="x", size=size, mips=False).validate(), pano).levels[0]

    assert resample.keeps_area_tables(size)
    resample._TABLES.clear()
    first, second = bake(), bake()
    kept = [key for key in resample._TABLES if key[0] == "footprints"]
    assert kept and all((resample._TABLES[key][0] != resample.FOOTPRINT_UNKNOWN).any() for key in kept)
    threads = numba.get_num_threads()
    try:
        with monkeypatch.context() as patch:
            patch.setattr(resample, "footprint_tables", lambda *args: resample._NO_FOOTPRINTS)
            numba.set_num_threads(1)
            none_kept = bake()
    finally:
        numba.set_num_threads(threads)
        resample._TABLES.clear()
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(first, none_kept)


def test_footprint_mean_declines_near_a_pole():
    height, width = 128, 256
    pano = np.ones((height, width, 3), np.float32)
    acc = np.zeros(3)
    # +Y face centre region: a few rows from the pole
    d = conventions.FACE_MAJOR[2] + 0.05 * conventions.FACE_U[2]
    u, v = conventions.openexr_dir_to_uv(*d)
    ok = footprint_mean(pano, sphere.latlong_row_bands(height), conventions.FACE_MAJOR.astype(np.float64),
                                  conventions.FACE_U.astype(np.float64), conventions.FACE_V.astype(np.float64), 2,
                                  0.05, 0.0, 1.0 / 48, -1.0, u * width, v * height, acc, NO_LIST)
    assert not ok and acc[0] == 0.0


def _bases():
    return (conventions.FACE_MAJOR.astype(np.float64), conventions.FACE_U.astype(np.float64),
            conventions.FACE_V.astype(np.float64))


def sub_parallelogram_mean(pano, row_weight, face, a, b, half, k):
    """The texel's mean over k x k sub-texels, each its footprint clipped against the pixels in
    plain Python (``clipped_mean``), weighted by its solid angle."""
    height, width = pano.shape[:2]
    step = 2 * half / k
    means, weights = [], []
    for sj in range(k):
        for si in range(k):
            sa, sb = a - half + (si + 0.5) * step, b - half + (sj + 0.5) * step
            _, corners = footprint(face, sa, sb, step / 2, height, width)
            means.append(clipped_mean(pano.astype(np.float64), row_weight, corners))
            weights.append(step * step / (1 + sa * sa + sb * sb) ** 1.5)
    return np.average(means, axis=0, weights=weights)


@pytest.mark.parametrize("a, b, k", [(0.3, 0.05, 2), (0.0, 0.3, 2), (0.1, 0.2, 3), (-0.12, 0.15, 4)])
def test_split_footprint_mean_is_the_exact_mean_over_sub_parallelograms(a, b, k):
    """A refined texel too near the pole for one parallelogram (+Y face, 1.7-row texels): the
    smallest split whose sub-texels are all far enough, each sub-texel's parallelogram clipped
    against the pixels in plain Python, weighted by its solid angle."""
    rng = np.random.default_rng(7)
    height, width = 128, 256
    pano = rng.random((height, width, 3)).astype(np.float32) * np.float32(10.0)
    row_weight = sphere.latlong_row_bands(height)
    half = 1.0 / 48
    bases = _bases()
    u_sign = resample._u_sign(sphere.PRESET_IDS["openexr"])
    centre, _ = parallelogram(2, a, b, half, height, width)
    single = np.empty(3)
    assert not footprint_mean(pano, row_weight, *bases, 2, a, b, half, u_sign, float(centre[0]),
                                        float(centre[1]), single, NO_LIST)
    acc, scratch = np.empty(3), np.empty(3)
    assert split_footprint_mean(pano, row_weight, sphere.PRESET_IDS["openexr"], *bases, 2, a, b, half,
                                          u_sign, 0.0, 2, resample.MAX_FOOTPRINT_SPLIT, acc, scratch, NO_LIST)
    entries = np.zeros(1 + 2 * 4096)
    assert split_footprint_mean(pano, row_weight, sphere.PRESET_IDS["openexr"], *bases, 2, a, b, half,
                                          u_sign, 0.0, 2, resample.MAX_FOOTPRINT_SPLIT, np.empty(3), scratch, entries)
    np.testing.assert_allclose(listed_mean(pano, entries), acc, rtol=1e-12)
    np.testing.assert_allclose(acc, sub_parallelogram_mean(pano, row_weight, 2, a, b, half, k), rtol=1e-6)
    if k > 2:  # the coarser split would not do: a sub-texel of it is too near the pole
        coarse = k - 1
        step = 2 * half / coarse
        near = [(a - half + (si + 0.5) * step, b - half + (sj + 0.5) * step) for sj in range(coarse)
                for si in range(coarse)]
        assert any(not footprint_mean(pano, row_weight, *bases, 2, sa, sb, step / 2, u_sign,
                                                *(float(x) for x in parallelogram(2, sa, sb, step / 2, height,
                                                                                  width)[0]), single, NO_LIST)
                   for sa, sb in near)


def test_split_footprint_mean_declines_at_the_pole():
    """Even four by four sub-texels of a texel on the pole are too near it: sub-texel boxes then."""
    pano = np.ones((128, 256, 3), np.float32)
    acc, scratch = np.empty(3), np.empty(3)
    assert not split_footprint_mean(pano, sphere.latlong_row_bands(128), sphere.PRESET_IDS["openexr"],
                                    *_bases(), 2, 0.0, 0.0, 1.0 / 48, -1.0, 0.0, 2, resample.MAX_FOOTPRINT_SPLIT, acc,
                                    scratch, NO_LIST)
    entries = np.zeros(1 + 2 * 4096)
    assert not split_footprint_mean(pano, sphere.latlong_row_bands(128), sphere.PRESET_IDS["openexr"],
                                    *_bases(), 2, 0.0, 0.0, 1.0 / 48, -1.0, 0.0, 2, resample.MAX_FOOTPRINT_SPLIT, acc,
                                    scratch, entries)
    assert entries[0] == 0.0  # a split that fails leaves no weight behind


def test_ring_concentrated_sees_a_source_beside_the_pole_rows():
    """Pole texels are split into 0.1-row sub-texels only when the rings around them hold a bright
    source beside something darker; a smooth sky gets the cheaper one-row split."""
    height, width = 256, 512
    rows = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None, None]
    sky = np.broadcast_to(1.0 + rows, (height, width, 3)).astype(np.float32)
    sunny = sky.copy()
    sunny[5:8, 300:303] = 1e4

    def concentrated(pano, y0, y1):
        shape = (-(-height // resample.BLOCK), -(-width // resample.BLOCK))
        block_max, block_min, block_sum = (np.empty(shape) for _ in range(3))
        resample._block_extremes(0, block_max.shape[0], pano, block_max, block_min, block_sum, np.zeros(1, np.int64))
        bright = resample.BRIGHT_FACTOR * block_sum.sum() / (height * width)
        return resample._ring_concentrated(block_max, block_min, y0, y1, bright)

    assert not concentrated(sky, 0.0, 2.0)
    assert concentrated(sunny, 0.0, 2.0)  # the sun is three rows below the texel's box
    assert concentrated(sunny, 9.0, 10.0)  # ... and one row above this one
    assert not concentrated(sunny, 40.0, 42.0)  # rings far from it


@pytest.mark.parametrize("background", ["flat", "bellparkpier_arboretum", "riverwalk_canarywharf"])
@pytest.mark.parametrize("row", [6, 12, 20, 40])
@pytest.mark.parametrize("size", [128, 256])
def test_sun_near_a_pole_keeps_its_energy(background, row, size):
    """A 3-pixel sun a few rows from the zenith, where refined texels are integrated over sub-texels'
    parallelograms (or sub-texel boxes nearer), on a flat sky and on the real photographs (their
    detail refined around it too): within 0.5% (measured at most 0.09%; sub-texels weighted
    wrongly lose up to 14%)."""
    from helpers import real_panoramas

    if background == "flat":
        pano = np.full((512, 1024, 3), 0.5, np.float32)
    else:  # the 512 x 256 photograph at 1024 x 512, each pixel repeated
        pano = np.repeat(np.repeat(real_panoramas()[background], 2, 0), 2, 1)
    pano[row - 1:row + 2, 516:519] = 1e5
    assert abs(area_energy_error(pano, size)) <= 0.005


@pytest.mark.parametrize("width, size, row", [(4096, 128, 20), (4096, 256, 10), (2048, 128, 10), (2048, 128, 15),
                                            (2048, 64, 25)])
def test_sun_a_few_texels_from_a_pole_keeps_its_energy(width, size, row):
    """A 3-pixel sun two to three of its texels' heights from the zenith: their footprints reach
    past their boxes in longitude, so the refinement's test reads their rings of rows and splits
    them into fifth-of-a-row sub-texel boxes.  Within 1% (measured at most 0.86%).  Before,
    testing their boxes alone left one unrefined (12% and 5.4% too much at the first two), and
    quarter-row boxes put 1.2-2.8% in the wrong place at the other three."""
    pano = np.full((width // 2, width, 3), 0.01, np.float32)
    pano[row:row + 3, 700:703] = 1e5
    assert abs(area_energy_error(pano, size)) <= 0.01


@pytest.mark.parametrize("size", [64, 128])
def test_sun_at_a_cube_corner_keeps_its_energy_on_a_big_panorama(size):
    """A 3-pixel sun at the cube's corner on a 4096-wide panorama, where the refined texels of
    three faces meet: their quadrilaterals through exact corners tile, within 0.01% (measured
    0.005%; the Jacobian parallelograms gained 3.5% at 64 faces and 0.9% at 128)."""
    height, width = 2048, 4096
    pano = np.full((height, width, 3), 0.01, np.float32)
    u, v = conventions.direction_to_latlong(np.ones(3) / math.sqrt(3), "openexr")
    c, r = int(u * width), int(v * height)
    pano[r - 1:r + 2, c - 1:c + 2] = 1e5
    assert abs(area_energy_error(pano, size)) <= 1e-4


@pytest.mark.parametrize("width, size, row, col", [(4096, 128, 1951, 211), (2048, 128, 946, 469), (2048, 64, 93, 1640)])
def test_sun_on_four_texels_corner_near_a_pole_keeps_its_energy(width, size, row, col):
    """A 3-pixel sun on the corner four texels share 12-20 of their heights from a pole (found by
    a random scan): their quadrilaterals tile where their parallelograms left a gap (6.7%, 6.2%
    and 3.8% lost), and their tests for a concentration read their boxes grown by
    POLE_FACE_GROWTH (two of the four went unrefined).  Within 0.5% (measured at most 0.22%)."""
    pano = np.full((width // 2, width, 3), 0.01, np.float32)
    pano[row:row + 3, col:col + 3] = 1e5
    assert abs(area_energy_error(pano, size)) <= 0.005


@pytest.mark.parametrize("preset, yaw, row, col, size", [("gltf", 0.7, 58, 1482, 128), ("gltf", 0.7, 711, 1051, 64),
                                                        ("cmft", 0.0, 711, 1280, 64)])
def test_sun_keeps_its_energy_under_other_presets_and_a_yaw(preset, yaw, row, col, size):
    """The footprints' corners and the pole tests under the gltf and cmft presets turned by a
    yaw, 2048 wide: a 3-pixel sun 58 rows from the zenith lost 19% (its texels' parallelograms left
    it in a gap, and two of them went unrefined), ones near a cube corner gained 2.1-2.2%; within 0.5%."""
    height, width = 1024, 2048
    pano = np.full((height, width, 3), 0.01, np.float32)
    pano[row:row + 3][:, np.arange(col - 1, col + 2) % width] = 1e5
    c, s_ = math.cos(yaw), math.sin(yaw)
    rotation = np.array([[c, 0, s_], [0, 1, 0], [-s_, 0, c]])
    faces = resample.resample_faces(pano, size, sphere.PRESET_IDS[preset], rotation, *_bases(), 2.0 / size,
                                    1.0 / size - 1.0, 1.0 / size, "area")
    assert abs(energy_error(pano, faces)) <= 0.005


def band_sums(pano, height_factor):
    weights = sphere.latlong_row_bands(pano.shape[0])
    weighted = pano.astype(np.float64) * weights[:, None, None]
    return weighted.reshape(pano.shape[0] // height_factor, height_factor, *pano.shape[1:]).sum(axis=(1, 2))


@pytest.mark.parametrize("factor", [2, 4, 8])
def test_reduction_keeps_every_band_energy(factor):
    rng = np.random.default_rng(factor)
    pano = np.exp(rng.normal(0.0, 2.0, (64, 128, 3))).astype(np.float32)
    pano[3, 7] = 3e38  # near float32's limit: the float64 sums must not overflow
    reduced = resample.reduced_panorama(pano, factor)
    assert reduced.shape == (64 // factor, 128 // factor, 3) and np.isfinite(reduced).all()
    np.testing.assert_allclose(band_sums(reduced, 1) * factor, band_sums(pano, factor), rtol=1e-6)
    constant = np.full((64, 128, 2), 0.7, np.float32)
    np.testing.assert_allclose(resample.reduced_panorama(constant, factor), 0.7, rtol=1e-6)


@pytest.mark.parametrize("shape, size, factor", [((512, 1024), 256, 1), ((512, 1024), 32, 1), ((512, 1024), 16, 2),
                                                 ((4096, 8192), 256, 1), ((4096, 8192), 64, 4),
                                                 ((500, 1000), 8, 2), ((1000, 2000), 8, 4), ((251, 502), 4, 1)])
def test_reduction_factor(shape, size, factor):
    """Shrink while at least 32 columns per texel stay and both sides stay whole."""
    assert resample.reduction_factor(*shape, size) == factor


def sun_panorama(where, height, width):
    pano = np.full((height, width, 3), 0.01, np.float32)
    s = width // 1024 * 3
    if where == "pole":
        pano[:s, 100:100 + s] = 1e5
    elif where == "seam":
        pano[height // 2 - 1:height // 2 - 1 + s, np.r_[width - s // 2 - 1:width, 0:s - s // 2 - 1]] = 1e5
    else:
        u, v = conventions.direction_to_latlong(np.ones(3) / math.sqrt(3), "openexr")
        c, r = int(u * width), int(v * height)
        pano[r - 1:r - 1 + s, c - 1:c - 1 + s] = 1e5
    return pano


@pytest.mark.parametrize("where", ["pole", "corner", "seam"])
@pytest.mark.parametrize("size", [16, 32])
def test_sun_energy_kept_on_a_reduced_panorama(where, size):
    """W/128 and W/64 of a 2048-wide panorama (shrunk 4x or 2x first): the sun keeps its energy
    within 1%, at a pole at W/128 within 2% (the full panorama gives 2.0% there, the shrunk one
    1.5%)."""
    pano = sun_panorama(where, 1024, 2048)
    assert resample.reduction_factor(1024, 2048, size) > 1
    assert abs(area_energy_error(pano, size)) <= (0.02 if where == "pole" and size == 16 else 0.01)


@pytest.mark.parametrize("half, k", [(1 / 32, 8), (1 / 64, 4), (1 / 16, 16), (1 / 8, 32), (1 / 128, 2),
                                     (1 / 256, 17), (1 / 1024, 17)])
def test_parallelogram_split_makes_sub_texels_of_at_most_the_refined_size(half, k):
    """The fewest sub-texels a side of at most REFINED_FOOTPRINT_MAX_HALF; a texel within that
    size gets more than MAX_REFINED_FOOTPRINT_SPLIT (sub-texel boxes: it needs a split only
    where it is too near a pole for its own parallelogram)."""
    assert resample.REFINED_FOOTPRINT_MAX_HALF == 1 / 256 and resample.MAX_REFINED_FOOTPRINT_SPLIT == 16
    assert resample._parallelogram_split(half) == k


def test_split_footprint_mean_from_a_finer_first_split():
    """A face-32 texel on a side face, split 8 x 8 from the start (as the refinement asks for
    one of its size): the solid-angle-weighted mean of its 64 sub-parallelograms, each clipped
    against the pixels in plain Python."""
    rng = np.random.default_rng(11)
    height, width = 256, 512
    pano = rng.random((height, width, 3)).astype(np.float32) * np.float32(10.0)
    row_weight = sphere.latlong_row_bands(height)
    a, b, half, k = 0.3, -0.2, 1.0 / 32, 8
    u_sign = resample._u_sign(sphere.PRESET_IDS["openexr"])
    acc, scratch = np.empty(3), np.empty(3)
    assert split_footprint_mean(pano, row_weight, sphere.PRESET_IDS["openexr"], *_bases(), 0, a, b, half, u_sign,
                                0.0, k, k, acc, scratch, NO_LIST)
    np.testing.assert_allclose(acc, sub_parallelogram_mean(pano, row_weight, 0, a, b, half, k), rtol=1e-6)


@pytest.mark.parametrize("where", ["corner", "seam", "mid"])
@pytest.mark.parametrize("width, size", [(1024, 16), (1024, 32), (2048, 16), (2048, 32), (4096, 16), (4096, 32)])
def test_sun_energy_kept_by_large_refined_texels(where, width, size):
    """Faces of 16 and 32, whose refined texels are integrated over sub-parallelograms (where far
    enough from a pole): a sun of a few pixels keeps its energy within 0.1% (measured: 0.053% at
    most, at the corner; with sub-texel boxes, 0.14% at 32 and 0.20% at 16)."""
    height = width // 2
    if where == "mid":
        pano = np.full((height, width, 3), 0.01, np.float32)
        pano[int(0.37 * height):int(0.37 * height) + 3, int(0.29 * width):int(0.29 * width) + 3] = 1e5
    else:
        pano = sun_panorama(where, height, width)
    assert abs(area_energy_error(pano, size)) <= 1e-3


def test_reduction_leaves_accuracy_unchanged(monkeypatch):
    """Against a converged reference, the reduced panorama's area cube is nearly as close as the
    full one's (a sharp lat-long checker on a tinted sky, W/64, shrunk 2x)."""
    from texbake.kernels import mips

    height, width, size = 1024, 2048, 32
    rows, cols = np.meshgrid(np.arange(height) * 12 // height, np.arange(width) * 24 // width, indexing="ij")
    pano = np.repeat(np.where((rows + cols) % 2 == 0, 1.0, 0.2)[..., None], 3, -1).astype(np.float32)
    pano *= np.linspace(0.5, 2.0, width, dtype=np.float32)[None, :, None]

    def faces(filter_name, s):
        spec = cube.CubeSpec(input="x", size=s, filter=filter_name).validate()
        return cube.bake(spec, pano).levels[0].astype(np.float64)

    reference = mips.cube_mip_chain(faces("nearest", 8 * size), 4)[-1]
    omega = sphere.texel_solid_angles(size)[None, :, :, None]

    def error(values):
        return math.sqrt(float((omega * (values - reference) ** 2).sum() / (omega * reference ** 2).sum()))

    reduced = error(faces("area", size))
    monkeypatch.setattr(resample, "REDUCED_COLUMNS_PER_TEXEL", 10 ** 6)
    resample._TABLES.clear()
    full = error(faces("area", size))
    assert reduced <= 1.25 * full, (reduced, full)
    assert reduced <= 0.15 * error(faces("bilinear", size))


@pytest.mark.parametrize("where, bound", [("seam", 1e-3), ("mid", 1e-3), ("corner", 0.01)])
@pytest.mark.parametrize("size", [128, 256])
def test_sun_energy_kept_by_tall_texels(where, bound, size):
    """A 4096-wide panorama to 128 and 256 faces: texels are about 8 and 4 rows tall, and the
    tall ones are integrated over their parallelograms.  A 3-pixel sun keeps its energy within
    0.1% (measured: 0.05% and 0.002% at the seam, where sub-texel boxes lost none), at the cube's
    corner within 1% as everywhere (0.92% and 0.21%, the same as with sub-texels)."""
    height, width = 2048, 4096
    pano = np.full((height, width, 3), 0.01, np.float32)
    if where == "seam":
        pano[height // 2 - 1:height // 2 + 2][:, [width - 1, 0, 1]] = 1e5
    elif where == "mid":
        pano[750:753, 1500:1503] = 1e5
    else:
        u, v = conventions.direction_to_latlong(np.ones(3) / math.sqrt(3), "openexr")
        c, r = int(u * width), int(v * height)
        pano[r - 1:r + 2, c - 1:c + 2] = 1e5
    assert abs(area_energy_error(pano, size)) <= bound


@pytest.mark.parametrize("face, a, b, moved", [(4, 0.1, -0.3, None), (0, -0.83, 0.77, None), (1, 0.6, 0.05, None),
                                               (5, 0.97, 0.02, None), (4, 0.1, -0.3, "aligned"), (0, 0.2, 0.1, "seam"),
                                               (2, 0.6, -0.55, None), (3, -0.65, 0.4, None), (2, 0.5, 0.4, "seam"),
                                               (2, 0.05, 0.02, None)])
def test_tall_footprint_mean_is_the_exact_overlap_mean(face, a, b, moved):
    """A tall texel's first pass sums its footprint by pieces, each row's covered columns in one
    run (``_quadrilateral_runs``): the mean polygon clipping gives, and the general sums' to
    rounding.  Texels about 14 rows tall: side faces' parallelograms (upright sides) and pole
    faces' (turned), and the exact quadrilaterals near a corner; a side face's with its upright
    sides moved onto a pixel column's edge; across the u = 0/1 seam (the footprint moved there),
    whose columns wrap, the general sums'; near a pole neither takes it.  On the pole faces
    texels about 7 rows tall, far enough from the pole for a parallelogram.  (Shown: a covered
    run one column short, an aligned side's column counted twice, or no seam test, fails.)"""
    rng = np.random.default_rng(face + 10)
    height, width = 512, 1024
    pano = np.exp(rng.normal(0.0, 2.0, (height, width, 3))).astype(np.float32)
    row_weight = sphere.latlong_row_bands(height)
    half = 1.0 / 48 if face in (2, 3) else 1.0 / 24
    centre, corners = footprint(face, a, b, half, height, width)
    if moved:
        left = min(x for x, _ in corners)
        shift = 2.0 - centre[0] if moved == "seam" else math.ceil(left) - left
        centre = centre + np.array([shift, 0.0])
        corners = [(x + shift, y) for x, y in corners]
        left = min(x for x, _ in corners)
        assert left < 0.0 if moved == "seam" else left == math.floor(left)
    u_sign = resample._u_sign(sphere.PRESET_IDS["openexr"])
    runs, sums = np.full(4, 7.0), np.empty(3)
    ok = tall_footprint_mean(pano, row_weight, *_bases(), face, a, b, half, u_sign, float(centre[0]),
                             float(centre[1]), runs[:3])
    assert ok == footprint_mean(pano, row_weight, *_bases(), face, a, b, half, u_sign, float(centre[0]),
                                float(centre[1]), sums, NO_LIST)
    assert runs[3] == 7.0
    if (face, a, b) == (2, 0.05, 0.02):
        assert not ok
        return
    assert ok
    np.testing.assert_allclose(runs[:3], clipped_mean(pano.astype(np.float64), row_weight, corners), rtol=1e-9)
    np.testing.assert_allclose(runs[:3], sums, rtol=1e-13)


def test_tall_texels_in_runs_give_the_general_sums_to_float32_rounding(monkeypatch):
    """Texels about ten rows tall (a 4096-wide sky with a sun to 128 faces, two yaws) take the
    runs (``has_tall_texels``, ``_tall_footprint_mean``); taken through the general sums, each
    texel is the same to two float32 steps."""
    from texbake.bench import _upsampled, real_skies

    skies = real_skies()
    if not skies:
        pytest.skip("needs data/real (a source checkout)")
    pano = _upsampled(list(skies.values())[1], 4096)
    pano[600:603, 1000:1003] = 1e5
    assert resample.has_tall_texels(2048, 1.0 / 128) and not resample.has_tall_texels(1024, 1.0 / 128)
    assert not resample.has_tall_texels(8192, 1.0 / 64)

    def bake(yaw):
        spec = cube.CubeSpec(input="x", size=128, mips=False, yaw=yaw).validate()
        return cube.bake(spec, pano).levels[0]

    linked = []
    link = resample.link_tall_sums
    monkeypatch.setattr(resample, "link_tall_sums", lambda: linked.append(link()))
    runs = [bake(yaw) for yaw in (0.0, 33.0)]
    assert len(linked) == 2
    monkeypatch.setattr(resample, "has_tall_texels", lambda height, half: False)
    sums = [bake(yaw) for yaw in (0.0, 33.0)]
    assert len(linked) == 2
    for run, general in zip(runs, sums):
        assert np.isfinite(run).all()
        np.testing.assert_allclose(run, general, rtol=2.5e-7, atol=0.0)


def test_tall_sums_compiled_here_say_so_first(monkeypatch):
    """The tall texels' sums compile only for bakes that have them, after a first run's notice
    has been said: where they compile (neither compiled nor cached), the compile notice for
    large inputs comes first (``kernels.set_compile_notice``), once; nothing where they are."""
    from texbake import kernels
    from texbake.kernels import _jit

    said = []
    kernels.set_compile_notice(lambda: said.append("compiling"))
    try:
        _jit.link(_jit.linked("texbake_test_tall_cached", resample.TALL_SIGNATURE, numba.types.boolean),
                  resample._tall_footprint_mean, notice=True)
        assert said == []
        monkeypatch.setattr(_jit, "compiled_or_cached", lambda dispatcher, argument_types: False)
        for name in ("texbake_test_tall_first", "texbake_test_tall_second"):
            _jit.link(_jit.linked(name, resample.TALL_SIGNATURE, numba.types.boolean), resample._tall_footprint_mean,
                      notice=True)
        assert said == ["compiling"]
    finally:
        kernels.set_compile_notice(None)
    options = []
    monkeypatch.setattr(resample, "link", lambda caller, dispatcher, **given: options.append(given))
    resample.link_tall_sums()
    assert options == [{"notice": True}]


@pytest.mark.parametrize("size", [128, 256])
def test_rgb_windows_in_registers_give_the_channel_loops_bytes(size):
    """Refined RGB texels take their windows' three means in one pass; the same sky with a
    fourth channel of zeros (the same magnitudes, so the same texels refined) takes them a
    channel at a time: the same bytes."""
    from texbake.bench import real_skies

    skies = real_skies()
    if not skies:
        pytest.skip("needs data/real (a source checkout)")
    rgb = np.repeat(np.repeat(list(skies.values())[1], 2, 0), 2, 1)
    rgb[100:103, 300:303] = 5e4
    rgba = np.concatenate([rgb, np.zeros_like(rgb[..., :1])], axis=2)
    resample._TABLES.clear()

    def bake(pano):
        return cube.bake(cube.CubeSpec(input="x", size=size, mips=False).validate(), pano).levels[0]

    three, four = bake(rgb), bake(rgba)
    kept = [value for key, value in resample._TABLES.items() if key[0] == "footprints"]
    resample._TABLES.clear()
    assert any((records < resample.FOOTPRINT_GENERAL).any() for records, _ in kept)  # windows were read
    np.testing.assert_array_equal(three, four[..., :3])


def test_tall_rgb_footprints_in_registers_give_the_channel_loops_bytes():
    """Texels about eight rows tall (a 4096-wide sky to 128 faces) are integrated over their
    parallelograms; RGB keeps its sums in registers, and the same sky with a fourth channel of
    zeros takes the general loop through memory: the same bytes."""
    from texbake.bench import _upsampled, real_skies

    skies = real_skies()
    if not skies:
        pytest.skip("needs data/real (a source checkout)")
    rgb = _upsampled(list(skies.values())[0], 4096)
    rgba = np.concatenate([rgb, np.zeros_like(rgb[..., :1])], axis=2)
    resample._TABLES.clear()

    def bake(pano):
        return cube.bake(cube.CubeSpec(input="x", size=128, mips=False).validate(), pano).levels[0]

    three, four = bake(rgb), bake(rgba)
    resample._TABLES.clear()
    np.testing.assert_array_equal(three, four[..., :3])


@pytest.mark.parametrize("width, size", [(1024, 128), (1024, 64), (2048, 64)])
def test_asking_for_the_texels_below_changes_no_byte(monkeypatch, width, size):
    """Big panoramas' first pass prefetches each texel's pixels a texel row ahead (planned
    texels inline, the others through ``_prefetch_footprint``): forced on a small sky with a sun
    (planned, inline-box, pole and eight-row texels), it gives the bytes without, and the helper
    is compiled with the signature its cell declares."""
    from numba.core import sigutils

    from texbake.bench import _upsampled, real_skies

    skies = real_skies()
    if not skies:
        pytest.skip("needs data/real (a source checkout)")
    pano = _upsampled(list(skies.values())[0], width)
    pano[width // 8:width // 8 + 3, width // 3:width // 3 + 3] = 1e5

    def bake():
        return cube.bake(cube.CubeSpec(input="x", size=size, mips=False).validate(), pano).levels[0]

    assert pano.size < resample.PREFETCH_MIN_VALUES
    plain = bake()
    monkeypatch.setattr(resample, "PREFETCH_MIN_VALUES", 0)
    asked = bake()
    np.testing.assert_array_equal(plain, asked)
    assert resample._prefetch_footprint.signatures == [
        tuple(sigutils.normalize_signature(resample.PREFETCH_SIGNATURE)[0])]


def test_a_bake_holds_its_footprint_tables_and_a_concurrent_one_keeps_none():
    """Two bakes of one face size at once in one process (a library user's threads): the second
    gets no tables to write into while the first holds them, and both give the bytes of a bake
    alone."""
    import threading

    key = ("test-band", 128)
    resample._TABLES.clear()
    held = resample.footprint_tables(key, 0.0, (6, 128, 128))
    assert held[0].shape == (6, 128, 128)
    assert resample.footprint_tables(key, 0.0, (6, 128, 128))[0].shape[0] == 0
    resample.release_footprint_tables(key, 0.0)
    again = resample.footprint_tables(key, 0.0, (6, 128, 128))
    assert again[0] is held[0]
    resample.release_footprint_tables(key, 0.0)
    resample._TABLES.clear()

    pano = _real_sky_with_a_sun()

    def bake():
        return cube.bake(cube.CubeSpec(input="x", size=128, mips=False).validate(), pano).levels[0]

    alone = bake()
    resample._TABLES.clear()
    results = [None] * 4
    threads = [threading.Thread(target=lambda k=k: results.__setitem__(k, bake())) for k in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    resample._TABLES.clear()
    for result in results:
        np.testing.assert_array_equal(result, alone)
    assert not resample._FOOTPRINTS_HELD
