"""The preview renders block-compressed assets (decoded on the CPU) and its checks pass."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def run(*args):
    return subprocess.run([sys.executable, "-m", "texbake.cli", *map(str, args)], capture_output=True, text=True)


@pytest.mark.gl
def test_preview_renders_and_checks_a_scene_of_block_compressed_assets(tmp_path, gl_context):
    scene = tmp_path / "scene.yaml"
    scene.write_text(
        f"output: {tmp_path / 'out'}\n"
        "assets:\n"
        f"  sky: {{type: cube, input: {REPO / 'data' / 'demo_sky.exr'}, size: 64, mips: true, format: bc6h}}\n"
        "  marble: {type: noise3d, noise: perlin, material: marble, size: 32, period: 4, format: bc7-srgb}\n"
        f"  rock: {{type: normalmap, input: {REPO / 'data' / 'rock_height.png'}, strength: 6.0, displacement: true,\n"
        "          format: bc5, disp_format: bc4, midlevel: 0.5, scale: 0.15}\n"
        "  lut: {type: brdf_lut, size: 32, samples: 256}\n"
        "effects:\n"
        "  - {type: envmap, cube: sky, roughness: 0.3}\n"
        "  - {type: ibl, cube: sky, lut: lut, diffuse: sh}\n"
        "  - {type: solid, volume: marble}\n"
        "  - {type: bump, normal: rock}\n"
        "  - {type: displacement, map: rock}\n"
        "preview: {size: [128, 128]}\n")
    baked = run("bake", scene)
    assert baked.returncode == 0, baked.stderr
    assert (tmp_path / "out" / "rock_disp.ktx2").exists() and (tmp_path / "out" / "rock_disp.ktx2.json").exists()
    shown = run("preview", scene)
    assert shown.returncode == 0, shown.stdout + shown.stderr
    report = json.loads((tmp_path / "out" / "preview" / "report.json").read_text())
    assert report["passed"] and not report["unchecked"]
    decoded = {effect["effect"]: effect.get("decoded_on_cpu", {}) for effect in report["effects"]}
    assert set(decoded) == {"envmap", "ibl", "solid", "bump", "displacement"}
    assert all(decoded.values())
    assert any("bc4" in note for note in decoded["displacement"].values())
