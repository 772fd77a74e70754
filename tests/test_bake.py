"""texbake bake: plans from effects, incremental skips, -j, dry runs, failures, validation."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from texbake.errors import ConfigError
from texbake.formats.image import write_image
from texbake.scene import load_scene, plan_scene

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def inputs(tmp_path):
    import OpenEXR

    pano = (np.ones((16, 32, 3)) * np.linspace(0.1, 2.0, 32)[None, :, None]).astype(np.float32)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": pano}).write(str(tmp_path / "sky.exr"))
    height = (np.add.outer(np.arange(32), np.arange(32)) % 7 * 9000).astype(np.uint16)
    write_image(tmp_path / "rock.png", height[..., None])
    return tmp_path


def write_scene(folder, text, name="scene.yaml"):
    path = folder / name
    path.write_text(text)
    return path


FULL = """output: out
assets:
  sky:    {type: cube, input: sky.exr, size: 8, mips: true}
  marble: {type: noise3d, material: marble, size: 16}
  rock:   {type: normalmap, input: rock.png, strength: 2.0, displacement: true}
  unused: {type: noise3d, material: wood, size: 8}
effects:
%s
"""


def bake(scene, *args):
    return subprocess.run([sys.executable, "-m", "texbake.cli", "bake", str(scene), *args], capture_output=True,
                          text=True)


def manifest(folder):
    return json.loads((folder / "out" / "manifest.json").read_text())


def test_lattice_only_bakes_nothing_and_says_why(inputs):
    scene = write_scene(inputs, FULL % "  - {type: lattice, repeat: [4, 4], bar: [0.5, 0.5]}")
    result = bake(scene)
    assert result.returncode == 0, result.stderr
    m = manifest(inputs)
    assert {r["status"] for r in m["assets"].values()} == {"skipped"}
    assert all(r["reason"] == "not used by any effect" for r in m["assets"].values())
    assert sorted(p.name for p in (inputs / "out").iterdir()) == [".texbake.lock", "manifest.json"]


def test_envmap_only_bakes_only_the_cube_without_mips_at_roughness_zero(inputs):
    scene = write_scene(inputs, FULL % "  - {type: envmap, cube: sky, roughness: 0.0}")
    assert bake(scene).returncode == 0
    m = manifest(inputs)
    assert m["assets"]["sky"]["status"] == "baked"
    assert [n for n, r in m["assets"].items() if r["status"] == "skipped"] == ["marble", "rock", "unused"]
    assert "mips skipped" in m["assets"]["sky"]["reason"]
    from texbake.formats.ktx2 import read_ktx2

    assert len(read_ktx2(inputs / "out" / "sky.ktx2").levels) == 1
    scene = write_scene(inputs, FULL % "  - {type: envmap, cube: sky, roughness: 0.5}")
    assert bake(scene).returncode == 0
    # rough reflections read a GGX chain: an 8-face cube, below --min-face 16, gets two levels
    assert "GGX chain added" in manifest(inputs)["assets"]["sky"]["reason"]
    assert len(read_ktx2(inputs / "out" / "sky.ktx2").levels) == 2


def test_displacement_only_when_an_effect_uses_it(inputs):
    scene = write_scene(inputs, FULL % "  - {type: bump, normal: rock}")
    planned = {p.entry.name: p for p in plan_scene(load_scene(scene))}
    assert planned["rock"].displacement is False and "displacement skipped" in planned["rock"].reason
    scene = write_scene(inputs, FULL % "  - {type: displacement, map: rock}")
    planned = {p.entry.name: p for p in plan_scene(load_scene(scene))}
    assert planned["rock"].displacement is True
    assert [p.name for p in planned["rock"].outputs] == ["rock.ktx2", "rock.ktx2.json", "rock_disp.exr"]


ALL_EFFECTS = """  - {type: envmap, cube: sky, roughness: 0.2}
  - {type: solid, volume: marble}
  - {type: bump, normal: rock}
  - {type: displacement, map: rock}
  - {type: lattice}"""


def test_second_run_bakes_nothing_and_changed_input_rebakes_only_its_asset(inputs):
    scene = write_scene(inputs, FULL % ALL_EFFECTS)
    assert bake(scene).returncode == 0
    first = manifest(inputs)
    assert {n: r["status"] for n, r in first["assets"].items()} == {
        "sky": "baked", "marble": "baked", "rock": "baked", "unused": "skipped"}
    stamps = {p.name: p.stat().st_mtime_ns for p in (inputs / "out").iterdir() if p.name != "manifest.json"}
    assert bake(scene).returncode == 0
    second = manifest(inputs)
    assert {n: r["status"] for n, r in second["assets"].items() if r["status"] != "skipped"} == {
        "sky": "up-to-date", "marble": "up-to-date", "rock": "up-to-date"}
    assert stamps == {p.name: p.stat().st_mtime_ns for p in (inputs / "out").iterdir() if p.name != "manifest.json"}
    height = (np.arange(32 * 32).reshape(32, 32) * 50 % 65535).astype(np.uint16)
    write_image(inputs / "rock.png", height[..., None])
    assert bake(scene).returncode == 0
    third = manifest(inputs)
    assert third["assets"]["rock"]["status"] == "baked"
    assert third["assets"]["sky"]["status"] == "up-to-date" and third["assets"]["marble"]["status"] == "up-to-date"
    assert third["assets"]["rock"]["action_key"] != first["assets"]["rock"]["action_key"]
    assert bake(scene, "--force").returncode == 0
    assert {r["status"] for n, r in manifest(inputs)["assets"].items() if n != "unused"} == {"baked"}
    # a damaged output is noticed (its hash no longer matches) and re-baked
    (inputs / "out" / "marble.ktx2").write_bytes(b"damaged")
    assert bake(scene).returncode == 0
    assert manifest(inputs)["assets"]["marble"]["status"] == "baked"


def test_parallel_jobs_equal_serial_bytes(inputs, tmp_path):
    scene = write_scene(inputs, FULL % ALL_EFFECTS)
    assert bake(scene, "-j", "1").returncode == 0
    serial = {p.name: p.read_bytes() for p in (inputs / "out").iterdir()}
    other = inputs / "other.yaml"
    other.write_text((FULL % ALL_EFFECTS).replace("output: out", "output: out2"))
    result = bake(other, "-j", "2")
    assert result.returncode == 0, result.stderr
    parallel = {p.name: p.read_bytes() for p in (inputs / "out2").iterdir()}
    for name in ("sky.ktx2", "marble.ktx2", "rock.ktx2", "rock_disp.exr"):
        assert serial[name] == parallel[name], name


def test_dry_run_writes_nothing(inputs):
    scene = write_scene(inputs, FULL % ALL_EFFECTS)
    result = bake(scene, "--dry-run")
    assert result.returncode == 0
    assert not (inputs / "out").exists()
    assert "would bake  sky (cube) -> sky.ktx2: used by envmap" in result.stdout
    assert "skipped     unused (noise3d): not used by any effect" in result.stdout


def test_one_failing_asset_does_not_stop_the_others(inputs):
    (inputs / "sky.exr").write_bytes(b"this is not an EXR")
    scene = write_scene(inputs, FULL % ALL_EFFECTS)
    result = bake(scene)
    assert result.returncode == 1
    m = manifest(inputs)
    assert m["assets"]["sky"]["status"] == "failed" and "sky.exr" in m["assets"]["sky"]["error"]
    assert m["assets"]["marble"]["status"] == "baked" and m["assets"]["rock"]["status"] == "baked"
    assert not (inputs / "out" / "sky.ktx2").exists()
    assert not [p for p in (inputs / "out").iterdir() if ".texbake-tmp-" in p.name]
    assert "asset sky:" in result.stderr


def test_a_missing_input_is_exit_4_in_a_scene_as_on_the_command_line(inputs):
    from texbake.errors import InputError

    scene = write_scene(inputs, "output: out\nassets:\n  a: {type: cube, input: nope.exr}\neffects: []\n")
    with pytest.raises(InputError, match=r"scene\.yaml:3: assets\.a\.input: file .*nope\.exr does not exist"):
        load_scene(scene)
    result = bake(scene)
    assert result.returncode == 4 and result.stderr.count("\n") == 1
    cli = subprocess.run([sys.executable, "-m", "texbake.cli", "cube", str(inputs / "nope.exr"), "-o",
                          str(inputs / "c.ktx2")], capture_output=True, text=True)
    assert cli.returncode == 4


def test_scene_errors_name_the_yaml_key_as_well_as_the_flag(inputs):
    import OpenEXR

    pano = np.ones((16, 32, 3), np.float32)
    pano[3, 4] = np.nan
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": pano}).write(str(inputs / "nan.exr"))
    scene = write_scene(inputs, "output: out\nassets:\n  a: {type: cube, input: nan.exr, size: 4}\n"
                                "effects:\n  - {type: envmap, cube: a}\n")
    result = bake(scene)
    assert result.returncode == 1
    assert "set nonfinite to zero (--nonfinite zero)" in result.stderr + result.stdout


@pytest.mark.parametrize(
    "text,message",
    [
        ("output: out\nassets:\n  a: {type: cube, input: sky.exr\neffects: []\n", r"scene\.yaml:\d+: YAML syntax error"),
        ("output: out\nassets:\n  a: {type: cube, input: sky.exr, sise: 8}\neffects: []\n",
         r"scene\.yaml:3: assets\.a\.sise: unknown key for a cube asset"),
        ("output: out\nassets:\n  a: {type: cube, input: sky.exr, size: big}\neffects: []\n",
         r"scene\.yaml:3: assets\.a\.size: expected a positive integer face size or auto, got 'big'"),
        ("output: out\nassets:\n  a: {type: cube, input: sky.exr, mips: 3}\neffects: []\n",
         r"scene\.yaml:3: assets\.a\.mips: expected true or false"),
        ("output: out\nassets:\n  a: {type: cube, input: sky.exr,\n      filter: sharp}\neffects: []\n",
         r"scene\.yaml:4: assets\.a\.filter: expected one of nearest, bilinear, area"),
        ("output: out\nassets:\n  a: {type: cube}\neffects: []\n", r"scene\.yaml:3: assets\.a\.input: missing required key"),
        ("assets: {}\neffects: []\n", r"scene\.yaml:1: output: missing required key"),
        ("output: out\nassets:\n  a: {type: noise3d}\n  a: {type: noise3d}\neffects: []\n",
         r"scene\.yaml:4: a: duplicate key"),
        ("output: out\nassets:\n  a: {type: noise3d}\neffects:\n  - {type: envmap, cube: b}\n",
         r"scene\.yaml:5: effects\[0\]\.cube: no asset named 'b'"),
        ("output: out\nassets:\n  a: {type: noise3d}\neffects:\n  - {type: envmap, cube: a}\n",
         r"scene\.yaml:5: effects\[0\]\.cube: asset 'a' is a noise3d, expected a cube"),
        ("output: out\nassets: {}\neffects:\n  - {type: lattice, bar: [0.5, 2]}\n",
         r"scene\.yaml:4: effects\[0\]\.bar: expected a number from 0\.01 to 1\.0, got 2"),
        ("output: out\nassets: {}\neffects:\n  - {type: glow}\n", r"scene\.yaml:4: effects\[0\]\.type: expected one of"),
        ("output: out\nassets:\n  a: {type: noise3d, period: 0}\neffects: []\n",
         r"scene\.yaml:3: assets\.a\.period: lattice periods must be positive"),
    ],
)
def test_validation_errors_name_file_line_and_field(inputs, text, message):
    scene = write_scene(inputs, text)
    with pytest.raises(ConfigError, match=message):
        load_scene(scene)
    result = bake(scene)
    assert result.returncode == 3
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


def test_bundled_demo_and_per_effect_scenes_validate():
    demo = load_scene(REPO / "configs" / "demo.yaml")
    assert {e.type for e in demo.effects} == {"envmap", "ibl", "lattice", "solid", "bump", "displacement"}
    for name in ("envmap", "lattice", "solid", "bump", "displacement"):
        scene = load_scene(REPO / "configs" / f"{name}.yaml")
        assert [e.type for e in scene.effects] == [name]
    ibl = load_scene(REPO / "configs" / "ibl.yaml")
    assert [(e.type, e.params["diffuse"]) for e in ibl.effects] == [("ibl", "sh"), ("ibl", "cube")]


def test_progress_redraws_only_on_a_tty_and_quiet_is_silent(inputs):
    import pty

    scene = write_scene(inputs, FULL % ALL_EFFECTS)
    plain = bake(scene, "--force")
    assert plain.returncode == 0 and "\r" not in plain.stderr and "[4/4]" in plain.stderr
    assert bake(scene, "--force", "-q").stderr == ""
    leader, follower = pty.openpty()
    process = subprocess.Popen([sys.executable, "-m", "texbake.cli", "bake", str(scene), "--force"],
                               stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=follower)
    os.close(follower)
    chunks = []
    while True:
        try:
            data = os.read(leader, 4096)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    assert process.wait() == 0
    os.close(leader)
    assert b"\r\x1b[K[" in b"".join(chunks)


def test_file_override_and_yaml_zstd(inputs):
    scene = write_scene(inputs, """output: out
