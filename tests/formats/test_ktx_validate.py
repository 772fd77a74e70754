"""Every KTX2 texbake writes passes Khronos' reference validator, where it is installed.

``ktx validate`` (KTX-Software) is not on the package registries; build it from its
public source and put it on PATH to run these (they are skipped otherwise).
"""

import shutil
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(shutil.which("ktx") is None, reason="ktx (KTX-Software) is not on PATH")

CASES = {
    "cube-ggx-chain": ["cube", "{demo}", "-o", "{out}", "--size", "64", "--specular", "ggx", "--min-face", "4"],
    "cube-mips-zstd": ["cube", "{demo}", "-o", "{out}", "--size", "32", "--zstd", "5"],
    "cube-rgb9e5": ["cube", "{demo}", "-o", "{out}", "--size", "32", "--format", "rgb9e5"],
    "brdf-lut-rg16f": ["brdf-lut", "-o", "{out}", "--size", "16", "--samples", "64"],
    "volume-mips": ["noise3d", "-o", "{out}", "--size", "16", "--mips"],
    "volume-marble": ["noise3d", "-o", "{out}", "--size", "16", "--material", "marble"],
    "normal-rg8-mips": ["normalmap", "{rock}", "-o", "{out}", "--format", "rg8", "--mips"],
    "cube-bc6h-mips": ["cube", "{demo}", "-o", "{out}", "--size", "20", "--format", "bc6h", "--quality", "fast"],
    "cube-astc-6x6-hdr": ["cube", "{demo}", "-o", "{out}", "--size", "20", "--format", "astc-6x6", "--quality", "fast"],
    "normal-bc5-mips": ["normalmap", "{rock}", "-o", "{out}", "--format", "bc5", "--mips"],
    "normal-astc-4x4": ["normalmap", "{rock}", "-o", "{out}", "--format", "astc-4x4", "--quality", "fast"],
    "volume-bc4-mips": ["noise3d", "-o", "{out}", "--size", "12", "--format", "bc4", "--mips"],
    "volume-bc7-srgb": ["noise3d", "-o", "{out}", "--size", "12", "--material", "marble", "--format", "bc7-srgb"],
    "volume-bc1-mips-zstd": ["noise3d", "-o", "{out}", "--size", "8", "--format", "bc1", "--mips", "--zstd", "3"],
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_ktx_validate_accepts_the_file(tmp_path, case):
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    out = tmp_path / f"{case}.ktx2"
    args = [a.format(demo=repo / "data" / "demo_sky.exr", rock=repo / "data" / "rock_height.png", out=out)
            for a in CASES[case]]
    baked = subprocess.run([sys.executable, "-m", "texbake.cli", *args], capture_output=True, text=True)
    assert baked.returncode == 0, baked.stderr
    checked = subprocess.run(["ktx", "validate", str(out)], capture_output=True, text=True)
    assert checked.returncode == 0, checked.stdout + checked.stderr
