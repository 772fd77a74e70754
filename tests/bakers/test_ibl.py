"""IBL stages: the GGX chain, SH9, the irradiance cube and the BRDF table.

References are computed here from the definitions with numpy (brute-force sums over
every level-0 texel, analytic integrals), not with texbake's kernels.
"""

import hashlib
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from helpers import detailed_panoramas, direction_panorama, real_panoramas
from texbake import conventions
from texbake.bakers import brdf_lut, cube, ibl
from texbake.errors import ConfigError, InputError
from texbake.kernels.sphere import texel_solid_angles

#: The adaptive estimator's default must stay within 1% relative RMS of the converged
#: reference on every level; it is measured at 0.5% at worst on these skies.
LEVEL_RMS = 0.01


def solid_angle_weights(n):
    return np.broadcast_to(texel_solid_angles(n)[None, :, :, None], (6, n, n, 1))


def brute_force(level0, size, alpha):
    """``sum L D(R.h) max(R.l, 0) Omega / sum D max(R.l, 0) Omega`` over every level-0 texel."""
    n = level0.shape[1]
    light = conventions.face_directions(n).reshape(-1, 3)
    omega = np.broadcast_to(texel_solid_angles(n), (6, n, n)).reshape(-1)
    values = level0.reshape(-1, level0.shape[-1]).astype(np.float64)
    out = []
    for r in np.array_split(conventions.face_directions(size).reshape(-1, 3), 16):
        cos_l = r @ light.T
        cos_h2 = 0.5 * (1 + cos_l)
        d = alpha ** 2 / (math.pi * ((alpha ** 2 - 1) * cos_h2 + 1) ** 2)
        w = d * np.maximum(cos_l, 0) * omega
        out.append((w @ values) / w.sum(1, keepdims=True))
    return np.concatenate(out).reshape(6, size, size, -1)


def relative_rms(value, reference):
    w = solid_angle_weights(value.shape[1])
    return float(np.sqrt(((value - reference) ** 2 * w).sum() / ((reference ** 2) * w).sum()))


def bake_chain(pano, size, **options):
    spec = cube.CubeSpec(size=size, specular="ggx", **options).validate()
    level0 = cube.bake(spec, pano).levels[0]
    result = ibl.bake_ibl(level0, spec, {"latlong": "openexr", "yaw": 0.0}, "test")
    return level0, result


@pytest.fixture(scope="module")
def skies():
    return dict(detailed_panoramas(256), **real_panoramas())


@pytest.mark.parametrize("name", ["texture", "edges", "sun", "stars", "riverwalk_canarywharf",
                                  "bellparkpier_arboretum"])
@pytest.mark.parametrize("estimator", ["adaptive", "sampled"])
def test_chain_matches_brute_force_convolution(skies, name, estimator):
    level0, result = bake_chain(skies[name], 64, min_face=8, estimator=estimator)
    assert [level.shape[1] for level in result.levels] == [64, 32, 16, 8]
    report = result.report["specular"]
    assert [entry["roughness"] for entry in report["per_level"]] == [0.0, 1 / 3, 2 / 3, 1.0]
    for level in range(1, 4):
        alpha = (level / 3) ** 2
        error = relative_rms(result.levels[level], brute_force(level0, 64 >> level, alpha))
        # importance sampling (1024 filtered samples) is measured, not the default: it
        # is only held to 10% here, which it misses on sharp suns by design (see bench)
        limit = LEVEL_RMS if estimator == "adaptive" else 0.1
        assert error <= limit, (name, level, error)


def test_sharpest_level_of_a_long_chain_matches_brute_force(skies):
    # min_face 1: nine levels, the first at alpha = 1/64: the lobe spans a few texels
    level0, result = bake_chain(skies["sun"], 64, min_face=1)
    assert len(result.levels) == 7
    error = relative_rms(result.levels[1], brute_force(level0, 32, (1 / 6) ** 2))
    assert error <= LEVEL_RMS


def test_roughness_zero_is_the_plain_cube_exactly(skies):
    plain = cube.bake(cube.CubeSpec(size=64, mips=False).validate(), skies["edges"]).levels[0]
    _, result = bake_chain(skies["edges"], 64)
    assert result.levels[0].tobytes() == plain.tobytes()


def test_a_constant_environment_stays_constant_on_every_level():
    pano = np.full((128, 256, 3), 2.5, np.float32)
    _, result = bake_chain(pano, 32, min_face=1)
    for level in result.levels:
        np.testing.assert_allclose(level, 2.5, rtol=1e-5)


