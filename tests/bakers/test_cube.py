"""texbake cube: the contract, energy, poles, seams, degenerate sizes, determinism."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from helpers import direction_panorama, real_panoramas
from texbake import conventions
from texbake.bakers import cube
from texbake.formats import ktx2
from texbake.kernels import resample, sphere

PRESETS = conventions.LATLONG_PRESETS


def bake(pano, size, filter_name="bilinear", preset="openexr", yaw=0.0, mips=False, storage="ktx"):
    spec = cube.CubeSpec(input="x", size=size, filter=filter_name, latlong=preset, yaw=yaw, mips=mips).validate()
    return cube.bake(spec, pano, storage=storage)


def angles(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0))


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("yaw", [0.0, 37.5])
def test_contract_direction_coded_bilinear(preset, yaw):
    """Stored value == panorama at the texel-centre direction (its own frame, yaw applied)."""
    pano = direction_panorama(512, 1024, preset)
    size = 96
    faces = bake(pano, size, "bilinear", preset, yaw).levels[0]
    expected = conventions.face_directions(size) @ conventions.yaw_matrix(yaw).T
    error = angles(faces.astype(np.float64), expected)
    texel = 2.0 / size
    assert error.max() <= 0.5 * texel
    assert np.isfinite(faces).all()


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("yaw", [0.0, 37.5])
@pytest.mark.parametrize("size", [96, 512])
def test_contract_direction_coded_area(preset, yaw, size):
    """The area filter's box is centred on the texel: the mean direction over it is the
    texel-centre direction, downsampling (96) and upsampling (W/2 = 512) alike."""
    pano = direction_panorama(512, 1024, preset)
    faces = bake(pano, size, "area", preset, yaw).levels[0]
    expected = conventions.face_directions(size) @ conventions.yaw_matrix(yaw).T
    error = angles(faces.astype(np.float64), expected) / (2.0 / size)
    assert error.max() <= 0.5
    # Signed data holds no suns: side faces are interpolated, never re-integrated in blocks.
    assert error[[0, 1, 4, 5]].max() <= 0.05


def uv_coded_panorama(height, width):
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    return np.stack([np.cos(2 * np.pi * uu), np.sin(2 * np.pi * uu), vv], -1).astype(np.float32)


def decode_uv(value):
    return np.mod(np.arctan2(value[..., 1], value[..., 0]) / (2 * np.pi), 1.0), value[..., 2]


# Literal (u, v) at each face centre, per preset (None: any u at a pole).
FACE_CENTRES = {
    "openexr": [(0.25, 0.5), (0.75, 0.5), (None, 0.0), (None, 1.0), (0.5, 0.5), (0.0, 0.5)],
    "gltf": [(0.5, 0.5), (0.0, 0.5), (None, 0.0), (None, 1.0), (0.75, 0.5), (0.25, 0.5)],
    "cmft": [(0.75, 0.5), (0.25, 0.5), (None, 0.0), (None, 1.0), (0.5, 0.5), (0.0, 0.5)],
}


def circular(a, b):
    d = np.abs(a - b) % 1.0
    return np.minimum(d, 1.0 - d)


@pytest.mark.parametrize("preset", PRESETS)
def test_face_centres_literal_table(preset):
    faces = bake(uv_coded_panorama(256, 512), 33, "bilinear", preset).levels[0]
    for face, (u, v) in enumerate(FACE_CENTRES[preset]):
        got_u, got_v = decode_uv(faces[face, 16, 16].astype(np.float64))
        if u is not None:
            assert circular(got_u, u) < 2e-3, (face, got_u, u)
        assert abs(got_v - v) < (2e-3 if u is not None else 0.02), (face, got_v, v)


def test_yaw_turns_the_environment_right_handed():
    """yaw 90: what the panorama shows at +Z is now seen at +X."""
    faces = bake(uv_coded_panorama(256, 512), 33, "bilinear", "openexr", 90.0).levels[0]
    got_u, _ = decode_uv(faces[0, 16, 16].astype(np.float64))
    assert circular(got_u, 0.5) < 2e-3


# The 12 cube-edge midpoints and their (u, v) under the openexr preset.
EDGE_MIDPOINTS = [
    ((1, 1, 0), 0.25, 0.25), ((1, -1, 0), 0.25, 0.75), ((-1, 1, 0), 0.75, 0.25), ((-1, -1, 0), 0.75, 0.75),
    ((1, 0, 1), 0.375, 0.5), ((1, 0, -1), 0.125, 0.5), ((-1, 0, 1), 0.625, 0.5), ((-1, 0, -1), 0.875, 0.5),
    ((0, 1, 1), 0.5, 0.25), ((0, 1, -1), 0.0, 0.25), ((0, -1, 1), 0.5, 0.75), ((0, -1, -1), 0.0, 0.75),
]


def test_edge_midpoints_literal_table():
    size = 65
    faces = bake(uv_coded_panorama(512, 1024), size, "bilinear").levels[0].astype(np.float64)
    centres = conventions.face_directions(size)
    for edge, u, v in EDGE_MIDPOINTS:
        e = np.array(edge, float) / math.sqrt(2)
        # The texel on each of the two faces sharing the edge whose centre is nearest to it.
        cosines = centres @ e
        picks = []
        for face in np.argsort(-cosines.reshape(6, -1).max(axis=1))[:2]:
            j, i = np.unravel_index(np.argmax(cosines[face]), (size, size))
            picks.append(faces[face, j, i])
        mean = 0.5 * (picks[0] + picks[1])
        got_u, got_v = decode_uv(mean)
        assert circular(got_u, u) < 2e-3 and abs(got_v - v) < 2e-3, (edge, got_u, got_v)


def exr_direction_independent(face, col, row, size):
    """OpenEXR's ImfEnvmap.cpp, written out: strip pixel -> face position -> direction."""
    s = size - 1
    # invert CubeMap::pixelPosition for this face
    pif = {
        0: (s - row, col), 1: (s - row, s - col), 2: (col, s - row),
        3: (col, row), 4: (s - col, s - row), 5: (col, s - row),
    }[face]
    px, py = pif[0] / s * 2 - 1, pif[1] / s * 2 - 1
    d = [(1, px, py), (-1, px, py), (px, 1, py), (px, -1, py), (px, py, 1), (px, py, -1)][face]
    return np.array(d, float) / np.linalg.norm(d)


