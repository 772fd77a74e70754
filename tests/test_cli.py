"""CLI contract: help, version, exit codes, one-line errors, no heavy imports on --help."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import texbake
from helpers import run_on_a_terminal
from texbake.errors import EXIT_CONFIG, EXIT_IO, EXIT_USAGE

COMMANDS = ("cube", "noise3d", "normalmap", "inspect")


def run(*args, env=None):
    return subprocess.run([sys.executable, "-m", "texbake.cli", *args], capture_output=True, text=True,
                          env=dict(os.environ, **(env or {})))


def test_help_lists_commands_and_imports_nothing_heavy():
    code = (
        "import sys\n"
        "from click.testing import CliRunner\n"
        "from texbake.cli import main\n"
        "r = CliRunner().invoke(main, ['--help'])\n"
        "heavy = [m for m in ('numba', 'OpenImageIO', 'OpenEXR', 'moderngl', 'scipy') if m in sys.modules]\n"
        "print(r.output)\n"
        "print('HEAVY', heavy)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "HEAVY []" in result.stdout, result.stdout
    for command in COMMANDS:
        assert command in result.stdout


def test_version():
    result = run("--version")
    assert result.returncode == 0 and texbake.__version__ in result.stdout


def test_usage_error_is_exit_2():
    assert run("cube").returncode == EXIT_USAGE


def test_missing_input_is_one_line_exit_4(tmp_path):
    out = tmp_path / "o.ktx2"
    result = run("cube", str(tmp_path / "nope.exr"), "-o", str(out))
    assert result.returncode == EXIT_IO
    assert result.stderr.strip().count("\n") == 0
    assert "nope.exr: input file does not exist" in result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()


def test_enumerations_are_click_choices_and_bad_values_are_usage_errors(tmp_path):
    # a value outside an enumeration is a usage error (exit 2) naming the choices; the
    # same value in a scene is a configuration error naming file:line and the field
    result = run("cube", "x.exr", "-o", str(tmp_path / "o.ktx2"), "--filter", "lanczos")
    assert result.returncode == 2
    assert "'lanczos' is not one of 'nearest', 'bilinear', 'area'" in result.stderr
    kernel = run("normalmap", "h.png", "-o", str(tmp_path / "n.png"), "--kernel", "laplace")
    assert kernel.returncode == 2 and "'laplace' is not one of 'central', 'sobel', 'scharr', 'prewitt'" in kernel.stderr
    assert not (tmp_path / "n.png").exists()
    number = run("cube", "x.exr", "-o", str(tmp_path / "o.ktx2"), "--size", "big")
    assert number.returncode == EXIT_CONFIG
    assert "size: expected a positive integer face size or auto, got 'big'" in number.stderr


def test_options_come_from_the_spec_fields_with_defaults_and_metavars():
    import dataclasses

    from texbake.bakers import spec_class

    for command, asset_type in (("cube", "cube"), ("noise3d", "noise3d"), ("normalmap", "normalmap"),
                                ("brdf-lut", "brdf_lut")):
        text = run(command, "--help").stdout
        for spec_field in dataclasses.fields(spec_class(asset_type)):
            if not spec_field.metadata.get("cli", True):
                continue
            assert "--" + spec_field.name.replace("_", "-") in text, (command, spec_field.name)
    cube_help = " ".join(run("cube", "--help").stdout.split())
    assert "--filter [nearest|bilinear|area] Resampling filter. [default: area]" in cube_help
    assert "--yaw DEG" in cube_help and "--max-memory BYTES" in cube_help and "--zstd LEVEL" in cube_help


def test_json_report_on_stdout_and_inspect(tmp_path):
    import OpenEXR

    pano = np.ones((16, 32, 3), np.float32)
    src = tmp_path / "p.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, {"RGB": pano}).write(str(src))
    out = tmp_path / "c.ktx2"
    result = run("cube", str(src), "-o", str(out), "--size", "8", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["size"] == 8 and report["levels"] == 4 and report["filter"] == "area"
    assert set(report["timings"]) >= {"read", "bake", "write", "total"}
    inspected = run("inspect", str(out), "--json")
    summary = json.loads(inspected.stdout)
    assert summary["kind"] == "cube" and summary["levels"] == 4 and summary["format"] == "rgba16f"
    assert summary["min"] == pytest.approx(1.0) and summary["max"] == pytest.approx(1.0)
    bad = tmp_path / "bad.ktx2"
    bad.write_bytes(out.read_bytes()[:100])
    result = run("inspect", str(bad))
    assert result.returncode == 4 and "not a valid KTX2 file" in result.stderr


def test_zstd_option_writes_supercompressed_ktx2_with_identical_pixels(tmp_path):
    import struct

    from texbake.formats.ktx2 import read_ktx2

    plain, packed = tmp_path / "a.ktx2", tmp_path / "b.ktx2"
    assert run("noise3d", "-o", str(plain), "--size", "16", "--format", "r16f", "--mips").returncode == 0
    assert run("noise3d", "-o", str(packed), "--size", "16", "--format", "r16f", "--mips", "--zstd", "9").returncode == 0
    assert struct.unpack_from("<I", packed.read_bytes(), 44)[0] == 2
    assert struct.unpack_from("<I", plain.read_bytes(), 44)[0] == 0
    a, b = read_ktx2(plain), read_ktx2(packed)
    assert all(np.array_equal(x, y) for x, y in zip(a.levels, b.levels))
    bad = run("noise3d", "-o", str(tmp_path / "c.ktx2"), "--zstd", "40")
    assert bad.returncode == EXIT_CONFIG and "zstd: expected a Zstandard level from 1 to 22" in bad.stderr


def test_first_run_compile_is_announced_on_a_terminal_only(tmp_path):
    import os

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    argv = ["brdf-lut", "-o", str(tmp_path / "lut.ktx2"), "--size", "4", "--samples", "4"]
    code, first = run_on_a_terminal(argv, env)
    assert code == 0
    assert "texbake: compiling kernels for first use, about 2 s (cached for later runs)" in first
    code, second = run_on_a_terminal(argv, env)
    assert code == 0 and "compiling kernels" not in second
    piped = subprocess.run([sys.executable, "-m", "texbake.cli", *argv], capture_output=True, text=True,
                           env=dict(env, NUMBA_CACHE_DIR=str(tmp_path / "other")))
    assert piped.returncode == 0 and "compiling kernels" not in piped.stderr


#: What a run that compiles for a large input says first, on a terminal.
LARGE_INPUT_NOTICE = "texbake: compiling kernels for large inputs, about 2 s once (cached for later runs)"


def _small_then_large_sky(tmp_path):
    """A small and a 2048 x 1024 half EXR (6.3M values, and as many in its 512 faces), and the
    environment of a kernel cache that has baked the small one (bilinear, no mips) on a
    terminal: the half floats' kernels are still not compiled."""
    import os

    import OpenEXR

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), TEXBAKE_COMPILE_AHEAD="off")
    for name, width in (("small", 64), ("large", 2048)):
        sky = np.random.default_rng(width).random((width // 2, width, 3)).astype(np.float16)
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     {"RGB": sky}).write(str(tmp_path / f"{name}.exr"))
    code, first = run_on_a_terminal(["cube", str(tmp_path / "small.exr"), "-o", str(tmp_path / "s.ktx2"),
                                      "--filter", "bilinear", "--no-mips"], env)
    assert code == 0 and "compiling kernels for first use" in first and "large inputs" not in first
    return env


def test_a_later_run_compiling_for_a_large_input_says_so_on_a_terminal(tmp_path):
    """Small inputs take numpy's way to the half floats while their kernels are not cached, so
    a first run need not compile them; a later, larger input does, and says so once before it;
    the run after says nothing."""
    import shutil

    env = _small_then_large_sky(tmp_path)
    options = ["--filter", "bilinear", "--no-mips"]
    shutil.copytree(tmp_path / "cache", tmp_path / "piped")
    large = ["cube", str(tmp_path / "large.exr"), "-o", str(tmp_path / "l.ktx2"), *options]
    code, second = run_on_a_terminal(large, env)
    assert code == 0 and second.count(LARGE_INPUT_NOTICE) == 1 and "for first use" not in second
    assert second.index(LARGE_INPUT_NOTICE) < second.index("texbake: cube 512x512")
    code, third = run_on_a_terminal(large, env)
    assert code == 0 and "compiling kernels" not in third
    piped = subprocess.run([sys.executable, "-m", "texbake.cli", *large], capture_output=True, text=True,
                           env=dict(env, NUMBA_CACHE_DIR=str(tmp_path / "piped")))
    assert piped.returncode == 0 and "compiling kernels" not in piped.stderr


def test_bake_workers_compiling_for_a_large_input_say_so_once_on_a_terminal(tmp_path):
    """With ``-j 2`` the workers compile, not the process that registered the notice: the first
    worker about to compile a kernel for a large input says so, the other does not repeat it."""
    env = _small_then_large_sky(tmp_path)
    (tmp_path / "scene.yaml").write_text(
        "output: out\nassets:\n"
        "  east: {type: cube, input: large.exr, size: 512, filter: bilinear, mips: false}\n"
        "  west: {type: cube, input: large.exr, size: 512, filter: bilinear, mips: false, yaw: 180}\n"
        "effects:\n  - {type: envmap, cube: east}\n  - {type: envmap, cube: west}\n")
    code, baked = run_on_a_terminal(["bake", "-j", "2", str(tmp_path / "scene.yaml")], env)
    assert code == 0 and baked.count(LARGE_INPUT_NOTICE) == 1 and "for first use" not in baked, baked
    assert baked.index(LARGE_INPUT_NOTICE) < baked.index("baked ")
    assert sorted(path.name for path in (tmp_path / "out").glob("*.ktx2")) == ["east.ktx2", "west.ktx2"]


def test_new_user_defects_stay_fixed(tmp_path):
    import OpenEXR

    from texbake.formats import read_texture

    repo = Path(__file__).resolve().parents[1]
    rock = repo / "data" / "rock_height.png"
    # 1. --mips where the container holds one level is refused, not reported as written
    refused = run("normalmap", str(rock), "-o", str(tmp_path / "n.png"), "--mips")
    assert refused.returncode == 3 and "write .ktx2 for a mip chain" in refused.stderr
    assert not (tmp_path / "n.png").exists()
    assert run("noise3d", "-o", str(tmp_path / "v.exr"), "--size", "4", "--mips").returncode == 3
    # 2. an EXR volume gets a format EXR holds by default; the advice names what works
    made = run("noise3d", "-o", str(tmp_path / "v.exr"), "--size", "4", "--json")
    assert made.returncode == 0, made.stderr
    assert json.loads(made.stdout)["format"] == "r16f" and read_texture(tmp_path / "v.exr").kind == "volume"
    wrong = run("noise3d", "-o", str(tmp_path / "w.exr"), "--size", "4", "--format", "r8")
    assert "format r8 needs .ktx2" in wrong.stderr and ".png" not in wrong.stderr
    # 3. inspect shows a plain 8-bit PNG as stored, in sRGB, and states the decoding
    from texbake.formats.image import write_image

    write_image(tmp_path / "grey.png", np.full((4, 4, 3), 128, np.uint8))
    summary = json.loads(run("inspect", str(tmp_path / "grey.png"), "--json").stdout)
    assert summary["colorspace"] == "srgb" and summary["max"] == pytest.approx(128 / 255)
    assert summary["decoded"]["colorspace"] == "linear"
    assert summary["decoded"]["max"] == pytest.approx(((128 / 255 + 0.055) / 1.055) ** 2.4, rel=1e-4)
    # 6. only the cube's containers are listed; one NaN in a grey panorama is one value
    dds = run("cube", str(tmp_path / "x.exr"), "-o", str(tmp_path / "x.dds"))
    assert "output extension must be one of .ktx2, .exr" in dds.stderr
    grey = np.full((8, 16), 0.5, np.float32)
    grey[2, 3] = np.nan
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"Y": grey}).write(str(tmp_path / "grey.exr"))
    nan = run("cube", str(tmp_path / "grey.exr"), "-o", str(tmp_path / "c.ktx2"))
    assert nan.returncode == 4 and "1 NaN/Inf value(s), first at pixel (x=3, y=2)" in nan.stderr
    assert "set nonfinite to zero (--nonfinite zero)" in nan.stderr
    # 6. the summary counts negative values clamped, as the JSON does
    negative = np.full((8, 16, 3), 0.5, np.float32)
    negative[1, 1] = -2.0
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": negative}).write(str(tmp_path / "neg.exr"))
    cube = run("cube", str(tmp_path / "neg.exr"), "-o", str(tmp_path / "n.ktx2"), "--size", "4", "--filter",
               "nearest", "--format", "b10g11r11", "--json")
    counts = json.loads(cube.stdout)["counts"]
    if counts["negative_clamped"]:
        assert f"and {counts['negative_clamped']} negative" in cube.stderr


