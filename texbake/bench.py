"""What accuracy costs in time: every quality setting's measured error and time, peers side by side.

Run as ``texbake bench [--quick] [-o DIR] [--update-docs]`` (or
``python benchmarks/accuracy_vs_time.py``, a wrapper).  Writes ``accuracy-vs-time.md``
(tables), ``accuracy-vs-time.png`` (error vs time) and ``accuracy-vs-time.json`` into
DIR, default ``./texbake-bench/`` (``~/.cache/texbake/bench`` when the working folder is in
the source checkout); never into the source tree unless ``-o`` names a folder there or
``--update-docs`` asks for ``docs/`` and the README's summary (maintainers, from a
checkout).  Times are medians of several runs after a warm-up
(numba compilation is excluded and reported separately where it matters).

References
----------
cube      the texel means of the panorama (piecewise constant, as stored) over
          each texel's footprint, converged by nearest-sampling an S-times finer
          cube and averaging it down by solid angle; errors are solid-angle
          weighted relative RMS and max relative to the largest reference value.
noise3d   float32 vs float64 accumulation of the same octaves.
normalmap the analytic normal of the noise-free height field.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

# ----------------------------------------------------------------------------- metrics


def weighted_relative_rms(values, reference, weights) -> float:
    """sqrt(sum w (x - r)^2) / sqrt(sum w r^2), weights broadcast over channels."""
    values, reference = np.asarray(values, float), np.asarray(reference, float)
    w = np.broadcast_to(np.asarray(weights, float), values.shape)
    return float(np.sqrt((w * (values - reference) ** 2).sum()) / np.sqrt((w * reference**2).sum()))


def relative_max(values, reference) -> float:
    """max |x - r| / max |r|."""
    return float(np.abs(np.asarray(values, float) - reference).max() / np.abs(reference).max())


def angle_errors_degrees(normals, truth) -> np.ndarray:
    """Per-pixel angle between unit vector fields, degrees."""
    a = np.asarray(normals, float)
    b = np.asarray(truth, float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def median_time(function, repeats: int = 3, warmup: int = 1) -> float:
    """Median wall time of ``function()`` over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def interleaved_medians(functions: dict, repeats: int) -> dict:
    """Median wall time of each ``functions[name]()``, the cases taking turns in every round
    (after one warm-up round), so slow drifts of a shared machine hit all of them alike."""
    for function in functions.values():
        function()
    times = {name: [] for name in functions}
    for _ in range(repeats):
        for name, function in functions.items():
            start = time.perf_counter()
            function()
            times[name].append(time.perf_counter() - start)
    return {name: float(np.median(values)) for name, values in times.items()}


# ----------------------------------------------------------------------------- helpers


def _peer(name):
    try:
        return importlib.import_module(name), None
    except Exception as exc:  # a peer that fails to import is reported, not dropped
        return None, f"missing ({type(exc).__name__}: {str(exc).splitlines()[0][:80] if str(exc) else ''})"


def _machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba

    return {"cpu": cpu, "cores": os.cpu_count(), "numba_threads": numba.config.NUMBA_NUM_THREADS,
            "python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__,
            "platform": platform.platform()}


def _direction_grid(height, width):
    from texbake import conventions

    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    return np.stack(conventions.openexr_uv_to_dir(uu, vv), -1)


def smooth_panorama(height, width):
    d = _direction_grid(height, width)
    f = 2.0 + d[..., 0] + 0.5 * d[..., 1] ** 2 - 0.7 * d[..., 2] + 0.3 * np.sin(3 * d[..., 0] + 2 * d[..., 2])
    return np.stack([f, 0.8 * f, 1.2 * f], -1).astype(np.float32)


def sharp_panorama(height, width):
    """A sky with a sun of 2000 and landmarks, plus a lat-long checker."""
    from texbake.demo import sky

    pano = sky(height, width).astype(np.float64)
    rows, cols = np.meshgrid(np.arange(height) * 8 // height, np.arange(width) * 16 // width, indexing="ij")
    pano *= np.where((rows + cols) % 2 == 0, 1.0, 0.35)[..., None]
    return pano.astype(np.float32)


def _bake_faces(pano, size, filter_name, preset="openexr", out=None, refine=None):
    from texbake import conventions
    from texbake.kernels import resample, sphere

    options = {} if refine is None else {"refine": refine}
    return resample.resample_faces(pano, size, sphere.PRESET_IDS[preset], np.eye(3), conventions.FACE_MAJOR,
                                   conventions.FACE_U, conventions.FACE_V, 2.0 / size, 1.0 / size - 1.0, 1.0 / size,
                                   filter_name, out=out, **options)


def cube_reference(pano, size, supersample, preset="openexr"):
    """Converged texel means: nearest at size*S, then solid-angle box down S times."""
    from texbake.kernels import mips

    fine = _bake_faces(pano, size * supersample, "nearest", preset)
    levels = mips.cube_mip_chain(fine, int(supersample).bit_length())
    return levels[-1].astype(np.float64)


# ----------------------------------------------------------------------------- sections


def bench_cube(quick: bool) -> dict:
    from texbake.formats.ktx2 import encode_ktx2
    from texbake.formats.pixels import FORMATS, decode, encode
    from texbake.kernels import sphere
    from texbake.texture import Texture

    width = 256 if quick else 1024
    height = width // 2
    supersample = 4 if quick else 8
    sizes = {"W/8": width // 8, "W/4": width // 4, "W/pi": int(round(width / np.pi))}
    rows = []
    py360, py360_missing = _peer("py360convert")
    for pano_name, pano in (("smooth", smooth_panorama(height, width)), ("sharp", sharp_panorama(height, width))):
        for label, size in sizes.items():
            reference = cube_reference(pano, size, supersample)
            omega = sphere.texel_solid_angles(size)[None, :, :, None]
            for filter_name in ("nearest", "bilinear", "area"):
                faces = _bake_faces(pano, size, filter_name)
                seconds = median_time(lambda: _bake_faces(pano, size, filter_name), 3 if quick else 5)
                rows.append({"panorama": pano_name, "size": f"{size} ({label})", "method": f"texbake {filter_name}",
                             "seconds": seconds, "rel_rms": weighted_relative_rms(faces, reference, omega),
                             "rel_max": relative_max(faces, reference)})
            if py360 is not None:
                # py360convert's faces map to KTX order directly under the cmft preset (R L U D F B);
                # the cmft copy of the panorama is the same environment, so the reference is shared.
                ref_cmft = reference

                def e2c():
                    return py360.e2c(_to_cmft(pano), face_w=size, mode="bilinear", cube_format="dict")

                peer = e2c()
                faces = np.stack([peer[k] for k in ("R", "L", "U", "D", "F", "B")])
                rows.append({"panorama": pano_name, "size": f"{size} ({label})", "method": "py360convert e2c bilinear",
                             "seconds": median_time(e2c, 3 if quick else 5),
                             "rel_rms": weighted_relative_rms(faces, ref_cmft, omega),
                             "rel_max": relative_max(faces, ref_cmft)})
    real_seconds = {} if quick else _real_sky_seconds()
    rows.extend(_real_sky_accuracy(real_seconds, supersample))
    # storage formats: quantisation error of the area-filtered cube, and bytes
    pano = sharp_panorama(height, width)
    faces = _bake_faces(pano, sizes["W/4"], "area")
    format_rows = []
    omega = sphere.texel_solid_angles(sizes["W/4"])[None, :, :, None]
    for name in ("rgba32f", "rgba16f", "b10g11r11", "rgb9e5"):
        fmt = FORMATS[name]
        data, _ = encode(faces, fmt)
        back = decode(data, fmt)[..., :3]
        payload, _ = encode_ktx2(Texture("cube", [faces]), name)
        format_rows.append({"format": name, "rel_rms": weighted_relative_rms(back, faces, omega),
                            "rel_max": relative_max(back, faces), "bytes": len(payload)})
    speed = [] if quick else bench_cube_speed(real_seconds)
    memory = [] if quick else bench_cube_memory()
    return {"accuracy": rows, "formats": format_rows, "speed": speed, "memory": memory,
            "peers": {"py360convert": py360_missing or "installed"}}


#: The real photographs' face sizes (1024 x 512 panoramas) the cube section times and checks.
REAL_SKY_SIZES = {"W/4": 256, "W/8": 128}
#: What the cube section bakes each real photograph with at those sizes.
REAL_SKY_METHODS = {"texbake bilinear": {"filter_name": "bilinear"}, "texbake area": {"filter_name": "area"},
                    "texbake area, refinement off": {"filter_name": "area", "refine": 0.0}}


def _real_sky_seconds() -> dict:
    """Median seconds of each ``REAL_SKY_METHODS`` bake of each real photograph (upsampled to
    1024 x 512) at each ``REAL_SKY_SIZES`` size, the methods interleaved: one timing for the
    area-against-bilinear rows and the refinement's accuracy rows both."""
    seconds = {}
    for name, sky in real_skies().items():
        pano = _upsampled(sky, 1024)
        for label, size in REAL_SKY_SIZES.items():
            bakes = {method: (lambda options=options: _bake_faces(pano, size, **options))
                     for method, options in REAL_SKY_METHODS.items()}
            seconds[name, label] = interleaved_medians(bakes, 7)
    return seconds


def _real_sky_accuracy(real_seconds: dict, supersample: int) -> list:
    """What the area filter's refinement buys on the real photographs and what it costs:
    bilinear, area, and area with the refinement off, each against the converged reference,
    with their times from ``real_seconds`` (``_real_sky_seconds``)."""
    from texbake.kernels import sphere

    rows = []
    skies = real_skies()
    for (name, label), seconds in real_seconds.items():
        pano, size = _upsampled(skies[name], 1024), REAL_SKY_SIZES[label]
        reference = cube_reference(pano, size, supersample)
        omega = sphere.texel_solid_angles(size)[None, :, :, None]
        for method, options in REAL_SKY_METHODS.items():
            faces = _bake_faces(pano, size, **options)
            rows.append({"panorama": name, "size": f"{size} ({label})", "method": method,
                         "seconds": seconds[method], "rel_rms": weighted_relative_rms(faces, reference, omega),
                         "rel_max": relative_max(faces, reference)})
    return rows


def _to_cmft(pano):
    """The same environment as an openexr-preset panorama, stored under the cmft preset."""
    # openexr: u = 1/2 - lon/2pi; cmft: u = 1/2 + lon/2pi (lon = atan2(x, z)): mirror columns.
    return np.ascontiguousarray(pano[:, ::-1])


def bench_cube_speed(real_seconds: dict | None = None) -> list:
    """4096 x 2048 RGB float -> 6 x 1024^2, texbake vs py360convert, plus the whole CLI;
    ``real_seconds`` (``_real_sky_seconds``, timed when not given) for the real photographs."""
    from texbake.kernels import resample

    rng = np.random.default_rng(1)
    pano = sharp_panorama(2048, 4096)
    noise = rng.random((2048, 4096, 3), dtype=np.float32)
    rows = []
    resample._TABLES.clear()
    store = resample._STORE[0]
    resample.set_table_store(None)
    try:
        start = time.perf_counter()
        _bake_faces(pano, 1024, "bilinear")
        rows.append({"case": "texbake bilinear, first call (tables built)", "seconds": time.perf_counter() - start})
    finally:
        resample.set_table_store(store)
    # A fresh 75 MB output costs from 0.01 s to far more on a VM whose free pages are not yet
    # backed by the host; the reused-buffer row shows the kernel alone.
    buffer = np.empty((6, 1024, 1024, 3), np.float32)
    cases = {
        "bilinear": lambda: _bake_faces(pano, 1024, "bilinear"),
        "bilinear_reused": lambda: _bake_faces(pano, 1024, "bilinear", out=buffer),
        "area": lambda: _bake_faces(pano, 1024, "area"),
        "area_noise": lambda: _bake_faces(noise, 1024, "area"),
    }
    py360, missing = _peer("py360convert")
    opencv = py360 is not None and _py360_opencv(py360) is not None
    if py360 is not None:
        cases["py360"] = lambda: _py360_e2c(py360, pano, 1024, opencv=False)
    # interleaved, so every case sees the same machine state (this VM drifts by 2x over minutes)
    seconds = interleaved_medians(cases, 7)
    if opencv:
        # py360convert caches its sampler (coordinates, and OpenCV's maps) per size whatever
        # the configuration: a round of its own, after clearing it, pairs OpenCV's path with
        # texbake's bilinear as a script calling e2c repeatedly meets both
        _py360_clear(py360)
        paired = interleaved_medians({"bilinear": cases["bilinear"],
                                      "py360_opencv": lambda: _py360_e2c(py360, pano, 1024, opencv=True)}, 7)
        _py360_clear(py360)
        seconds["py360_opencv"], seconds["bilinear_opencv_round"] = paired["py360_opencv"], paired["bilinear"]
    bilinear, bilinear_reused, area = seconds["bilinear"], seconds["bilinear_reused"], seconds["area"]
    rows.append({"case": "texbake bilinear (tables cached)", "seconds": bilinear})
    rows.append({"case": "texbake bilinear (tables cached, output buffer reused)", "seconds": bilinear_reused})
    rows.append({"case": "texbake area, natural sky", "seconds": area, "vs_bilinear": area / bilinear})
    rows.append({"case": "texbake area, white noise", "seconds": seconds["area_noise"],
                 "vs_bilinear": seconds["area_noise"] / bilinear})
    if py360 is None:
        rows.append({"case": "py360convert e2c bilinear", "seconds": None, "note": missing})
    else:
        peer = seconds["py360"]
        rows.append({"case": "py360convert e2c bilinear", "seconds": peer, "texbake_bilinear_speedup": peer / bilinear,
                     "texbake_area_speedup": peer / area})
        rows.append({"case": "py360convert e2c bilinear vs texbake bilinear with its output buffer reused",
                     "seconds": peer, "texbake_bilinear_speedup": peer / bilinear_reused})
        if opencv:
            peer = seconds["py360_opencv"]
            rows.append({"case": "py360convert e2c bilinear with OpenCV (its fastest path, sampler cached)",
                         "seconds": peer, "texbake_bilinear_speedup": peer / seconds["bilinear_opencv_round"]})
        else:
            rows.append({"case": "py360convert e2c bilinear with OpenCV", "seconds": None,
                         "note": "opencv-python-headless not installed (pip install -e '.[bench]')"})
    rows.extend(_area_on_real_skies(_real_sky_seconds() if real_seconds is None else real_seconds))
    rows.extend(_cli_cube_process(pano))
    rows.extend(_cli_cube_against_py360(pano))
    rows.extend(_first_runs())
    return rows


def bench_cube_memory() -> list:
    """Peak memory of whole ``texbake cube`` processes (area, mips, rgba16f KTX2) on a real sky,
    counted above the same command on a 16 x 8 panorama (interpreter, libraries, kernels), against
    the decoded input plus the output file."""
    skies = real_skies()
    if not skies:
        return []
    name, sky = next(iter(skies.items()))
    folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
    try:
        env = _installed_python(folder)
        tiny = folder / "tiny.exr"
        _write_half_exr(tiny, _upsampled(sky, 16))

        def command(src, size):
            return [sys.executable, "-m", "texbake.cli", "cube", str(src), "-o", str(folder / "c.ktx2"),
                    "--size", str(size)]

        subprocess.run(command(tiny, 4), check=True, capture_output=True, env=env)  # compiles, once
        baseline = _peak_memory_mib(command(tiny, 4), env)
        rows = []
        for width, size in ((4096, 1024), (8192, 2048)):
            src = folder / f"pano{width}.exr"
            pano = _upsampled(sky, width)
            _write_half_exr(src, pano)
            peak = _peak_memory_mib(command(src, size), env)
            output = (folder / "c.ktx2").stat().st_size / 2 ** 20
            data = pano.nbytes / 2 ** 20 + output
            rows.append({"case": f"{name} {width}x{width // 2} -> {size}, area + mips", "peak_memory_mib": peak,
                         "above_baseline_mib": peak - baseline, "input_plus_output_mib": data,
                         "over_input_plus_output": (peak - baseline) / data})
            del pano
            src.unlink()
        rows.append({"case": "the same command on a 16x8 panorama (the baseline)", "peak_memory_mib": baseline})
        return rows
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _py360_opencv(py360):
    """py360convert's OpenCV module if it found one (it uses cv2.remap when it does)."""
    return getattr(importlib.import_module(py360.__name__ + ".utils"), "cv2", None)


def _py360_clear(py360) -> None:
    """Forget py360convert's cached samplers (they hold OpenCV's maps, or not)."""
    utils = importlib.import_module(py360.__name__ + ".utils")
    for name in dir(utils):
        factory = getattr(getattr(utils, name), "from_cubemap", None)
        if hasattr(factory, "cache_clear"):
            factory.cache_clear()


def _py360_e2c(py360, pano, size, opencv: bool):
    """py360convert ``e2c`` with or without its OpenCV path (it picks OpenCV up by itself)."""
    utils = importlib.import_module(py360.__name__ + ".utils")
    found = utils.cv2
    if not opencv:
        utils.cv2 = None
    try:
        return py360.e2c(pano, face_w=size, mode="bilinear", cube_format="list")
    finally:
        utils.cv2 = found


def _area_on_real_skies(real_seconds: dict) -> list:
    """Area against bilinear on the real HDR photographs (1024 x 512) at W/4 and W/8, from
    ``real_seconds`` (``_real_sky_seconds``: interleaved)."""
    rows = []
    for (name, label), seconds in real_seconds.items():
        rows.append({"case": f"texbake area, {name} 1024x512 -> {REAL_SKY_SIZES[label]} ({label})",
                     "seconds": seconds["texbake area"],
                     "vs_bilinear": seconds["texbake area"] / seconds["texbake bilinear"]})
    # cost follows the output: the same sky at 8x the resolution, to the same faces
    for name, pano in list(real_skies().items())[:1]:
        small, large = _upsampled(pano, 1024), _upsampled(pano, 8192)
        seconds = interleaved_medians({"small": lambda: _bake_faces(small, 256, "area"),
                                       "large": lambda: _bake_faces(large, 256, "area")}, 5)
        rows.append({"case": f"texbake area, {name} 8192x4096 -> 256 (against 1024x512 -> 256)",
                     "seconds": seconds["large"], "vs_1024x512": seconds["large"] / seconds["small"]})
        # interleaved, each bake's tables evict the other's: the small one alone, its tables
        # kept, and what reading the large input once costs, for the floor of "cost follows
        # the output"
        alone = interleaved_medians({"small": lambda: _bake_faces(small, 256, "area")}, 9)["small"]
        read = interleaved_medians({"read": lambda: float(large.max())}, 9)["read"]
        rows.append({"case": f"texbake area, {name} 1024x512 -> 256 alone (its tables kept)", "seconds": alone})
        rows.append({"case": f"texbake area, {name} 8192x4096 -> 256 against that", "seconds": seconds["large"],
                     "vs_1024x512": seconds["large"] / alone})
        rows.append({"case": f"one read of {name} 8192x4096 (numpy max, one thread: a floor for -> 256) "
                             "against that", "seconds": read, "vs_1024x512": read / alone})
        # small faces, whose refined texels are larger than a parallelogram can stand in for
        seconds = interleaved_medians({"small": lambda: _bake_faces(small, 64, "area"),
                                       "large": lambda: _bake_faces(large, 64, "area"),
                                       "bilinear": lambda: _bake_faces(large, 64, "bilinear")}, 5)
        rows.append({"case": f"texbake area, {name} 8192x4096 -> 64 (against 1024x512 -> 64)",
                     "seconds": seconds["large"], "vs_1024x512": seconds["large"] / seconds["small"],
                     "vs_bilinear": seconds["large"] / seconds["bilinear"]})
    return rows


_PEAK_OF_CHILD = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, capture_output=True); "
                  "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")


