"""First runs compile in a second process (texbake.warmup.compiling_ahead): it must compile
the specialisations the bake then loads, change no output byte, leave nothing behind, and
die with the bake."""

import hashlib
import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc, uses PR_SET_PDEATHSIG")

SCENE = """output: out
assets:
  sky: {type: cube, input: sky.exr, size: 16, filter: bilinear, min_face: 4}
  lut: {type: brdf_lut, size: 8, samples: 16}
  rock: {type: normalmap, input: height.png}
effects:
  - {type: ibl, cube: sky, lut: lut, diffuse: sh}
  - {type: bump, normal: rock}
"""


def _scene(folder: Path) -> Path:
    import OpenEXR

    from texbake.demo import rock, sky
    from texbake.formats.image import write_image

    folder.mkdir(parents=True, exist_ok=True)
    # half floats, as most HDR skies are: reading them runs a kernel of its own
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": sky(32, 64).astype(np.float16)}).write(str(folder / "sky.exr"))
    write_image(folder / "height.png", np.rint(rock(16) * 65535).astype(np.uint16)[..., None])
    (folder / "scene.yaml").write_text(SCENE)
    return folder / "scene.yaml"


def _helpers() -> list:
    """Pids of processes compiling ahead."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                command = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"--ahead" in command and any(b"texbake.warmup" in part for part in command):
                found.append(int(entry.name))
    return found


# the kernel modules a cold bake of SCENE compiles itself, and their functions, when the
# process compiling ahead has finished first: only the cube filter (and the lat-long mappings
# it inlines) is left to it
LISTENER = """
import sys
from numba.core import event
compiled = set()
class Listener(event.Listener):
    def on_start(self, ev):
        function = ev.data["dispatcher"].py_func
        compiled.add(function.__module__ + "." + function.__qualname__)
    def on_end(self, ev):
        pass
event.register("numba:compile", Listener())
from texbake.cli import main
try:
    main(["bake", sys.argv[1]])
except SystemExit as exit:
    assert not exit.code, exit.code
print("COMPILED", sorted(compiled))
"""


def _compiled_after_ahead(tmp_path, scene_text=SCENE, area_helpers=False) -> list:
    """The texbake functions a cold bake of the scene compiles itself once the process
    compiling ahead has finished."""
    from texbake.scene import load_scene, plan_scene
    from texbake.warmup import _plan_entries

    scene = _scene(tmp_path / "scene")
    scene.write_text(scene_text)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), TEXBAKE_COMPILE_AHEAD="off")
    planned = [(p.entry.type, p.spec, p.entry.file) for p in plan_scene(load_scene(scene)) if p.action == "bake"]
    plan = {"parent": 0, "folder": str(tmp_path / "ahead"), "assets": _plan_entries(planned),
            "area_helpers": area_helpers}
    (tmp_path / "ahead").mkdir()
    ahead = subprocess.run([sys.executable, "-c", "import json, sys\nfrom texbake.warmup import compile_ahead\n"
                            "plan = json.load(sys.stdin)\n"
                            "compile_ahead(plan['assets'], plan['folder'], plan['area_helpers'])"],
                           input=json.dumps(plan), capture_output=True, text=True, env=env)
    assert ahead.returncode == 0, ahead.stderr
    bake = subprocess.run([sys.executable, "-c", LISTENER, str(scene)], capture_output=True, text=True, env=env,
                          cwd=scene.parent)
    assert bake.returncode == 0, bake.stderr
    return [name for name in json.loads(bake.stdout.split("COMPILED", 1)[1].strip().replace("'", '"'))
            if name.startswith("texbake.")]  # (numba's own overloads compile with whichever needs them)


def test_the_process_compiling_ahead_leaves_the_bake_only_the_cube_filter(tmp_path):
    compiled = _compiled_after_ahead(tmp_path)
    # the GGX chain, SH9, half floats both ways, the BRDF table and the normal map were all loaded
    assert all(name.split(".")[-2] in ("resample", "sphere", "conventions") for name in compiled), compiled
    assert any(".resample." in name for name in compiled)


def test_the_process_compiling_ahead_compiles_the_area_filters_helpers(tmp_path):
    """With the signatures the kernels call them with: the bake loads every one of them and
    compiles the rest of the filter itself."""
    from texbake.kernels import resample

    compiled = _compiled_after_ahead(tmp_path, SCENE.replace("filter: bilinear", "filter: area"), True)
    ahead = {f"texbake.kernels.resample.{name}" for name, _ in resample.AREA_AHEAD}
    assert not ahead & set(compiled), compiled
    assert {"texbake.kernels.resample._area", "texbake.kernels.resample._area_tile"} <= set(compiled)


FIRST_BAKE = """
from numba.core import event
from texbake import demo
from texbake.bakers import cube
compiled = set()
class Listener(event.Listener):
    def on_start(self, ev):
        compiled.add(ev.data["dispatcher"].py_func.__qualname__)
    def on_end(self, ev):
        pass