def test_every_level_keeps_the_solid_angle_mean_with_a_bright_sun():
    pano = np.full((256, 512, 3), 0.5, np.float32)
    pano[60:63, 300:303] = 1e5
    level0, result = bake_chain(pano, 64, min_face=4)
    mean0 = (level0 * solid_angle_weights(64)).sum((0, 1, 2)) / (4 * math.pi)
    for level in result.levels[1:]:
        mean = (level * solid_angle_weights(level.shape[1])).sum((0, 1, 2)) / (4 * math.pi)
        np.testing.assert_allclose(mean, mean0, rtol=0.01)


def test_a_tiny_sun_of_1e5_makes_no_fireflies():
    pano = np.full((256, 512, 3), 0.2, np.float32)
    pano[70:73, 200:203] = 1e5
    level0, result = bake_chain(pano, 64, min_face=4)
    roughness = [entry["roughness"] for entry in result.report["specular"]["per_level"]]
    checked = 0
    for level, faces in enumerate(result.levels):
        if roughness[level] < 0.25:
            continue
        reference = brute_force(level0, faces.shape[1], roughness[level] ** 2)
        assert float((faces / reference).max()) <= 1.5, level
        checked += 1
    assert checked >= 3


@pytest.mark.parametrize("size", [1, 2, 3, 4])
def test_tiny_faces_and_min_face_one_stay_finite(skies, size):
    _, result = bake_chain(skies["sun"], size, min_face=1)
    assert len(result.levels) == (1 if size == 1 else max(2, int(size).bit_length()))
    for level in result.levels:
        assert np.isfinite(level).all()


def test_chain_sizes_follow_min_face():
    assert ibl.chain_sizes(256, 16) == [256, 128, 64, 32, 16]
    assert ibl.chain_sizes(256, 20) == [256, 128, 64, 32]
    assert ibl.chain_sizes(100, 16) == [100, 50, 25]
    assert ibl.chain_sizes(8, 16) == [8, 4]
    assert ibl.chain_sizes(1, 16) == [1]
    assert ibl.level_roughness(5) == [0.0, 0.25, 0.5, 0.75, 1.0]


def test_nonfinite_and_negative_inputs_follow_the_cube_policy(skies):
    pano = skies["texture"].copy()
    pano[10, 20] = np.nan
    spec = cube.CubeSpec(size=16, specular="ggx").validate()
    with pytest.raises(InputError, match="NaN"):
        cube.prepare_panorama(pano, spec, "sky.exr")
    spec = cube.CubeSpec(size=16, specular="ggx", nonfinite="zero").validate()
    zeroed, _ = cube.prepare_panorama(pano, spec, "sky.exr")
    zeroed[40:50, :] = -3.0  # negative light (a difference image) is kept, not clamped
    level0 = cube.bake(spec, zeroed).levels[0]
    result = ibl.bake_ibl(level0, spec, {}, "test")
    for level in result.levels:
        assert np.isfinite(level).all()
    assert min(float(level.min()) for level in result.levels[1:]) < 0
    # a 16 face under min_face 16 still gets a rough level: roughness 1
    assert result.report["specular"]["per_level"][1]["roughness"] == 1.0
    error = relative_rms(result.levels[1], brute_force(level0, 8, 1.0))
    assert error <= LEVEL_RMS


def test_irradiance_cube_is_the_exact_cosine_convolution_over_pi(skies):
    spec = cube.CubeSpec(size=64, irradiance="irr.ktx2", irradiance_size=16).validate()
    level0 = cube.bake(spec, skies["sun"]).levels[0]
    result = ibl.bake_ibl(level0, spec, {}, "test")
    # GGX at alpha = 1 has a constant D: the normalised cosine lobe, i.e. E / pi
    reference = brute_force(level0, 16, 1.0)
    assert relative_rms(result.irradiance, reference) <= 0.003
    light = conventions.face_directions(64).reshape(-1, 3)
    omega = np.broadcast_to(texel_solid_angles(64), (6, 64, 64)).reshape(-1)
    normal = conventions.face_directions(16)[2, 8, 8]
    exact = (np.maximum(light @ normal, 0) * omega) @ level0.reshape(-1, 3) / math.pi
    np.testing.assert_allclose(result.irradiance[2, 8, 8], exact, rtol=0.005)


def sh_of(pano, **options):
    spec = cube.CubeSpec(size=32, sh="sh.json", **options).validate()
    level0 = cube.bake(spec, pano).levels[0]
    return ibl.bake_ibl(level0, spec, {"latlong": spec.latlong, "yaw": float(spec.yaw)}, "test").sh


