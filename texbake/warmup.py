"""``texbake warmup``: compile every kernel into numba's cache ahead of the first real run.

A first run in a fresh environment spends most of its time compiling (numba caches the
machine code afterwards, in ``NUMBA_CACHE_DIR``).  Container images and farm workers can
pay that once at build time: ``RUN texbake warmup`` in a Dockerfile.  Warming up bakes
tiny versions of every asset kind with the settings that select separate kernels (each
cube filter and lat-long preset, the GGX chain with both estimators, SH9 and irradiance,
each noise basis and material, each normal-map kernel, the BRDF table) through the same
code path as the CLI, in a temporary folder that is removed afterwards.

A first run without a warm-up compiles on one core while the other idles: most of a cube's
compilation is the area filter's, which comes first.  ``compiling_ahead`` starts a second
process meanwhile.  When the bake compiles the area filter, that process first compiles the
filter's per-texel helpers, which the bake meets after the filter's tables and first pass;
then it bakes tiny versions of the same assets with the cube filter left out (the cubes'
later stages first, the other assets last first), so that the mips, the GGX chain, SH9 and
the other assets' kernels are in numba's cache by the time the bake reaches them.  The
adaptive GGX chain it compiles by signature from its last kernel, while the bake meets it from
its first; and it waits for, or leaves out, what the bake names as compiling in a file of its
own, as the bake does for it.  A kernel it
is compiling when the bake needs it, the bake waits for (``_sharing_compiles``), and meanwhile,
outside any compile of its own, bakes the tiny versions of the assets other than cubes itself,
in its order (``_WhileWaiting``);
the kernels with a numpy way to the same bits (the half-float conversions, small cube mips) take
it meanwhile (``kernels._jit.compiled_elsewhere``), and the second process compiles them last.
It writes nothing but numba's cache (whose files numba replaces atomically) and, in its own
folder, a note of what it is compiling.  It is stopped when the bake ends, except after a
finished bake on a terminal (``finish``): then it goes on alone, detached from the terminal and at
the lowest priority, through what it had left (what it compiles last, the bake took numpy's
way to, so a later run compiled it), removes its folder and exits.  A killed bake's dies with it.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import typing
from pathlib import Path

import numpy as np

from . import _module_command

#: ``off`` keeps first runs from compiling ahead in a second process.
AHEAD_VARIABLE = "TEXBAKE_COMPILE_AHEAD"
#: How long the bake waits for the process compiling ahead to stop by itself when it ends.
STOP_GRACE_SECONDS = 0.05
#: What tells the process compiling ahead to go on alone after the bake (``compiling_ahead``'s
#: ``finish``), and what the kernel sends it when the bake's process exits: numbered in the
#: order its handlers must run in.
#: (None where there are no such signals: it is stopped then, as before.)
FINISH_SIGNAL = getattr(signal, "SIGUSR1", None)
PARENT_EXIT_SIGNAL = getattr(signal, "SIGUSR2", None)
#: How long the bake, handing over, looks for the process having ended instead.
HANDOVER_CHECK_SECONDS = 0.01
#: The file in its folder where the process compiling ahead names the kernels it is compiling.
COMPILING_FILE = "compiling"
#: The one where the bake names those it is compiling.
BAKE_COMPILING_FILE = "compiling-bake"
#: The longest the bake waits for the process compiling ahead to finish a kernel it needs.
SHARED_WAIT_SECONDS = 30.0
#: How long after that the bake looks for the kernel's file in numba's cache.
SAVE_WAIT_SECONDS = 1.0
#: How the compiling file names a specialisation whose compile has ended and whose cache file
#: numba is writing (it writes it just after the compile's event ends).
SAVING_PREFIX = "saving "


def _cases(folder: Path) -> list:
    """``(asset type, spec fields, output)`` covering every kernel specialisation users reach."""
    cases = []
    for latlong in ("openexr", "gltf", "cmft"):
        for filter_name in ("area", "bilinear", "nearest"):
            cases.append(("cube", {"input": str(folder / "sky.exr"), "size": 8, "filter": filter_name,
                                   "latlong": latlong}, folder / f"cube-{latlong}-{filter_name}.ktx2"))
    cases.append(("cube", {"input": str(folder / "sky.exr"), "size": 8}, folder / "cube.exr"))
    cases.append(("cube", {"input": str(folder / "sky.exr"), "size": 8, "format": "bc6h"}, folder / "cube-bc6h.ktx2"))
    for estimator in ("adaptive", "sampled"):
        cases.append(("cube", {"input": str(folder / "sky.exr"), "size": 16, "specular": "ggx", "min_face": 4,
                               "estimator": estimator, "samples": 16, "sh": str(folder / f"{estimator}.json"),
                               "irradiance": str(folder / f"{estimator}-irr.ktx2"), "irradiance_size": 4},
                      folder / f"ggx-{estimator}.ktx2"))
    for noise in ("perlin", "simplex"):
        for fractal in ("fbm", "turbulence", "ridged"):
            cases.append(("noise3d", {"noise": noise, "size": 8, "fractal": fractal, "mips": True},
                          folder / f"{noise}-{fractal}.ktx2"))
    for material in ("wood", "marble"):
        cases.append(("noise3d", {"material": material, "size": 8}, folder / f"{material}.ktx2"))
    for kernel in ("central", "sobel", "scharr", "prewitt"):
        cases.append(("normalmap", {"input": str(folder / "height.png"), "kernel": kernel},
                      folder / f"normal-{kernel}.png"))
    cases.append(("normalmap", {"input": str(folder / "height.png"), "format": "rg8", "mips": True},
                  folder / "normal.ktx2"))
    cases.append(("brdf_lut", {"size": 8, "samples": 16}, folder / "lut.ktx2"))
    return cases


def warm_up(progress=None) -> dict:
    """Bake every case once (compiling what numba has not cached); return seconds per asset type.

    Parameters
    ----------
    progress : callable, optional
        Called with one line per asset type as it finishes.

    Returns
    -------
    dict
        Asset type -> seconds spent (compilation dominates on a cold cache).
    """
    import OpenEXR

    from .bakers import spec_class
    from .bakers.common import spec_from_mapping
    from .demo import rock, sky
    from .formats.image import write_image
    from .kernels import halves, resample
    from .kernels._jit import kernels_for_every_size
    from .pipeline import run_asset

    seconds = {}
    with tempfile.TemporaryDirectory(prefix="texbake-warmup-") as name, kernels_for_every_size():
        folder = Path(name)
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     {"RGB": sky(32, 64)}).write(str(folder / "sky.exr"))
        write_image(folder / "height.png", np.rint(rock(32) * 65535).astype(np.uint16)[..., None])
        for asset_type, fields, output in _cases(folder):
            start = time.perf_counter()
            run_asset(asset_type, spec_from_mapping(spec_class(asset_type), fields), output)
            seconds[asset_type] = seconds.get(asset_type, 0.0) + time.perf_counter() - start
        # the area filter's pole tables' builder, which a single bake never asks for, and the
        # half floats' widening, which these bakes' float inputs do not need
        start = time.perf_counter()
        resample.compile_area_ahead()
        halves.compile_ahead()
        seconds["cube"] = seconds.get("cube", 0.0) + time.perf_counter() - start
        for asset_type, spent in seconds.items():
            if progress:
                progress(f"texbake: warmup: {asset_type} kernels ready ({spent:.1f} s)")
    return seconds


def _tiny_fields(asset_type: str, fields: dict, folder: Path) -> dict:
    """An asset's Spec fields for a tiny bake that selects the same kernels."""
    tiny = dict(fields)
    if asset_type == "cube":
        tiny.update(input=str(folder / "sky.exr"), size=16 if fields.get("specular", "none") != "none" else 8,
                    min_face=min(int(fields.get("min_face", 4)), 4), samples=16, irradiance_size=4)
        for key in ("sh", "irradiance"):
            if fields.get(key):
                tiny[key] = str(folder / f"ahead-{key}{Path(fields[key]).suffix}")
    elif asset_type == "noise3d":
        # the smallest volume each period fits in (sizes and periods are per axis)
        period = fields.get("period", 4)
        tiny["size"] = [max(8, int(p)) for p in period] if isinstance(period, (list, tuple)) else max(8, int(period))
    elif asset_type == "normalmap":
        tiny["input"] = str(folder / "height.png")
    elif asset_type == "brdf_lut":
        tiny.update(size=8, samples=16)
    return tiny