@pytest.fixture
def two_panoramas(tmp_path):
    import OpenEXR

    for name, seed in (("dawn.exr", 1), ("dusk.exr", 2)):
        pano = (np.random.default_rng(seed).random((16, 32, 3)) * 3.0).astype(np.float32)
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     {"RGB": pano}).write(str(tmp_path / name))
    return tmp_path


def test_several_inputs_in_one_call_equal_one_call_each(two_panoramas):
    folder = two_panoramas
    result = run("cube", str(folder / "dawn.exr"), str(folder / "dusk.exr"), "-o", str(folder / "out"), "--size", "8",
                 "--specular", "ggx", "--min-face", "2", "--sh", str(folder / "out" / "{stem}.json"), "--json")
    assert result.returncode == 0, result.stderr
    reports = json.loads(result.stdout)
    assert [Path(r["output"]).name for r in reports] == ["dawn.ktx2", "dusk.ktx2"]
    for stem in ("dawn", "dusk"):
        single = run("cube", str(folder / f"{stem}.exr"), "-o", str(folder / f"{stem}_alone.ktx2"), "--size", "8",
                     "--specular", "ggx", "--min-face", "2", "--sh", str(folder / f"{stem}_alone.json"))
        assert single.returncode == 0, single.stderr
        assert (folder / "out" / f"{stem}.ktx2").read_bytes() == (folder / f"{stem}_alone.ktx2").read_bytes()
        assert (folder / "out" / f"{stem}.json").read_bytes() == (folder / f"{stem}_alone.json").read_bytes()