def _write_half_exr(path, pano) -> None:
    """A panorama as the half-float RGB EXR a user would hand the CLI."""
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": np.asarray(pano).astype(np.float16)}).write(str(path))


def _peak_memory_mib(command, env=None) -> float:
    """Peak resident memory of one run of ``command``; RUSAGE_CHILDREN of this process would
    be the largest of every child so far, so a fresh interpreter runs it alone."""
    result = subprocess.run([sys.executable, "-c", _PEAK_OF_CHILD, *command], check=True, capture_output=True,
                            text=True, env=env)
    return int(result.stdout) / 1024


def _cli_cube_process(pano) -> list:
    folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
    try:
        src = folder / "pano.exr"
        _write_half_exr(src, pano)
        rows = []
        for filter_name in ("bilinear", "area"):
            command = [sys.executable, "-m", "texbake.cli", "cube", str(src), "-o", str(folder / "c.ktx2"),
                       "--size", "1024", "--filter", filter_name, "--json"]
            subprocess.run(command, check=True, capture_output=True)  # warm the numba cache
            times, reports = [], []
            for _ in range(3):
                start = time.perf_counter()
                result = subprocess.run(command, check=True, capture_output=True, text=True)
                times.append(time.perf_counter() - start)
                reports.append(json.loads(result.stdout)["timings"])
            peak = _peak_memory_mib(command)
            stages = {k: float(np.median([r[k] for r in reports])) for k in reports[0]}
            rows.append({"case": f"CLI: read 4096x2048 EXR, {filter_name}, write KTX2 with mips",
                         "seconds": float(np.median(times)), "stages": stages, "peak_memory_mib": peak})
        return rows
    finally:
        shutil.rmtree(folder, ignore_errors=True)


_PY360_SCRIPT = """
import sys
import numpy as np
import OpenImageIO as oiio
import py360convert
for source, target in zip(sys.argv[1::2], sys.argv[2::2]):
    pano = oiio.ImageInput.open(source).read_image("float")
    faces = py360convert.e2c(pano, face_w=1024, mode="bilinear", cube_format="list")
    np.save(target, np.stack(faces).astype(np.float16))
"""