def _plan_entries(assets) -> list:
    """``assets`` as ``compiling_ahead`` hands them to its process: JSON-ready asset type,
    Spec fields and output suffix, in the order the bake meets them."""
    import dataclasses

    return [{"type": asset_type, "fields": dataclasses.asdict(spec), "suffix": Path(str(output)).suffix}
            for asset_type, spec, output in assets]


def _available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class AheadPlan(typing.NamedTuple):
    """What a first run's second process does (``ahead_plan``)."""

    #: Whether it starts at all.
    start: bool
    #: Whether it compiles the area filter's per-texel helpers first (``kernels.compile_lanes``).
    area_helpers: bool
    #: The kernel modules the assets need that are not in numba's cache.
    cold: tuple
    #: Whether a cube with the area filter is among the assets.
    area: bool


def ahead_plan(assets) -> AheadPlan:
    """Whether ``compiling_ahead(assets)`` starts a second process, and what it compiles.

    It starts when some kernels are not cached, with two cores or more, not turned off, and
    when the process would compile something before the bake needs it (the bake is busy
    compiling the cube filter first, or meets several kinds of asset in turn).

    Parameters
    ----------
    assets : list of tuple
        As for ``compiling_ahead``.

    Returns
    -------
    AheadPlan
    """
    from .kernels import assets_cold_modules, compile_lanes

    cold = tuple(assets_cold_modules(assets)[1])
    area = any(filters_by_area(asset_type, spec) for asset_type, spec, _ in assets)
    if os.environ.get(AHEAD_VARIABLE, "").lower() in ("off", "0", "no", "false") or _available_cores() < 2:
        return AheadPlan(False, False, cold, area)
    ahead = set(cold) - {"resample"}
    start = bool(ahead) and ("resample" in cold or len({asset_type for asset_type, _, _ in assets}) > 1)
    return AheadPlan(start, start and compile_lanes(cold, area)[2], cold, area)


