"""The face table and its inverse, tie-breaks, lat-long presets, yaw, OpenEXR cube."""

import math

import numpy as np
import pytest

from texbake import conventions as cv

# GL spec Table 8.19: (face, sc, tc, ma) as functions of the direction r.
GL_TABLE = {
    0: lambda r: (-r[2], -r[1], r[0]),
    1: lambda r: (r[2], -r[1], r[0]),
    2: lambda r: (r[0], r[2], r[1]),
    3: lambda r: (r[0], -r[2], r[1]),
    4: lambda r: (r[0], -r[1], r[2]),
    5: lambda r: (-r[0], -r[1], r[2]),
}


def test_inverse_table_against_gl_selection(rng):
    d = rng.normal(size=(5000, 3))
    face, s, t = cv.direction_to_face(d)
    for k in range(len(d)):
        sc, tc, ma = GL_TABLE[int(face[k])](d[k])
        assert abs(0.5 * (sc / abs(ma) + 1) - s[k]) < 1e-12
        assert abs(0.5 * (tc / abs(ma) + 1) - t[k]) < 1e-12


def test_face_directions_round_trip():
    size = 7
    face, s, t = cv.direction_to_face(cv.face_directions(size))
    centres = (np.arange(size) + 0.5) / size
    assert (face == np.arange(6)[:, None, None]).all()
    np.testing.assert_allclose(s, np.broadcast_to(centres[None, None, :], s.shape), atol=1e-15)
    np.testing.assert_allclose(t, np.broadcast_to(centres[None, :, None], t.shape), atol=1e-15)


def test_literal_face_centres_and_corner():
    d = cv.face_directions(1)[:, 0, 0]
    np.testing.assert_array_equal(d, cv.FACE_MAJOR)
    # top-left texel of +X at N=2 points at (1, +y, +z) (s grows toward -z, t toward -y)
    np.testing.assert_allclose(cv.face_directions(2)[0, 0, 0], np.array([1, 0.5, 0.5]) / math.sqrt(1.5))


@pytest.mark.parametrize(
    "direction,face",
    [((1, 1, 1), 0), ((-1, 1, 1), 1), ((0, 1, 1), 2), ((0, -1, 1), 3), ((1, 1, 0), 0), ((0, 0, -1), 5),
     ((-1, -1, -1), 1), ((0.5, 0.5, -0.5), 0)],
)
def test_tie_break_prefers_x_then_y(direction, face):
    assert cv.major_face(*direction) == face
    assert int(cv.direction_to_face(np.array([direction], float))[0][0]) == face


@pytest.mark.parametrize("preset,plus_x_u,centre", [("openexr", 0.25, (0, 0, 1)), ("gltf", 0.5, (1, 0, 0)),
                                                     ("cmft", 0.75, (0, 0, 1))])
def test_latlong_presets_literal(preset, plus_x_u, centre):
    u, v = cv.LATLONG_DIR_TO_UV[preset](1.0, 0.0, 0.0)
    assert abs(u - plus_x_u) < 1e-15 and abs(v - 0.5) < 1e-15
    np.testing.assert_allclose(cv.LATLONG_UV_TO_DIR[preset](0.5, 0.5), centre, atol=1e-15)
    np.testing.assert_allclose(cv.LATLONG_UV_TO_DIR[preset](0.3, 0.0), (0, 1, 0), atol=1e-15)


@pytest.mark.parametrize("preset", cv.LATLONG_PRESETS)
def test_latlong_round_trip(preset, rng):
    u, v = rng.random(1000), rng.uniform(0.01, 0.99, 1000)
    x, y, z = cv.LATLONG_UV_TO_DIR[preset](u, v)
    u2, v2 = cv.LATLONG_DIR_TO_UV[preset](x, y, z)
    np.testing.assert_allclose(np.mod(u2, 1.0), u, atol=1e-12)
    np.testing.assert_allclose(v2, v, atol=1e-12)