event.register("numba:compile", Listener())
cube.bake(cube.CubeSpec(input="x", size=8).validate(), demo.sky(32, 64))
assert not {"_pole_weights", "_pole_mean", "_prefetch_footprint"} & compiled and "_area" in compiled, sorted(compiled)
"""


def test_a_first_bake_does_without_the_pole_tables_builder(tmp_path):
    """It would add about 2 s to a first run for tables that only later bakes of the size use
    (the bytes are the same without them: tests/bakers/test_area_pole_tables.py); their reader,
    which only a bake with tables calls, is not compiled either, nor the prefetch only big
    panoramas call."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    result = subprocess.run([sys.executable, "-c", FIRST_BAKE], capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stderr[-2000:]


SIGNATURES = """
from numba.core import sigutils
from texbake import demo
from texbake.bakers import cube
from texbake.kernels import resample
# twice: the second bake of a size builds the pole tables (the first does without their builder)
for _ in range(2):
    cube.bake(cube.CubeSpec(input="x", size=8).validate(), demo.sky(32, 64))
for name, signature in resample.AREA_AHEAD:
    called = getattr(resample, name).signatures
    assert called == [tuple(sigutils.normalize_signature(signature)[0])], (name, called)
"""


def test_the_area_helpers_compiled_ahead_have_the_signatures_the_kernels_call(tmp_path):
    """Each as the cold bake compiles it (a wrong one would cost the process compiling ahead
    time on a specialisation nothing uses)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    result = subprocess.run([sys.executable, "-c", SIGNATURES], capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stderr[-2000:]


CHAIN_SIGNATURES = """
from pathlib import Path
from numba.core import sigutils
from texbake import demo
from texbake.bakers import spec_class
from texbake.bakers.common import spec_from_mapping
from texbake.kernels import ggx
from texbake.pipeline import run_asset
import OpenEXR
OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
             {"RGB": demo.sky(32, 64)}).write("sky.exr")
run_asset("cube", spec_from_mapping(spec_class("cube"), {"input": "sky.exr", "size": 16, "specular": "ggx"}),
          Path("sky.ktx2"))
for name, signature in ggx.CHAIN_AHEAD:
    called = getattr(ggx, name).signatures
    assert called == [tuple(sigutils.normalize_signature(signature)[0])], (name, called)
"""


def test_the_ggx_chain_compiled_ahead_has_the_signatures_a_cube_bake_calls(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    result = subprocess.run([sys.executable, "-c", CHAIN_SIGNATURES], capture_output=True, text=True, env=env,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]


def test_the_second_process_takes_the_ggx_chain_last_kernel_first_leaving_out_what_the_bake_compiles(tmp_path):
    """The bake meets the chain from its first kernel: the two would otherwise compile each
    kernel at the same time.  One the bake names in its file is left out, not compiled twice."""
    from texbake import warmup
    from texbake.kernels import ggx

    status = tmp_path / warmup.BAKE_COMPILING_FILE
    status.write_text(warmup._specialisation(ggx._build_parents, ("any",)))
    asked = []

    def skip(kernel, types):
        asked.append(kernel.py_func.__name__)
        return True  # (nothing compiled here: a test of the order and of what is asked)

    assert ggx.compile_chain_ahead(skip) == asked == [
        "_prefilter_adaptive", "_lobe_records", "_build_parents", "_base_radius", "_build_base"]
    assert warmup._named_in(status, warmup._specialisation(ggx._build_parents, ("any",)))
    assert not warmup._named_in(status, warmup._specialisation(ggx._build_base, ("any",)))
    assert not warmup._named_in(tmp_path / "absent", "anything")


def test_with_the_bake_on_the_ggx_chain_the_second_process_bakes_the_other_assets_first(tmp_path, monkeypatch):
    """A tiny cube would wait for the chain kernels the bake is compiling; the other assets
    (last first) go before it then, and after it otherwise."""
    from texbake import warmup
    from texbake.kernels import ggx, halves

    entries = [{"type": "cube", "fields": {"specular": "ggx", "estimator": "adaptive"}, "suffix": ".ktx2"},
               {"type": "noise3d", "fields": {}, "suffix": ".ktx2"},
               {"type": "brdf_lut", "fields": {}, "suffix": ".ktx2"}]
    baked = []
    monkeypatch.setattr(warmup, "_write_plain_inputs", lambda folder, types: None)
    monkeypatch.setattr(warmup, "_bake_tiny", lambda entry, output, folder, done: baked.append(entry["type"]))
    monkeypatch.setattr(halves, "compile_ahead", lambda: None)
    monkeypatch.setattr(warmup.os, "nice", lambda increment: 0)  # (not this test process's priority)
    for skipped, order in (([], ["cube", "brdf_lut", "noise3d"]), (["_build_parents"], ["brdf_lut", "noise3d", "cube"])):
        monkeypatch.setattr(ggx, "compile_chain_ahead", lambda skip=None, skipped=skipped: skipped)
        baked.clear()
        warmup._compile_in_turn(entries, tmp_path, False, tmp_path / warmup.BAKE_COMPILING_FILE)
        assert baked == order


def test_the_second_process_waits_for_what_the_bake_is_compiling_only_while_the_bake_runs(tmp_path):
    """The other way round: its tiny bakes load what the bake is compiling once it is cached;
    with the bake gone (no longer its parent) they do not wait."""
    import threading

    from numba import types as nb

    from texbake import warmup

    dispatcher, module = _stand_in_module()
    status = tmp_path / warmup.BAKE_COMPILING_FILE
    status.write_text(warmup._specialisation(dispatcher, (nb.int64,)))
    assert warmup._Parent(os.getppid()).poll() is None
    assert warmup._Parent(os.getppid() + 1).poll() is not None and warmup._Parent(None).poll() is not None

    def finish():
        time.sleep(0.3)
        dispatcher._cache.held[(nb.int64,)] = "compiled by the bake"
        status.write_text("")

    started = time.monotonic()
    with warmup._sharing_compiles(warmup._Parent(os.getppid() + 1), status, [module]):
        assert dispatcher._cache.load_overload((nb.int64,), None) is None
    assert time.monotonic() - started < warmup.SAVE_WAIT_SECONDS
    threading.Thread(target=finish).start()
    with warmup._sharing_compiles(warmup._Parent(os.getppid()), status, [module]):
        assert dispatcher._cache.load_overload((nb.int64,), None) == "compiled by the bake"
    assert time.monotonic() - started >= 0.3


def _digests(folder: Path) -> dict:
    """The baked files' digests (not the manifest, which records timings and paths)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.is_file() and p.name != "manifest.json" and not p.name.startswith(".")}