def filters_by_area(asset_type: str, spec) -> bool:
    """Whether an asset (its Spec, or the Spec's fields) is a cube with the area filter.

    Parameters
    ----------
    asset_type : str
        The asset's type.
    spec : Spec or dict
        Its Spec, or the Spec's fields.

    Returns
    -------
    bool
    """
    filter_name = spec.get("filter") if isinstance(spec, dict) else getattr(spec, "filter", None)
    return asset_type == "cube" and filter_name == "area"


@contextlib.contextmanager
def compiling_ahead(assets, plan: AheadPlan | None = None, finish: bool = False):
    """While the body bakes ``assets``, compile their later kernels in a second process.

    Parameters
    ----------
    assets : list of tuple
        ``(asset type, Spec, output path)`` in the order the body bakes them.
    plan : AheadPlan, optional
        ``ahead_plan(assets)``, when the caller has it already.
    finish : bool
        When the body ends without an exception, let the process finish its kernels on its own
        (the CLI's on a terminal, whose user is back at the prompt meanwhile), rather than stop it.

    Yields
    ------
    bool
        Whether a second process is compiling.

    Notes
    -----
    Only on a first run (some of the kernels not in numba's cache), with two cores or more,
    and unless ``TEXBAKE_COMPILE_AHEAD=off``.  The process runs at a lower priority, writes
    its tiny bakes into a temporary folder, and is stopped when the body ends (this process
    removes the folder) unless ``finish`` lets it go on (it removes the folder when done); if
    this process is killed, it removes the folder and exits (on Linux).
    """
    import shutil

    helper = folder = announcer = None
    baked = False
    if plan is None:
        plan = ahead_plan(assets)
    if assets and plan.start:
        try:
            folder = tempfile.mkdtemp(prefix="texbake-ahead-")
            # a field JSON cannot hold goes as text: at worst that tiny bake fails and is skipped
            request = json.dumps({"parent": os.getpid(), "folder": folder, "assets": _plan_entries(assets),
                                  "area_helpers": plan.area_helpers}, default=str).encode()
            helper = subprocess.Popen([*_module_command("texbake.warmup"), "--ahead"], stdin=subprocess.PIPE,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                      env=dict(os.environ, NUMBA_NUM_THREADS="1"))
            helper.stdin.write(request)
            helper.stdin.close()
        except OSError:  # no folder or process to spare: the bake compiles everything itself, as without
            if helper is not None:
                helper.kill()
                helper.wait()
            helper = None
    if helper is not None:
        # (imports numba: only where a second process compiles)
        from .kernels._jit import compiled_elsewhere
    try:
        with contextlib.ExitStack() as sharing:
            if helper is not None:
                import importlib

                compiled_elsewhere(True)
                modules = [importlib.import_module(f"{__package__}.kernels.{name}") for name in plan.cold]
                sharing.enter_context(_sharing_compiles(helper, Path(folder) / COMPILING_FILE, modules,
                                                        _WhileWaiting(_plan_entries(assets), Path(folder) / "bake")))
                # and the other way round: that process waits for, or leaves out, what the bake is compiling
                announcer = _announce_compiles(Path(folder) / BAKE_COMPILING_FILE)
            yield helper is not None
        baked = True
    finally:
        if helper is not None:
            from numba.core import event

            compiled_elsewhere(False)
            if announcer is not None:
                event.unregister("numba:compile", announcer)
            if finish and baked and FINISH_SIGNAL is not None and helper.poll() is None:
                # it takes the handover when next in Python, before the signal that this
                # process has exited (a lower number: Python runs pending handlers in order)
                helper.send_signal(FINISH_SIGNAL)
                try:
                    # one that was ending anyway, and missed the handover, leaves its folder here
                    helper.wait(timeout=HANDOVER_CHECK_SECONDS)
                except subprocess.TimeoutExpired:
                    folder = None
            else:
                # at once: what it has not compiled yet is of no use now.  SIGTERM first, which
                # it answers between two Python steps by removing the cache file numba may be
                # writing (numba replaces cache files atomically, but a killed writer leaves its
                # temporary); SIGKILL if it is inside a long LLVM call instead, where it writes none
                helper.terminate()
                try:
                    helper.wait(timeout=STOP_GRACE_SECONDS)
                except subprocess.TimeoutExpired:
                    helper.kill()
                    helper.wait()
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)