def _installed_python(folder) -> dict:
    """The environment of an installed package: modules compiled to bytecode once, as pip
    does at install time (into ``folder``, never beside the sources), even where the shell
    sets PYTHONDONTWRITEBYTECODE."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(Path(folder) / "pycache")
    return env


def _first_runs(rounds: int = 2) -> list:
    """What a user meets first: whole processes into an empty kernel cache (and table store),
    a default ``texbake cube`` of the demo sky and the demo scene's bake, each beside the same
    command with the cache warm; rounds interleaved, medians."""
    folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
    try:
        scene = _demo_scene(folder)
        cli = [sys.executable, "-m", "texbake.cli"]
        cases = {
            "texbake cube demo_sky.exr -o sky.ktx2 (defaults: area, mips, rgba16f)":
                cli + ["cube", str(folder / "demo_sky.exr"), "-o", str(folder / "out" / "sky.ktx2")],
            "texbake bake demo.yaml (the README demo's scene)": cli + ["bake", str(scene)],
        }
        plain = _installed_python(folder)
        warm = dict(plain, NUMBA_CACHE_DIR=str(folder / "warm-cache"))
        for command in cases.values():
            subprocess.run(command, check=True, capture_output=True, env=warm)
        times = {(name, kind): [] for name in cases for kind in ("first", "warm")}
        for round_ in range(rounds):
            for name, command in cases.items():
                for kind in ("first", "warm"):
                    shutil.rmtree(folder / "out", ignore_errors=True)
                    env = warm if kind == "warm" else dict(plain, NUMBA_CACHE_DIR=str(folder / f"cold-{round_}"))
                    start = time.perf_counter()
                    subprocess.run(command, check=True, capture_output=True, env=env)
                    times[name, kind].append(time.perf_counter() - start)
                    shutil.rmtree(folder / f"cold-{round_}", ignore_errors=True)
        rows = []
        for name in cases:
            first, again = float(np.median(times[name, "first"])), float(np.median(times[name, "warm"]))
            rows.append({"case": f"first run: {name}, empty kernel cache", "seconds": first, "first_run": True})
            rows.append({"case": f"{name}, kernels cached", "seconds": again, "first_run": True})
        return rows
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _cli_cube_against_py360(pano) -> list:
    """Whole processes, interleaved: ``texbake cube`` 4096x2048 -> 1024 bilinear without mips
    (tables loaded from the store, and built), a py360convert script (OpenCV when installed:
    its fastest path) doing the same, and three panoramas in one call against three scripts;
    then the default cube (area, mips) with its tables from the store and as its size's first
    run, into an empty store."""
    folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
    try:
        sources = [folder / f"pano{k}.exr" for k in range(3)]
        for k, src in enumerate(sources):
            _write_half_exr(src, np.roll(pano, k * 512, axis=1))
        texbake = [sys.executable, "-m", "texbake.cli", "cube", "--size", "1024", "--filter", "bilinear", "--no-mips"]
        plain = _installed_python(folder)
        env = dict(plain, TEXBAKE_TABLE_CACHE=str(folder / "tables"))
        one = texbake + [str(sources[0]), "-o", str(folder / "one.ktx2")]
        (folder / "out").mkdir()
        # each case: the processes it runs, one after the other
        cases = {
            "texbake cube -> 1024 bilinear --no-mips (tables from the store)": [(one, env)],
            "texbake cube, same, tables built (TEXBAKE_TABLE_CACHE=off)": [(one, dict(env, TEXBAKE_TABLE_CACHE="off"))],
            "texbake cube a.exr b.exr c.exr -o out/ (three panoramas, one process)":
                [(texbake + [*map(str, sources), "-o", str(folder / "out")], env)],
        }
        py360, missing = _peer("py360convert")
        if py360 is not None:
            peer = "py360convert e2c bilinear" + (" with OpenCV" if _py360_opencv(py360) is not None else " (no OpenCV)")
            scripts = [([sys.executable, "-c", _PY360_SCRIPT, str(src), str(folder / f"peer{k}.npy")], plain)
                       for k, src in enumerate(sources)]
            cases[f"{peer}: a script reading the EXR with OpenImageIO, writing float16 .npy"] = scripts[:1]
            cases[f"{peer}: three script processes"] = scripts
        default = [sys.executable, "-m", "texbake.cli", "cube", str(sources[0]), "-o", str(folder / "default.ktx2")]
        fresh = folder / "fresh-tables"
        first_of_size = "texbake cube, same, the size's first run (an empty table store)"
        cases["texbake cube -> 1024 (defaults: area, mips, rgba16f; tables from the store)"] = [(default, env)]
        cases[first_of_size] = [(default, dict(env, TEXBAKE_TABLE_CACHE=str(fresh)))]

        def run(runs, empty=None):
            if empty is not None:
                shutil.rmtree(empty, ignore_errors=True)
            for command, environment in runs:
                subprocess.run(command, check=True, capture_output=True, env=environment)

        functions = {name: (lambda runs=runs, empty=(fresh if name == first_of_size else None): run(runs, empty))
                     for name, runs in cases.items()}
        medians = interleaved_medians(functions, 5)
        names = list(medians)
        rows = [{"case": f"CLI: {name}", "seconds": medians[name]} for name in names]
        if py360 is not None:
            rows[3]["peer_over_texbake"] = medians[names[3]] / medians[names[0]]
            rows[4]["peer_over_texbake"] = medians[names[4]] / medians[names[2]]
        else:
            rows.append({"case": "CLI: py360convert script", "seconds": None, "note": missing})
        return rows
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def bench_noise(quick: bool) -> dict:
    from texbake.bakers.noise3d import Noise3DSpec, field_values

    size = 32 if quick else 64
    octave_list = (1, 2, 4) if quick else (1, 2, 4, 6, 8)
    rows = []
    for kind in ("perlin", "simplex"):
        for octaves in octave_list:
            spec = Noise3DSpec(noise=kind, size=size, period=4, octaves=octaves,
                               fractal="fbm" if octaves > 1 else "none").validate()
            seconds = median_time(lambda: field_values(spec), 3)
            acc64 = field_values(spec)
            acc32 = np.zeros(acc64.shape, np.float32)
            previous = np.zeros_like(acc64)
            for o in range(1, octaves + 1):
                partial = field_values(Noise3DSpec(noise=kind, size=size, period=4, octaves=o,
                                                   fractal="fbm" if octaves > 1 else "none").validate())
                acc32 += (partial - previous).astype(np.float32)
                previous = partial
            rows.append({"noise": kind, "octaves": octaves, "ns_per_sample": seconds / size**3 / octaves * 1e9,
                         "seconds": seconds, "float32_vs_float64_max": float(np.abs(acc32 - acc64).max())})
    big = 64 if quick else 256
    throughput = []
    import numba

    def at(threads, spec):
        numba.set_num_threads(threads)
        field_values(spec)

    for kind in ("perlin", "simplex"):
        spec = Noise3DSpec(noise=kind, size=big, period=8, fractal="none").validate()
        counts = sorted({1, numba.config.NUMBA_NUM_THREADS})
        # interleaved: the scaling is a ratio of two runs, and this VM drifts between them
        try:
            medians = interleaved_medians({threads: (lambda t=threads: at(t, spec)) for threads in counts}, 5)
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        for threads in counts:
            throughput.append({"case": f"texbake {kind} tileable, {big}^3, {threads} thread(s)",
                               "msamples_per_s": big**3 / medians[threads] / 1e6})
    fbm = Noise3DSpec(size=128, period=4, octaves=4, fractal="fbm").validate()
    throughput.append({"case": "texbake perlin fBm 4 octaves 128^3 (ms)", "ms": median_time(lambda: field_values(fbm), 3) * 1e3})
    volume = field_values(Noise3DSpec(size=size, period=4).validate())
    start = time.perf_counter()
    for axis in range(3):
        v = np.moveaxis(volume, axis, 0)
        np.abs(np.diff(v, axis=0)).mean(axis=(1, 2))
        np.abs(v[0] - v[-1]).mean()
    tiling_check = time.perf_counter() - start
    peers = {}
    fnl, missing = _peer("pyfastnoiselite.pyfastnoiselite")
    axis = np.arange(big, dtype=np.float32) * 8 / big
    if fnl is None:
        peers["pyfastnoiselite"] = missing
    else:
        noise = fnl.FastNoiseLite(1)
        noise.noise_type = fnl.NoiseType.NoiseType_Perlin
        noise.frequency = 1.0
        coords = np.stack([g.ravel() for g in np.meshgrid(axis, axis, axis, indexing="ij")]).astype(np.float32)
        seconds = median_time(lambda: noise.gen_from_coords(coords), 3)
        throughput.append({"case": f"pyfastnoiselite perlin (not tileable), {big}^3, 1 thread",
                           "msamples_per_s": big**3 / seconds / 1e6})
        throughput.extend(_simplex_against_opensimplex2(fnl, 64 if quick else 128))
        peers["pyfastnoiselite"] = "installed"
    opensimplex, missing = _peer("opensimplex")
    if opensimplex is None:
        peers["opensimplex"] = missing
    else:
        opensimplex.seed(1)
        small = axis[: big // 2].astype(np.float64)
        seconds = median_time(lambda: opensimplex.noise3array(small, small, small), 2)
        throughput.append({"case": f"opensimplex noise3array (not tileable), {big // 2}^3",
                           "msamples_per_s": (big // 2) ** 3 / seconds / 1e6})
        peers["opensimplex"] = "installed"
    simd, missing = _peer("pyfastnoisesimd")
    peers["pyfastnoisesimd"] = missing or "installed"
    if not quick:
        folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
        try:
            command = [sys.executable, "-m", "texbake.cli", "noise3d", "-o", str(folder / "n.ktx2"), "--size", "256",
                       "--period", "8", "--octaves", "4", "--format", "r8"]
            subprocess.run(command, check=True, capture_output=True)
            seconds = median_time(lambda: subprocess.run(command, check=True, capture_output=True), 3, 0)
            throughput.append({"case": "CLI: texbake noise3d 256^3 fBm 4 octaves -> r8 KTX2 (whole process, ms)",
                               "ms": seconds * 1e3})
        finally:
            shutil.rmtree(folder, ignore_errors=True)
    return {"octaves": rows, "throughput": throughput, "tiling_check_seconds": tiling_check, "peers": peers,
            "memory": [] if quick else bench_noise_memory()}


def bench_noise_memory() -> list:
    """Peak memory of whole ``texbake noise3d`` processes at 256^3, counted above the same
    command at 8^3, against the output file."""
    folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
    try:
        env = _installed_python(folder)
        rows = []
        for label, options in (("raw r8", []), ("marble rgba8-srgb", ["--material", "marble"]),
                               ("raw r8 with mips", ["--mips"])):
            def command(size):
                return [sys.executable, "-m", "texbake.cli", "noise3d", "--size", str(size), *options,
                        "-o", str(folder / "n.ktx2")]

            subprocess.run(command(8), check=True, capture_output=True, env=env)  # compiles, once
            baseline = _peak_memory_mib(command(8), env)
            peak = _peak_memory_mib(command(256), env)
            output = (folder / "n.ktx2").stat().st_size / 2 ** 20
            rows.append({"case": f"noise3d 256^3 {label}", "peak_memory_mib": peak, "baseline_mib": baseline,
                         "above_baseline_mib": peak - baseline, "output_mib": output,
                         "over_output": (peak - baseline) / output})
        return rows
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _simplex_against_opensimplex2(fnl, side: int) -> list:
    """texbake simplex and FastNoiseLite's OpenSimplex2, fBm 4 octaves, one thread, interleaved."""
    import numba

    from texbake.bakers.noise3d import Noise3DSpec, field_values

    spec = Noise3DSpec(noise="simplex", size=side, period=4, octaves=4, fractal="fbm").validate()
    noise = fnl.FastNoiseLite(1)
    noise.noise_type = fnl.NoiseType.NoiseType_OpenSimplex2
    noise.fractal_type = fnl.FractalType.FractalType_FBm
    noise.fractal_octaves = 4
    noise.frequency = 1.0
    axis = np.arange(side, dtype=np.float32) * 4 / side
    coords = np.stack([g.ravel() for g in np.meshgrid(axis, axis, axis, indexing="ij")]).astype(np.float32)
    numba.set_num_threads(1)
    try:
        seconds = interleaved_medians({"texbake": lambda: field_values(spec),
                                       "fnl": lambda: noise.gen_from_coords(coords)}, 5)
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return [{"case": f"texbake simplex tileable fBm 4 octaves, {side}^3, 1 thread",
             "msamples_per_s": side**3 / seconds["texbake"] / 1e6,
             "vs_peer": seconds["fnl"] / seconds["texbake"]},
            {"case": f"pyfastnoiselite OpenSimplex2 fBm 4 octaves (not tileable), {side}^3, 1 thread",
             "msamples_per_s": side**3 / seconds["fnl"] / 1e6}]


def bench_normalmap(quick: bool) -> dict:
    from texbake.kernels import gradient, mips

    size = 256 if quick else 1024
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    w = 2 * np.pi / size
    amplitude = 0.02
    h = amplitude * np.sin(w * 4 * x) * np.cos(w * 3 * y)
    dh_dx = amplitude * w * 4 * np.cos(w * 4 * x) * np.cos(w * 3 * y)
    dh_drow = -amplitude * w * 3 * np.sin(w * 4 * x) * np.sin(w * 3 * y)
    strength = 60.0
    truth = np.stack([-strength * dh_dx, strength * dh_drow, np.ones_like(h)], -1)  # OpenGL frame
    rng = np.random.default_rng(3)
    noisy = h + rng.normal(0, amplitude * 0.002, h.shape)
    lo, hi = noisy.min(), noisy.max()
    inputs = {"float": noisy, "16-bit": np.rint((noisy - lo) / (hi - lo) * 65535) / 65535 * (hi - lo) + lo,
              "8-bit": np.rint((noisy - lo) / (hi - lo) * 255) / 255 * (hi - lo) + lo}
    rows = []
    for name, height in inputs.items():
        for kernel in gradient.KERNELS:
            n = gradient.height_to_normals(height, kernel, strength, "opengl", True)
            seconds = median_time(lambda: gradient.height_to_normals(height, kernel, strength, "opengl", True), 3)
            errors = angle_errors_degrees(n, truth)
            rows.append({"input": name, "kernel": kernel, "mean_deg": float(errors.mean()),
                         "p99_deg": float(np.quantile(errors, 0.99)), "seconds": seconds})
    n = gradient.height_to_normals(inputs["float"], "sobel", strength, "opengl", True)
    mip_seconds = median_time(lambda: mips.normal_mip_chain(n), 3)
    big = 1024 if quick else 4096
    field = rng.random((big, big))
    kernel_4k = median_time(lambda: gradient.height_to_normals(field, "sobel", 1.0, "opengl", True), 3)
    # the kernels cost about the same at one size; what a user meets is how that grows
    throughput = []
    for side in ((128, 256, 512) if quick else (256, 512, 1024, 2048, 4096)):
        square = rng.random((side, side))
        for kernel in ("central", "sobel"):
            seconds = median_time(lambda: gradient.height_to_normals(square, kernel, 1.0, "opengl", True), 3)
            throughput.append({"size": side, "kernel": kernel, "seconds": seconds,
                               "mpixels_per_s": side * side / seconds / 1e6})
    return {"accuracy": rows, "mip_chain_seconds": mip_seconds, "size": size, "throughput": throughput,
            "kernel_seconds": {f"{big}^2 sobel": kernel_4k}, "process": [] if quick else _normal_process()}