@pytest.mark.parametrize("filter_name", ["bilinear", "area"])
def test_exr_output_decodes_with_openexr_face_formulas(tmp_path, filter_name):
    from texbake.formats.exr import read_exr, write_exr

    size = 17
    texture = bake(direction_panorama(256, 512), size, filter_name, storage="openexr")
    path = tmp_path / "cube.exr"
    write_exr(texture, path, pixel_type="float")
    back = read_exr(path)
    assert back.kind == "cube" and back.metadata["cube_convention"] == "openexr"
    import OpenEXR

    header = OpenEXR.File(str(path)).header()
    assert int(header["envmap"]) == int(OpenEXR.ENVMAP_CUBE)
    strip = back.levels[0]
    worst = 0.0
    for face in range(6):
        for row in range(size):
            for col in range(size):
                expected = exr_direction_independent(face, col, row, size)
                worst = max(worst, float(angles(strip[face, row, col].astype(float), expected)))
    assert worst <= 0.5 * 2.0 / (size - 1)


@pytest.mark.parametrize("filter_name", ["nearest", "bilinear", "area"])
def test_constant_panorama_every_texel_every_mip(filter_name):
    pano = np.full((64, 128, 3), 3.25, np.float32)
    levels = bake(pano, 32, filter_name, mips=True).levels
    assert len(levels) == 6
    for level in levels:
        np.testing.assert_allclose(level, 3.25, rtol=1e-6, atol=0)


def panorama_integral(pano):
    weights = sphere.latlong_pixel_solid_angles(*pano.shape[:2])
    return (pano.astype(np.float64) * weights[:, None, None]).sum(axis=(0, 1))


def cube_integral(faces):
    omega = sphere.texel_solid_angles(faces.shape[1])
    return (faces.astype(np.float64) * omega[None, :, :, None]).sum(axis=(0, 1, 2))


def test_energy_random_hdr_area(rng):
    pano = np.exp(rng.normal(0.0, 1.0, (256, 512, 3))).astype(np.float32)
    faces = bake(pano, 64, "area").levels[0]
    relative = np.abs(cube_integral(faces) / panorama_integral(pano) - 1.0)
    assert relative.max() <= 1e-3


def sun_panorama(where):
    height, width = 512, 1024
    pano = np.full((height, width, 3), 0.01, np.float32)
    if where == "pole":
        rows, cols = slice(0, 3), slice(100, 103)
    elif where == "seam":
        rows, cols = slice(255, 258), np.array([width - 1, 0, 1])
    else:  # the cube corner (+1, +1, +1) under the openexr preset
        d = np.ones(3) / math.sqrt(3)
        u, v = conventions.direction_to_latlong(d, "openexr")
        c, r = int(u * width), int(v * height)
        rows, cols = slice(r - 1, r + 2), slice(c - 1, c + 2)
    pano[rows, cols] = 1e5
    return pano