def _specialisation(dispatcher, argument_types) -> str:
    """A kernel's specialisation as the two processes name it to each other."""
    function = dispatcher.py_func
    return f"{function.__module__}.{function.__qualname__}{tuple(argument_types)}"


def _named_in(status: Path, name: str, saving: bool = False) -> bool:
    """Whether the other process's ``_announce_compiles`` file names ``name`` as compiling
    (or, with ``saving``, as being saved)."""
    try:
        lines = status.read_text().split("\n")
    except OSError:
        return False
    return name in lines or (saving and SAVING_PREFIX + name in lines)


def _announce_compiles(path: Path):
    """Keep ``path`` naming the specialisations this process is compiling, one a line (callers
    first), for ``_sharing_compiles`` in the other process, and after them, until the next
    compile event, the one that ended last, as being saved (``SAVING_PREFIX``): numba writes a
    kernel's cache file just after its compile event ends, and a bake that looked it up between
    the two compiled it again (the BRDF table's kernel in the demo scene, 0.4 s at the end of a
    first run).  Returns the numba event listener."""
    from numba.core import event

    compiling = []
    saving = []

    def write():
        with contextlib.suppress(OSError):
            temporary = path.with_name(path.name + ".new")
            temporary.write_text("\n".join(compiling + [SAVING_PREFIX + name for name in saving]))
            os.replace(temporary, path)

    class Announcer(event.Listener):
        def on_start(self, ev):
            saving.clear()
            compiling.append(_specialisation(ev.data["dispatcher"], ev.data["args"]))
            write()

        def on_end(self, ev):
            saving[:] = [compiling.pop()]
            write()

    announcer = Announcer()
    event.register("numba:compile", announcer)
    return announcer


