"""The Python API as a pipeline uses it: many assets in one process, arrays in, files out,
the same bytes as the CLI for the same options, the same errors."""

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

import texbake
from texbake.errors import ConfigError

REPO = __import__("pathlib").Path(__file__).resolve().parents[1]
SKY = REPO / "data" / "demo_sky.exr"
ROCK = REPO / "data" / "rock_height.png"


def cli(*args):
    result = subprocess.run([sys.executable, "-m", "texbake.cli", *map(str, args)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return result


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_import_texbake_stays_cheap():
    code = "import sys, texbake; print(sorted(m for m in ('numpy', 'numba', 'OpenImageIO', 'moderngl') if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


@pytest.mark.parametrize("case", ["cube", "cube-ggx", "noise3d", "normalmap", "displacement", "brdf_lut"])
def test_api_bytes_equal_the_cli(tmp_path, case):
    api_out, cli_out = tmp_path / "api.ktx2", tmp_path / "cli.ktx2"
    if case == "cube":
        texbake.write(texbake.cube(SKY, size=16, filter="bilinear", yaw=30), api_out)
        cli("cube", SKY, "-o", cli_out, "--size", 16, "--filter", "bilinear", "--yaw", 30)
    elif case == "cube-ggx":
        texbake.write(texbake.cube(SKY, size=32, specular="ggx", min_face=4), api_out, zstd=3)
        cli("cube", SKY, "-o", cli_out, "--size", 32, "--specular", "ggx", "--min-face", 4, "--zstd", 3)
    elif case == "noise3d":
        texbake.write(texbake.noise3d(size=16, material="marble", seed=7), api_out)
        cli("noise3d", "-o", cli_out, "--size", 16, "--material", "marble", "--seed", 7)
    elif case == "normalmap":
        api_out, cli_out = tmp_path / "api.png", tmp_path / "cli.png"
        texbake.write(texbake.normalmap(ROCK, strength=3.0, kernel="scharr"), api_out)
        cli("normalmap", ROCK, "-o", cli_out, "--strength", 3.0, "--kernel", "scharr")
    elif case == "displacement":
        api_out, cli_out = tmp_path / "api.exr", tmp_path / "cli.exr"
        texbake.write(texbake.displacement(ROCK, midlevel=0.25, scale=2.0), api_out)
        cli("normalmap", ROCK, "-o", tmp_path / "n.png", "--displacement", cli_out, "--midlevel", 0.25,
            "--scale", 2.0)
    else:
        texbake.write(texbake.brdf_lut(size=16, samples=64), api_out)
        cli("brdf-lut", "-o", cli_out, "--size", 16, "--samples", 64)
    assert digest(api_out) == digest(cli_out)


def test_a_pipeline_bakes_many_arrays_in_one_process(tmp_path):
    rng = np.random.default_rng(3)
    results = []
    for index in range(12):
        height = rng.random((32, 32)).astype(np.float32)
        texture = texbake.normalmap(height, colorspace="linear", strength=1 + index, wrap=bool(index % 2))
        results.append(texbake.write(texture, tmp_path / f"n{index}.png"))
    assert len({r.sha256 for r in results}) == 12
    assert all(r.format == "rgba8" and r.path.is_file() for r in results)
    back = texbake.read(tmp_path / "n3.png")
    assert back.semantic == "normal" and back.to_numpy().shape == (32, 32, 4)
    pano = np.full((32, 64, 3), 0.5, np.float32)
    sky = texbake.cube(pano, colorspace="linear", size=8)
    np.testing.assert_allclose(sky.to_numpy(), 0.5)
    srgb = texbake.cube(np.full((32, 64, 3), 0.5, np.float32), colorspace="srgb", size=8, mips=False)
    np.testing.assert_allclose(srgb.to_numpy(), 0.21404114, rtol=1e-5)


def test_same_errors_as_the_cli():
    with pytest.raises(ConfigError, match="kernel: expected one of central, sobel, scharr, prewitt, got 'bogus'"):
        texbake.normalmap(np.zeros((8, 8)), colorspace="linear", kernel="bogus")
    with pytest.raises(ConfigError, match="frobnicate: unknown key"):
        texbake.noise3d(frobnicate=1)
    with pytest.raises(ConfigError, match="colorspace: state the colour space of the panorama array"):
        texbake.cube(np.zeros((8, 16, 3)))
    with pytest.raises(ConfigError, match="sh: the Python API returns it"):
        texbake.cube(SKY, sh="out.json")


def test_ibl_set_and_texture_type():
    ibl = texbake.cube_ibl(SKY, size=16, specular="ggx", min_face=4, sh=True, irradiance=True, irradiance_size=8)
    assert len(ibl.cube.levels) == 3 and ibl.irradiance.levels[0].shape == (6, 8, 8, 3)
    assert len(ibl.sh["irradiance"]) == 9 and ibl.report["specular"]["levels"] == 3
    assert repr(ibl.cube) == ("Texture(kind='cube', size=16x16, levels=3, channels=3, semantic='color', "
                              "colorspace='linear')")
    made = texbake.Texture.from_numpy(np.zeros((6, 4, 4, 3), np.float32))
    assert made.kind == "cube" and made.extent == (4, 4, 1)
    with pytest.raises(ConfigError, match="format: this texture has no default storage format"):
        texbake.write(made, "/nonexistent/x.ktx2")


def test_bake_and_preview_a_scene_given_as_a_mapping(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scene = {"output": "out", "assets": {"sky": {"type": "cube", "input": str(SKY), "size": 16},
                                         "lut": {"type": "brdf_lut", "size": 16, "samples": 64}},
             "effects": [{"type": "envmap", "cube": "sky", "roughness": 0.0}]}
    result = texbake.bake(scene)
    assert result.exit_code == 0 and result.failed == []
    assert result.manifest["assets"]["sky"]["status"] == "baked"
    assert result.manifest["assets"]["lut"]["status"] == "skipped"
    again = texbake.bake(scene)
    assert again.manifest["assets"]["sky"]["status"] == "up-to-date"
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["assets"]["sky"]["status"] == "up-to-date"