@pytest.mark.parametrize("where", ["pole", "corner", "seam"])
def test_sun_energy_kept_when_upsampling(where):
    """N = W/2: texels are about half a row; the sun still keeps its energy."""
    pano = sun_panorama(where)
    truth = panorama_integral(pano)[0]
    faces = bake(pano, pano.shape[1] // 2, "area").levels[0]
    assert abs(cube_integral(faces)[0] / truth - 1.0) <= 0.01


def checker_panorama(height, width):
    """Sharp edges in every direction: a lat-long checker times a direction-dependent tint."""
    d = direction_panorama(height, width).astype(np.float64)
    rows, cols = np.meshgrid(np.arange(height) * 12 // height, np.arange(width) * 24 // width, indexing="ij")
    checker = np.where((rows + cols) % 2 == 0, 1.0, 0.2)
    base = (2.0 + d[..., 0] - 0.5 * d[..., 2]) * checker
    return np.stack([base, 0.7 * base, 1.3 * base], -1).astype(np.float32)


@pytest.mark.parametrize("size", [32, 64, 128])
def test_area_is_closer_than_bilinear_to_the_footprint_mean(size):
    """Against a converged reference (nearest at 8N, then exact solid-angle means down to N),
    area's error is a fraction of bilinear's from W/16 to the matched size (at the matched
    size most of what is left comes from the face corners, where texels are smaller than a
    pixel and area falls back to interpolation)."""
    from texbake.kernels import mips

    pano = checker_panorama(256, 512)
    fine = bake(pano, 8 * size, "nearest").levels[0]
    reference = mips.cube_mip_chain(fine, 4)[-1].astype(np.float64)
    omega = sphere.texel_solid_angles(size)[None, :, :, None]

    def weighted_rms(faces):
        return math.sqrt(float((omega * (faces - reference) ** 2).sum() / (omega * reference ** 2).sum()))

    area = weighted_rms(bake(pano, size, "area").levels[0])
    bilinear = weighted_rms(bake(pano, size, "bilinear").levels[0])
    assert area <= {32: 0.2, 64: 0.2, 128: 0.6}[size] * bilinear, (area, bilinear)


@pytest.mark.parametrize("where", ["pole", "corner", "seam"])
def test_sun_energy_kept_by_area_filter(where):
    pano = sun_panorama(where)
    truth = panorama_integral(pano)[0]
    size = matched = cube.matched_size(pano.shape[1])
    assert matched == 256
    errors = {}
    for name in ("nearest", "bilinear", "area"):
        faces = bake(pano, size, name).levels[0]
        errors[name] = abs(cube_integral(faces)[0] / truth - 1.0)
    assert errors["area"] <= 0.01, errors
    # Point sampling misses or multiplies the sun: show how far off it is.
    assert max(errors["nearest"], errors["bilinear"]) > 3 * errors["area"], errors


def test_pole_centres_equal_row_means_and_no_nan():
    height, width = 128, 256
    u = (np.arange(width) + 0.5) / width
    pano = np.zeros((height, width, 3), np.float32)
    pano[:] = 1.0
    pano[:16] = (2.0 + np.cos(2 * np.pi * u))[None, :, None]   # top cap: mean 2
    pano[-16:] = (5.0 + np.sin(4 * np.pi * u))[None, :, None]  # bottom cap: mean 5
    faces = bake(pano, 9, "area").levels[0]
    assert np.isfinite(faces).all()
    np.testing.assert_allclose(faces[2, 4, 4], 2.0, rtol=2e-3)
    np.testing.assert_allclose(faces[3, 4, 4], 5.0, rtol=2e-3)
    for name in ("nearest", "bilinear"):
        assert np.isfinite(bake(pano, 9, name).levels[0]).all()


def smooth_function(d):
    return 2.0 + d[..., 0] + 0.5 * d[..., 1] ** 2 - 0.7 * d[..., 2] + 0.3 * d[..., 0] * d[..., 2]


def smooth_panorama(height, width, preset="openexr"):
    d = direction_panorama(height, width, preset).astype(np.float64)
    return np.repeat(smooth_function(d)[..., None], 3, axis=-1).astype(np.float32)


def edge_neighbours(size):
    """For each border texel: (face, j, i) of its neighbour across the edge and one step inside."""
    step = 2.0 / size
    centre = (np.arange(size) + 0.5) * step - 1.0
    pairs = []
    for face in range(6):
        for k in range(size):
            for (i, j, da, db) in ((0, k, -1, 0), (size - 1, k, 1, 0), (k, 0, 0, -1), (k, size - 1, 0, 1)):
                a, b = centre[i] + da * step, centre[j] + db * step
                d = conventions.FACE_MAJOR[face] + a * conventions.FACE_U[face] + b * conventions.FACE_V[face]
                f2, s, t = conventions.direction_to_face(d[None])
                i2 = min(int(s[0] * size), size - 1)
                j2 = min(int(t[0] * size), size - 1)
                pairs.append(((face, j, i), (int(f2[0]), j2, i2), (face, j - db, i - da)))
    return pairs


@pytest.mark.parametrize("filter_name", ["bilinear", "area"])
def test_no_seams_at_cube_edges_any_mip(filter_name):
    levels = bake(smooth_panorama(256, 512), 32, filter_name, mips=True).levels
    for level in levels[:-2]:
        size = level.shape[1]
        across, inside = [], []
        for here, there, inward in edge_neighbours(size):
            across.append(abs(level[here][0] - level[there][0]))
            inside.append(abs(level[here][0] - level[inward][0]))
        assert np.mean(across) <= 1.5 * np.mean(inside), (size, np.mean(across), np.mean(inside))


def test_no_column_seam_at_u_wrap():
    """-Z straddles u = 0/1 under openexr: it must be as accurate as +Z, which does not."""
    size = 64
    faces = bake(smooth_panorama(256, 512), size, "bilinear").levels[0].astype(np.float64)
    truth = smooth_function(conventions.face_directions(size))
    error = np.abs(faces[..., 0] - truth)
    assert error[5].max() <= 2.0 * error[4].max() + 1e-4


@pytest.mark.parametrize("size", [1, 2, 3])
@pytest.mark.parametrize("filter_name", ["nearest", "bilinear", "area"])
def test_degenerate_sizes_write_every_texel(size, filter_name):
    pano = smooth_panorama(64, 128)
    out = np.full((6, size, size, 3), np.nan, np.float32)
    resample.resample_faces(pano, size, 0, np.eye(3), conventions.FACE_MAJOR, conventions.FACE_U,
                            conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0, 1.0 / size, filter_name, out=out)
    assert np.isfinite(out).all()
    levels = bake(pano, size, filter_name, mips=True).levels
    assert [lv.shape[1] for lv in levels] == [max(1, size >> k) for k in range(size.bit_length())]


def test_tiny_panorama_upsampled():
    pano = smooth_panorama(4, 8)
    texture = bake(pano, 64, "area", mips=True)
    assert len(texture.levels) == 7 and texture.levels[-1].shape == (6, 1, 1, 3)
    assert all(np.isfinite(lv).all() for lv in texture.levels)
    # The 1x1 level is the solid-angle mean: the panorama's mean radiance.
    mean = panorama_integral(pano)[0] / (4 * np.pi)
    top = cube_integral(texture.levels[-1])[0] / (4 * np.pi)
    assert abs(top - mean) / mean < 0.02


def test_matched_size_rule():
    assert [cube.matched_size(w) for w in (8, 512, 1024, 4096, 8192)] == [2, 128, 256, 1024, 2048]


def test_nonfinite_policy_and_message():
    from texbake.errors import InputError

    pano = np.ones((8, 16, 3), np.float32)
    pano[2, 5, 1] = np.nan
    pano[3, 1, 0] = np.inf
    spec = cube.CubeSpec(input="sky.exr").validate()
    with pytest.raises(InputError, match=r"sky\.exr: 2 NaN/Inf value\(s\), first at pixel \(x=5, y=2\)"):
        cube.prepare_panorama(pano, spec, "sky.exr")
    clean, counts = cube.prepare_panorama(pano, cube.CubeSpec(input="s", nonfinite="zero").validate(), "s")
    assert counts["nonfinite"] == 2 and np.isfinite(clean).all() and clean[2, 5, 1] == 0.0


def test_aspect_ratio_policy():
    from texbake.errors import InputError

    with pytest.raises(InputError, match=r"p\.exr: panorama is 30x10, expected a 2:1"):
        cube.prepare_panorama(np.ones((10, 30, 3), np.float32), cube.CubeSpec(input="p").validate(), "p.exr")
    cube.prepare_panorama(np.ones((10, 30, 3), np.float32), cube.CubeSpec(input="p", allow_aspect=True).validate(), "p")


def write_exr_input(path, pano):
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": pano.astype(np.float32)}).write(str(path))


def run_cli(args, env_extra=None, cwd=None):
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, "-m", "texbake.cli", *args], capture_output=True, text=True, env=env,
                          cwd=cwd)