class _WhileWaiting:
    """What the bake runs itself, one at a time, while it waits for the process compiling
    ahead (``_sharing_compiles``) outside any compile (a callee's lookup while numba types its
    caller only waits): the tiny bakes (``_bake_tiny``) of the scene's assets other than cubes,
    in the bake's order: in a scene it waited for the GGX chain for about 3 s, then compiled
    these assets' kernels after it, while that process takes them last first.  (The texels'
    solid angles, which it compiled first, are the area filter's own kernel now.)"""

    def __init__(self, entries: list, folder: Path):
        self.pending = [entry for entry in entries if entry["type"] != "cube"]
        self.folder = folder
        self.done: set = set()
        self.running = False
        self.baked = 0

    def run_one(self) -> bool:
        """Bake the next one, unless none is left or one is running (a kernel it waits for);
        False when nothing was run."""
        if self.running or not self.pending:
            return False
        import contextvars

        from .kernels._jit import numba

        self.running = True
        threads = numba.get_num_threads()
        # one thread: the wait holds numba's compiler lock, which the pool's threads would wait for
        numba.set_num_threads(1)
        try:
            entry = self.pending.pop(0)
            if not self.baked:
                self.folder.mkdir(exist_ok=True)
                # in a context of its own: its inputs and outputs must not join the output
                # transaction of the asset the bake is writing (``formats.atomic``)
                contextvars.Context().run(_write_plain_inputs, self.folder, {e["type"] for e in self.pending + [entry]})
            self.baked += 1
            contextvars.Context().run(_bake_tiny, entry, self.folder / f"bake-{self.baked}{entry['suffix']}",
                                      self.folder, self.done)
        except Exception:  # noqa: BLE001 - no folder or inputs: the bake compiles them in turn, as before
            pass
        finally:
            numba.set_num_threads(threads)
            self.running = False
        return True