def test_a_failing_input_does_not_stop_the_others(two_panoramas):
    folder = two_panoramas
    result = run("cube", str(folder / "dawn.exr"), str(folder / "missing.exr"), str(folder / "dusk.exr"),
                 "-o", str(folder / "out" / "{stem}.exr"), "--size", "4")
    assert result.returncode == EXIT_IO
    assert f"texbake: error: {folder / 'missing.exr'}: input file does not exist" in result.stderr
    assert sorted(p.name for p in (folder / "out").iterdir()) == ["dawn.exr", "dusk.exr"]


def _fsync_watch(monkeypatch, on_fsync):
    """Call ``on_fsync(name)`` before each fsync of an output temporary."""
    from texbake.formats import atomic

    real = atomic.os.fsync

    def fsync(fd):
        name = os.readlink(f"/proc/self/fd/{fd}").rsplit("/", 1)[-1]
        if atomic.TMP_MARKER in name:
            on_fsync(name)
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync)


def test_an_input_is_synced_while_the_next_one_bakes(two_panoramas, monkeypatch):
    import threading

    from click.testing import CliRunner

    from texbake.cli import main
    from texbake.formats import image

    folder = two_panoramas
    dusk_read = threading.Event()
    real_read = image.read_image

    def read_image(path, *args, **kwargs):
        if Path(path).name == "dusk.exr":
            dusk_read.set()
        return real_read(path, *args, **kwargs)

    waited = {}

    def on_fsync(name):
        # dawn's commit holds until dusk's bake has begun: it never does if they take turns
        if name.startswith(".dawn.") and "dawn" not in waited:
            waited["dawn"] = (dusk_read.wait(30), threading.current_thread().name)

    monkeypatch.setattr(image, "read_image", read_image)
    _fsync_watch(monkeypatch, on_fsync)
    result = CliRunner().invoke(main, ["cube", str(folder / "dawn.exr"), str(folder / "dusk.exr"), "-o",
                                       str(folder / "out"), "--size", "4", "--filter", "nearest"])
    assert result.exit_code == 0, result.output
    assert waited["dawn"][0] and waited["dawn"][1].startswith("texbake-commit")
    lines = result.stderr.splitlines()
    assert [Path(line.rsplit(" -> ", 1)[1].split(" (")[0]).name for line in lines] == ["dawn.ktx2", "dusk.ktx2"]