def test_sh9_of_analytic_environments():
    ones = sh_of(np.ones((64, 128, 3), np.float32))
    radiance, irradiance = np.array(ones["radiance"]), np.array(ones["irradiance"])
    np.testing.assert_allclose(radiance[0], 0.5 * math.sqrt(1 / math.pi) * 4 * math.pi, rtol=1e-4)
    np.testing.assert_allclose(radiance[1:], 0, atol=1e-4)
    np.testing.assert_allclose(irradiance[0] * 0.5 * math.sqrt(1 / math.pi), math.pi, rtol=1e-4)
    # L(d) = d: the x, y, z channels are the band-1 functions; integral x * Y11 = c1 4 pi / 3
    directional = sh_of(direction_panorama(64, 128))
    radiance = np.array(directional["radiance"])
    c1 = math.sqrt(3 / (4 * math.pi))
    expected = np.zeros((9, 3))
    expected[3, 0] = expected[1, 1] = expected[2, 2] = c1 * 4 * math.pi / 3
    np.testing.assert_allclose(radiance, expected, atol=2e-3)
    assert directional["basis"]["order"] == ["Y00", "Y1-1", "Y10", "Y11", "Y2-2", "Y2-1", "Y20", "Y21", "Y22"]
    assert directional["basis"]["functions"][6] == "0.315391565 (3 z^2 - 1)"
    assert directional["basis"]["condon_shortley_phase"] is False


def test_sh9_is_in_the_cube_frame_with_preset_and_yaw(skies):
    # a panorama that is bright towards its own +X: with yaw 90 (about +Y) the light
    # arrives from world -Z (R(+90) takes +X to -Z)
    pano = np.ascontiguousarray(np.maximum(direction_panorama(64, 128)[..., :1], 0).repeat(3, 2) ** 4)
    plain = np.array(sh_of(pano)["radiance"])
    turned = np.array(sh_of(pano, yaw=90.0)["radiance"])
    first = lambda c: np.array([c[3, 0], c[1, 0], c[2, 0]])  # noqa: E731 (x, y, z)
    assert first(plain) @ np.array([1, 0, 0]) > 0.99 * np.linalg.norm(first(plain))
    assert first(turned) @ np.array([0, 0, -1]) > 0.99 * np.linalg.norm(first(turned))