allow_outside_output: true
assets:
  vol: {type: noise3d, size: 8, file: custom/volume.ktx2, zstd: 5}
effects:
  - {type: solid, volume: vol}
""")
    assert bake(scene).returncode == 0
    target = inputs / "custom" / "volume.ktx2"
    assert target.is_file() and not (inputs / "out" / "vol.ktx2").exists()
    import struct

    assert struct.unpack_from("<I", target.read_bytes(), 44)[0] == 2
    assert manifest(inputs)["assets"]["vol"]["files"] == [os.path.join("..", "custom", "volume.ktx2")]


IBL = """output: out
assets:
  sky: {type: cube, input: sky.exr, size: 16%s}
  lut: {type: brdf_lut, size: 8, samples: 64}
effects:
%s
"""


def test_ibl_effect_adds_the_stages_it_reads_and_only_those(inputs):
    scene = write_scene(inputs, IBL % ("", "  - {type: ibl, cube: sky, lut: lut}"))
    planned = {p.entry.name: p for p in plan_scene(load_scene(scene))}
    sky = planned["sky"]
    assert sky.spec.specular == "ggx" and "GGX chain added: an ibl effect reads it" in sky.reason
    assert [p.name for p in sky.outputs] == ["sky.ktx2", "sky_sh.json"]
    assert sky.spec.irradiance == ""
    assert [p.name for p in planned["lut"].outputs] == ["lut.ktx2"]
    scene = write_scene(inputs, IBL % (", irradiance: out/irr.ktx2, sh: true", "  - {type: ibl, cube: sky, lut: lut, diffuse: cube}"))
    sky = {p.entry.name: p for p in plan_scene(load_scene(scene))}["sky"]
    assert [p.name for p in sky.outputs] == ["sky.ktx2", "irr.ktx2"]
    assert "sh skipped: no ibl effect reads it" in sky.reason
    result = bake(scene)
    assert result.returncode == 0, result.stderr
    m = manifest(inputs)
    assert m["assets"]["sky"]["specular"]["shader"] == "textureLod(env, R, roughness * (levels - 1))"
    assert "irradiance" in m["assets"]["sky"] and "definition" in m["assets"]["lut"]
    assert m["effects"] == [{"type": "ibl", "assets": ["sky", "lut"], "cube": "sky", "lut": "lut", "diffuse": "cube"}]
    again = bake(scene)
    assert "up-to-date" in again.stderr + again.stdout
    assert manifest(inputs)["assets"]["sky"]["specular"] == m["assets"]["sky"]["specular"]


def test_envmap_at_roughness_zero_bakes_no_ggx_chain_even_if_asked(inputs):
    scene = write_scene(inputs, IBL % (", specular: ggx", "  - {type: envmap, cube: sky, roughness: 0.0}"))
    sky = {p.entry.name: p for p in plan_scene(load_scene(scene))}["sky"]
    assert sky.spec.specular == "none" and "GGX chain skipped: no effect reads roughness > 0" in sky.reason
    dry = bake(scene, "--dry-run")
    assert "GGX chain skipped" in dry.stdout + dry.stderr


@pytest.mark.parametrize("effect, message", [
    ("{type: ibl, cube: sky}", "effects[0].lut: missing required key (the brdf_lut asset to use)"),
    ("{type: ibl, cube: sky, lut: sky}", "effects[0].lut: asset 'sky' is a cube, expected a brdf_lut"),
    ("{type: ibl, cube: lut, lut: lut}", "effects[0].cube: asset 'lut' is a brdf_lut, expected a cube"),
    ("{type: ibl, cube: sky, lut: lut, diffuse: ambient}", "effects[0].diffuse: expected one of sh, cube"),
])
def test_ibl_effect_errors_name_file_line_and_field(inputs, effect, message):
    scene = write_scene(inputs, IBL % ("", "  - " + effect))
    with pytest.raises(ConfigError) as error:
        load_scene(scene)
    assert message in error.value.message and "scene.yaml:6:" in error.value.message


def test_ibl_output_names_stay_inside_the_output_folder(inputs):
    scene = write_scene(inputs, IBL % (", sh: ../escape.json", "  - {type: ibl, cube: sky, lut: lut}"))
    with pytest.raises(ConfigError, match="assets.sky.sh: .* is outside the output folder"):
        load_scene(scene)
    scene = write_scene(inputs, IBL % (", sh: out/sky.ktx2", "  - {type: ibl, cube: sky, lut: lut}"))
    with pytest.raises(ConfigError, match="expected a .json file name"):
        load_scene(scene)


def test_verbose_says_why_each_asset_bakes_and_which_folders_it_creates(inputs):
    text = "output: out/deep\nassets:\n  sky: {type: cube, input: sky.exr, size: %d}\neffects:\n  - {type: envmap, cube: sky}\n"
    scene = write_scene(inputs, text % 8)
    first = bake(scene, "-v")
    assert first.returncode == 0, first.stderr
    assert f"creating output folder {inputs / 'out' / 'deep'}" in first.stderr
    assert "sky bakes: not baked before" in first.stderr
    scene = write_scene(inputs, text % 16)
    assert "sky bakes: setting size: 8 -> 16" in bake(scene, "-v").stderr
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": np.full((16, 32, 3), 0.3, np.float32)}).write(str(inputs / "sky.exr"))
    assert "sky bakes: input sky.exr changed" in bake(scene, "-v").stderr
    (inputs / "out" / "deep" / "sky.ktx2").unlink()
    assert "sky bakes: output sky.ktx2 is missing" in bake(scene, "-v").stderr
    quiet = bake(scene)
    assert "bakes:" not in quiet.stderr