def _normal_process() -> list:
    """Whole processes from the same 16-bit height PNG (the demo rock tiled) at 2048^2 and
    4096^2: texbake to PNG and KTX2 against nvcompress -tonormal (when on PATH), interleaved,
    with each one's peak memory."""
    from texbake.formats.image import write_image

    folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
    try:
        from texbake.demo import rock

        rows = []
        env = _installed_python(folder)
        nvcompress = shutil.which("nvcompress")
        for side in (2048, 4096):
            height = np.tile(np.rint(rock() * 65535).astype(np.uint16), (side // 256, side // 256))
            src = folder / f"h{side}.png"
            write_image(src, height[..., None])
            commands = {
                f"texbake normalmap {side}^2 16-bit PNG -> rgba8 PNG":
                    [sys.executable, "-m", "texbake.cli", "normalmap", str(src), "-o", str(folder / "n.png")],
                f"texbake normalmap {side}^2 16-bit PNG -> rgba8 KTX2":
                    [sys.executable, "-m", "texbake.cli", "normalmap", str(src), "-o", str(folder / "n.ktx2")],
            }
            if nvcompress:
                commands[f"nvcompress -tonormal -rgb -nomips -nocuda {side}^2 (DDS)"] = [
                    nvcompress, "-tonormal", "-rgb", "-nomips", "-nocuda", str(src), str(folder / "n.dds")]
            medians = interleaved_medians({name: (lambda c=c: subprocess.run(c, check=True, capture_output=True,
                                                                             env=env))
                                           for name, c in commands.items()}, 3)
            peer = next((medians[name] for name in medians if name.startswith("nvcompress")), None)
            for name, command in commands.items():
                row = {"case": f"{name} (whole process)", "seconds": medians[name],
                       "peak_memory_mib": _peak_memory_mib(command)}
                if peer is not None and name.startswith("texbake"):
                    row["texbake_speedup"] = peer / medians[name]
                rows.append(row)
        if nvcompress is None:
            rows.append({"case": "nvcompress -tonormal", "seconds": None,
                         "note": "missing (Debian package libnvtt-bin)"})
        return rows
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def real_skies() -> dict:
    """The CC0 HDR photo composites of ``data/real`` (512 x 256), when running from a checkout."""
    repo = source_checkout()
    folder = repo / "data" / "real" if repo else None
    if folder is None or not folder.is_dir():
        return {}
    import OpenEXR

    skies = {}
    for path in sorted(folder.glob("*.exr")):
        with OpenEXR.File(str(path)) as handle:
            skies[f"real: {path.stem}"] = np.ascontiguousarray(handle.channels()["RGB"].pixels, np.float32)
    return skies


def sunny_panorama(height, width, sun=1e5):
    """The soft sky with a 3 x 3 pixel sun of ``sun`` above the horizon."""
    pano = smooth_panorama(height, width)
    row, col = int(0.3 * height), int(0.62 * width)
    pano[row - 1:row + 2, col - 1:col + 2] = sun
    return pano


def _upsampled(pano, width):
    """A panorama at ``width`` columns (pixel repetition: the detail stays the photo's)."""
    factor = max(1, width // pano.shape[1])
    return np.ascontiguousarray(np.repeat(np.repeat(pano, factor, 0), factor, 1))[:width // 2, :width]


def _level_errors(levels, references, sizes):
    from texbake.kernels.sphere import texel_solid_angles

    errors = []
    for level, reference in zip(levels, references):
        omega = texel_solid_angles(level.shape[1])[None, :, :, None]
        errors.append(weighted_relative_rms(level, reference, omega))
    return errors


def bench_ibl(quick: bool) -> dict:
    """GGX chain estimators against the brute-force convolution, SH9 ringing, the BRDF table,
    time per stage and level, and the whole process (with cmft when it is on PATH)."""
    from texbake.bakers import brdf_lut, cube, ibl
    from texbake.bakers.common import Timer
    from texbake.kernels import brdf, ggx, mips

    width, face, min_face = (256, 32, 4) if quick else (512, 128, 16)
    skies = {"soft sky": smooth_panorama(width // 2, width), "tiny sun 1e5": sunny_panorama(width // 2, width)}
    for name, pano in real_skies().items():
        factor = pano.shape[1] // width
        skies[name] = pano.reshape(width // 2, factor, width, factor, 3).mean((1, 3)).astype(np.float32)
    estimators, ringing = [], []
    ibl.warm_up("sampled")
    repeats = 1 if quick else 3
    for sky, pano in skies.items():
        spec = cube.CubeSpec(size=face, specular="ggx", min_face=min_face, sh="sh.json").validate()
        level0 = cube.bake(spec, pano).levels[0]
        sizes = ibl.chain_sizes(face, min_face)
        roughness = ibl.level_roughness(len(sizes))
        references = [ggx.prefilter_direct(level0, sizes[l], roughness[l] ** 2) for l in range(1, len(sizes))]
        chain = ggx.padded_chain(mips.cube_mip_chain(level0))
        base = ibl.pyramid_base(face, min_face)
        cases = {}
        for samples in ((16, 256, 1024) if quick else (16, 64, 256, 1024, 4096)):
            for filtered in (True, False):
                cases[("sampled, FIS" if filtered else "sampled", f"{samples} samples")] = (
                    lambda samples=samples, filtered=filtered: [
                        ggx.prefilter_sampled(chain, sizes[l], roughness[l] ** 2, samples, filtered)
                        for l in range(1, len(sizes))])
        for tolerance in (0.25, 0.5, 1.0, 2.0):
            name = "adaptive" + (" (default)" if tolerance == ggx.ADAPTIVE_TOLERANCE else "")
            cases[(name, f"tolerance {tolerance}")] = (
                lambda tolerance=tolerance: [
                    ggx.prefilter_adaptive(ggx.MomentPyramid(level0, base), sizes[l], roughness[l] ** 2, tolerance)[0]
                    for l in range(1, len(sizes))])
        # every estimator of a sky takes its turn in each round (paired, interleaved medians)
        medians = interleaved_medians(cases, repeats)
        for (estimator, setting), function in cases.items():
            errors = _level_errors(function(), references, sizes)
            estimators.append({"sky": sky, "estimator": estimator, "setting": setting, "seconds": medians[(estimator,
                                                                                                           setting)],
                               "worst_level_rms": max(errors), "level_rms": [round(e, 5) for e in errors]})
        result = ibl.bake_ibl(level0, spec, {}, "bench")
        ringing.append(dict(result.report["sh"]["ringing"], sky=sky))
    # the split-sum table against a 64k-sample one
    lut_size = 32 if quick else 128
    reference = brdf.brdf_lut(lut_size, 16384 if quick else 65536)
    lut = []
    for samples in (64, 256, 1024, 4096):
        spec = brdf_lut.BrdfLutSpec(size=lut_size, samples=samples).validate()
        seconds = median_time(lambda: brdf_lut.bake(spec), 3, 1)
        table = brdf_lut.bake(spec).levels[0]
        lut.append({"samples": samples, "size": lut_size, "seconds": seconds,
                    "max_abs_error": float(np.abs(table - reference).max()),
                    "rms_error": float(np.sqrt(((table - reference) ** 2).mean())),
                    "default": samples == brdf_lut.BrdfLutSpec().samples})
    # time per stage and level at the issue's case, and the growth with output texels
    stages, scaling = [], []
    speed_width, speed_face = (512, 64) if quick else (1024, 256)
    for sky, pano in (("soft sky", smooth_panorama(speed_width // 2, speed_width)),
                      ("tiny sun 1e5", sunny_panorama(speed_width // 2, speed_width)),
                      ("sharp demo sky", sharp_panorama(speed_width // 2, speed_width)),
                      *[(name, _upsampled(pano, speed_width)) for name, pano in real_skies().items()]):
        spec = cube.CubeSpec(size=speed_face, specular="ggx", sh="sh.json", irradiance="irr.ktx2").validate()
        level0 = cube.bake(spec, pano).levels[0]
        runs = []
        for _ in range(3):
            timer = Timer()
            result = ibl.bake_ibl(level0, spec, {}, "bench", timer)
            runs.append((timer.stages, result.report["specular"]["per_level"]))
        stage = {k: float(np.median([r[0][k] for r in runs])) for k in runs[0][0]}
        per_level = {entry["face"]: float(np.median([r[1][i]["seconds"] for r in runs]))
                     for i, entry in enumerate(runs[0][1]) if entry["level"] > 0}
        stages.append({"sky": sky, "case": f"{speed_width}x{speed_width // 2} -> {speed_face} faces, chain to 16, "
                                            "SH9 and a 32 irradiance cube",
                       "kernel_seconds": sum(stage.values()), "stages": stage, "per_level": per_level})
    for size in ((32, 64) if quick else (64, 128, 256, 512)):
        pano = sharp_panorama(2 * size * 2, 4 * size * 2) if not quick else sharp_panorama(size * 2, size * 4)
        spec = cube.CubeSpec(size=size, specular="ggx").validate()
        level0 = cube.bake(spec, pano).levels[0]
        pyramid = ggx.MomentPyramid(level0, ibl.pyramid_base(size, 16))
        for level, alpha in ((1, (1 / (len(ibl.chain_sizes(size, 16)) - 1)) ** 2), (2, None)):
            if alpha is None:
                continue
            out_size = size >> level
            seconds = median_time(lambda: ggx.prefilter_adaptive(pyramid, out_size, alpha), 3, 1)
            visits = ggx.prefilter_adaptive(pyramid, out_size, alpha)[1]
            scaling.append({"face": size, "level": f"1 ({out_size} faces, alpha {alpha:.4g})", "seconds": seconds,
                            "ns_per_output_texel": seconds / (6 * out_size ** 2) * 1e9,
                            "nodes_per_tile": visits})
    return {"estimators": estimators, "ringing": ringing, "lut": lut, "stages": stages, "scaling": scaling,
            "process": [] if quick else _ibl_process(sharp_panorama(512, 1024))}


def _ibl_process(pano) -> list:
    """Whole processes at 256 faces: texbake warm and first run (empty kernel cache), cmft if on PATH."""
    folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
    try:
        src = folder / "pano.exr"
        _write_half_exr(src, pano)
        command = [sys.executable, "-m", "texbake.cli", "cube", str(src), "-o", str(folder / "env.ktx2"), "--size",
                   "256", "--specular", "ggx", "--sh", str(folder / "sh.json"), "--irradiance",
                   str(folder / "irr.ktx2")]
        rows = []
        cold = dict(os.environ, NUMBA_CACHE_DIR=str(folder / "numba-cache"))
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True, env=cold)
        first = time.perf_counter() - start
        cases = {"texbake cube --specular ggx --sh --irradiance, 1024x512 -> 256 (warm cache)": command}
        cmft = shutil.which("cmft")
        if cmft:
            import OpenImageIO as oiio

            tga = folder / "pano.hdr"
            out = oiio.ImageOutput.create(str(tga))
            out.open(str(tga), oiio.ImageSpec(pano.shape[1], pano.shape[0], 3, "float"))
            out.write_image(np.ascontiguousarray(pano, np.float32))
            out.close()
            cases["cmft --filter radiance, 256 faces, 9 levels, 2 threads (CPU)"] = [
                cmft, "--input", str(tga), "--filter", "radiance", "--srcFaceSize", "256", "--dstFaceSize", "256",
                "--excludeBase", "false", "--mipCount", "9", "--glossScale", "10", "--glossBias", "1",
                "--lightingModel", "blinnbrdf", "--numCpuProcessingThreads", "2", "--useOpenCL", "false",
                "--inputGammaNumerator", "1.0", "--inputGammaDenominator", "1.0", "--outputGammaNumerator", "1.0",
                "--outputGammaDenominator", "1.0", "--outputNum", "1", "--output0", str(folder / "cmft"),
                "--output0params", "ktx,rgba16f,cubemap"]
        functions = {name: (lambda c=c: subprocess.run(c, check=True, capture_output=True)) for name, c in cases.items()}
        medians = interleaved_medians(functions, 3)
        for name, seconds in medians.items():
            rows.append({"case": name, "seconds": seconds})
        rows.append({"case": "texbake, same, first run (kernels compiled into an empty cache)", "seconds": first})
        if cmft:
            ratio = medians[next(n for n in medians if n.startswith("cmft"))] / medians[next(iter(cases))]
            rows[0]["cmft_over_texbake"] = ratio
        else:
            rows.append({"case": "cmft", "seconds": None, "note": "not on PATH (build it from its public source)"})
        return rows
    finally:
        shutil.rmtree(folder, ignore_errors=True)


#: The demo scene's assets and effects, on inputs the bench writes itself (so it runs
#: from an installed package, without the checkout's configs/ and data/).
DEMO_SCENE = """output: {folder}
assets:
  sky:    {{type: cube, input: demo_sky.exr, size: 128, filter: area}}
  marble: {{type: noise3d, noise: perlin, material: marble, size: 64, period: 4, fractal: turbulence}}
  rock:   {{type: normalmap, input: rock_height.png, strength: 6.0, displacement: true, format: rgba8,
           midlevel: 0.5, scale: 0.15}}
  lut:    {{type: brdf_lut}}
effects:
  - {{type: envmap, cube: sky, roughness: 0.3}}
  - {{type: ibl, cube: sky, lut: lut, diffuse: sh}}
  - {{type: solid, volume: marble, scale: 1.0}}
  - {{type: bump, normal: rock}}
  - {{type: displacement, map: rock}}
  - {{type: lattice, repeat: [8, 8], bar: [0.5, 0.5]}}
"""


def _demo_scene(folder: Path) -> Path:
    """The demo scene and its inputs, written into ``folder`` (outputs to ``folder / "out"``)."""
    from texbake.demo import rock, sky
    from texbake.formats.image import write_image

    _write_half_exr(folder / "demo_sky.exr", sky())
    write_image(folder / "rock_height.png", np.rint(rock() * 65535).astype(np.uint16)[..., None])
    scene = folder / "demo.yaml"
    scene.write_text(DEMO_SCENE.format(folder=folder / "out"))
    return scene


def bench_preview(quick: bool) -> dict:
    """Render time of every effect of the demo scene."""
    from texbake.errors import PreviewUnavailableError
    from texbake.pipeline import bake_scene
    from texbake.preview.run import _render_job, jobs_from_scene
    from texbake.scene import load_scene

    folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
    try:
        scene = load_scene(_demo_scene(folder))
        bake_scene(scene)
        size = (64, 64) if quick else (256, 256)
        rows = []
        try:
            for job in jobs_from_scene(scene):
                _render_job(job, size)
                seconds = median_time(lambda: _render_job(job, size), 3, 0)
                rows.append({"effect": job.type, "size": f"{size[0]}x{size[1]}", "seconds": seconds})
        except PreviewUnavailableError as exc:
            return {"renders": [], "note": str(exc)}
        from texbake.preview import gl

        return {"renders": rows, "renderer": gl.renderer_string()}
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def scheduler_address(scheduler_file: Path, scheduler, deadline: float) -> str | None:
    """The address in a starting ``dask scheduler``'s ``--scheduler-file``, once it holds one.

    Parameters
    ----------
    scheduler_file : pathlib.Path
        The file the scheduler writes.
    scheduler : subprocess.Popen
        The scheduler's process.
    deadline : float
        ``time.monotonic()`` past which to give up.

    Returns
    -------
    str or None
        None if the process ended or the deadline passed first.
    """
    while time.monotonic() <= deadline and scheduler.poll() is None:
        try:
            return json.loads(scheduler_file.read_text())["address"]
        except (OSError, ValueError, KeyError, TypeError):
            # not there yet, or there but not whole: dask writes it in place, so it can be
            # read empty between its creation and the write (a CI run met that)
            time.sleep(0.05)
    return None


class DaskProcesses:
    """A ``dask scheduler`` and N ``dask worker`` processes (one thread each) on 127.0.0.1,
    as a user starts them; a context manager that stops them.

    Parameters
    ----------
    folder : pathlib.Path
        For the scheduler file and the workers' local directories.
    workers : int
        Worker processes.
    timeout : float
        Seconds the scheduler may take to start.
    """

    def __init__(self, folder: Path, workers: int = 2, timeout: float = 60.0):
        folder.mkdir(parents=True, exist_ok=True)
        dask = str(Path(sys.executable).parent / "dask")
        scheduler_file = folder / "scheduler.json"
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL,
                 "env": dict(os.environ, NUMBA_NUM_THREADS="1")}
        self.scheduler = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                           "--scheduler-file", str(scheduler_file)], **quiet)
        self.workers = []
        self.address = scheduler_address(scheduler_file, self.scheduler, time.monotonic() + timeout)
        if self.address is None:
            self.close()
            raise RuntimeError("dask scheduler did not start")
        self.workers = [subprocess.Popen([dask, "worker", self.address, "--nthreads", "1", "--nworkers", "1",
                                          "--no-dashboard", "--host", "127.0.0.1",
                                          "--local-directory", str(folder / f"worker{i}")], **quiet)
                        for i in range(workers)]

    def close(self) -> None:
        """SIGTERM every process, SIGKILL what is still there after 20 s."""
        processes = self.workers + [self.scheduler]
        for process in processes:
            if process.poll() is None:
                process.terminate()
        for process in processes:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _cluster_scene(folder: Path, large: bool) -> Path:
    """24 assets (8 cubes, 8 volumes, 8 normal maps) on inputs written here."""
    from texbake.formats.image import write_image

    width = 1024 if large else 256
    _write_half_exr(folder / "sky.exr", sharp_panorama(width // 2, width))
    side = 1024 if large else 128
    rng = np.random.default_rng(3)
    write_image(folder / "height.png", (rng.random((side, side, 1)) * 65535).astype(np.uint16))
    lines = [f"output: {folder / 'out'}", "assets:"]
    for i in range(8):
        lines.append(f"  cube{i}: {{type: cube, input: sky.exr, size: {256 if large else 32}, yaw: {i * 10}, "
                     "mips: true}")
        lines.append(f"  volume{i}: {{type: noise3d, size: {96 if large else 24}, seed: {i}}}")
        lines.append(f"  normal{i}: {{type: normalmap, input: height.png, strength: {i + 1}}}")
    lines.append("effects: []")
    scene = folder / "scene.yaml"
    scene.write_text("\n".join(lines) + "\n")
    return scene



def _block_inputs(quick: bool) -> dict:
    """Uncompressed bakes to compress: cubes of the real photograph and the synthetic demo
    sky (face 256 with mips), and the demo rock's normal map (1024^2 from its 256^2 height)."""
    from texbake import api

    repo = Path(__file__).resolve().parents[1]
    face = 64 if quick else 256
    inputs = {}
    for label, sky in (("real photograph", repo / "data" / "real" / "bellparkpier_arboretum.exr"),
                       ("synthetic sky", repo / "data" / "demo_sky.exr")):
        inputs[label] = api.cube(str(sky), size=face, mips=True)
    from scipy.ndimage import zoom

    from texbake.formats.image import read_image

    height, _ = read_image(repo / "data" / "rock_height.png", role="data")
    side = 256 if quick else 1024
    height = zoom(height[..., 0].astype(np.float64), side / height.shape[0], order=3, mode="grid-wrap")
    pano, _ = read_image(repo / "data" / "real" / "bellparkpier_arboretum.exr", role="color")
    luminance = pano[..., :3] @ np.array([0.2126, 0.7152, 0.0722])
    luminance = np.log1p(luminance) / np.log1p(luminance).max()  # a detailed real-world height field
    inputs["heights"] = {f"rock height (synthetic) {side}^2": height,
                         f"photograph luminance (real) {2 * luminance.shape[1]}x{2 * luminance.shape[0]}":
                             np.clip(zoom(luminance, 2, order=3, mode="grid-wrap"), 0, 1)}
    inputs["rock normal map"] = api.normalmap(height[..., None], colorspace="linear", format="rg8", strength=6.0)
    inputs["rock normal map rgba8"] = api.normalmap(height[..., None], colorspace="linear", format="rgba8",
                                                    strength=6.0)
    return inputs


def _dds_payload(path: Path) -> bytes:
    """The data of a DDS file nvcompress wrote (128-byte header, plus 20 with DX10)."""
    data = path.read_bytes()
    return data[148:] if data[84:88] == b"DX10" else data[128:]


def _unit_from_rgb(rgb: np.ndarray) -> np.ndarray:
    """Normals from biased x, y (z rebuilt when only two channels come)."""
    v = rgb[..., :2].astype(np.float64) * 2 - 1
    z = np.sqrt(np.maximum(0.0, 1 - (v ** 2).sum(-1, keepdims=True))) if rgb.shape[-1] < 3 else \
        rgb[..., 2:3].astype(np.float64) * 2 - 1
    n = np.concatenate([v, z], -1)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def _block_peer_rows(heights: dict, normal_png: Path, face_exr: Path, folder: Path, repeats: int) -> list:
    """texbake and its peers in the same rounds (interleaved medians), each error against
    the same tool's uncompressed output:

    * BC5 normal maps from a height field, whole processes: ``texbake normalmap
      --format bc5`` and ``nvcompress -tonormal -bc5 -nocuda`` (NVTT 2.0);
    * ASTC 4x4 of a normal map PNG: texbake's encoder in process, ``astcenc -cl`` whole;
    * HDR ASTC 4x4 of a cube face: texbake in process, ``astcenc -ch`` whole.
    """
    from texbake.formats import read_texture
    from texbake.formats.blocks import decode_blocks, encode_blocks, get_block_format
    from texbake.formats.compare import level_error, normal_angles
    from texbake.formats.image import read_image

    rows = []
    bc5 = get_block_format("bc5")
    for label, height_png in heights.items():
        side_h, side_w = read_image(height_png, role="data")[0].shape[:2]
        ours = [sys.executable, "-m", "texbake.cli", "normalmap", str(height_png), "-o", str(folder / "t.ktx2"),
                "--format", "bc5", "--strength", "6"]
        cases = {"texbake normalmap --format bc5": lambda: subprocess.run(ours, check=True, capture_output=True)}
        nv = ["nvcompress", "-tonormal", "-bc5", "-nocuda", "-nomips", str(height_png), str(folder / "nv.dds")]
        if shutil.which("nvcompress"):
            cases["nvcompress -tonormal -bc5 -nocuda (NVTT 2.0)"] = lambda: subprocess.run(
                nv, check=True, capture_output=True)
        medians = interleaved_medians(cases, repeats)
        subprocess.run(ours[:6] + [str(folder / "t-rg8.ktx2"), "--format", "rg8", "--strength", "6"], check=True,
                       capture_output=True)
        error = level_error(read_texture(folder / "t.ktx2").levels[0], read_texture(folder / "t-rg8.ktx2").levels[0],
                            "angle")
        for name, seconds in medians.items():
            row = dict(input=label, format="bc5", tool=name, seconds=seconds, whole_process=True,
                       mpixels_per_s=side_w * side_h / seconds / 1e6)
            if name.startswith("texbake"):
                row.update(error, against="texbake rg8")
            else:
                subprocess.run(nv[:2] + ["-rgb", "-nocuda", "-nomips", str(height_png), str(folder / "nv-rgb.dds")],
                               check=True, capture_output=True)
                plain = np.frombuffer(_dds_payload(folder / "nv-rgb.dds"), np.uint8)[:side_w * side_h * 4]
                plain = plain.reshape(side_h, side_w, 4)[..., [2, 1, 0]] / 255.0
                blocks = decode_blocks(_dds_payload(folder / "nv.dds")[:bc5.level_bytes(side_w, side_h)], bc5,
                                       side_w, side_h)
                angles = np.degrees(np.arccos(np.clip((_unit_from_rgb(blocks) * _unit_from_rgb(plain)).sum(-1), -1, 1)))
                row.update(mean_degrees=float(angles.mean()), p99_degrees=float(np.percentile(angles, 99)),
                           max_degrees=float(angles.max()), against="nvcompress -rgb")
            rows.append(row)
    normal = read_image(normal_png, role="data")[0]
    face = read_image(face_exr, role="data")[0]
    for fmt_name, source, argv, output in (
            ("astc-4x4", normal, ["astcenc", "-cl", str(normal_png), str(folder / "n.astc"), "4x4", "-medium",
                                  "-silent"], folder / "n.astc"),
            ("astc-4x4-hdr", face, ["astcenc", "-ch", str(face_exr), str(folder / "h.astc"), "4x4", "-medium",
                                    "-silent"], folder / "h.astc")):
        fmt = get_block_format(fmt_name)
        height, width = source.shape[:2]
        cases = {f"texbake {fmt_name} normal (in process)": lambda: encode_blocks(source, fmt, "normal")}
        if shutil.which("astcenc"):
            cases[" ".join(argv[:2] + argv[4:6]) + " (whole process)"] = lambda: subprocess.run(
                argv, check=True, capture_output=True)
        medians = interleaved_medians(cases, repeats)
        for name, seconds in medians.items():
            if name.startswith("texbake"):
                payload = encode_blocks(source, fmt, "normal")[0]
            else:
                payload = output.read_bytes()[16:]  # .astc: 16-byte header
            decoded = decode_blocks(payload[:fmt.level_bytes(width, height)], fmt, width, height)
            if fmt_name.endswith("hdr"):
                error = level_error(decoded, source.astype(np.float16).astype(np.float32), "log_rms")
            else:
                angles = normal_angles(decoded[..., :3], source[..., :3], True)
                error = {"mean_degrees": float(angles.mean()), "p99_degrees": float(np.percentile(angles, 99))}
            rows.append(dict(error, input="rock normal map PNG" if source is normal else "real photograph, cube face",
                             format=fmt_name, tool=name, seconds=seconds, whole_process="whole" in name,
                             mpixels_per_s=width * height / seconds / 1e6, against="the input"))
    return rows


def bench_blocks(quick: bool) -> dict:
    """Block-compressed formats: error against the uncompressed bake, bytes, encode speed;
    the uncompressed 4-byte HDR formats as reference rows; nvcompress and astcenc beside."""
    from texbake.formats.blocks import QUALITIES, decode_blocks, encode_blocks, get_block_format
    from texbake.formats.compare import level_error
    from texbake.formats.ktx2 import encode_ktx2, decode_ktx2

    repeats = 1 if quick else 3
    inputs = _block_inputs(quick)
    rows = []
    for label in ("real photograph", "synthetic sky"):
        cube = inputs[label]
        texels = sum(level.shape[0] * level.shape[1] * level.shape[2] for level in cube.levels)
        reference = [level.astype(np.float16).astype(np.float32) for level in cube.levels]  # rgba16f as stored
        for name, qualities in (("rgb9e5", ("-",)), ("b10g11r11", ("-",)), ("bc6h", QUALITIES),
                                ("astc-6x6-hdr", QUALITIES), ("astc-4x4-hdr", ("normal",))):
            for quality in qualities:
                options = {} if quality == "-" else {"quality": quality}
                seconds = median_time(lambda: encode_ktx2(cube, name, **options), repeats)
                payload, _ = encode_ktx2(cube, name, **options)
                decoded = decode_ktx2(payload).levels
                errors = [level_error(d, r, "log_rms")["log_rms"] for d, r in zip(decoded, reference)]
                rows.append({"input": f"{label}, cube {cube.levels[0].shape[1]} + mips", "format": name,
                             "quality": quality, "log_rms": errors[0], "worst_level_log_rms": max(errors),
                             "bytes": len(payload), "seconds": seconds, "mpixels_per_s": texels / seconds / 1e6})
    if not quick:  # the issue's speed case: a 1024 cube with mips
        from texbake import api

        for label in ("real photograph", "synthetic sky"):
            sky = {"real photograph": "real/bellparkpier_arboretum.exr", "synthetic sky": "demo_sky.exr"}[label]
            cube = api.cube(str(Path(__file__).resolve().parents[1] / "data" / sky), size=1024, mips=True)
            texels = sum(level.shape[0] * level.shape[1] * level.shape[2] for level in cube.levels)
            reference = [level.astype(np.float16).astype(np.float32) for level in cube.levels]
            for quality in ("fast", "normal"):
                seconds = median_time(lambda: encode_ktx2(cube, "bc6h", quality=quality), repeats)
                payload, _ = encode_ktx2(cube, "bc6h", quality=quality)
                errors = [level_error(d, r, "log_rms")["log_rms"] for d, r in zip(decode_ktx2(payload).levels, reference)]
                rows.append({"input": f"{label}, cube 1024 + mips", "format": "bc6h", "quality": quality,
                             "log_rms": errors[0], "worst_level_log_rms": max(errors),
                             "bytes": len(payload), "seconds": seconds, "mpixels_per_s": texels / seconds / 1e6})
    normal_rg = inputs["rock normal map"].levels[0]
    normal_rgba = inputs["rock normal map rgba8"].levels[0]
    reference_rg = np.rint(normal_rg * 255) / 255  # what rg8 stores
    side = normal_rg.shape[0]
    for name, source, qualities in (("rg8", normal_rg, ("-",)), ("bc5", normal_rg, ("normal",)),
                                    ("bc7", normal_rgba, QUALITIES), ("bc1", normal_rgba, ("normal",)),
                                    ("astc-4x4", normal_rgba, QUALITIES), ("astc-6x6", normal_rgba, ("normal",))):
        for quality in qualities:
            if name == "rg8":
                decoded, seconds, size = reference_rg, 0.0, side * side * 2
            else:
                fmt = get_block_format(name)
                seconds = median_time(lambda: encode_blocks(source, fmt, quality), repeats)
                payload, _ = encode_blocks(source, fmt, quality)
                decoded, size = decode_blocks(payload, fmt, side, side), len(payload)
            error = level_error(decoded, normal_rg if decoded.shape[-1] == 2 else normal_rgba, "angle")
            rows.append(dict(error, input=f"rock normal map {side}^2", format=name, quality=quality, bytes=size,
                             seconds=seconds, mpixels_per_s=side * side / seconds / 1e6 if seconds else None))
    peers = []
    if not quick:
        from texbake.formats.exr import write_exr
        from texbake.formats.image import write_image
        from texbake.texture import Texture

        with tempfile.TemporaryDirectory(prefix="texbake-bench-blocks-") as folder:
            folder = Path(folder)
            png = folder / "normal.png"
            write_image(png, np.rint(normal_rgba * 255).astype(np.uint8))
            exr = folder / "face.exr"
            write_exr(Texture("2d", [inputs["real photograph"].levels[0][0]]), exr, pixel_type="half")
            heights = {}
            for label, height in inputs["heights"].items():
                heights[label] = folder / f"height-{len(heights)}.png"
                write_image(heights[label], np.rint(np.clip(height, 0, 1) * 65535).astype(np.uint16)[..., None])
            peers = _block_peer_rows(heights, png, exr, folder, repeats)
    note = ("The format rows time texbake's encoder in process (the whole KTX2 for cubes, the blocks for normal "
            "maps). The peer rows are interleaved rounds: BC5 as whole processes from the same 16-bit height PNG, "
            "each tool's BC5 measured against its own uncompressed normal map; ASTC with texbake in process and "
            "astcenc as a whole process. Height fields: the demo's synthetic rock and the luminance of the real "
            "photograph; the cube rows include the real photograph.")
    return {"formats": rows, "peers": peers, "note": note}

def bench_cluster(quick: bool) -> dict:
    """The same 24-asset scene with ``-j 1``, ``-j 2`` and 2-worker Dask clusters, whole processes."""
    if quick:
        return {"runs": [], "note": "full runs only"}
    if importlib.util.find_spec("distributed") is None:
        return {"runs": [], "note": "distributed is not installed (pip install 'texbake[cluster]')"}
    rows = []
    folder = Path(tempfile.mkdtemp(prefix="texbake-bench-"))
    try:
        with DaskProcesses(folder / "cluster") as cluster:
            for large in (False, True):
                scene_folder = folder / ("large" if large else "small")
                scene_folder.mkdir()
                scene = _cluster_scene(scene_folder, large)
                bake = [sys.executable, "-m", "texbake.cli", "bake", str(scene), "--all", "--force", "-q"]
                modes = {"-j 1": ["-j", "1"], "-j 2": ["-j", "2"],
                         "--scheduler local:2 (cluster started by the run)": ["--scheduler", "local:2"],
                         "--scheduler tcp:// (2 workers already running)": ["--scheduler", cluster.address]}
                functions = {mode: (lambda extra=extra: subprocess.run(bake + extra, check=True,
                                                                       capture_output=True))
                             for mode, extra in modes.items()}
                medians = interleaved_medians(functions, 3)
                manifest = json.loads((scene_folder / "out" / "manifest.json").read_text())
                kernel = sum(r.get("seconds", 0.0) for r in manifest["assets"].values())
                outputs = sum(f.stat().st_size for f in (scene_folder / "out").rglob("*") if f.is_file()
                              and f.name != "manifest.json")
                inputs = sum((scene_folder / name).stat().st_size for name in ("sky.exr", "height.png"))
                for mode, seconds in medians.items():
                    rows.append({"scene": ("large" if large else "small") + f": 24 assets, {kernel:.2f} s of baking "
                                 f"in all, {(inputs + outputs) / 1e6:.3g} MB shipped", "mode": mode,
                                 "seconds": seconds, "over_j2": seconds / medians["-j 2"]})
            transfer = _cluster_round_trips(cluster.address)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {"runs": rows, "transfer": transfer}


def _cluster_round_trips(address: str) -> list:
    """One task at a time: bytes sent to a worker and back, what each asset adds on a cluster."""
    import distributed

    from texbake.executors.dask import _input_bytes

    rows = []
    with distributed.Client(address, set_as_default=False) as client:
        client.wait_for_workers(1)
        for megabytes in (0, 1, 10, 50):
            payload = np.random.default_rng(megabytes).bytes(megabytes * 1_000_000)

            def round_trip():
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message="Sending large graph")
                    future = client.submit(_input_bytes, payload, pure=False)
                assert len(future.result()) == len(payload)

            rows.append({"megabytes_each_way": megabytes, "round_trip_ms": median_time(round_trip, 5, 1) * 1e3})
    return rows


# ----------------------------------------------------------------------------- report


def _fmt(value, digits=3):
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _table(rows, columns):
    lines = ["| " + " | ".join(title for title, _ in columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        lines.append("| " + " | ".join(_fmt(row.get(key)) for _, key in columns) + " |")
    return "\n".join(lines)


def _section_hosts(results: dict) -> dict:
    """The CPU each section was measured on (sections from reports older than the record: the
    report's machine)."""
    hosts = results.get("section_hosts") or {}
    return {name: hosts.get(name, results["machine"]["cpu"]) for name in SECTIONS if name in results}


def _section_dates(results: dict) -> str:
    """When each section was measured, and on which CPU if not all on one, if they were not
    all measured in one run."""
    runs = results.get("section_runs") or {}
    if len(set(runs.values())) <= 1:
        return ""
    hosts = _section_hosts(results)
    several = len(set(hosts.values())) > 1
    return "Sections measured in different runs (each section's ratios come from its own interleaved rounds): " + \
        ", ".join(f"{name} {date}" + (f" on {hosts[name]}" if several else "") for name, date in runs.items()) + "."


def write_report(results: dict, folder: Path) -> None:
    """Markdown tables, the JSON, and the error-vs-time plot."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "accuracy-vs-time.json").write_text(json.dumps(results, indent=2, sort_keys=True, default=str) + "\n")
    m = results["machine"]
    parts = [
        "# What accuracy costs in time",
        "",
        f"Generated by `texbake bench{' --quick' if results['quick'] else ''}` "
        f"on {m['cpu']} ({m['cores']} cores, numba threads {m['numba_threads']}), "
        f"Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}. Times are medians after warm-up.",
        "",
        ("**This is a quick smoke run**: sizes are too small for the times to rank the methods (most cases take "
         "milliseconds, mostly overhead); run `texbake bench` without `--quick` for figures." if results["quick"]
         else "Full run."),
        _section_dates(results),
        "",
        "## Cube maps: error against a converged reference",
        "",
        "Reference: texel means of the panorama over each footprint (nearest-sampled at "
        f"{results['cube_supersample']}x the face size, averaged down by solid angle). "
        "rel RMS is solid-angle weighted; rel max is relative to the largest reference value.",
        "",
        _table(results["cube"]["accuracy"], [("panorama", "panorama"), ("face size", "size"), ("method", "method"),
                                             ("seconds", "seconds"), ("rel RMS", "rel_rms"), ("rel max", "rel_max")]),
        "",
        "### Storage formats (area-filtered sharp panorama, face W/4)",
        "",
        _table(results["cube"]["formats"], [("format", "format"), ("rel RMS", "rel_rms"), ("rel max", "rel_max"),
                                            ("KTX2 bytes", "bytes")]),
    ]
    if results["cube"]["speed"]:
        parts += ["", "### Speed: 4096x2048 RGB float -> 6 x 1024^2", "",
                  _table(results["cube"]["speed"], [("case", "case"), ("seconds", "seconds"),
                                                    ("area / bilinear", "vs_bilinear"),
                                                    ("against the 1024x512 input", "vs_1024x512"),
                                                    ("py360convert / texbake bilinear", "texbake_bilinear_speedup"),
                                                    ("peer process / texbake process", "peer_over_texbake"),
                                                    ("peak MiB", "peak_memory_mib")])]
        for row in results["cube"]["speed"]:
            if "stages" in row:
                parts.append(f"- {row['case']}: " + ", ".join(f"{k} {v:.3f} s" for k, v in row["stages"].items()))
    if results["cube"].get("memory"):
        parts += ["", "### Peak memory: whole `texbake cube` processes", "",
                  _table(results["cube"]["memory"], [("case", "case"), ("peak MiB", "peak_memory_mib"),
                                                     ("above the baseline", "above_baseline_mib"),
                                                     ("decoded input + output file", "input_plus_output_mib"),
                                                     ("ratio", "over_input_plus_output")])]
    parts += ["", f"Peers: {results['cube']['peers']}", ""]
    if "ibl" in results:
        ibl = results["ibl"]
        parts += ["## Image-based lighting", "",
                  "GGX chain estimators against the brute-force convolution (every level-0 texel, exact solid "
                  "angles) on the rough levels; error is the worst level's solid-angle weighted relative RMS, time "
                  "all rough levels together.", "",
                  _table(ibl["estimators"], [("sky", "sky"), ("estimator", "estimator"), ("setting", "setting"),
                                             ("seconds", "seconds"), ("worst level rel RMS", "worst_level_rms"),
                                             ("per level", "level_rms")]),
                  "", "SH9 irradiance against the exact convolution (16 x 16 cube texels):", "",
                  _table(ibl["ringing"], [("sky", "sky"), ("max error / max", "max_abs_error_relative_to_max"),
                                          ("rel RMS", "rms_relative_error"), ("min SH irradiance", "min_sh_irradiance"),
                                          ("negative texels", "negative_texels")]),
                  "", "BRDF table against a 64k-sample table:", "",
                  _table(ibl["lut"], [("samples", "samples"), ("size", "size"), ("seconds", "seconds"),
                                      ("max abs error", "max_abs_error"), ("RMS error", "rms_error"),
                                      ("default", "default")]),
                  "", "Kernel time per stage (median of 3):", ""]
        for row in ibl["stages"]:
            parts.append(f"- {row['sky']}, {row['case']}: {row['kernel_seconds']:.3f} s: "
                         + ", ".join(f"{k} {v:.3f} s" for k, v in row["stages"].items())
                         + "; per level: " + ", ".join(f"{k} faces {v:.3f} s" for k, v in row["per_level"].items()))
        parts += ["", "Growth with output texels (sharpest rough level, adaptive estimator):", "",
                  _table(ibl["scaling"], [("source face", "face"), ("level", "level"), ("seconds", "seconds"),
                                          ("ns / output texel", "ns_per_output_texel"),
                                          ("nodes / tile", "nodes_per_tile")])]
        if ibl["process"]:
            parts += ["", _table(ibl["process"], [("whole process", "case"), ("seconds", "seconds"),
                                                  ("cmft / texbake", "cmft_over_texbake"), ("note", "note")])]
        parts.append("")
    parts += ["## noise3d", "",
              _table(results["noise"]["octaves"], [("noise", "noise"), ("octaves", "octaves"),
                                                   ("ns / sample / octave", "ns_per_sample"), ("seconds", "seconds"),
                                                   ("max |f32 - f64| accumulation", "float32_vs_float64_max")]),
              "",
              _table(results["noise"]["throughput"], [("case", "case"), ("M samples/s", "msamples_per_s"),
                                                      ("ms", "ms"), ("speed / peer's", "vs_peer")]),
              "",
              f"Tiling check (mean |step| of every slice, 3 axes): {results['noise']['tiling_check_seconds'] * 1e3:.2f} ms. "
              f"Peers: {results['noise']['peers']}",
              "",
              *(["Peak memory of whole processes, above the same command at 8^3:", "",
                 _table(results["noise"]["memory"], [("case", "case"), ("peak MiB", "peak_memory_mib"),
                                                     ("above the baseline", "above_baseline_mib"),
                                                     ("output file MiB", "output_mib"), ("ratio", "over_output")]),
                 ""] if results["noise"].get("memory") else []),
              "## normalmap: angular error against the analytic normal", "",
              f"Height {results['normalmap']['size']}^2, sin x cos field plus noise of 0.2% of its amplitude, "
              "strength 60 (slopes up to ~30 deg).",
              "",
              _table(results["normalmap"]["accuracy"], [("input", "input"), ("kernel", "kernel"),
                                                        ("mean deg", "mean_deg"), ("p99 deg", "p99_deg"),
                                                        ("seconds", "seconds")]),
              "",
              "Throughput by size:", "",
              _table(results["normalmap"].get("throughput", []), [("side", "size"), ("kernel", "kernel"),
                                                                  ("seconds", "seconds"),
                                                                  ("M pixels / s", "mpixels_per_s")]),
              "",
              f"Renormalised mip chain: {results['normalmap']['mip_chain_seconds'] * 1e3:.1f} ms. Kernel: "
              + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in results["normalmap"]["kernel_seconds"].items())]
    if results["normalmap"]["process"]:
        parts += ["", _table(results["normalmap"]["process"], [("case", "case"), ("seconds", "seconds"),
                                                               ("nvcompress / texbake", "texbake_speedup"),
                                                               ("peak MiB", "peak_memory_mib"),
                                                               ("note", "note")])]
    cluster = results.get("cluster", {"runs": []})
    parts += ["", "## bake on a cluster (whole processes, interleaved medians of 3)", "",
              "The same scene baked with every mode in turn (`--force`, so every asset bakes), whole "
              "`texbake bake` processes:", "",
              _table(cluster["runs"], [("scene", "scene"), ("mode", "mode"), ("seconds", "seconds"),
                                       ("/ -j 2", "over_j2")]),
              "", "What one asset adds on the running cluster: a task that receives N MB and returns them, "
              "one at a time (median of 5):", "",
              _table(cluster.get("transfer", []), [("MB each way", "megabytes_each_way"),
                                                   ("round trip, ms", "round_trip_ms")])]
    if cluster.get("note"):
        parts += ["", cluster["note"]]
    blocks = results.get("blocks", {"formats": [], "peers": []})
    parts += ["", "## block-compressed formats (error against the uncompressed bake, medians of 3)", "",
              "HDR cubes: relative RMS in log space against rgba16f (level 0, and the worst level):", "",
              _table([r for r in blocks["formats"] if "log_rms" in r],
                     [("input", "input"), ("format", "format"), ("quality", "quality"), ("log RMS", "log_rms"),
                      ("worst level", "worst_level_log_rms"), ("bytes", "bytes"), ("seconds", "seconds"),
                      ("M texels/s", "mpixels_per_s")]),
              "", "Normal maps: angle to the uncompressed map's normals (rg8's against the float normals):", "",
              _table([r for r in blocks["formats"] if "mean_degrees" in r],
                     [("input", "input"), ("format", "format"), ("quality", "quality"), ("mean deg", "mean_degrees"),
                      ("p99 deg", "p99_degrees"), ("bytes", "bytes"), ("seconds", "seconds"),
                      ("M texels/s", "mpixels_per_s")]),
              "", "Side by side with the peers (interleaved medians of 3):", "",
              _table(blocks["peers"], [("input", "input"), ("tool", "tool"), ("format", "format"),
                                       ("mean deg", "mean_degrees"), ("p99 deg", "p99_degrees"),
                                       ("log RMS", "log_rms"), ("error against", "against"), ("seconds", "seconds"),
                                       ("M texels/s", "mpixels_per_s")]),
              "", blocks.get("note", "")]
    parts += ["", "## preview (llvmpipe)", "",
              _table(results["preview"].get("renders", []), [("effect", "effect"), ("size", "size"),
                                                             ("seconds", "seconds")]),
              "", f"Renderer: {results['preview'].get('renderer', results['preview'].get('note'))}", "",
              "![error vs time](accuracy-vs-time.png)", ""]
    (folder / "accuracy-vs-time.md").write_text("\n".join(parts))
    _plot(results, folder / "accuracy-vs-time.png")


def _plot(results, path):
    """Error against time: each point labelled, each method's trade-off a line across sizes."""
    try:
        import matplotlib
    except ImportError:
        from texbake.errors import ConfigError

        raise ConfigError("the accuracy-vs-time plot needs matplotlib: pip install -e '.[bench]'") from None

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = 4 if results.get("ibl") else 3
    figure, axes = plt.subplots(1, panels, figsize=(5.6 * panels, 5.0))
    smoke = ""
    if results["quick"]:
        figure.suptitle("quick smoke run: sizes too small for the times to rank the methods", fontsize=10,
                        color="tab:red")
    # cube: one line per method and panorama across face sizes
    styles = {"texbake nearest": ("s", "tab:orange"), "texbake bilinear": ("o", "tab:blue"),
              "texbake area": ("^", "tab:green"), "py360convert e2c bilinear": ("x", "tab:red")}
    for panorama, dash in (("smooth", ":"), ("sharp", "-")):
        for method, (marker, colour) in styles.items():
            rows = [r for r in results["cube"]["accuracy"] if r["method"] == method and r["panorama"] == panorama]
            if not rows:
                continue
            rows.sort(key=lambda r: r["seconds"])
            axes[0].plot([r["seconds"] for r in rows], [r["rel_rms"] for r in rows], dash, marker=marker,
                         color=colour, label=f"{method}, {panorama}")
            for r in rows:
                axes[0].annotate(r["size"].split(" ")[0], (r["seconds"], r["rel_rms"]), fontsize=6,
                                 xytext=(3, 3), textcoords="offset points")
    axes[0].set(xscale="log", yscale="log", xlabel="seconds", ylabel="relative RMS error",
                title="cube map by face size" + smoke)
    axes[0].legend(fontsize=6, ncol=2)
    # normal maps cost the same whatever the kernel: error by kernel and input depth, no time axis
    kernels = ["central", "sobel", "scharr", "prewitt"]
    inputs = ["float", "16-bit", "8-bit"]
    width = 0.25
    for offset, name in enumerate(inputs):
        values = []
        for kernel in kernels:
            match = [r["mean_deg"] for r in results["normalmap"]["accuracy"] if r["kernel"] == kernel
                     and r["input"] == name]
            values.append(match[0] if match else np.nan)
        positions = np.arange(len(kernels)) + (offset - 1) * width
        axes[1].bar(positions, values, width, label=f"{name} input")
    axes[1].set_xticks(np.arange(len(kernels)), kernels)
    axes[1].set(ylabel="mean angular error (deg)", title="normal map kernels (each about the same time)")
    axes[1].legend(fontsize=7)
    for kernel, marker in (("central", "o"), ("sobel", "s")):
        rows = [r for r in results["normalmap"].get("throughput", []) if r["kernel"] == kernel]
        axes[2].plot([r["size"] for r in rows], [r["mpixels_per_s"] for r in rows], marker=marker, label=kernel)
    axes[2].set(xscale="log", xlabel="height field side (pixels)", ylabel="M pixels / s",
                title="normal map throughput by size" + smoke)
    axes[2].legend(fontsize=7)
    if panels == 4:
        colours = {"adaptive": "tab:green", "sampled, FIS": "tab:blue", "sampled": "tab:red"}
        for sky, marker in (("soft sky", "o"), ("tiny sun 1e5", "^")):
            for estimator, colour in colours.items():
                rows = [r for r in results["ibl"]["estimators"] if r["sky"] == sky
                        and r["estimator"].replace(" (default)", "") == estimator]
                if not rows:
                    continue
                rows.sort(key=lambda r: r["seconds"])
                axes[3].plot([r["seconds"] for r in rows], [r["worst_level_rms"] for r in rows],
                             "-" if sky == "tiny sun 1e5" else ":", marker=marker, color=colour,
                             label=f"{estimator}, {sky}")
                for r in rows:
                    axes[3].annotate(r["setting"].replace(" samples", "").replace("tolerance ", "tol "),
                                     (r["seconds"], r["worst_level_rms"]), fontsize=6, xytext=(3, 3),
                                     textcoords="offset points")
        axes[3].set(xscale="log", yscale="log", xlabel="seconds (all rough levels)",
                    ylabel="worst level relative RMS", title="GGX chain estimators" + smoke)
        axes[3].legend(fontsize=6)
    for axis in axes:
        axis.tick_params(labelsize=7)
        axis.title.set_fontsize(9)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def summary_table(results: dict) -> str:
    """The README's summary: one line per headline measurement, with the machine."""
    m = results["machine"]
    hosts = set(_section_hosts(results).values()) or {m["cpu"]}
    on = f"on {m['cpu']}, " if len(hosts) == 1 else "with "
    lines = [f"Measured by `texbake bench` {on}{m['cores']} cores, numba {m['numba']} "
             f"({'quick' if results['quick'] else 'full'} run). {_section_dates(results)}".rstrip(), "",
             "| what | error | time |", "|---|---|---|"]
    for row in results["cube"]["accuracy"]:
        if "W/4" in row["size"] and row["panorama"] == "sharp":
            lines.append(f"| cube {row['method']}, sharp panorama, face {row['size']} | rel RMS {row['rel_rms']:.3g} "
                         f"| {row['seconds'] * 1e3:.3g} ms |")
    for row in results["cube"]["speed"]:
        if row.get("seconds") is not None and "CLI" not in row["case"] and not row.get("first_run"):
            value = f"{row['seconds']:.3g} s"
            if "texbake_bilinear_speedup" in row:
                value += f" (texbake bilinear {row['texbake_bilinear_speedup']:.3g}x faster)"
            else:
                ratios = [f"{row['vs_bilinear']:.3g}x bilinear"] if "vs_bilinear" in row else []
                if "vs_1024x512" in row:
                    ratios.append(f"{row['vs_1024x512']:.3g}x the 1024x512 input")
                value += f" ({', '.join(ratios)})" if ratios else ""
            where = "cube" if "->" in row["case"] else "cube 4096x2048 -> 6x1024^2"
            lines.append(f"| {where}: {row['case']} | | {value} |")
    for row in results["cube"]["speed"]:
        if row["case"].startswith("CLI: texbake cube") or "peer_over_texbake" in row:
            extra = ""
            if "peer_over_texbake" in row:
                ratio = row["peer_over_texbake"]
                extra = f" (texbake {ratio:.3g}x faster)" if ratio >= 1 else f" (texbake {1 / ratio:.3g}x slower)"
            lines.append(f"| cube 4096x2048 EXR -> 1024, whole process: {row['case'][5:]} | | "
                         f"{row['seconds']:.3g} s{extra} |")
    for row in results["cube"]["speed"]:
        if row.get("first_run"):
            lines.append(f"| {row['case']} | | {row['seconds']:.3g} s |")
    for row in results.get("ibl", {}).get("estimators", []):
        if "default" in row["estimator"]:
            lines.append(f"| GGX chain, {row['sky']}, adaptive (default), all rough levels | worst level rel RMS "
                         f"{row['worst_level_rms']:.3g} | {row['seconds']:.3g} s |")
    for row in results.get("ibl", {}).get("stages", []):
        lines.append(f"| IBL kernels, {row['sky']}: {row['case']} | | {row['kernel_seconds']:.3g} s |")
    for row in results.get("ibl", {}).get("process", []):
        if row.get("seconds") is not None:
            extra = f" (cmft {row['cmft_over_texbake']:.3g}x slower)" if "cmft_over_texbake" in row else ""
            lines.append(f"| {row['case']} | | {row['seconds']:.3g} s{extra} |")
    for row in results["noise"]["throughput"]:
        value = f"{row['msamples_per_s']:.3g} M samples/s" if "msamples_per_s" in row else f"{row['ms']:.3g} ms"
        lines.append(f"| noise3d: {row['case']} | | {value} |")
    for row in results["normalmap"]["accuracy"]:
        if row["kernel"] in ("central", "sobel"):
            lines.append(f"| normalmap {row['kernel']}, {row['input']} input | mean {row['mean_deg']:.3g} deg, "
                         f"p99 {row['p99_deg']:.3g} deg | {row['seconds'] * 1e3:.3g} ms |")
    for row in results["normalmap"]["process"]:
        if row.get("seconds") is not None:
            memory = f", peak {row['peak_memory_mib']:.0f} MiB" if "peak_memory_mib" in row else ""
            lines.append(f"| {row['case']} | | {row['seconds']:.3g} s{memory} |")
    for row in results.get("blocks", {}).get("formats", []):
        if row["format"] == "bc6h" and row["quality"] == "normal":
            lines.append(f"| {row['format']} (normal), {row['input']} | log RMS {row['log_rms']:.3g} vs rgba16f "
                         f"| {row['seconds']:.3g} s encode |")
        if row["format"] == "bc5":
            lines.append(f"| bc5, {row['input']} | mean {row['mean_degrees']:.3g} deg, p99 {row['p99_degrees']:.3g} deg "
                         f"| {row['seconds'] * 1e3:.3g} ms encode |")
    for row in results.get("blocks", {}).get("peers", []):
        if row["format"] == "bc5":
            lines.append(f"| {row['tool']}, {row['input']} (whole process) | mean {row['mean_degrees']:.3g} deg vs "
                         f"{row['against']} | {row['seconds']:.3g} s |")
    for row in results.get("cluster", {}).get("runs", []):
        lines.append(f"| bake {row['scene']}, {row['mode']} | | {row['seconds']:.3g} s |")
    return "\n".join(lines)


def update_readme(results: dict, readme: Path) -> None:
    """Replace the block after ``<!-- bench-summary -->`` (up to the plot) with the summary."""
    text = readme.read_text()
    marker = "<!-- bench-summary -->"
    if marker not in text:
        return
    head, tail = text.split(marker, 1)
    rest = tail[tail.index("![error vs time]"):] if "![error vs time]" in tail else tail
    readme.write_text(head + marker + "\n\n" + summary_table(results) + "\n\n" + rest)


def source_checkout():
    """The source tree texbake runs from, or None when it is an installed package."""
    repo = Path(__file__).resolve().parents[1]
    return repo if (repo / "README.md").is_file() and (repo / "docs").is_dir() else None


def default_output_dir() -> Path:
    """Where a report goes without ``-o``: ``./texbake-bench``, unless the working folder is in
    the source checkout texbake runs from, which the bench writes into only when asked
    (``--update-docs``, or an explicit ``-o``): then ``texbake/bench`` in the user's cache folder
    (``$XDG_CACHE_HOME``, else ``~/.cache``)."""
    folder = Path("texbake-bench")
    repo = source_checkout()
    if repo is not None and folder.resolve().is_relative_to(repo.resolve()):
        return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "texbake" / "bench"
    return folder


SECTIONS = {"cube": bench_cube, "ibl": bench_ibl, "noise": bench_noise, "normalmap": bench_normalmap,
            "blocks": bench_blocks, "preview": bench_preview, "cluster": bench_cluster}


def run(quick: bool = False, output=None, update_docs: bool = False, sections=None) -> dict:
    """Run the sections and write the report; returns the results.

    Parameters
    ----------
    quick : bool
        Small sizes (a smoke run: its times do not rank the methods).
    output : path-like, optional
        Report folder, default ``default_output_dir()``.
    update_docs : bool
        Write ``docs/`` and the README's summary in the source checkout instead.
    sections : list of str, optional
        Only these (names of ``SECTIONS``): the report folder's previous full report keeps
        the others, and ``section_runs`` records when each section was measured.
    """
    from texbake.errors import ConfigError

    repo = source_checkout()
    if update_docs and repo is None:
        raise ConfigError("--update-docs: texbake is not running from a source checkout (no README.md and docs/)")
    folder = repo / "docs" if update_docs else Path(output or default_output_dir())
    names = list(SECTIONS) if not sections else list(sections)
    unknown = [name for name in names if name not in SECTIONS]
    if unknown:
        raise ConfigError(f"--section: expected some of {', '.join(SECTIONS)}, got {', '.join(unknown)}")
    results = {}
    if sections:
        previous = folder / "accuracy-vs-time.json"
        try:
            results = json.loads(previous.read_text())
        except (OSError, ValueError):
            raise ConfigError(f"--section: {previous} holds no earlier report to update; run every section once") from None
        if results.get("quick") != quick or any(name not in results for name in SECTIONS):
            raise ConfigError(f"--section: {previous} is not a {'quick' if quick else 'full'} report of every "
                              "section; run every section once")
    now = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    runs = results.get("section_runs") or {name: "an earlier run" for name in SECTIONS}
    hosts = _section_hosts(results) if results else {}
    results.update({"quick": quick, "machine": _machine(), "cube_supersample": 4 if quick else 8})
    from texbake.pipeline import install_table_store

    from texbake.kernels._jit import kernels_for_every_size

    # in-process bakes keep their tables where the CLI and the Python API do
    install_table_store()
    for name in names:
        start = time.perf_counter()
        # in process, the kernels as a process baking many runs them (``_jit.NUMPY_WAY_BUDGET``),
        # from the first round on; the whole processes measured are CLI calls as users make them
        with kernels_for_every_size():
            results[name] = SECTIONS[name](quick)
        runs[name] = now
        hosts[name] = results["machine"]["cpu"]
        print(f"bench: {name} done in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    results["section_runs"] = runs
    results["section_hosts"] = hosts
    write_report(results, folder)
    if update_docs:
        update_readme(results, repo / "README.md")
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, no whole-process peers (a smoke run)")
    parser.add_argument("-o", "--output", help="output folder (default ./texbake-bench)")
    parser.add_argument("--update-docs", action="store_true", help="write docs/ and the README summary (maintainers)")
    parser.add_argument("--section", action="append", choices=list(SECTIONS),
                        help="only this section (repeatable); the previous report keeps the others")
    args = parser.parse_args(argv)
    run(args.quick, args.output, args.update_docs, args.section)
    return 0


if __name__ == "__main__":
    sys.exit(main())