def test_openexr_preset_matches_imf_latlong_formula():
    """ImfEnvmap.cpp LatLongMap::direction with texel centres instead of border sampling."""
    for u, v in [(0.1, 0.2), (0.75, 0.5), (0.9, 0.95)]:
        lat, lon = -math.pi * (v - 0.5), -2 * math.pi * (u - 0.5)
        expected = (math.sin(lon) * math.cos(lat), math.sin(lat), math.cos(lon) * math.cos(lat))
        np.testing.assert_allclose(cv.openexr_uv_to_dir(u, v), expected, atol=1e-15)


def test_yaw_is_right_handed_about_y():
    u, _ = cv.direction_to_latlong(np.array([1.0, 0.0, 0.0]), "openexr", 90.0)
    assert abs(u - 0.5) < 1e-12  # +X now shows what +Z showed
    np.testing.assert_allclose(cv.yaw_matrix(90.0) @ [1, 0, 0], [0, 0, 1], atol=1e-15)


def test_exr_cube_is_ktx_cube_mirrored_in_z():
    """reference §1.2: KTX = EXR with +Z and -Z swapped (up to border sampling)."""
    n = 1
    exr = cv.exr_cube_directions(n)
    ktx = cv.face_directions(n)
    mirrored = exr * np.array([1, 1, -1])
    order = [0, 1, 2, 3, 5, 4]
    np.testing.assert_allclose(mirrored[order], ktx, atol=1e-15)
    # Interior pixels only: border samples lie on the cube edges, where the tie-break decides.
    size = 5
    exr = (cv.exr_cube_directions(size) * np.array([1, 1, -1]))[:, 1:-1, 1:-1]
    f, s, t = cv.direction_to_face(exr.reshape(-1, 3))
    assert (f.reshape(6, -1) == np.array(order)[:, None]).all()
    # Same pixel positions, no flips: pixel (row, col) keeps its place on the swapped face.
    interior = (np.arange(1, size - 1) / (size - 1))
    np.testing.assert_allclose(s.reshape(6, size - 2, size - 2), np.broadcast_to(interior[None, None, :], (6, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(t.reshape(6, size - 2, size - 2), np.broadcast_to(interior[None, :, None], (6, 3, 3)), atol=1e-12)


def test_validate_choice_lists_options():
    with pytest.raises(ValueError, match="filter: expected one of a, b, got 'c'"):
        cv.validate_choice("c", ("a", "b"), "filter")
    assert cv.validate_choice(" A ", ("a", "b"), "x") == "a"


@pytest.mark.parametrize("preset", list(cv.LATLONG_PRESETS))
def test_the_python_u_of_a_preset_is_the_compiled_ones_to_the_bit(preset, rng):
    """``sphere.latlong_u`` (the cube filters' probes of a yaw's shift and u's sign, run
    without compiling) against ``sphere.latlong_uv``: random directions, yawed probes, and the
    seam and axis directions where u wraps."""
    from texbake.kernels.sphere import PRESET_IDS, latlong_u, latlong_uv

    preset_id = PRESET_IDS[preset]
    directions = list(rng.normal(size=(3000, 3)))
    for yaw in np.concatenate([rng.uniform(-7.0, 7.0, 2000), np.arange(-8, 9) * math.pi / 4]):
        c, s = math.cos(yaw), math.sin(yaw)
        directions.append(np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ np.array([0.3, 0.0, 0.8]))
    directions += [np.array(d, float) for d in ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (-0.0, 0.0, -1.0), (1.0, 0.0, 0.0),
                                                (-1.0, 0.0, 0.0), (0.01, 0.0, 1.0), (1e-300, 0.0, -1.0))]
    mismatched = [tuple(d) for d in directions if latlong_u(preset_id, *d) != latlong_uv(preset_id, *d)[0]]
    assert not mismatched, mismatched[:5]