def test_a_failed_commit_keeps_that_inputs_old_output_and_its_place_in_the_reports(two_panoramas, monkeypatch):
    from click.testing import CliRunner

    from texbake.cli import main

    folder = two_panoramas
    (folder / "out").mkdir()
    (folder / "out" / "dawn.ktx2").write_bytes(b"old dawn")

    def on_fsync(name):
        if name.startswith(".dawn."):
            raise OSError(5, "Input/output error")

    _fsync_watch(monkeypatch, on_fsync)
    result = CliRunner().invoke(main, ["cube", str(folder / "dawn.exr"), str(folder / "dusk.exr"), "-o",
                                       str(folder / "out"), "--size", "4", "--filter", "nearest", "--json"])
    assert result.exit_code == EXIT_IO
    lines = result.stderr.splitlines()
    assert lines[0] == f"texbake: error: {folder / 'out' / 'dawn.ktx2'}: cannot write (Input/output error)"
    assert lines[1].startswith("texbake: cube ") and lines[1].split(" -> ")[1].startswith(str(folder / "out" / "dusk"))
    reports = json.loads(result.stdout)
    assert [r.get("exit_code") for r in reports] == [EXIT_IO, None]
    assert (folder / "out" / "dawn.ktx2").read_bytes() == b"old dawn"
    assert sorted(p.name for p in (folder / "out").iterdir()) == ["dawn.ktx2", "dusk.ktx2"]