def test_compiling_ahead_changes_no_byte_and_leaves_nothing_behind(tmp_path):
    outputs = {}
    for setting in ("on", "off"):
        scene = _scene(tmp_path / setting)
        temporary = tmp_path / f"tmp-{setting}"
        temporary.mkdir()
        env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / f"cache-{setting}"), TEXBAKE_COMPILE_AHEAD=setting,
                   TMPDIR=str(temporary))
        result = subprocess.run([sys.executable, "-m", "texbake.cli", "bake", str(scene)], capture_output=True,
                                text=True, env=env)
        assert result.returncode == 0, result.stderr
        outputs[setting] = _digests(scene.parent / "out")
        assert not list(temporary.iterdir())  # the ahead folder is gone
        assert not _helpers()
    assert outputs["on"] == outputs["off"] and len(outputs["on"]) >= 4


def test_a_lone_area_cube_sharing_the_helpers_changes_no_byte(tmp_path):
    """The case where the bake waits for the second process's area helpers (a lone area
    cube, first run): the bytes of a bake with everything cached, and nothing left behind."""
    scene = _scene(tmp_path / "scene")
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    outputs = {}
    for run, cache in (("cold", str(tmp_path / "cache")), ("cached", os.environ.get("NUMBA_CACHE_DIR", ""))):
        env = dict(os.environ, TEXBAKE_COMPILE_AHEAD="on", TMPDIR=str(temporary), NUMBA_CACHE_DIR=cache)
        if not cache:
            env.pop("NUMBA_CACHE_DIR")
        out = tmp_path / f"{run}.ktx2"
        result = subprocess.run([sys.executable, "-m", "texbake.cli", "cube", str(scene.parent / "sky.exr"), "-o",
                                 str(out), "--size", "16"], capture_output=True, text=True, env=env, timeout=600)
        assert result.returncode == 0, result.stderr
        outputs[run] = out.read_bytes()
        assert not list(temporary.iterdir()) and not _helpers()
    assert outputs["cold"] == outputs["cached"]


def test_the_process_compiling_ahead_dies_with_a_killed_bake_and_cleans_up(tmp_path):
    scene = _scene(tmp_path / "scene")
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), TEXBAKE_COMPILE_AHEAD="on", TMPDIR=str(temporary))
    bake = subprocess.Popen([sys.executable, "-m", "texbake.cli", "bake", str(scene)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)
    deadline = time.monotonic() + 60
    while not _helpers() and time.monotonic() < deadline and bake.poll() is None:
        time.sleep(0.05)
    helpers = _helpers()
    assert helpers, "a cold bake of a cube and two other assets compiles ahead"
    time.sleep(2.0)  # past its start, into its compiling
    assert bake.poll() is None and _helpers() == helpers
    os.kill(bake.pid, signal.SIGKILL)
    bake.wait()
    # at once: left alone, its tiny bakes would keep it compiling for several seconds more
    deadline = time.monotonic() + 3
    while any(Path(f"/proc/{pid}").exists() and b"zombie" not in _state(pid) for pid in helpers) \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [pid for pid in helpers if Path(f"/proc/{pid}").exists() and b"zombie" not in _state(pid)]
    assert not list(temporary.iterdir())  # its folder of tiny bakes went with it


#: What the second process compiles last, for the runs after a first one (``_compile_in_turn``),
#: as numba's cache index files name them.
LAST_KERNELS = ("halves._to_half_bits", "halves._to_float_bits", "resample._block_extremes",
                "resample._block_flags", "resample._pole_mean", "resample._prefetch_footprint")


def test_on_a_terminal_the_second_process_finishes_its_kernels_after_the_bake(tmp_path):
    """What it compiles last (the bake takes numpy's way to those meanwhile) it used to be
    stopped before: a later run then compiled them.  On a terminal it now goes on after the
    bake ends, detached and at the lowest priority, then removes its folder and exits; the
    bake returns as before."""
    from helpers import run_on_a_terminal

    scene = _scene(tmp_path / "scene")
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    cache = tmp_path / "cache"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), TEXBAKE_COMPILE_AHEAD="on", TMPDIR=str(temporary))
    code, printed = run_on_a_terminal(["cube", str(scene.parent / "sky.exr"), "-o", str(tmp_path / "sky.ktx2"),
                                       "--size", "16"], env)
    assert code == 0 and "compiling kernels for first use" in printed, printed
    deadline = time.monotonic() + 180
    while (list(temporary.iterdir()) or _helpers()) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not list(temporary.iterdir()) and not _helpers()
    missing = [name for name in LAST_KERNELS if not list(cache.rglob(f"{name}-*.nbi"))]
    assert not missing, missing


