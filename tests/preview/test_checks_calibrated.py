"""The preview's checks are calibrated on both sides: every correct asset passes, however
detailed its source (finer than the baked texels), and every broken one fails."""

import json
import subprocess
import sys

import numpy as np
import pytest

from helpers import detailed_panoramas
from texbake.bakers import cube
from texbake.bakers.common import spec_from_mapping
from texbake.preview import envmap
from texbake.preview.common import sample_latlong

pytestmark = pytest.mark.gl
RENDER = (256, 256)


@pytest.fixture(scope="module")
def panoramas():
    return detailed_panoramas(1024)


def bake_levels(pano, size, preset="openexr", yaw=0.0, filter_name="area", mips=False):
    spec = spec_from_mapping(cube.CubeSpec, dict(input="pano.exr", size=size, latlong=preset, yaw=yaw,
                                                 filter=filter_name, mips=mips))
    prepared, _ = cube.prepare_panorama(pano, spec, "pano.exr")
    # read back as a file would be: half floats
    return [lv.astype(np.float16).astype(np.float32) for lv in cube.bake(spec, prepared, storage="ktx").levels]


def check(levels, pano, preset="openexr", yaw=0.0, filter_name="area", roughness=0.0):
    source = {"pano": pano, "latlong": preset, "yaw": yaw, "filter": filter_name}
    return envmap.render(RENDER, levels, roughness, source).check


@pytest.mark.parametrize("size", [16, 32, 64, 128, 256, 512])
@pytest.mark.parametrize("name", ["texture", "edges", "sun", "stars"])
def test_detailed_panoramas_pass_at_every_face_size(ctx, panoramas, name, size):
    result = check(bake_levels(panoramas[name], size), panoramas[name])
    assert result["passed"], result
    assert result["pixels"] >= 2000 and result["checked_lods"] == [0.0]
    assert result["mean_error"] <= 0.6 * envmap.TOLERANCE  # margin, not a knife edge


@pytest.mark.parametrize("preset,yaw,roughness,size", [("gltf", 37.0, 0.0, 64), ("cmft", -90.0, 0.5, 32),
                                                       ("openexr", 12.5, 0.8, 128), ("gltf", 200.0, 0.3, 512)])
def test_presets_yaw_and_rough_levels_pass(ctx, panoramas, preset, yaw, roughness, size):
    levels = bake_levels(panoramas["edges"], size, preset, yaw, mips=roughness > 0)
    result = check(levels, panoramas["edges"], preset, yaw, roughness=roughness)
    assert result["passed"], result
    assert result["checked_lods"][0] == 0.0 and len(result["checked_lods"]) == (2 if roughness else 1)
    if roughness:
        assert result["checked_lods"][1] == pytest.approx(roughness * (len(levels) - 1))


def mirrored(levels):
    return [lv[[1, 0, 2, 3, 4, 5]][:, :, ::-1].copy() for lv in levels]


def faces_swapped(levels):
    return [lv[[0, 1, 2, 3, 5, 4]].copy() for lv in levels]


def half_texel_shifted(pano, size):
    """The classic point-sampling bug: texels sampled at their corners, i/N, not (i + 1/2)/N."""
    a = 2 * np.arange(size) / size - 1
    aa, bb = np.meshgrid(a, a)
    faces = []
    for face in range(6):
        d = envmap._GL_MAJOR[face] + aa[..., None] * envmap._GL_ALONG_S[face] + bb[..., None] * envmap._GL_ALONG_T[face]
        faces.append(sample_latlong(pano, d.reshape(-1, 3), "openexr", 0.0).reshape(size, size, -1))
    return [np.stack(faces).astype(np.float16).astype(np.float32)]


@pytest.mark.parametrize("size", [16, 512])
@pytest.mark.parametrize("name", ["texture", "edges"])
def test_broken_cubes_fail_at_the_smallest_and_largest_size(ctx, panoramas, name, size):
    pano = panoramas[name]
    levels = bake_levels(pano, size)
    assert not check(mirrored(levels), pano)["passed"]
    assert not check(faces_swapped(levels), pano)["passed"]
    assert not check(bake_levels(pano, size, yaw=10.0), pano)["passed"]  # a yaw the scene does not state
    assert not check(half_texel_shifted(pano, size), pano, filter_name="bilinear")["passed"]
    # and the same point-sampling filter without the bug passes
    assert check(bake_levels(pano, size, filter_name="bilinear"), pano, filter_name="bilinear")["passed"]


def test_report_states_what_the_tolerance_covers(ctx, panoramas):
    result = check(bake_levels(panoramas["sun"], 32), panoramas["sun"])
    assert "half-float" in result["tolerance_covers"] and "llvmpipe" in result["tolerance_covers"]
    assert "texel footprints" in result["reference"] and "area filter" in result["reference"]


# -- the other checks, and the defects a new user hit ------------------------------------------

def texbake(*args):
    return subprocess.run([sys.executable, "-m", "texbake.cli", *map(str, args)], capture_output=True, text=True)


@pytest.fixture
def fine_inputs(tmp_path):
    """A height field with detail at the texel (white noise) and a panorama."""
    import OpenEXR

    from texbake.formats.image import write_image

    rng = np.random.default_rng(11)
    write_image(tmp_path / "noise.png", (rng.random((512, 512, 1)) * 65535).astype(np.uint16))
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": detailed_panoramas(256)["texture"]}).write(str(tmp_path / "sky.exr"))
    return tmp_path