@pytest.mark.parametrize("extra, message", [
    (["-o", "sky.ktx2"], "-o sky.ktx2: with 2 inputs, give a folder or a name with {stem}"),
    (["-o", "out/", "--sh", "sh.json"], "--sh sh.json: with 2 inputs, give a folder or a name with {stem}"),
])
def test_several_inputs_need_distinct_output_names(two_panoramas, extra, message):
    result = run("cube", str(two_panoramas / "dawn.exr"), str(two_panoramas / "dusk.exr"), *extra)
    assert result.returncode == EXIT_CONFIG
    assert message in result.stderr


def test_two_inputs_with_one_stem_are_refused(two_panoramas):
    (two_panoramas / "other").mkdir()
    (two_panoramas / "other" / "dawn.exr").write_bytes((two_panoramas / "dawn.exr").read_bytes())
    result = run("cube", str(two_panoramas / "dawn.exr"), str(two_panoramas / "other" / "dawn.exr"),
                 "-o", str(two_panoramas / "out"))
    assert result.returncode == EXIT_CONFIG
    assert "would both write" in result.stderr and "(same stem)" in result.stderr
    assert not (two_panoramas / "out").exists()


def test_several_height_fields_with_displacement(tmp_path):
    from texbake.formats.image import write_image

    for name, seed in (("rock", 1), ("sand", 2)):
        write_image(tmp_path / f"{name}.png", (np.random.default_rng(seed).random((16, 16, 1)) * 65535)
                    .astype(np.uint16))
    result = run("normalmap", str(tmp_path / "rock.png"), str(tmp_path / "sand.png"),
                 "-o", str(tmp_path / "out" / "{stem}_n.png"), "--displacement", str(tmp_path / "out"))
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["rock_disp.exr", "rock_n.png", "sand_disp.exr",
                                                                    "sand_n.png"]