def test_a_hang_up_during_a_first_run_leaves_no_process_or_folder_behind(tmp_path):
    """A closed terminal sends SIGHUP to its processes, the second process among them (the
    same group): it removes its folder of tiny bakes as it goes."""
    scene = _scene(tmp_path / "scene")
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), TEXBAKE_COMPILE_AHEAD="on", TMPDIR=str(temporary))
    bake = subprocess.Popen([sys.executable, "-m", "texbake.cli", "bake", str(scene)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    deadline = time.monotonic() + 60
    while not _helpers() and time.monotonic() < deadline and bake.poll() is None:
        time.sleep(0.05)
    helpers = _helpers()
    assert helpers and bake.poll() is None
    time.sleep(1.0)  # into its compiling
    os.killpg(bake.pid, signal.SIGHUP)  # what the terminal's hang-up does to its process group
    bake.wait()
    deadline = time.monotonic() + 5
    while any(b"zombie" not in _state(pid) for pid in helpers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [pid for pid in helpers if b"zombie" not in _state(pid)]
    assert not list(temporary.iterdir())


def _state(pid: int) -> bytes:
    try:
        status = Path(f"/proc/{pid}/status").read_bytes()
    except OSError:
        return b"zombie"
    return status.split(b"State:", 1)[1].split(b"\n", 1)[0].lower()


def test_the_first_run_notice_counts_the_two_processes(tmp_path, monkeypatch):
    """With a second process compiling, the wait is about the longer of its lane (but what the
    bake takes numpy's way to) and the cube filter's, plus what sharing the machine costs:
    less than the sum; a cube without the area filter compiles little of resample."""
    import re

    from texbake import kernels

    monkeypatch.setattr(kernels, "cold_modules", lambda names, entries=None: list(names))
    modules = ["resample", "mips", "sphere", "ggx", "halves"]

    def seconds(ahead):
        return int(re.search(r"about (\d+) s", kernels.first_use_notice(modules, ahead)).group(1))

    lanes = (kernels.TAP_FILTER_SECONDS, sum(kernels.COMPILE_SECONDS[m] for m in modules[1:]))
    numpy_way = sum(kernels.COMPILE_SECONDS[m] for m in kernels.NUMPY_WAY_MODULES)
    assert seconds(True) == round(max(lanes[0], lanes[1] - numpy_way) + kernels.SHARED_CORE_SLOWDOWN * min(lanes))
    assert seconds(True) < seconds(False) == round(sum(lanes))
    monkeypatch.setattr(kernels, "cold_modules", lambda names, entries=None: [])
    assert kernels.first_use_notice(modules, True) is None
    # small inputs take numpy's way to these while they are not cached, so they may stay
    # uncompiled: no notice for them alone, at every run
    monkeypatch.setattr(kernels, "cold_modules", lambda names, entries=None: list(kernels.NUMPY_WAY_MODULES))
    assert kernels.first_use_notice(modules, True) is None and kernels.first_use_notice(modules) is None


def test_the_second_process_takes_the_area_helpers_whenever_the_bake_compiles_the_filter(monkeypatch):
    """The bake waits for what that process is compiling rather than compile it again, so
    taking them ahead never lengthens the bake's wait: for a lone cube and for a scene."""
    import re

    from texbake import kernels

    cube = ["mips", "resample", "sphere", "halves"]
    bake, ahead, moved = kernels.compile_lanes(cube, area=True)
    assert moved and max(bake, ahead) < max(kernels.COMPILE_SECONDS["resample"],
                                            sum(kernels.COMPILE_SECONDS[m] for m in cube if m != "resample"))
    assert bake + ahead == pytest.approx(sum(kernels.COMPILE_SECONDS[m] for m in cube))
    demo = cube + ["ggx", "brdf", "noise", "gradient"]
    assert kernels.compile_lanes(demo, area=True)[2]
    assert not kernels.compile_lanes(["resample", "mips"], area=False)[2]
    assert not kernels.compile_lanes(["mips", "halves"], area=True)[2]  # the filter is cached
    # the notice: the bake shares the rest once done with the filter, all but what it takes
    # numpy's way to meanwhile (the half floats, small mips)
    monkeypatch.setattr(kernels, "cold_modules", lambda names, entries=None: list(names))
    bake, ahead, _ = kernels.compile_lanes(demo, area=True)
    numpy_way = sum(kernels.COMPILE_SECONDS[m] for m in kernels.NUMPY_WAY_MODULES)
    seconds = int(re.search(r"about (\d+) s", kernels.first_use_notice(demo, True, area=True)).group(1))
    assert seconds == round((bake + ahead - numpy_way) / 2 + kernels.SHARED_CORE_SLOWDOWN * bake) < bake + ahead
    bake, ahead, _ = kernels.compile_lanes(cube, area=True)
    lone = int(re.search(r"about (\d+) s", kernels.first_use_notice(cube, True, area=True)).group(1))
    assert lone == round(max(bake, (bake + ahead - numpy_way) / 2) + kernels.SHARED_CORE_SLOWDOWN * bake)


def test_no_folder_or_process_to_spare_means_the_bake_compiles_alone(monkeypatch):
    from texbake import warmup
    from texbake.bakers import spec_class
    from texbake.bakers.common import spec_from_mapping

    spec = spec_from_mapping(spec_class("brdf_lut"), {"size": 8, "samples": 16})
    monkeypatch.setattr(warmup, "ahead_plan", lambda assets: warmup.AheadPlan(True, False, (), False))

    def no_space(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(warmup.tempfile, "mkdtemp", no_space)
    with warmup.compiling_ahead([("brdf_lut", spec, "lut.ktx2")]) as started:
        assert started is False
    monkeypatch.undo()
    monkeypatch.setattr(warmup, "ahead_plan", lambda assets: warmup.AheadPlan(True, False, (), False))
    monkeypatch.setattr(warmup.subprocess, "Popen", no_space)
    before = set(Path(warmup.tempfile.gettempdir()).glob("texbake-ahead-*"))
    with warmup.compiling_ahead([("brdf_lut", spec, "lut.ktx2")]) as started:
        assert started is False
    assert set(Path(warmup.tempfile.gettempdir()).glob("texbake-ahead-*")) == before


def test_the_bake_leaves_the_kernels_with_a_numpy_way_to_the_second_process_while_it_runs(monkeypatch):
    """Only while a second process is compiling (it compiles them last, for the runs after):
    without one, the bake compiles them as it meets them."""
    from texbake import warmup
    from texbake.bakers import spec_class
    from texbake.bakers.common import spec_from_mapping
    from texbake.kernels import _jit

    class Helper:
        stdin = type("Pipe", (), {"write": lambda self, data: None, "close": lambda self: None})()

        def terminate(self):
            pass

        def wait(self, timeout=None):
            return 0

    spec = spec_from_mapping(spec_class("brdf_lut"), {"size": 8, "samples": 16})
    monkeypatch.setattr(warmup.subprocess, "Popen", lambda *args, **kwargs: Helper())
    for start in (True, False):
        monkeypatch.setattr(warmup, "ahead_plan", lambda assets: warmup.AheadPlan(start, False, (), False))
        with warmup.compiling_ahead([("brdf_lut", spec, "lut.ktx2")]) as started:
            assert started is start and _jit._ELSEWHERE[0] is start
        assert _jit._ELSEWHERE[0] is False


class _Cache:
    """Stands in for numba's cache of one dispatcher: what it holds, by signature."""

    def __init__(self):
        self.held = {}

    def load_overload(self, sig, target_context):
        return self.held.get(tuple(sig))


def _stand_in_module():
    """A kernel module holding one stand-in dispatcher with a cache of its own."""
    import types

    def kernel(x):
        return x

    kernel.__module__ = "texbake.kernels.stand_in"
    dispatcher = types.SimpleNamespace(py_func=kernel, _cache=_Cache(), overloads={}, targetctx=None)
    return dispatcher, types.SimpleNamespace(kernel=dispatcher)


def test_the_bake_waits_for_a_kernel_the_second_process_is_compiling(tmp_path):
    """Not compiled twice: the bake's cache lookup waits while the other process names that
    specialisation, then loads what it saved; for anything else it answers at once."""
    import threading

    from numba import types as nb

    from texbake import warmup
    from texbake.kernels._jit import compiled_or_cached

    dispatcher, module = _stand_in_module()
    status = tmp_path / warmup.COMPILING_FILE
    name = warmup._specialisation(dispatcher, (nb.int64,))
    status.write_text(f"texbake.kernels.resample._refine_tile(...)\n{name}")
    helper = type("Helper", (), {"poll": lambda self: None})()

    def finish():
        time.sleep(0.3)
        dispatcher._cache.held[(nb.int64,)] = "compiled there"
        status.write_text("")

    with warmup._sharing_compiles(helper, status, [module]):
        assert dispatcher._cache.load_overload((nb.float64,), None) is None  # another signature: no wait
        # the kernels with a numpy way ask unhooked, and take it rather than wait
        started = time.monotonic()
        assert not compiled_or_cached(dispatcher, (nb.int64,)) and time.monotonic() - started < 0.2
        started = time.monotonic()
        threading.Thread(target=finish).start()
        assert dispatcher._cache.load_overload((nb.int64,), None) == "compiled there"
        assert time.monotonic() - started >= 0.3
    assert "load_overload" not in vars(dispatcher._cache)  # put back as it was


def test_the_bake_waits_for_a_kernel_the_second_process_is_saving_but_not_for_ever(tmp_path):
    """Named as being saved (its compile ended, numba is writing its cache file), a kernel is
    looked for in the cache until it is there, for SAVE_WAIT_SECONDS at most."""
    import threading

    from numba import types as nb

    from texbake import warmup

    dispatcher, module = _stand_in_module()
    status = tmp_path / warmup.COMPILING_FILE
    status.write_text(warmup.SAVING_PREFIX + warmup._specialisation(dispatcher, (nb.int64,)))
    helper = type("Helper", (), {"poll": lambda self: None})()

    def save():
        time.sleep(0.2)
        dispatcher._cache.held[(nb.int64,)] = "saved there"

    with warmup._sharing_compiles(helper, status, [module]):
        started = time.monotonic()
        threading.Thread(target=save).start()
        assert dispatcher._cache.load_overload((nb.int64,), None) == "saved there"
        assert 0.2 <= time.monotonic() - started < warmup.SAVE_WAIT_SECONDS
        status.write_text(warmup.SAVING_PREFIX + warmup._specialisation(dispatcher, (nb.float64,)))
        started = time.monotonic()
        assert dispatcher._cache.load_overload((nb.float64,), None) is None  # a save that never came
        assert warmup.SAVE_WAIT_SECONDS <= time.monotonic() - started < warmup.SAVE_WAIT_SECONDS + 0.5


def test_the_bake_does_not_wait_for_a_second_process_that_ended(tmp_path):
    from numba import types as nb

    from texbake import warmup

    dispatcher, module = _stand_in_module()
    status = tmp_path / warmup.COMPILING_FILE
    status.write_text(warmup._specialisation(dispatcher, (nb.int64,)))
    ended = type("Helper", (), {"poll": lambda self: -15})()
    started = time.monotonic()
    with warmup._sharing_compiles(ended, status, [module]):
        assert dispatcher._cache.load_overload((nb.int64,), None) is None
    assert time.monotonic() - started < warmup.SAVE_WAIT_SECONDS


def test_while_it_waits_the_bake_runs_the_other_assets_tiny_bakes_one_at_a_time(tmp_path, monkeypatch):
    """The wait runs inside a numba compile: each tiny bake runs on the waiting thread alone
    (the pool's threads would wait for the compiler's lock), none inside another, and none
    adds an output to the transaction of the asset the bake is writing."""
    import threading

    import numba
    from numba import types as nb
    from numba.core.compiler_lock import global_compiler_lock

    from texbake import pipeline, warmup
    from texbake.formats import atomic
    from texbake.scene import load_scene, plan_scene

    scene = _scene(tmp_path / "scene")
    planned = [(p.entry.type, p.spec, p.entry.file) for p in plan_scene(load_scene(scene)) if p.action == "bake"]
    while_waiting = warmup._WhileWaiting(warmup._plan_entries(planned), tmp_path / "ahead" / "bake")
    (tmp_path / "ahead").mkdir()
    assert sorted(entry["type"] for entry in while_waiting.pending) == ["brdf_lut", "normalmap"]

    seen = []
    original_run_asset = pipeline.run_asset

    def run_asset(asset_type, spec, output):
        seen.append((asset_type, numba.get_num_threads(), atomic._transaction.get(), while_waiting.run_one()))
        return original_run_asset(asset_type, spec, output)

    monkeypatch.setattr(pipeline, "run_asset", run_asset)
    dispatcher, module = _stand_in_module()
    status = tmp_path / "ahead" / warmup.COMPILING_FILE
    status.write_text(warmup._specialisation(dispatcher, (nb.int64,)))
    helper = type("Helper", (), {"poll": lambda self: None})()
    loaded = []

    def finish():
        deadline = time.monotonic() + 120
        while while_waiting.pending and time.monotonic() < deadline:
            time.sleep(0.01)
        dispatcher._cache.held[(nb.int64,)] = "compiled there"
        status.write_text("")

    def bake():
        numba.set_num_threads(2)
        with global_compiler_lock, atomic.output_transaction() as outer:
            with warmup._sharing_compiles(helper, status, [module], while_waiting):
                loaded.append(dispatcher._cache.load_overload((nb.int64,), None))
            loaded.append((outer.pending_digests(), numba.get_num_threads()))

    threading.Thread(target=finish, daemon=True).start()
    baking = threading.Thread(target=bake, daemon=True)
    baking.start()
    baking.join(120)
    assert not baking.is_alive(), "the bake and its tiny bakes are waiting for each other"
    assert loaded == ["compiled there", ({}, 2)]
    assert sorted(entry[0] for entry in seen) == ["brdf_lut", "normalmap"]
    assert all(threads == 1 and transaction is None and not nested for _, threads, transaction, nested in seen)
    assert len(list((tmp_path / "ahead" / "bake").glob("bake-*.ktx2"))) == 2


def test_the_second_process_names_what_it_is_compiling_while_it_compiles(tmp_path):
    """Callers first, then the callee; nothing once both are done."""
    import numba
    from numba.core import event

    from texbake import warmup

    status = tmp_path / warmup.COMPILING_FILE
    seen = []

    class Reader(event.Listener):
        def on_start(self, ev):
            seen.append(status.read_text().split("\n"))

        def on_end(self, ev):
            pass

    @numba.njit
    def inner(x):
        return x + 1

    @numba.njit
    def outer(x):
        return inner(x) * 2

    announcer, reader = warmup._announce_compiles(status), Reader()
    event.register("numba:compile", reader)
    try:
        assert outer(1) == 4
    finally:
        event.unregister("numba:compile", reader)
        event.unregister("numba:compile", announcer)
    assert [[line.split("(")[0].rsplit(".", 1)[-1] for line in names] for names in seen] == [
        ["outer"], ["outer", "inner"]]
    assert all(line.endswith("(int64,)") for names in seen for line in names)
    # the last to end as being saved, until the next compile starts
    assert status.read_text() == warmup.SAVING_PREFIX + warmup._specialisation(outer, (numba.int64,))


def test_a_stopped_helper_removes_the_cache_temporary_it_is_writing(tmp_path):
    """numba writes a cache file as ``<file>.tmp.<uuid>`` and renames it: the process compiling
    ahead, stopped in between, removes the one it has open, and nothing else."""
    from texbake import warmup

    writing = tmp_path / "resample._area-1146.py311.nbi.tmp.0123456789abcdef"
    closed = tmp_path / "resample._area-1146.py311.1.nbc.tmp.fedcba9876543210"
    closed.write_bytes(b"another process's")
    unrelated = tmp_path / "notes.tmp.txt"
    with open(writing, "wb") as handle, open(unrelated, "wb"):
        handle.write(b"half an index")
        warmup._remove_open_temporaries()
        assert not writing.exists()
    assert closed.exists() and unrelated.exists()


@pytest.mark.parametrize("module, request_bytes", [
    ("texbake.warmup", json.dumps({"parent": 1, "folder": "unused", "assets": []}).encode()),
    # a 4x4 strip's header without its texels
    ("texbake.formats.blocks.bc7_worker", struct.pack("<II?", 4, 4, False) + b"fast    "),
])
def test_child_processes_run_this_texbake_whatever_the_working_directory_holds(tmp_path, module, request_bytes):
    """The process compiling ahead and the BC7 workers, started from a folder holding another
    ``texbake`` (a checkout, say): ``python -m`` would import that one first."""
    from texbake import _module_command

    (tmp_path / "texbake").mkdir()
    (tmp_path / "texbake" / "__init__.py").write_text(
        "open(__file__ + '.imported', 'w').close()\nraise SystemExit(7)\n")
    marker = tmp_path / "texbake" / "__init__.py.imported"
    arguments = ["--ahead"] if module == "texbake.warmup" else []
    # the trap is real: -m from that folder runs the other package
    shadowed = subprocess.run([sys.executable, "-m", module, *arguments], cwd=tmp_path, input=request_bytes,
                              capture_output=True, timeout=120)
    assert shadowed.returncode == 7 and marker.exists()
    marker.unlink()
    child = subprocess.run([*_module_command(module), *arguments], cwd=tmp_path, input=request_bytes,
                           capture_output=True, timeout=120)
    assert not marker.exists()
    # the warm-up's parent is gone (pid 1 is not its parent): it exits at once; the worker
    # rejects the strip without texels
    assert child.returncode == (0 if module == "texbake.warmup" else 2), child.stderr


def test_the_process_compiling_ahead_takes_cubes_first_then_the_rest_last_first(tmp_path, monkeypatch):
    """The bake waits for a cube's later stages if this process is on them (it is a little
    behind, having taken the area helpers first); the rest last first, so the two meet in the
    middle."""
    from texbake import pipeline, warmup
    from texbake.kernels import resample

    baked = []
    monkeypatch.setattr(resample, "resample_faces", resample.resample_faces)  # restored afterwards
    monkeypatch.setattr(os, "nice", lambda increment: 0)
    monkeypatch.setattr(pipeline, "run_asset", lambda asset_type, spec, output: baked.append(asset_type))
    assets = [{"type": kind, "fields": fields, "suffix": ".ktx2"} for kind, fields in (
        ("noise3d", {"size": 8}), ("cube", {"input": "sky.exr"}), ("normalmap", {"input": "height.png"}),
        ("brdf_lut", {}))]
    warmup.compile_ahead(assets, tmp_path)
    assert baked == ["cube", "brdf_lut", "normalmap", "noise3d"]
    # the tiny inputs, for the assets that read one
    assert {path.name for path in tmp_path.iterdir()} == {"sky.exr", "height.png"}


def test_compiling_ahead_for_a_cube_leaves_the_noise_kernels_alone(tmp_path):
    """Its tiny inputs are made without the noise kernels (the demo's rock is Perlin noise)."""
    code = ("import json, sys\nfrom texbake.warmup import compile_ahead\n"
            "compile_ahead(json.loads(sys.argv[1]), sys.argv[2])\n"
            "print('texbake.kernels.noise' in sys.modules)")
    assets = [{"type": "cube", "fields": {"input": "sky.exr", "filter": "bilinear"}, "suffix": ".ktx2"}]
    result = subprocess.run([sys.executable, "-c", code, json.dumps(assets), str(tmp_path)], capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split()[-1] == "False"
    assert {path.name for path in tmp_path.iterdir()} >= {"sky.exr", "ahead-0.ktx2"}  # its tiny bake ran


def test_a_cube_cached_with_one_filter_leaves_the_other_cold(tmp_path):
    """A module counts as cached for an asset only when the kernels its settings select are:
    after a bilinear cube the area filter's first compile is announced and compiled ahead."""
    scene = _scene(tmp_path / "scene")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), TEXBAKE_COMPILE_AHEAD="off")
    baked = subprocess.run([sys.executable, "-m", "texbake.cli", "cube", str(scene.parent / "sky.exr"), "-o",
                            str(tmp_path / "sky.ktx2"), "--filter", "bilinear", "--size", "8", "--no-mips"],
                           capture_output=True, text=True, env=env)
    assert baked.returncode == 0, baked.stderr
    code = ("from texbake.bakers.cube import CubeSpec\nfrom texbake.kernels import assets_cold_modules, cold_modules\n"
            "print(cold_modules(['resample']), [assets_cold_modules([('cube', CubeSpec(input='x', filter=f))])[1]"
            " for f in ('bilinear', 'area')])")
    check = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    expected = "[] [['halves', 'mips'], ['halves', 'mips', 'resample']]"
    assert check.stdout.split("\n")[0] == expected, check.stdout + check.stderr


def test_the_cache_folders_are_numbas_own_and_found_without_importing_numba(tmp_path):
    """``numba_cache_folder`` works out numba's folder for a kernel module as numba does, so
    that a first run's cold check (and so its second process) comes before numba's import."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    code = ("import sys\nfrom texbake.bakers.cube import CubeSpec\nfrom texbake.kernels import assets_cold_modules\n"
            "assets_cold_modules([('cube', CubeSpec(input='x'))])\nprint('numba' in sys.modules)\n"
            "from texbake.kernels import halves, numba_cache_folder, resample\n"
            "print(all(numba_cache_folder(k.py_func.__code__.co_filename) == k._cache._cache_path"
            " for k in (halves._to_float_bits, resample._area, resample._footprint_sum)))")
    check = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert check.stdout.split() == ["False", "True"], check.stdout + check.stderr
    # set empty, numba caches beside the sources: a copy of the package, so that nothing is
    # written into the source tree
    import shutil

    import texbake

    shutil.copytree(Path(texbake.__file__).parent, tmp_path / "copy" / "texbake",
                    ignore=shutil.ignore_patterns("__pycache__"))
    env = dict(os.environ, NUMBA_CACHE_DIR="", PYTHONPATH=str(tmp_path / "copy"))
    check = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120,
                           cwd=tmp_path)
    assert check.stdout.split() == ["False", "True"], check.stdout + check.stderr


def test_the_kernels_that_say_an_asset_is_cached_are_kernels_of_their_module():
    """A name that no longer exists would leave its module cold for ever (a second process
    and a notice at every run)."""
    import importlib

    from texbake.bakers.cube import CubeSpec
    from texbake.bakers.noise3d import Noise3DSpec
    from texbake.kernels import asset_entry_kernels

    specs = [("cube", CubeSpec(input="x", filter=f, specular=s, estimator=e, sh=h, irradiance=r))
             for f in ("area", "bilinear", "nearest") for s in ("none", "ggx") for e in ("adaptive", "sampled")
             for h in ("", "x.json") for r in ("", "x.ktx2")]
    specs += [("noise3d", Noise3DSpec(noise=n)) for n in ("perlin", "simplex")]
    named = {(module, name) for asset_type, spec in specs
             for module, names in asset_entry_kernels(asset_type, spec).items() for name in names}
    assert {module for module, _ in named} == {"resample", "ggx", "noise"}
    for module, name in named:
        kernel = getattr(importlib.import_module(f"texbake.kernels.{module}"), name)
        assert hasattr(kernel, "py_func") and kernel.py_func.__name__ == name


def test_a_wait_inside_a_compile_runs_no_tiny_bake(tmp_path):
    """A callee's lookup happens while numba types its caller: a tiny bake compiled there
    failed to type numpy's own functions (and the real bake of that asset after it), so such
    a wait only waits."""
    import threading

    from numba import types as nb
    from numba.core import event

    from texbake import warmup

    dispatcher, module = _stand_in_module()
    status = tmp_path / warmup.COMPILING_FILE
    status.write_text(warmup._specialisation(dispatcher, (nb.int64,)))
    helper = type("Helper", (), {"poll": lambda self: None})()
    entries = [{"type": "brdf_lut", "fields": {}, "suffix": ".ktx2"}, {"type": "cube", "fields": {}, "suffix": ".ktx2"}]
    while_waiting = warmup._WhileWaiting(entries, tmp_path / "bake")

    def finish():
        time.sleep(0.3)
        dispatcher._cache.held[(nb.int64,)] = "compiled there"
        status.write_text("")

    threading.Thread(target=finish).start()
    with warmup._sharing_compiles(helper, status, [module], while_waiting):
        with event.trigger_event("numba:compile", data={"dispatcher": dispatcher, "args": (), "return_type": None}):
            assert dispatcher._cache.load_overload((nb.int64,), None) == "compiled there"
    assert len(while_waiting.pending) == 1