def test_cli_bytes_identical_across_thread_counts(tmp_path, rng):
    pano = np.exp(rng.normal(0, 1, (64, 128, 3))).astype(np.float32)
    src = tmp_path / "pano.exr"
    write_exr_input(src, pano)
    outputs = []
    for threads in ("1", "2"):
        out = tmp_path / f"c{threads}.ktx2"
        result = run_cli(["cube", str(src), "-o", str(out), "--size", "16"], {"NUMBA_NUM_THREADS": threads})
        assert result.returncode == 0, result.stderr
        outputs.append(out.read_bytes())
        info = ktx2.parse_ktx2(outputs[-1])
        assert info.faces == 6 and info.levels == 5
    assert outputs[0] == outputs[1]


def _rotation_about_y(degrees):
    t = math.radians(degrees)
    return np.array([[math.cos(t), 0.0, math.sin(t)], [0.0, 1.0, 0.0], [-math.sin(t), 0.0, math.cos(t)]])


def _float64_bilinear(pano, u, v):
    """Bilinear lookup written from the addressing rules alone: columns wrap, and a tap
    past a pole reads the mirrored row half a turn away."""
    height, width, _ = pano.shape
    x = u * width - 0.5
    y = v * height - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    result = 0.0
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        row = y0.astype(np.int64) + dy
        shift = np.where((row < 0) | (row >= height), width // 2, 0)
        row = np.where(row < 0, -row - 1, np.where(row >= height, 2 * height - 1 - row, row))
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            col = (x0.astype(np.int64) + dx + shift) % width
            result = result + wx * wy * pano[row, col].astype(np.float64)
    return result


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("yaw", [0.0, 37.5])
@pytest.mark.parametrize("channels", [1, 3, 4])
def test_bilinear_equals_an_independent_float64_bilinear(rng, preset, yaw, channels):
    """The tabulated taps (pixel index, 16-bit weights) against float64 bilinear at every
    texel, the seam and pole texels included: within the weights' 1.5e-5 pixel."""
    pano = rng.random((32, 64, channels), dtype=np.float32) * 100.0
    size = 24
    rotation = _rotation_about_y(yaw)
    faces = resample.resample_faces(pano, size, sphere.PRESET_IDS[preset], rotation, conventions.FACE_MAJOR,
                                    conventions.FACE_U, conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0,
                                    1.0 / size, "bilinear")
    d = conventions.face_directions(size) @ rotation.T
    u, v = conventions.LATLONG_DIR_TO_UV[preset](d[..., 0], d[..., 1], d[..., 2])
    expected = _float64_bilinear(pano, u - np.floor(u), v)
    # a weight off by 2^-17 moves a value by at most that share of its neighbours' 100 range
    np.testing.assert_allclose(faces, expected, rtol=0, atol=100.0 * 2.0 ** -16)


@pytest.mark.parametrize("filter_name", ["bilinear", "area"])
def test_resample_fills_the_buffer_it_is_given_and_refuses_a_strided_one(rng, filter_name):
    pano = rng.random((32, 64, 3), dtype=np.float32)
    size = 8
    args = (pano, size, sphere.PRESET_IDS["openexr"], np.eye(3), conventions.FACE_MAJOR, conventions.FACE_U,
            conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0, 1.0 / size, filter_name)
    buffer = np.full((6, size, size, 3), np.nan, np.float32)
    assert resample.resample_faces(*args, out=buffer) is buffer
    np.testing.assert_array_equal(buffer, resample.resample_faces(*args))
    strided = np.empty((6, size, size, 6), np.float32)[..., ::2]
    with pytest.raises(ValueError, match="C-contiguous"):
        resample.resample_faces(*args, out=strided)


def test_area_filter_on_a_read_only_panorama_gives_the_same_bytes(rng):
    """A read-only panorama is another numba type of ``_area``'s arguments: its tile kernels'
    entry points are those of that type, not the writable one's (which would be refused)."""
    pano = rng.lognormal(0.0, 2.0, (64, 128, 3)).astype(np.float32)
    size = 16
    args = (size, sphere.PRESET_IDS["openexr"], np.eye(3), conventions.FACE_MAJOR, conventions.FACE_U,
            conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0, 1.0 / size, "area")
    writable = resample.resample_faces(pano, *args)
    frozen = pano.copy()
    frozen.flags.writeable = False
    np.testing.assert_array_equal(resample.resample_faces(frozen, *args), writable)


def _area_without_plan(monkeypatch, *args, **kwargs):
    """The area filter with every texel's box summed (the plan's fast paths emptied)."""
    original = resample.area_plan

    def nothing_planned(*plan_args):
        pixels, weights, reach, flag_blocks = original(*plan_args)
        return np.full_like(pixels, resample.GENERAL_PIXEL), weights, reach, flag_blocks

    with monkeypatch.context() as patch:
        patch.setattr(resample, "area_plan", nothing_planned)
        resample._TABLES.clear()
        summed = resample.resample_faces(*args, **kwargs)
    resample._TABLES.clear()
    return summed


@pytest.mark.parametrize("size, planned_share, wide_share, broad_share",
                         [(64, 0.95, (0.0, 0.1), (0.0, 0.1)), (32, 0.95, (0.5, 1.0), (0.1, 0.3)),
                          (16, 0.45, (0.0, 0.05), (0.4, 1.0))])
def test_area_plan_equals_the_summed_boxes(rng, monkeypatch, size, planned_share, wide_share, broad_share):
    """The area filter's precomputed fast paths (3 x 2, 4 x 3 and 8 x 4 pixels) give what
    summing each box gives, and cover most texels at the matched size and at half of it (else a
    fast path silently vanished); the 4 x 3 plan is most of them at half the matched size, the
    8 x 4 one the rest of those beyond 3 x 2 and half of all at a quarter (the others are wider)."""
    pano = (rng.random((128, 256, 3), dtype=np.float32) * 10.0) ** 2
    pano[60:63, 100:103] = 1e5  # a sun, so the refinement pass runs too
    args = (pano, size, 0, _rotation_about_y(20.0), conventions.FACE_MAJOR, conventions.FACE_U,
            conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0, 1.0 / size, "area")
    resample._TABLES.clear()
    planned = resample.resample_faces(*args)
    plans = [table for key, table in resample._TABLES.items() if key[0] == "plan"]
    assert len(plans) == 1  # all six faces' (tables this small stay in memory together)
    pixels = plans[0][0]
    in_plan = pixels != resample.GENERAL_PIXEL
    assert in_plan.mean() > planned_share
    wide = in_plan & (pixels >= resample.WIDE_PLAN)
    assert wide_share[0] <= wide.mean() <= wide_share[1]
    broad = in_plan & ~wide & (pixels >= resample.BROAD_PLAN)
    assert broad_share[0] <= broad.mean() <= broad_share[1]
    summed = _area_without_plan(monkeypatch, *args)
    # float32 weights: a few 1e-8 of the box's brightest pixel (values here reach 100)
    np.testing.assert_allclose(planned, summed, rtol=2e-6, atol=100.0 * 1e-6)


def _plan_of(boxes, height, width):
    """The area plan's pixel words of hand-made ``box_tables`` records (one face, one row) for a
    ``height`` x ``width`` panorama: (u, first row, last row, width in pixels) each, not split."""
    boxes = np.array([[[[x_centre / width, y0, y1, extent] for x_centre, y0, y1, extent in boxes]]], np.float32)
    pixels = np.empty(boxes.shape[:3], np.uint32)
    resample._area_plan(0, 1, boxes, 0.0, height, width, resample._row_bands(height), conventions.FACE_MAJOR[:1],
                        -(-height // resample.BLOCK), -(-width // resample.BLOCK), pixels,
                        np.zeros(boxes.shape[:3] + (5,), np.float32), np.empty((1, 1, 4)),
                        np.empty((0, 0, 0), np.uint32))
    return pixels[0, 0]


def test_area_plan_leaves_pixels_past_thirty_bits_to_the_boxes():
    """The plan's flags sit on the pixel index's top two bits, so a box whose first pixel's index
    reaches 2^30 (a panorama of more than a billion pixels, past its first rows) is left to the
    box tables, where a planned one would be read at another pixel; one nearer the top is planned."""
    height, width = 23500, 47000
    assert height * width > resample.PLAN_INDEX_LIMIT
    # boxes of 3 x 2, 4 x 3 and 8 x 4 pixels, at the top and at the bottom of the panorama
    shapes = [(2.5, 1.6), (3.0, 2.6), (6.5, 3.6)]
    boxes = [(1000.5 + 20 * k, y0, y0 + rows, extent) for y0 in (100.2, height - 10.2)
             for k, (extent, rows) in enumerate(shapes)]
    pixels = _plan_of(boxes, height, width)
    planned, beyond = pixels[:3], pixels[3:]
    assert planned[0] < resample.BROAD_PLAN
    assert resample.WIDE_PLAN <= planned[1] < resample.GENERAL_PIXEL
    assert resample.BROAD_PLAN <= planned[2] < resample.WIDE_PLAN
    # each planned index is its box's first pixel
    first = [int(np.floor(np.float64(np.float32(x / width)) * width - 0.5 * extent)) for x, _, _, extent in boxes[:3]]
    np.testing.assert_array_equal(planned & resample.PLANNED_INDEX, [100 * width + column for column in first])
    np.testing.assert_array_equal(beyond, resample.GENERAL_PIXEL)


def test_area_plan_keeps_broad_boxes_within_the_panorama():
    """A broad box reads 8 x 4 pixels and one value more whatever its size: one whose block would
    reach past the panorama's last row or wrap past its last column is left to the box tables.
    (The pole splits keep such boxes from the bottom rows of a real bake; this is the plan's own
    guard.)"""
    height, width = 64, 128
    # 6.5 pixels wide about column 50.5 or 123.5: the first column 47 or 120, and 8 read from it
    within = [(50.5, 30.2, 33.8), (50.5, 60.2, 63.8), (123.5, 30.2, 33.8)]
    # the first row 61 (rows 61 to 64 read); the first column 121 (to 128); and the block that
    # ends in the last pixel, whose fourth lane would read one past it
    beyond = [(50.5, 61.2, 63.8), (124.5, 30.2, 33.8), (123.5, 60.2, 63.8)]
    pixels = _plan_of([box + (6.5,) for box in within + beyond], height, width)
    assert ((resample.BROAD_PLAN <= pixels[:3]) & (pixels[:3] < resample.WIDE_PLAN)).all()
    np.testing.assert_array_equal(pixels[3:], resample.GENERAL_PIXEL)


@pytest.mark.parametrize("size, period", [(64, 4), (32, 4), (16, 12)])
def test_area_plan_leaks_nothing_from_past_a_box(rng, monkeypatch, size, period):
    """A planned box reads whole 3 x 2, 4 x 3 or 8 x 4 pixel blocks; the pixels past its end must get
    exactly no weight: a stripe a million times brighter than the sky every ``period``-th column
    (the boxes at 16 faces are 4 to 8 pixels wide) would show a weight of a few 1e-8 as a
    relative error of 1e-3 in texels beside it."""
    pano = rng.random((128, 256, 3), dtype=np.float32) + 1.0
    pano[:, ::period] = 1e6
    args = (pano, size, 0, _rotation_about_y(20.0), conventions.FACE_MAJOR, conventions.FACE_U,
            conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0, 1.0 / size, "area")
    resample._TABLES.clear()
    # no refinement, which would redo the texels beside the stripes
    planned = resample.resample_faces(*args, refine=0.0)
    summed = _area_without_plan(monkeypatch, *args, refine=0.0)
    between = summed.max(axis=-1) < 10.0
    assert between.mean() > 0.01
    np.testing.assert_allclose(planned[between], summed[between], rtol=1e-5, atol=0)
    # over a stripe, float32 weights: a few 1e-8 of the stripe
    np.testing.assert_allclose(planned, summed, rtol=1e-5, atol=1e6 * 2e-7)


@pytest.mark.parametrize("height, size, yaw, preset", [(128, 32, 20.0, "openexr"), (128, 64, 0.0, "gltf"),
                                                       (256, 100, 47.0, "cmft"), (512, 128, 33.0, "openexr"),
                                                       ("real", 128, 0.0, "openexr"), ("real", 64, 47.0, "gltf")])
def test_the_plans_flag_blocks_skip_only_texels_their_own_test_skips(rng, monkeypatch, height, size, yaw, preset):
    """The refinement skips a texel on the flag of the block the plan names for it
    (``flag_blocks``) without reading its box; taking every texel's test in full instead gives the
    same bytes, on a sky of many small suns so that the flags change from block to block, and on
    the real photographs (bright clouds and lamps against dark detail)."""
    if height == "real":
        skies = real_panoramas()
        if not skies:
            pytest.skip("needs data/real (a source checkout)")
        pano = np.ascontiguousarray(np.repeat(np.repeat(list(skies.values())[1], 2, 0), 2, 1))
    else:
        pano = rng.random((height, 2 * height, 3), dtype=np.float32) + 0.5
        for _ in range(height // 2):
            row, col = rng.integers(0, height - 3), rng.integers(0, 2 * height - 3)
            side = rng.integers(1, 4)
            pano[row:row + side, col:col + side] = rng.uniform(1e3, 1e5)
    args = (pano, size, sphere.PRESET_IDS[preset], _rotation_about_y(yaw), conventions.FACE_MAJOR, conventions.FACE_U,
            conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0, 1.0 / size, "area")
    resample._TABLES.clear()
    named = resample.resample_faces(*args)
    plans = [table for key, table in resample._TABLES.items() if key[0] == "plan"]
    flag_blocks = plans[0][3]
    assert (flag_blocks != resample.NO_FLAG_BLOCK).mean() > 0.8
    original = resample.area_plan

    def nothing_named(*plan_args):
        pixels, weights, reach, flag_blocks = original(*plan_args)
        return pixels, weights, reach, np.full_like(flag_blocks, resample.NO_FLAG_BLOCK)

    with monkeypatch.context() as patch:
        patch.setattr(resample, "area_plan", nothing_named)
        resample._TABLES.clear()
        tested = resample.resample_faces(*args)
    resample._TABLES.clear()
    unrefined = resample.resample_faces(*args, refine=0.0)
    resample._TABLES.clear()
    refined = np.any(tested != unrefined, axis=-1)
    assert 0.02 < refined.mean() < 0.9, refined.mean()
    np.testing.assert_array_equal(named, tested)
    # a plan made anew at every bake (tables not kept) names none: the refinement tests every
    # texel in full (``test_banded_tables_make_the_same_faces_as_whole_ones``: the same bytes)
    monkeypatch.setattr(resample, "MAX_KEPT_AREA_TABLE_BYTES", 0)
    built = []

    def recorded(*plan_args):
        plan = original(*plan_args)
        built.append(plan)
        return plan

    with monkeypatch.context() as patch:
        patch.setattr(resample, "area_plan", recorded)
        resample.resample_faces(*args)
    resample._TABLES.clear()
    assert built and all(plan[3].shape == (0, 0, 0) for plan in built)


_GUARDED_BAKES = r"""
import ctypes, mmap, sys
import numba
import numpy as np
from texbake import conventions
from texbake.kernels import resample, sphere

libc = ctypes.CDLL(None, use_errno=True)
libc.mprotect.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
page = mmap.PAGESIZE


def guarded(shape):
    # a float32 array whose last value ends where an unreadable page begins
    size = int(np.prod(shape)) * 4
    pages = -(-size // page) + 1
    region = mmap.mmap(-1, pages * page)
    start = ctypes.addressof(ctypes.c_char.from_buffer(region))
    if libc.mprotect(start + (pages - 1) * page, page, 0) != 0:
        raise OSError(ctypes.get_errno(), "mprotect")
    offset = (pages - 1) * page - size
    return np.frombuffer(region, np.float32, int(np.prod(shape)), offset).reshape(shape)


rng = np.random.default_rng(7)
# (the tiny ones upsampled: there boxes that end in the last pixel are summed inline)
for height in (2, 3, 4, 64):
    pano = guarded((height, 2 * height, 3))
    pano[...] = (rng.random(pano.shape, dtype=np.float32) * 4.0) ** 2
    pano[height - 3:, -3:] = 50.0  # bright beside the last pixel: its texels are refined too
    for size in (8, 12, 32, 64):
        # the first case twice: its pole tables are built when asked again, and read, their
        # lists ending in the last pixel
        for degrees, preset in [(0.0, 0)] + [(d, p) for d in (0.0, 37.0, 180.0) for p in sphere.PRESET_IDS.values()]:
            turn = np.radians(degrees)
            rotation = np.array([[np.cos(turn), 0.0, np.sin(turn)], [0.0, 1.0, 0.0],
                                 [-np.sin(turn), 0.0, np.cos(turn)]])
            resample.resample_faces(pano, size, preset, rotation, conventions.FACE_MAJOR, conventions.FACE_U,
                                    conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0, 1.0 / size, "area")
    assert any((table[2][:table[1][-1]] == pano.size // 3 - 1).any()
               for key, table in resample._TABLES.items() if key[0] == "pole"), "no list holds the last pixel"


@numba.njit
def window_sums(flat, top, stride, weights):
    return resample._window_sums(flat, top, stride, weights)


@numba.njit
def listed_rgb(pixels, weights, flat):
    return resample._listed_rgb(pixels, weights, flat, 0, pixels.shape[0])


@numba.njit
def run_rgb(pano, row, first, stop):
    return resample._run_rgb(pano, row, first, stop)


# a window and a list that end in the last pixel (in a bake, texels that near the pole have
# neither): its three channels, and nothing read past them
pano = guarded((16, 32, 3))
pano[...] = rng.random(pano.shape, dtype=np.float32)
flat = pano.reshape(-1)
shares = rng.random(16).astype(np.float32)
window = pano[-4:, -4:].astype(np.float64)
sums = window_sums(flat, (12 * 32 + 28) * 3, 32 * 3, shares)
np.testing.assert_allclose(sums[:3], (shares.astype(np.float64)[:, None] * window.reshape(16, 3)).sum(axis=0))
assert sums[3] == sum(float(share) for share in shares)
last = 16 * 32 - 1
pixels = np.array([last - 1, last, int(resample.LIST_BOX_TOTAL), int(resample.LIST_OMEGA),
                   int(resample.LIST_END)], np.int32)
weights = np.array([0.25, 0.75, 2.0, 1.0, 1.0])
np.testing.assert_allclose(listed_rgb(pixels, weights, flat), (0.25 * flat[-6:-3] + 0.75 * flat[-3:]) / 2.0)
# a tall texel's covered runs to the last pixel, its pairs' and its odd one's
for first in (20, 21):
    np.testing.assert_allclose(run_rgb(pano, 15, first, 32), pano[15, first:].astype(np.float64).sum(axis=0))
print("read nothing past the panorama")
"""


def test_area_filter_reads_nothing_past_the_panorama(tmp_path):
    """The tile kernels read four lanes a pixel, the fourth past it (``_planned_box_lanes``, the
    footprint windows' and the pole lists' readers, the tall texels' runs): never past the
    panorama's last value.  Each panorama here ends where an unreadable page begins (a read past
    it kills the process), baked at many sizes, yaws and presets, with a bright corner so that
    the refinement runs there too; and a window, a list and runs that end in the last pixel are
    read directly.  (Shown: without the
    inline box sum's test of its last pixel, or the readers', the process dies.)"""
    result = subprocess.run([sys.executable, "-c", _GUARDED_BAKES], capture_output=True, text=True, timeout=600,
                            cwd=tmp_path)
    assert result.returncode == 0, (result.returncode, result.stderr[-2000:])
    assert "read nothing past the panorama" in result.stdout


@pytest.mark.parametrize("filter_name", ["nearest", "bilinear", "area"])
def test_values_at_float32_limit_stay_finite(filter_name):
    """Neighbours of +-3.4e38: their difference overflows float32, the result must not."""
    big = np.finfo(np.float32).max
    alternating = np.full((64, 128, 3), big, np.float32)
    alternating[:, ::2] = -big
    for size in (16, 64, 200):
        levels = bake(alternating, size, filter_name, mips=True).levels
        assert all(np.isfinite(level).all() for level in levels)
        assert max(np.abs(level).max() for level in levels) <= big
    constant = bake(np.full((64, 128, 3), big, np.float32), 64, filter_name).levels[0]
    assert (constant == big).all()


def test_prepare_panorama_counts_negatives_and_nonfinite_across_slabs(monkeypatch):
    rng = np.random.default_rng(11)
    pixels = rng.random((40, 80, 4), dtype=np.float32) - 0.3
    pixels[3, 7, 2] = np.nan
    pixels[30, 1, 0] = -np.inf
    spec = cube.CubeSpec(input="sky.exr", nonfinite="zero").validate()
    monkeypatch.setattr(cube, "SCAN_CHUNK", 7)  # slabs that end mid-pixel
    pano, counts = cube.prepare_panorama(pixels, spec)
    assert counts == {"nonfinite": 2, "negative": int(np.count_nonzero(np.nan_to_num(pixels[..., :3], nan=0.0,
                                                                                        neginf=0.0) < 0))}
    assert pano.shape == (40, 80, 3) and np.isfinite(pano).all()