def test_sh9_matches_a_direct_projection_and_reports_its_ringing(skies):
    document = sh_of(skies["sun"])
    spec = cube.CubeSpec(size=32).validate()
    level0 = cube.bake(spec, skies["sun"]).levels[0]
    # the basis evaluated at every texel centre, weighted by exact solid angles
    d = conventions.face_directions(32).reshape(-1, 3)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    basis = np.stack([np.full_like(x, 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x, 1.092548 * x * y,
                      1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z, 0.546274 * (x * x - y * y)])
    omega = np.broadcast_to(texel_solid_angles(32), (6, 32, 32)).reshape(-1)
    direct = (basis * omega) @ level0.reshape(-1, 3).astype(np.float64)
    np.testing.assert_allclose(document["radiance"], direct, rtol=2e-6, atol=1e-5)
    ringing = document["ringing"]
    # a 3 x 3 sun of 5e4: nine coefficients cannot hold it, and the report says so
    assert ringing["max_abs_error_relative_to_max"] > 0.05
    assert ringing["negative_texels"] > 0


def test_brdf_table_limits_and_independent_quadrature():
    from texbake.preview.lighting import split_sum_quadrature

    spec = brdf_lut.BrdfLutSpec(size=32, samples=4096).validate()
    table = brdf_lut.bake(spec).levels[0]
    assert table.shape == (32, 32, 2)
    n_dot_v = (np.arange(32) + 0.5) / 32
    # row 0 is roughness 1/64: nearly a mirror, where A = 1 - Fc(n.v) and B = Fc(n.v)
    np.testing.assert_allclose(table[0, :, 0], 1 - (1 - n_dot_v) ** 5, atol=3e-3)
    np.testing.assert_allclose(table[0, :, 1], (1 - n_dot_v) ** 5, atol=3e-3)
    rows, cols = np.array([3, 10, 16, 24, 31]), np.array([5, 12, 20, 28, 31])
    reference = split_sum_quadrature(n_dot_v[cols], (rows + 0.5) / 32)
    np.testing.assert_allclose(table[rows, cols], reference, atol=5e-3)
    # energy: F0 = 1 reflects at most what arrives
    assert float((table[..., 0] + table[..., 1]).max()) <= 1.0 + 1e-3


def test_brdf_table_file_layout_in_ktx2_and_exr(tmp_path):
    from texbake.formats import read_texture
    from texbake.pipeline import run_asset

    spec = brdf_lut.BrdfLutSpec(size=16, samples=256).validate()
    run_asset("brdf_lut", spec, tmp_path / "lut.ktx2")
    run_asset("brdf_lut", spec, tmp_path / "lut.exr")
    ktx = read_texture(tmp_path / "lut.ktx2")
    exr = read_texture(tmp_path / "lut.exr")
    assert ktx.channels == 2 and exr.channels == 4
    np.testing.assert_array_equal(exr.levels[0][..., :2], ktx.levels[0])
    np.testing.assert_array_equal(exr.levels[0][..., 2], 0)
    np.testing.assert_array_equal(exr.levels[0][..., 3], 1)
    # storage row 0 is the smoothest roughness: at n.v near 1 its A is largest
    assert ktx.levels[0][0, -1, 0] > ktx.levels[0][-1, -1, 0]
    payload = (tmp_path / "lut.ktx2").read_bytes()
    assert int.from_bytes(payload[12:16], "little") == 83  # VK_FORMAT_R16G16_SFLOAT


def test_spec_errors_name_the_field():
    with pytest.raises(ConfigError, match="specular: expected one of none, ggx"):
        cube.CubeSpec(specular="blinn").validate()
    with pytest.raises(ConfigError, match="min_face: expected an integer from 1"):
        cube.CubeSpec(min_face=0).validate()
    with pytest.raises(ConfigError, match="sh: expected a .json file"):
        cube.CubeSpec(sh="coeffs.txt").validate()
    with pytest.raises(ConfigError, match="irradiance: expected a .ktx2 file"):
        cube.CubeSpec(irradiance="irr.exr").validate()
    with pytest.raises(ConfigError, match="samples: expected an integer from 1"):
        brdf_lut.BrdfLutSpec(samples=0).validate()


def run_cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "texbake.cli", *map(str, args)], capture_output=True, text=True,
                          env=env)


@pytest.fixture(scope="module")
def sky_file(tmp_path_factory):
    import OpenEXR

    path = tmp_path_factory.mktemp("ibl") / "sky.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"RGB": detailed_panoramas(256)["sun"]}).write(str(path))
    return path


def test_cli_bakes_the_three_outputs_with_definitions_in_the_report(tmp_path, sky_file):
    result = run_cli("cube", sky_file, "-o", tmp_path / "env.ktx2", "--size", 32, "--specular", "ggx",
                     "--sh", tmp_path / "sh.json", "--irradiance", tmp_path / "irr.ktx2", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["specular"]["shader"] == "textureLod(env, R, roughness * (levels - 1))"
    assert report["specular"]["levels"] == 2
    assert {"compile", "pyramid", "ggx", "irradiance", "sh"} <= set(report["timings"])
    assert set(report["sha256"]) == {str(tmp_path / n) for n in ("env.ktx2", "sh.json", "irr.ktx2")}
    from texbake.formats import read_texture

    assert read_texture(tmp_path / "irr.ktx2").levels[0].shape == (6, 32, 32, 4)
    assert len(json.loads((tmp_path / "sh.json").read_text())["irradiance"]) == 9


def test_cli_refuses_a_chain_in_exr_and_writes_nothing(tmp_path, sky_file):
    result = run_cli("cube", sky_file, "-o", tmp_path / "env.exr", "--specular", "ggx")
    assert result.returncode == 3
    assert "write it as .ktx2" in result.stderr
    assert list(tmp_path.iterdir()) == []


def test_bytes_do_not_depend_on_the_thread_count(tmp_path, sky_file):
    digests = set()
    for threads in ("1", "2"):
        out = tmp_path / f"env{threads}.ktx2"
        env = dict(os.environ, NUMBA_NUM_THREADS=threads)
        result = run_cli("cube", sky_file, "-o", out, "--size", 64, "--specular", "ggx", "--min-face", 4,
                         "--irradiance", tmp_path / f"irr{threads}.ktx2", env=env)
        assert result.returncode == 0, result.stderr
        digests.add((hashlib.sha256(out.read_bytes()).hexdigest(),
                     hashlib.sha256((tmp_path / f"irr{threads}.ktx2").read_bytes()).hexdigest()))
    assert len(digests) == 1
