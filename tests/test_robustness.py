"""Robustness: a bad-input matrix over every command, kills mid-write, fuzzed readers, determinism."""

import os
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from click.testing import CliRunner

from texbake.cli import main
from texbake.errors import EXIT_CONFIG, EXIT_IO, TexbakeError
from texbake.formats import exr, ktx2
from texbake.formats.image import write_image
from texbake.texture import Texture

SENTINEL = b"previous output, must survive"


def write_exr(path, pixels):
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": np.ascontiguousarray(pixels, dtype=np.float32)}).write(str(path))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    rng = np.random.default_rng(0)
    good_pano = rng.random((16, 32, 3)).astype(np.float32) + 0.1
    write_exr(root / "pano.exr", good_pano)
    write_exr(root / "wide.exr", rng.random((10, 30, 3)))
    write_exr(root / "tiny.exr", np.ones((1, 1, 3)))
    nan = good_pano.copy()
    nan[3, 7, 0] = np.nan
    write_exr(root / "nan.exr", nan)
    huge = good_pano.copy()
    huge[5, 5, :] = 1e30
    write_exr(root / "huge.exr", huge)
    negative = good_pano.copy()
    negative[2:8, :, 1] = -4.0
    write_exr(root / "negative.exr", negative)
    height = (rng.random((16, 16)) * 65535).astype(np.uint16)
    write_image(root / "height.png", height[..., None])
    write_image(root / "rgba_height.png", (rng.random((8, 8, 4)) * 255).astype(np.uint8))
    nan_height = np.full((8, 8, 3), 0.5, np.float32)
    nan_height[1, 2] = np.inf
    write_exr(root / "inf_height.exr", nan_height)
    payload, _ = ktx2.encode_ktx2(Texture("2d", [rng.random((8, 8, 4), dtype=np.float32)]), "rgba16f")
    (root / "good.ktx2").write_bytes(payload)
    for name, source in (("pano", "pano.exr"), ("height", "height.png"), ("tex", "good.ktx2")):
        data = (root / source).read_bytes()
        ext = source.rsplit(".", 1)[1]
        for cut in (0, 8, len(data) // 3, len(data) - 5):
            (root / f"cut{cut}_{name}.{ext}").write_bytes(data[:cut])
        # Damage the structure (headers, chunk tables, DFD): raw pixel bytes can hold any
        # finite value, so flipping them is undetectable by design.
        flipped = bytearray(data)
        for offset in range(8, min(len(data), 120), 7):
            flipped[offset] ^= 0xFF
        (root / f"flipped_{name}.{ext}").write_bytes(bytes(flipped))
    (root / "folder.exr").mkdir()
    (root / "not_a_dir").write_bytes(b"x")
    return root


CASES = [
    # (id, argv builder, exit code, message regex)
    ("missing", lambda r, o: ["cube", str(r / "nope.exr"), "-o", o], EXIT_IO, r"nope\.exr: input file does not exist"),
    ("directory", lambda r, o: ["cube", str(r / "folder.exr"), "-o", o], EXIT_IO, r"folder\.exr: is a directory"),
    ("not 2:1", lambda r, o: ["cube", str(r / "wide.exr"), "-o", o], EXIT_IO, r"wide\.exr: panorama is 30x10, expected a 2:1"),
    ("1x1", lambda r, o: ["cube", str(r / "tiny.exr"), "-o", o], EXIT_IO, r"tiny\.exr: panorama is 1x1"),
    ("nan", lambda r, o: ["cube", str(r / "nan.exr"), "-o", o], EXIT_IO, r"nan\.exr: 1 NaN/Inf value\(s\), first at pixel \(x=7, y=3\)"),
    ("half overflow", lambda r, o: ["cube", str(r / "huge.exr"), "-o", o, "--overflow", "error", "--size", "4"],
     EXIT_CONFIG, r"exceed the half-float range"),
    ("size 0", lambda r, o: ["cube", str(r / "pano.exr"), "-o", o, "--size", "0"], EXIT_CONFIG, r"size: expected a positive integer"),
    ("size negative", lambda r, o: ["cube", str(r / "pano.exr"), "-o", o, "--size", "-8"], EXIT_CONFIG, r"size: expected a positive integer"),
    ("size non-integer", lambda r, o: ["cube", str(r / "pano.exr"), "-o", o, "--size", "2.5"], EXIT_CONFIG, r"size: expected a positive integer"),
    ("size over budget", lambda r, o: ["cube", str(r / "pano.exr"), "-o", o, "--size", "16000"], EXIT_CONFIG,
     r"size: a 16000x16000 cube .* needs about \d+\.\d+ GiB, above the memory budget of 8\.00 GiB; raise max_memory \(--max-memory\)"),
    ("output is input", lambda r, o: ["cube", str(r / "pano.exr"), "-o", str(r / "pano.exr")], EXIT_CONFIG,
     r"pano\.exr: output path is the input file"),
    ("output dir not writable", lambda r, o: ["cube", str(r / "pano.exr"), "-o", str(r / "not_a_dir" / "c.ktx2")],
     EXIT_IO, r"not_a_dir: is a file, expected an output directory"),
    ("bad extension", lambda r, o: ["cube", str(r / "pano.exr"), "-o", o + ".bmp"], EXIT_CONFIG, r"output extension must be one of"),
    ("noise size 0", lambda r, o: ["noise3d", "-o", o, "--size", "0"], EXIT_CONFIG, r"size: voxel counts must be at least 1"),
    ("noise period", lambda r, o: ["noise3d", "-o", o, "--period", "2.5"], EXIT_CONFIG, r"period: expected an integer"),
    ("noise over budget", lambda r, o: ["noise3d", "-o", o, "--size", "4096", "--format", "r8"], EXIT_CONFIG,
     r"needs about .* GiB, above the memory budget"),
    ("normal missing", lambda r, o: ["normalmap", str(r / "nope.png"), "-o", o + ".png"], EXIT_IO, r"nope\.png: input file does not exist"),
    ("normal inf", lambda r, o: ["normalmap", str(r / "inf_height.exr"), "-o", o + ".png"], EXIT_IO,
     r"inf_height\.exr: height map holds 1 NaN/Inf value\(s\), first at pixel \(x=2, y=1\)"),
    ("inspect missing", lambda r, o: ["inspect", str(r / "nope.ktx2")], EXIT_IO, r"nope\.ktx2: input file does not exist"),
    ("bake missing scene", lambda r, o: ["bake", str(r / "nope.yaml")], EXIT_CONFIG, r"nope\.yaml: scene file does not exist"),
    ("preview nothing", lambda r, o: ["preview", "-o", o], EXIT_CONFIG, r"preview: give a scene file or at least one"),
]
for name in ("pano", "height", "tex"):
    for stem in ("cut0", "cut8", "flipped"):
        ext = {"pano": "exr", "height": "png", "tex": "ktx2"}[name]
        command = {"pano": "cube", "height": "normalmap", "tex": "inspect"}[name]
        regex = rf"{stem}_{name}\.{ext}: "
        if command == "inspect":  # a file failing validation is an input error, whatever its container
            CASES.append((f"{stem} {name}", lambda r, o, s=stem, n=name, e=ext: ["inspect", str(r / f"{s}_{n}.{e}")],
                          EXIT_IO, regex))
        else:
            out = ".ktx2" if command == "cube" else ".png"
            CASES.append((f"{stem} {name}", lambda r, o, s=stem, n=name, e=ext, c=command, x=out:
                          [c, str(r / f"{s}_{n}.{e}"), "-o", o + x], EXIT_IO, regex))


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_matrix(case, files, tmp_path):
    _, argv_of, code, message = case
    output = tmp_path / "out.ktx2"
    output.write_bytes(SENTINEL)
    for suffix in (".png", ".bmp"):
        (tmp_path / f"out.ktx2{suffix}").write_bytes(SENTINEL)
    argv = argv_of(files, str(output))
    result = CliRunner().invoke(main, argv)
    assert result.exit_code == code, (result.exit_code, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("texbake: error: "), result.stderr
    import re

    assert re.search(message, lines[0]), lines[0]
    assert "Traceback" not in result.stderr and result.stdout == ""
    for path in tmp_path.iterdir():
        if path.name.startswith("out.ktx2"):
            assert path.read_bytes() == SENTINEL
    assert not [p for p in tmp_path.iterdir() if "~texbake-tmp-" in p.name]


def test_unreadable_file_message(files, monkeypatch, tmp_path):
    """Root ignores file permissions, so the check itself is exercised."""
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, m: False if str(p).endswith("pano.exr") and m == os.R_OK else real_access(p, m))
    result = CliRunner().invoke(main, ["cube", str(files / "pano.exr"), "-o", str(tmp_path / "c.ktx2")])
    assert result.exit_code == EXIT_IO and "pano.exr: input file is not readable (permission denied)" in result.stderr


def test_policies_for_nan_negative_and_huge_values(files, tmp_path):
    runner = CliRunner()
    zeroed = runner.invoke(main, ["cube", str(files / "nan.exr"), "-o", str(tmp_path / "a.ktx2"), "--nonfinite", "zero",
                                  "--size", "4", "--json"])
    assert zeroed.exit_code == 0 and '"nonfinite": 1' in zeroed.stdout
    clamped = runner.invoke(main, ["cube", str(files / "huge.exr"), "-o", str(tmp_path / "b.ktx2"), "--size", "4", "--json"])
    assert clamped.exit_code == 0
    back = ktx2.read_ktx2(tmp_path / "b.ktx2")
    assert all(np.isfinite(level).all() and level.max() <= 65504 for level in back.levels)
    assert '"clamped": 0' not in clamped.stdout
    unsigned = runner.invoke(main, ["cube", str(files / "negative.exr"), "-o", str(tmp_path / "c.ktx2"), "--size", "4",
                                    "--format", "rgb9e5", "--filter", "nearest", "--json"])
    assert unsigned.exit_code == 0 and '"negative_clamped": 0' not in unsigned.stdout
    assert ktx2.read_ktx2(tmp_path / "c.ktx2").levels[0].min() >= 0
    four = runner.invoke(main, ["normalmap", str(files / "rgba_height.png"), "-o", str(tmp_path / "n.png")])
    assert four.exit_code == 0  # documented: Rec. 709 luma of RGB, alpha ignored


def test_killed_write_leaves_previous_output_and_next_run_cleans_up(tmp_path):
    out = tmp_path / "big.ktx2"
    out.write_bytes(SENTINEL)
    command = [sys.executable, "-m", "texbake.cli", "noise3d", "-o", str(out), "--size", "256", "--format", "rgba16f",
               "--octaves", "1", "--fractal", "none"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None:
        if any("~texbake-tmp-" in p.name for p in tmp_path.iterdir()):
            break
        time.sleep(0.0005)
    killed = process.poll() is None
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert killed, "the writer finished before it could be killed"
    assert out.read_bytes() == SENTINEL
    leftovers = [p for p in tmp_path.iterdir() if "~texbake-tmp-" in p.name]
    assert all(p.name.startswith(".") for p in leftovers)  # hidden, never mistaken for output
    small = subprocess.run(command[:-6] + ["--size", "8"], capture_output=True)
    assert small.returncode == 0
    assert not [p for p in tmp_path.iterdir() if "~texbake-tmp-" in p.name]
    assert ktx2.read_ktx2(out).extent == (8, 8, 8)


def _mutations(base: bytes, count: int, seed: int):
    rng = np.random.default_rng(seed)
    header_fields = [12, 16, 20, 24, 28, 32, 36, 40, 44, 48, 52, 56, 60, 80, 88, 96]
    for index in range(count):
        data = bytearray(base)
        kind = index % 4
        if kind == 0:
            for _ in range(rng.integers(1, 10)):
                data[rng.integers(0, len(data))] = rng.integers(0, 256)
        elif kind == 1:
            data = data[: rng.integers(0, len(data))]
        elif kind == 2:
            offset = int(rng.choice(header_fields))
            if offset + 4 <= len(data):
                struct.pack_into("<I", data, offset, int(rng.choice([0, 1, 6, 2**31 - 1, 2**32 - 1, rng.integers(0, 2**32)])))
        else:
            start = rng.integers(0, len(data))
            data[start:start + 8] = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
        yield bytes(data)


def test_fuzz_ktx2_reader_only_raises_texbake_errors(rng):
    textures = [
        (Texture("2d", [rng.random((8, 8, 4), dtype=np.float32), rng.random((4, 4, 4), dtype=np.float32)]), "rgba16f", 0),
        (Texture("cube", [rng.random((6, 4, 4, 3), dtype=np.float32)]), "rgb9e5", 0),
        (Texture("volume", [rng.random((4, 4, 4, 1), dtype=np.float32)]), "r8", 0),
        (Texture("2d", [rng.random((8, 8, 4), dtype=np.float32)]), "rgba16f", 3),
    ]
    accepted = 0
    for seed, (texture, fmt, zstd_level) in enumerate(textures):
        base, _ = ktx2.encode_ktx2(texture, fmt, zstd_level=zstd_level)
        for data in _mutations(base, 1000, seed):
            try:
                ktx2.decode_ktx2(data, "fuzz.ktx2")
                accepted += 1
            except TexbakeError:
                pass
    assert accepted < 4000  # most damage is detected; anything accepted decoded cleanly


def test_fuzz_exr_reader_only_raises_texbake_errors(tmp_path, rng):
    path = tmp_path / "base.exr"
    exr.write_exr(Texture("volume", [rng.random((2, 8, 8, 3), dtype=np.float32)], semantic="data"), path)
    base = path.read_bytes()
    target = tmp_path / "fuzz.exr"
    for data in _mutations(base, 400, 11):
        target.write_bytes(data)
        try:
            texture = exr.read_exr(target)
            assert all(np.isfinite(level).all() for level in texture.levels)
        except TexbakeError:
            pass


COMMANDS = {
    "cube-ktx2": lambda src, out: ["cube", str(src["pano"]), "-o", str(out / "c.ktx2"), "--size", "8"],
    "cube-exr": lambda src, out: ["cube", str(src["pano"]), "-o", str(out / "c.exr"), "--size", "8"],
    "noise3d": lambda src, out: ["noise3d", "-o", str(out / "n.ktx2"), "--size", "16", "--material", "marble", "--mips"],
    "noise3d-exr": lambda src, out: ["noise3d", "-o", str(out / "n.exr"), "--size", "8", "--format", "r16f"],
    "normalmap": lambda src, out: ["normalmap", str(src["height"]), "-o", str(out / "n.png"), "--displacement",
                                   str(out / "d.exr")],
    "normalmap-ktx2": lambda src, out: ["normalmap", str(src["height"]), "-o", str(out / "n.ktx2"), "--mips",
                                        "--format", "rgba16f"],
}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_outputs_identical_across_runs_and_thread_counts(name, files, tmp_path):
    sources = {"pano": files / "pano.exr", "height": files / "height.png"}
    outputs = []
    for run, threads in enumerate(("1", "2", "2")):
        folder = tmp_path / f"run{run}"
        folder.mkdir()
        result = subprocess.run([sys.executable, "-m", "texbake.cli", *COMMANDS[name](sources, folder)],
                                capture_output=True, env=dict(os.environ, NUMBA_NUM_THREADS=threads))
        assert result.returncode == 0, result.stderr
        outputs.append({p.name: p.read_bytes() for p in sorted(folder.iterdir())})
    assert outputs[0] == outputs[1] == outputs[2]