def test_warmup_leaves_nothing_to_compile_for_a_first_bake(tmp_path):
    cache = tmp_path / "numba-cache"
    env = {"NUMBA_CACHE_DIR": str(cache)}
    result = run("warmup", env=env)
    assert result.returncode == 0, result.stderr
    assert "texbake: warmup: compiling" in result.stderr and "warmup done in" in result.stderr
    code = ("from texbake.kernels import ASSET_KERNELS, cold_modules\n"
            "print(cold_modules(sorted({m for ms in ASSET_KERNELS.values() for m in ms} | {'ggx'})))")
    check = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=dict(os.environ, **env))
    assert check.stdout.strip() == "[]", check.stdout + check.stderr
    # and the kernels that say an asset's settings are compiled (kernels.asset_entry_kernels)
    code = ("from texbake.bakers.cube import CubeSpec\nfrom texbake.bakers.noise3d import Noise3DSpec\n"
            "from texbake.kernels import assets_cold_modules\n"
            "specs = [('cube', CubeSpec(input='x', filter=f, specular=s, estimator=e, sh=h)) for f in ('area', "
            "'bilinear') for s in ('none', 'ggx') for e in ('adaptive', 'sampled') for h in ('', 'x.json')]\n"
            "specs += [('noise3d', Noise3DSpec(noise=n)) for n in ('perlin', 'simplex')]\n"
            "print([assets_cold_modules([spec])[1] for spec in specs])")
    check = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=dict(os.environ, **env))
    assert check.returncode == 0 and check.stdout.strip() == str([[]] * 18), check.stdout + check.stderr
    # the area filter's pole tables' builder too: a first bake then builds them at once
    code = ("from texbake import demo\nfrom texbake.bakers import cube\nfrom texbake.kernels import resample\n"
            "cube.bake(cube.CubeSpec(input='x', size=8).validate(), demo.sky(32, 64))\n"
            "print(any(key[0] == 'pole' for key in resample._TABLES))")
    check = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=dict(os.environ, **env))
    assert check.stdout.strip() == "True", check.stdout + check.stderr
    again = run("warmup", env=env)
    assert "every kernel module is cached" in again.stderr


def test_the_console_script_exits_without_teardown_after_flushing_and_running_exit_handlers(tmp_path):
    """``texbake.cli.run`` (the console script and ``python -m texbake.cli``) leaves out
    Python's teardown, not the exit code, the streams' last bytes or the exit handlers."""
    script = ("import atexit, sys\n"
              "atexit.register(lambda: print('HANDLER RAN', file=sys.stderr))\n"
              "sys.argv = ['texbake', *sys.argv[1:]]\n"
              "from texbake.cli import run\n"
              "run()\n")
    missing = subprocess.run([sys.executable, "-c", script, "cube", str(tmp_path / "nope.exr"), "-o",
                              str(tmp_path / "o.ktx2")], capture_output=True, text=True)
    assert missing.returncode == EXIT_IO and "nope.exr: input file does not exist" in missing.stderr
    assert "HANDLER RAN" in missing.stderr
    baked = subprocess.run([sys.executable, "-c", script, "brdf-lut", "--size", "8", "--samples", "16", "--json",
                            "-o", str(tmp_path / "lut.ktx2")], capture_output=True, text=True)
    assert baked.returncode == 0, baked.stderr
    assert json.loads(baked.stdout)  # the whole report, flushed
    assert (tmp_path / "lut.ktx2").stat().st_size > 0 and "HANDLER RAN" in baked.stderr
    assert run("--bogus").returncode == EXIT_USAGE
    # under a profiler, which writes its report once the command returns: the usual exit
    profiled = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(tmp_path / "profile"), "-m", "texbake.cli",
                               "--version"], capture_output=True, text=True)
    assert profiled.returncode == 0 and (tmp_path / "profile").stat().st_size > 0