SCENE = """output: out
assets:
  sky:   {{type: cube, input: sky.exr, size: 32}}
  sky2:  {{type: cube, input: sky.exr, size: 16, filter: bilinear}}
  rock:  {{type: normalmap, input: noise.png, strength: 2.0, mips: true, scale: 0.05, convention: {convention}}}
  fine:  {{type: noise3d, size: 16, period: 8, octaves: 6, material: marble, mips: true}}
effects:
  - {{type: envmap, cube: sky, roughness: 0.4}}
  - {{type: envmap, cube: sky2}}
  - {{type: bump, normal: rock}}
  - {{type: displacement, map: rock}}
  - {{type: solid, volume: fine}}
preview: {{size: [{size}, {size}]}}
"""


@pytest.mark.parametrize("size", [256, 1024])
def test_fine_sources_pass_at_render_sizes_256_and_1024(ctx, fine_inputs, size):
    scene = fine_inputs / "s.yaml"
    scene.write_text(SCENE.format(convention="directx", size=size))
    assert texbake("bake", scene, "-q").returncode == 0
    result = texbake("preview", scene, "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert [e["image"] for e in report["effects"]] == ["envmap-sky.png", "envmap-sky2.png", "bump-rock.png",
                                                       "displacement-rock.png", "solid-fine.png"]
    assert all(e["status"] == "pass" for e in report["effects"]), report
    assert len({e["image"] for e in report["effects"]}) == 5
    for entry in report["effects"]:
        assert (fine_inputs / "out" / "preview" / entry["image"]).is_file()
    assert report["effects"][0]["checked_lods"][0] == 0.0 and report["effects"][0]["checked_lods"][1] > 0
    assert report["effects"][3]["units"].startswith("world")
    # the same scene with a wrong midlevel in the map fails at both sizes
    from texbake.formats import read_texture, write_texture

    disp = read_texture(fine_inputs / "out" / "rock_disp.exr")
    shifted = type(disp)("2d", [disp.levels[0] + 0.05], semantic=disp.semantic, metadata=disp.metadata)
    write_texture(shifted, fine_inputs / "out" / "rock_disp.exr", "r16f")
    result = texbake("preview", scene, "--json")
    assert result.returncode == 1
    assert json.loads(result.stdout)["failed"] == ["displacement-rock"]


def test_mislabelled_directx_map_and_shifted_volume_fail(ctx, fine_inputs):
    scene = fine_inputs / "s.yaml"
    scene.write_text(SCENE.format(convention="directx", size=256))
    assert texbake("bake", scene, "-q").returncode == 0
    # a DirectX map that claims to be OpenGL: rewrite the sidecar's convention
    sidecar = fine_inputs / "out" / "rock.ktx2.json"
    record = json.loads(sidecar.read_text())
    assert record["metadata"]["convention"] == "directx"
    record["metadata"]["convention"] = "opengl"
    sidecar.write_text(json.dumps(record))
    from texbake.formats import read_texture, write_texture

    volume = read_texture(fine_inputs / "out" / "fine.ktx2")
    moved = type(volume)("volume", [np.roll(lv, 1, axis=2) for lv in volume.levels], semantic=volume.semantic,
                         colorspace=volume.colorspace, metadata=volume.metadata)
    write_texture(moved, fine_inputs / "out" / "fine.ktx2", "rgba8-srgb")
    report = json.loads(texbake("preview", scene, "--json").stdout)
    assert report["failed"] == ["bump-rock", "solid-fine"]


def test_ad_hoc_volume_with_mips_and_wrong_file_kinds(ctx, tmp_path):
    volume, sky, normal = tmp_path / "m.ktx2", tmp_path / "c.ktx2", tmp_path / "n_dx.ktx2"
    assert texbake("noise3d", "-o", volume, "--mips", "--size", "16").returncode == 0
    result = texbake("preview", "--volume", volume, "-o", tmp_path / "p")
    assert result.returncode == 0, result.stderr
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": detailed_panoramas(64)["sun"]}).write(str(tmp_path / "p.exr"))
    assert texbake("cube", tmp_path / "p.exr", "-o", sky, "--size", "8").returncode == 0
    for flag, path, message in (("--volume", sky, "is a cube map, the solid effect needs a 3D texture"),
                                ("--cube", volume, "is a 3D texture, the envmap effect needs a cube map"),
                                ("--normal", volume, "is a 3D texture, the bump effect needs a 2D normal map")):
        result = texbake("preview", flag, path, "-o", tmp_path / "p")
        assert result.returncode == 3, result.stderr
        assert result.stderr.strip() == f"texbake: error: {path} {message}"
    # an ad hoc DirectX map: unchecked, and rendered with the convention its sidecar records
    from texbake.formats.image import write_image

    write_image(tmp_path / "h.png", (np.random.default_rng(1).random((32, 32, 1)) * 65535).astype(np.uint16))
    assert texbake("normalmap", tmp_path / "h.png", "-o", normal, "--convention", "directx").returncode == 0
    result = texbake("preview", "--normal", normal, "-o", tmp_path / "p", "--json")
    assert result.returncode == 0
    entry = json.loads(result.stdout)["effects"][0]
    assert entry["status"] == "unchecked" and entry["passed"] is None
    assert entry["settings"]["convention"] == "directx"