@contextlib.contextmanager
def _sharing_compiles(helper, status: Path, modules, while_waiting: _WhileWaiting | None = None):
    """While the body bakes, a kernel of ``modules`` that is not in numba's cache when the bake
    needs it, but that the process compiling ahead (``helper``) is compiling right then, is
    waited for and loaded, not compiled a second time: the bake met the area filter's
    refinement (1.5-2.5 s of compiling) a fraction of a second before the other process had it
    cached, and compiled it again, and in a scene the two met the GGX chain's kernels at the
    same time.  Waiting costs the bake no more than compiling would, and leaves that process
    free for its next kernels.  The wait ends when that process moves on or ends, or after
    SHARED_WAIT_SECONDS; meanwhile, unless the lookup is inside another compile, the bake runs
    ``while_waiting``'s tiny bakes, one at a time.

    The hook is numba's cache lookup, which a dispatcher makes before compiling (a private
    API: without it the bake compiles them itself, as before).  ``kernels._jit.compiled_or_cached``
    asks the cache unhooked: the kernels with a numpy way take it rather than wait."""
    import threading

    from numba.core import event
    from numba.core.sigutils import normalize_signature

    # how many compiles each thread is inside: a tiny bake run within one (a callee's lookup
    # while numba types its caller) failed to type numpy's own functions; it runs only where
    # the wait is for a kernel the bake called, outside any compile
    nesting = threading.local()

    class Nesting(event.Listener):
        def on_start(self, ev):
            nesting.depth = getattr(nesting, "depth", 0) + 1

        def on_end(self, ev):
            nesting.depth -= 1

    def outside_compiles():
        return not getattr(nesting, "depth", 0)

    listener = Nesting()
    event.register("numba:compile", listener)
    patched = []
    for module in modules:
        for dispatcher in list(vars(module).values()):
            cache = getattr(dispatcher, "_cache", None)
            original = getattr(cache, "load_overload", None)
            if original is None or not hasattr(dispatcher, "py_func") or "load_overload" in vars(cache):
                continue

            def load_overload(sig, target_context, original=original, dispatcher=dispatcher):
                loaded = original(sig, target_context)
                name = _specialisation(dispatcher, normalize_signature(sig)[0]) if loaded is None else None
                if name is not None and _named_in(status, name, saving=True):
                    deadline = time.monotonic() + SHARED_WAIT_SECONDS
                    while helper.poll() is None and _named_in(status, name) and time.monotonic() < deadline:
                        if while_waiting is None or not outside_compiles() or not while_waiting.run_one():
                            time.sleep(0.02)
                    # numba writes the cache file just after its compile event ends
                    deadline = min(deadline, time.monotonic() + SAVE_WAIT_SECONDS)
                    loaded = original(sig, target_context)
                    while loaded is None and helper.poll() is None and time.monotonic() < deadline:
                        time.sleep(0.02)
                        loaded = original(sig, target_context)
                return loaded

            cache.load_overload = load_overload
            patched.append(cache)
    try:
        yield
    finally:
        event.unregister("numba:compile", listener)
        for cache in patched:
            del cache.load_overload


def _remove_open_temporaries() -> None:
    """Remove the temporaries numba's cache writer has open in this process (``<cache
    file>.tmp.<uuid>``, renamed over the cache file once written): this process is about to
    exit, and they would stay behind as garbage."""
    fds = Path("/proc/self/fd")
    with contextlib.suppress(OSError):
        for fd in fds.iterdir():
            with contextlib.suppress(OSError):
                target = os.readlink(fd)
                name = os.path.basename(target)
                if ".tmp." in name and name.split(".tmp.", 1)[0].endswith((".nbi", ".nbc")):
                    os.unlink(target)


#: Whether the process compiling ahead goes on alone after the bake (``FINISH_SIGNAL``).
_FINISHING = [False]


def _set_parent_death_signal(number: int) -> None:
    """The signal the kernel sends this process when its parent exits (0: none; Linux only)."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, number)  # PR_SET_PDEATHSIG


def _die_with_parent(parent: int, folder: str) -> None:
    """Remove ``folder`` and exit when ``parent`` dies (asked of the kernel, on Linux) or
    has died already, or the terminal hangs up: a bake killed outright leaves no process and no
    folder behind.  Unless the bake handed the rest over first (``FINISH_SIGNAL``): then go on,
    detached from its terminal (whose hang-up or interrupt is not for this process any more) and
    at the lowest priority."""
    import shutil

    def stop(*_):
        _remove_open_temporaries()
        shutil.rmtree(folder, ignore_errors=True)
        os._exit(0)

    def parent_exited(*_):
        if not _FINISHING[0]:
            stop()

    def take_over(*_):
        _FINISHING[0] = True
        _set_parent_death_signal(0)
        with contextlib.suppress(OSError):
            os.setsid()
        with contextlib.suppress(OSError, AttributeError):
            os.nice(19)

    signal.signal(signal.SIGTERM, stop)
    if hasattr(signal, "SIGHUP"):
        # a closed terminal hangs up its process group, this process with the bake
        signal.signal(signal.SIGHUP, stop)
    if FINISH_SIGNAL is not None:
        signal.signal(FINISH_SIGNAL, take_over)
        signal.signal(PARENT_EXIT_SIGNAL, parent_exited)
    _set_parent_death_signal(PARENT_EXIT_SIGNAL or signal.SIGTERM)
    if os.getppid() != parent:
        stop()


def _faces_unfiltered(pano, size, *args, out=None, **kwargs):
    """Stands in for the cube filter in the process compiling ahead: the faces' type, not their values."""
    faces = out if out is not None else np.empty((6, size, size, pano.shape[2]), np.float32)
    faces[...] = 0.5
    return faces


