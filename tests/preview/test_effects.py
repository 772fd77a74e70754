"""Preview: every effect passes on correct assets and fails on deliberately broken ones."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import direction_panorama
from texbake.bakers import cube, noise3d, normalmap
from texbake.kernels import gradient
from texbake.preview import bump, displacement, envmap, lattice, solid

SIZE = (128, 128)
pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def direction_cube():
    pano = direction_panorama(128, 256)
    spec = cube.CubeSpec(input="p", size=48, filter="bilinear", mips=True).validate()
    return pano, cube.bake(spec, pano).levels


def test_envmap_matches_source_and_mirrored_cube_fails(ctx, direction_cube):
    pano, levels = direction_cube
    source = {"pano": pano, "latlong": "openexr", "yaw": 0.0}
    good = envmap.render(SIZE, levels, 0.0, source)
    assert good.check["passed"], good.check
    assert good.check["pixels"] >= 64 and good.check["mean_error"] < 0.01
    mirrored = [lv[[1, 0, 2, 3, 5, 4]][:, :, ::-1].copy() for lv in levels]
    bad = envmap.render(SIZE, mirrored, 0.0, source)
    assert not bad.check["passed"] and bad.check["mean_error"] > 5 * good.check["mean_error"]
    wrong_preset = envmap.render(SIZE, levels, 0.0, dict(source, latlong="gltf"))
    assert not wrong_preset.check["passed"]


def test_envmap_roughness_checks_lod_zero_and_the_level_it_reads(ctx, direction_cube):
    pano, levels = direction_cube
    source = {"pano": pano, "latlong": "openexr", "yaw": 0.0, "filter": "bilinear"}
    result = envmap.render(SIZE, levels, 1.0, source)
    assert result.settings["lod"] == pytest.approx(len(levels) - 1)
    # the 1x1 level is all face edge (GL blends it across faces): the 3x3 one is the last compared
    assert [lv.shape[1] for lv in levels] == [48, 24, 12, 6, 3, 1]
    assert result.check["passed"] and result.check["checked_lods"] == [0.0, 4.0], result.check
    half = envmap.render(SIZE, levels, 0.5, source)
    assert half.check["passed"] and half.check["checked_lods"] == [0.0, 2.5]
    # a chain whose coarse levels are wrong passes at LOD 0 and fails at the level it reads
    wrong = levels[:2] + [lv[[1, 0, 3, 2, 5, 4]] for lv in levels[2:]]
    broken = envmap.render(SIZE, wrong, 0.5, source)
    assert broken.check["levels"][0]["passed"] and not broken.check["levels"][1]["passed"]
    assert not broken.check["passed"]


def test_cube_upload_keeps_texbakes_own_mips(ctx, direction_cube):
    """moderngl cannot write cube mip levels; the glTexSubImage2D path must store every
    level exactly as baked (not GL's own box-filtered mips)."""
    from texbake.preview import gl

    _, levels = direction_cube
    texture = gl.texture_cube(levels)
    for level, expected in enumerate(levels):
        back = gl.read_cube_level(texture, level, expected.shape[1], expected.shape[3])
        np.testing.assert_array_equal(back, expected)
    texture.release()


def test_constant_cube_renders_constant_sphere_and_sky(ctx):
    levels = [np.full((6, 8 >> k, 8 >> k, 4), 0.25, np.float32) for k in range(4)]
    result = envmap.render(SIZE, levels, 0.0, None)
    np.testing.assert_allclose(result.image, 0.25 / 1.25, atol=1e-5)


def test_lattice_pattern_and_background_exact(ctx):
    result = lattice.render(SIZE, (6, 4), (0.4, 0.5))
    assert result.check["passed"] and result.check["background_exact"]
    assert result.check["through_hole_pixels"] > 0 and result.check["mismatch_fraction"] == 0.0


def test_lattice_check_catches_a_wrong_pattern(ctx, monkeypatch):
    original = lattice._discarded
    monkeypatch.setattr(lattice, "_discarded", lambda s, t, r, b: original(s, t, r, (b[1], b[0])))
    assert not lattice.render(SIZE, (6, 4), (0.3, 0.6)).check["passed"]


@pytest.fixture(scope="module")
def marble():
    spec = noise3d.Noise3DSpec(material="marble", size=32, period=2, fractal="turbulence", octaves=3).validate()
    texture, _ = noise3d.bake(spec)
    return spec, texture


def test_solid_matches_material_function_and_shifted_volume_fails(ctx, marble):
    spec, texture = marble
    good = solid.render(SIZE, texture.levels, 1.0, lambda c: noise3d.evaluate(spec, c))
    assert good.check["passed"], good.check
    shifted = [np.roll(texture.levels[0], 8, axis=2)]
    assert not solid.render(SIZE, shifted, 1.0, lambda c: noise3d.evaluate(spec, c)).check["passed"]


@pytest.fixture(scope="module")
def height_field():
    y, x = np.mgrid[0:64, 0:64] / 64.0
    return 0.5 + 0.25 * np.sin(2 * np.pi * 3 * x) * np.cos(2 * np.pi * 2 * y) + 0.1 * np.sin(2 * np.pi * (x + 5 * y))


def _normal_texture(height, convention="opengl", fmt="rgba16f"):
    spec = normalmap.NormalMapSpec(input="h", strength=4.0, convention=convention, format=fmt).validate()
    return normalmap.bake(spec, height)[0], spec


@pytest.mark.parametrize("fmt", ["rgba8", "rgba16f", "rg8"])
def test_bump_matches_source_normals_and_dx_map_read_as_gl_fails(ctx, height_field, fmt):
    reference = gradient.height_to_normals(height_field, "sobel", 4.0, "opengl", True).astype(np.float64)
    texture, _ = _normal_texture(height_field, fmt=fmt)
    settings = bump.decode_settings(texture.metadata, texture.channels)
    good = bump.render(SIZE, texture.levels, settings, reference)
    assert good.check["passed"], good.check
    directx, _ = _normal_texture(height_field, "directx", fmt)
    lied = dict(directx.metadata, convention="opengl")  # a DirectX map mislabelled as OpenGL
    bad = bump.render(SIZE, directx.levels, bump.decode_settings(lied, directx.channels), reference)
    assert not bad.check["passed"]
    honest = bump.render(SIZE, directx.levels, bump.decode_settings(directx.metadata, directx.channels), reference)
    assert honest.check["passed"]


def test_flat_normal_map_lights_uniformly(ctx):
    texture, _ = _normal_texture(np.full((16, 16), 0.3))
    settings = bump.decode_settings(texture.metadata, texture.channels)
    result = bump.render(SIZE, texture.levels, settings, np.tile([0.0, 0.0, 1.0], (16, 16, 1)))
    assert result.check["passed"] and result.check["max_error"] < 0.01


def test_displacement_silhouette_and_wrong_midlevel_fails(ctx, height_field):
    texture, spec = _normal_texture(height_field)
    spec = normalmap.NormalMapSpec(input="h", strength=4.0, midlevel=0.5, scale=0.2, format="rgba16f").validate()
    disp, _ = normalmap.bake_displacement(spec, height_field)
    settings = bump.decode_settings(texture.metadata, texture.channels)
    good = displacement.render(SIZE, disp, texture.levels, settings, height_field, 0.5, 0.2)
    assert good.check["passed"], good.check
    assert good.check["silhouette_change"] >= 0.05 and good.check["units"].startswith("world")
    wrong = displacement.render(SIZE, disp, texture.levels, settings, height_field, 0.2, 0.2)
    assert not wrong.check["passed"]
    r16 = normalmap.NormalMapSpec(input="h", midlevel=0.5, scale=0.2, disp_format="r16").validate()
    stored, _ = normalmap.bake_displacement(r16, height_field)
    assert stored.metadata["stored"] == "height"
    assert displacement.render(SIZE, stored, texture.levels, settings, height_field, 0.5, 0.2).check["passed"]


def test_exr_cube_is_resampled_to_ktx_for_gl(ctx):
    from texbake import conventions
    from texbake.preview.run import exr_cube_to_ktx

    size = 33
    converted = exr_cube_to_ktx(conventions.exr_cube_directions(size))
    d = conventions.face_directions(size)
    unit = converted / np.linalg.norm(converted, axis=-1, keepdims=True)
    assert np.degrees(np.arccos(np.clip((unit * d).sum(-1), -1, 1))).max() < 0.1


REPO = Path(__file__).resolve().parents[2]


def test_cli_preview_of_a_scene_writes_report_and_sheet(ctx, tmp_path):
    import shutil

    for name in ("demo_sky.exr", "rock_height.png"):
        shutil.copy(REPO / "data" / name, tmp_path / name)
    scene = tmp_path / "s.yaml"
    scene.write_text("""output: out
assets:
  sky:  {type: cube, input: demo_sky.exr, size: 32}
  rock: {type: normalmap, input: rock_height.png, strength: 4.0, scale: 0.1}
  vol:  {type: noise3d, size: 16, material: wood}
effects:
  - {type: envmap, cube: sky}
  - {type: bump, normal: rock}
  - {type: displacement, map: rock}
  - {type: solid, volume: vol}
  - {type: lattice, repeat: [4, 4], bar: [0.5, 0.5]}
preview: {size: [96, 96]}
""")
    cli = [sys.executable, "-m", "texbake.cli"]
    assert subprocess.run(cli + ["bake", str(scene), "-q"], capture_output=True).returncode == 0
    result = subprocess.run(cli + ["preview", str(scene), "--json"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["passed"] and [e["effect"] for e in report["effects"]] == [
        "envmap", "bump", "displacement", "solid", "lattice"]
    for entry in report["effects"]:
        assert entry["pixels"] >= 64 and "llvmpipe" in entry["renderer"] or entry["renderer"]
        assert (tmp_path / "out" / "preview" / entry["image"]).is_file()
    from texbake.formats.image import read_image

    sheet, _ = read_image(tmp_path / "out" / "preview" / "sheet.png")
    assert sheet.shape[1] >= 5 * 96 and sheet.shape[0] > 96
    # a failing check exits 1: swap the baked cube for a mirrored one
    from texbake.formats import read_texture, write_texture
    from texbake.texture import Texture

    baked = read_texture(tmp_path / "out" / "sky.ktx2")
    mirrored = Texture("cube", [lv[[1, 0, 2, 3, 5, 4]][:, :, ::-1].copy() for lv in baked.levels])
    write_texture(mirrored, tmp_path / "out" / "sky.ktx2", "rgba16f")
    result = subprocess.run(cli + ["preview", str(scene)], capture_output=True, text=True)
    assert result.returncode == 1 and "envmap-sky           FAIL" in result.stderr


def test_no_gl_is_one_clear_line_exit_4(tmp_path):
    env = dict(os.environ, GLCONTEXT_LINUX_LIBEGL="/nonexistent/libEGL.so", GLCONTEXT_LINUX_LIBGL="/nonexistent/libGL.so")
    result = subprocess.run([sys.executable, "-m", "texbake.cli", "preview", "--lattice", "4x4:0.5x0.5", "-o",
                             str(tmp_path / "p")], capture_output=True, text=True, env=env)
    assert result.returncode == 4, result.stderr
    assert "headless OpenGL (EGL) unavailable" in result.stderr and "libegl1" in result.stderr
    assert result.stderr.count("\n") == 1


def test_cli_ad_hoc_flags_render_each_effect(ctx, tmp_path):
    import OpenEXR

    from texbake.formats.image import write_image

    pano = direction_panorama(32, 64)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": pano}).write(str(tmp_path / "p.exr"))
    y, x = np.mgrid[0:32, 0:32] / 32.0
    write_image(tmp_path / "h.png", np.rint((0.5 + 0.3 * np.sin(2 * np.pi * x) * np.cos(2 * np.pi * y)) * 65535)
                .astype(np.uint16)[..., None])
    cli = [sys.executable, "-m", "texbake.cli"]
    for args in (["cube", str(tmp_path / "p.exr"), "-o", str(tmp_path / "c.exr"), "--size", "16"],
                 ["noise3d", "-o", str(tmp_path / "v.ktx2"), "--size", "16", "--material", "wood"],
                 ["normalmap", str(tmp_path / "h.png"), "-o", str(tmp_path / "n.png"), "--strength", "3",
                  "--displacement", str(tmp_path / "d.exr"), "--scale", "0.2"]):
        assert subprocess.run(cli + args, capture_output=True).returncode == 0
    result = subprocess.run(cli + ["preview", "--cube", str(tmp_path / "c.exr"), "--volume", str(tmp_path / "v.ktx2"),
                                   "--normal", str(tmp_path / "n.png"), "--displacement", str(tmp_path / "d.exr"),
                                   "--lattice", "6x6:0.5x0.4", "--size", "128x96", "-o", str(tmp_path / "out"),
                                   "--json"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert [e["effect"] for e in report["effects"]] == ["envmap", "lattice", "solid", "bump", "displacement"]
    # without sources nothing independent of the files can be compared: unchecked, never "pass"
    assert [e["status"] for e in report["effects"]] == ["unchecked", "pass", "unchecked", "unchecked", "unchecked"]
    assert [e["passed"] for e in report["effects"]] == [None, True, None, None, None]
    assert "no source panorama" in report["effects"][0]["reason"]
    assert report["unchecked"] == ["envmap-c", "solid-v", "bump-n", "displacement-n"] and report["failed"] == []
    assert report["effects"][0]["assets"] == [str(tmp_path / "c.exr")]
    verdicts = [line.split()[2] for line in result.stderr.splitlines() if line.startswith("texbake: ")][:-1]
    assert verdicts == ["unchecked", "pass", "unchecked", "unchecked", "unchecked"]