def _write_plain_inputs(folder: Path, asset_types) -> None:
    """The tiny bakes' inputs, for those of ``asset_types`` that read one, made with numpy
    alone: the demo's rock is Perlin noise, and making it compiled the noise kernel (about a
    second) before anything else here, whether the scene had noise or not.  Their content
    selects no kernel (the cube filter is left out, its faces are constant)."""
    import OpenEXR

    from .formats.image import write_image

    if "cube" in asset_types:
        sky = np.empty((32, 64, 3), np.float32)
        sky[...] = np.linspace(0.1, 2.0, 32, dtype=np.float32)[:, None, None]
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     {"RGB": sky}).write(str(folder / "sky.exr"))
    if "normalmap" in asset_types:
        y, x = np.mgrid[0:32, 0:32] * (2.0 * np.pi / 32)
        height = 0.5 + 0.25 * (np.sin(x) + np.cos(2.0 * y))
        write_image(folder / "height.png", np.rint(height * 65535).astype(np.uint16)[..., None])


class _Parent:
    """The bake as ``_sharing_compiles`` in the process compiling ahead sees it: running while
    it is this process's parent."""

    def __init__(self, pid: int | None):
        self.pid = pid

    def poll(self):
        return None if self.pid and os.getppid() == self.pid else 0


def compile_ahead(assets: list, folder, area_helpers: bool = False, parent: int | None = None) -> None:
    """Bake tiny versions of ``assets`` (``_plan_entries``) in ``folder`` with the cube
    filter left out: what ``compiling_ahead``'s process runs.  An asset whose tiny version
    fails is skipped: the bake compiles its kernels itself.

    With ``area_helpers`` the area filter's per-texel helpers come first
    (``resample.compile_area_ahead``).  Then cubes, in the bake's order: the bake meets their
    later stages right after compiling the filter (and waits for what this process is compiling
    then, ``_sharing_compiles``), except for the adaptive GGX chain, which this process takes
    last kernel first (``ggx.compile_chain_ahead``).  The other assets follow last first, so
    that the bake, reaching them in its order, and this process, in the opposite one, compile
    different kernels.  With ``parent`` (the bake's pid), a kernel the bake is compiling this
    process waits for, and one of the GGX chain it leaves out."""
    import importlib

    from numba.core import event

    from .kernels import COMPILE_SECONDS, resample
    from .kernels._jit import kernels_for_every_size

    with contextlib.suppress(OSError, AttributeError):
        os.nice(5)
    resample.resample_faces = _faces_unfiltered
    folder = Path(folder)
    announcer = _announce_compiles(folder / COMPILING_FILE)
    try:
        with contextlib.ExitStack() as sharing:
            sharing.enter_context(kernels_for_every_size())
            if parent:
                modules = [importlib.import_module(f"{__package__}.kernels.{name}") for name in COMPILE_SECONDS]
                sharing.enter_context(_sharing_compiles(_Parent(parent), folder / BAKE_COMPILING_FILE, modules))
            _compile_in_turn(assets, folder, area_helpers, folder / BAKE_COMPILING_FILE if parent else None)
    finally:
        event.unregister("numba:compile", announcer)
        # nothing is compiling here any more (and its folder keeps only the tiny inputs)
        with contextlib.suppress(OSError):
            (folder / COMPILING_FILE).unlink()


def _bake_tiny(entry: dict, output: Path, folder: Path, done: set) -> None:
    """Bake the tiny version of one of ``_plan_entries``' assets into ``output``, reading the
    inputs ``_write_plain_inputs`` made in ``folder``: not one whose tiny fields are in
    ``done`` already, and not one that fails (the bake meets, and reports, any real problem)."""
    from .bakers import spec_class
    from .bakers.common import spec_from_mapping
    from .pipeline import run_asset

    try:
        fields = _tiny_fields(entry["type"], entry["fields"], folder)
        key = json.dumps([entry["type"], fields, entry["suffix"]], sort_keys=True, default=str)
        if key in done:
            return
        done.add(key)
        run_asset(entry["type"], spec_from_mapping(spec_class(entry["type"]), fields), output)
    except Exception:  # noqa: BLE001 - see above
        return


def _adaptive_chain(entry: dict) -> bool:
    fields = entry["fields"]
    return entry["type"] == "cube" and fields.get("specular") == "ggx" and fields.get("estimator") == "adaptive"


def _compile_in_turn(assets: list, folder: Path, area_helpers: bool, bake_status: Path | None = None) -> None:
    from .kernels import halves, resample
    from .kernels._jit import numpy_way_for

    if area_helpers:
        # first: the bake meets them once it has compiled the filter's tables and first pass
        with contextlib.suppress(Exception):
            # (not the pole tables' reader and builder: the process would still be compiling them
            # as the bake runs its kernels, on the core they would use)
            resample.compile_area_ahead(builder=False)
    bake_on_chain = False
    if any(_adaptive_chain(entry) for entry in assets):
        from .kernels import ggx

        with contextlib.suppress(Exception):
            bake_on_chain = bool(ggx.compile_chain_ahead(None if bake_status is None else (
                lambda kernel, types: _named_in(bake_status, _specialisation(kernel, types), saving=True))))
    cubes = [entry for entry in assets if entry["type"] == "cube"]
    others = [entry for entry in assets if entry["type"] != "cube"][::-1]
    # with the bake on the chain's first kernels, a tiny cube would wait for them (0.3 s in the
    # demo scene): the other assets first then, which the bake meets after its cubes
    ordered = others + cubes if bake_on_chain else cubes + others
    _write_plain_inputs(folder, {entry["type"] for entry in ordered})
    done = set()
    # the bake takes numpy's way to the half floats meanwhile: compiled last, with the rest below
    with numpy_way_for(halves._to_half_bits, halves._to_float_bits):
        for index, entry in enumerate(ordered):
            _bake_tiny(entry, folder / f"ahead-{index}{entry['suffix']}", folder, done)
    # last: the bake converts half floats, and sums the area filter's blocks, with numpy
    # meanwhile (``_jit.compiled_elsewhere``), so these are for the runs after it, at the
    # lowest priority: the bake is running its kernels by then, on both cores
    with contextlib.suppress(OSError, AttributeError):
        os.nice(19)
    with contextlib.suppress(Exception):
        halves.compile_ahead()
    if area_helpers:
        with contextlib.suppress(Exception):
            resample.compile_block_statistics_ahead()
            # and the pole tables' reader, the big panoramas' prefetch and the tall texels' sums,
            # which a first bake of the demo's sizes does without
            resample.link_pole_reader()
            resample.link_prefetch()
            resample.link_tall_sums()


if __name__ == "__main__" and sys.argv[1:] == ["--ahead"]:
    import shutil

    _plan = json.loads(sys.stdin.read())
    _die_with_parent(_plan["parent"], _plan["folder"])
    compile_ahead(_plan["assets"], _plan["folder"], _plan.get("area_helpers", False), _plan["parent"])
    if _FINISHING[0]:
        # the bake handed its folder over with the rest (while it runs, it bakes in it)
        shutil.rmtree(_plan["folder"], ignore_errors=True)
