"""Running bakes: one asset (read -> bake -> write) and whole scene plans.

``run_asset`` is the single path every command takes, so ``texbake cube`` and a
``type: cube`` asset in a scene produce the same bytes for the same spec.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import time
from contextlib import contextmanager
from pathlib import Path

from . import __version__
from .errors import ConfigError, TexbakeError

def _stats_dict(stats) -> dict:
    return {"clamped": stats.clamped, "negative_clamped": stats.negative}


def _clamp_text(stats) -> str:
    """The summary's count of values the format could not hold, negatives included."""
    text = f"clamped {stats.clamped}"
    return text + f" and {stats.negative} negative" if stats.negative else text


@functools.cache
def install_table_store() -> None:
    """Point the cube kernels at the on-disk table store (``TEXBAKE_TABLE_CACHE``), once per process.

    Big area-filter tables are kept there only, not in memory, so without it every bake at
    face sizes above 256 builds them again.
    """
    from . import conventions
    from .formats.tables import default_store
    from .kernels import resample, sphere

    resample.set_table_store(default_store([resample.__file__, sphere.__file__, conventions.__file__]))


def _use_table_store() -> dict:
    """Install the table store; return the table counts so far, for ``_table_use_since``."""
    from .kernels import resample

    install_table_store()
    return dict(resample.TABLE_COUNTS)


def _table_use_since(before: dict) -> dict:
    """Tables built and loaded from the store since ``before``."""
    from .kernels import resample

    return {key: resample.TABLE_COUNTS[key] - before[key] for key in before}


def run_cube(spec, output, timer) -> dict:
    """Read a panorama, bake a cube map (and its IBL stages), write the outputs; return the report."""
    from .bakers import cube
    from .formats import check_block_container, container_of, write_texture
    from .formats.atomic import prepare_output, write_bytes_atomic
    from .formats.image import read_image
    from .bakers.common import parse_memory

    container = container_of(output, ("ktx2", "exr"))
    check_block_container(output, spec.format)
    if spec.specular != "none" and container != "ktx2":
        raise ConfigError(f"{output}: a GGX chain has several levels; write it as .ktx2 (EXR cube maps hold one)")
    prepare_output(output, [spec.input])
    extra_outputs = [p for p in (spec.sh, spec.irradiance) if p]
    for path in extra_outputs:
        prepare_output(path, [spec.input, output])
    if len({str(Path(p).resolve()) for p in [output] + extra_outputs}) != 1 + len(extra_outputs):
        raise ConfigError(f"{output}: the cube, --sh and --irradiance outputs must be different files")
    from .bakers import ibl as ibl_stages

    with timer.stage("read"):
        pixels, info = read_image(spec.input, role="color", max_bytes=parse_memory(spec.max_memory))
    with timer.stage("bake"):
        pano, counts = cube.prepare_panorama(pixels, spec, spec.input)
    tables_before = _use_table_store()
    # handed over alone in a list, the panorama (as big as the cube) is freed before the mips
    handed_over = [pano]
    del pixels, pano
    baked = ibl_stages.bake_cube_set(spec, handed_over, __version__,
                                     storage="ktx" if container == "ktx2" else "openexr", sh=bool(spec.sh),
                                     irradiance=bool(spec.irradiance), timer=timer)
    texture, irradiance, report = baked.cube, baked.irradiance, baked.report
    for key, path in (("sh", spec.sh), ("irradiance", spec.irradiance)):
        if key in report:
            report[key]["file"] = str(path)
    sh_payload = (json.dumps(baked.sh, indent=2) + "\n").encode() if baked.sh is not None else None
    with timer.stage("write"):
        stats = write_texture(texture, output, spec.format, overflow=spec.overflow, ktx_metadata=spec.ktx_metadata,
                              zstd_level=spec.zstd, quality=spec.quality)
        if irradiance is not None:
            irradiance_stats = write_texture(irradiance, spec.irradiance, spec.format, overflow=spec.overflow,
                                             ktx_metadata=spec.ktx_metadata, zstd_level=spec.zstd, quality=spec.quality)
            report["irradiance"]["counts"] = _stats_dict(irradiance_stats)
        if sh_payload is not None:
            write_bytes_atomic(spec.sh, sh_payload)
    size = texture.levels[0].shape[1]
    specular = f", GGX chain of {len(texture.levels)}" if spec.specular == "ggx" else ""
    return dict(report, **{
        "size": size,
        "levels": len(texture.levels),
        "filter": spec.filter,
        "latlong": spec.latlong,
        "yaw": spec.yaw,
        "layout": spec.layout,
        "format": spec.format,
        "input": {"file": str(spec.input), "width": info["width"], "height": info["height"], "bits": info["bits"]},
        "counts": dict(counts, **_stats_dict(stats)),
        "tables": _table_use_since(tables_before),
        "summary": f"cube {size}x{size} x6, {len(texture.levels)} level(s){specular}, {spec.filter}, {spec.latlong}, "
                   f"{'three.js layout, ' if spec.layout == 'threejs' else ''}{spec.format}, {_clamp_text(stats)}, non-finite {counts['nonfinite']}",
    })


def run_noise3d(spec, output, timer) -> dict:
    """Bake a tileable noise volume and write ``output``; return the report."""
    from .bakers import noise3d
    from .formats import check_block_container, container_of, write_texture
    from .formats.atomic import prepare_output
    from .formats.blocks import is_block_format

    container = container_of(output, ("ktx2", "exr"))
    if spec.mips and container != "ktx2":
        raise ConfigError(f"{output}: mips: an EXR slice stack holds one level; write .ktx2 for a mip chain")
    prepare_output(output)
    fmt = noise3d.output_format(spec, container)
    check_block_container(output, fmt)
    # the stored values depend on the format (UNORM formats are normalised): fix it first
    spec = dataclasses.replace(spec, format=fmt)
    store = None
    if container == "ktx2" and not is_block_format(fmt):
        from .formats.pixels import encode, get_format

        # the level is kept as the file stores it (an r8 volume is a quarter of its float32 values)
        pixel_format = get_format(fmt)
        store = (pixel_format.name, lambda values: encode(values, pixel_format, "clamp"))
    with timer.stage("bake"):
        texture, facts = noise3d.bake(spec, store=store)
    with timer.stage("write"):
        stats = write_texture(texture, output, fmt, ktx_metadata=spec.ktx_metadata, zstd_level=spec.zstd,
                              quality=spec.quality)
    width, height, depth = texture.extent
    return dict(
        facts,
        size=[width, height, depth],
        levels=len(texture.levels),
        format=fmt,
        counts=_stats_dict(stats),
        summary=f"noise3d {width}x{height}x{depth} {spec.noise} {spec.fractal} {spec.material}, "
                f"{len(texture.levels)} level(s), range [{facts['min']:.4f}, {facts['max']:.4f}]",
    )


def run_normalmap(spec, output, timer, displacement_output=None) -> dict:
    """Read a height field, bake its normal (and displacement) map; return the report."""
    from .bakers import normalmap
    from .formats import check_block_container, container_of, write_texture
    from .formats.atomic import prepare_output
    from .formats.image import read_image
    from .bakers.common import parse_memory

    if spec.mips and container_of(output) != "ktx2":
        raise ConfigError(f"{output}: mips: PNG, TIFF and EXR outputs hold one level; write .ktx2 for a mip chain")
    check_block_container(output, spec.format)
    prepare_output(output, [spec.input])
    if displacement_output:
        check_block_container(displacement_output, spec.disp_format)
        if container_of(displacement_output) == "image" and spec.disp_format != "r16":
            raise ConfigError(f"{displacement_output}: PNG/TIFF displacement needs disp_format r16 (--disp-format r16)")
        prepare_output(displacement_output, [spec.input, output])
        if Path(displacement_output).resolve() == Path(output).resolve():
            raise ConfigError(f"{displacement_output}: displacement output must differ from the normal map output")
    with timer.stage("read"):
        pixels, info = read_image(spec.input, role="data", max_bytes=parse_memory(spec.max_memory))
    with timer.stage("bake"):
        height = normalmap.prepare_height(pixels, spec, spec.input)
        del pixels  # where the heights are a new array (luma, invert), the decoded image goes now
        texture, facts = normalmap.bake(spec, height)
        disp, disp_clamped = normalmap.bake_displacement(spec, height) if displacement_output else (None, 0)
        del height
    with timer.stage("write"):
        stats = write_texture(texture, output, spec.format, overflow="clamp", ktx_metadata=spec.ktx_metadata,
                              zstd_level=spec.zstd, quality=spec.quality)
        disp_stats = None
        if disp is not None:
            disp_stats = write_texture(disp, displacement_output, spec.disp_format, overflow=spec.overflow,
                                       ktx_metadata=spec.ktx_metadata, zstd_level=spec.zstd, quality=spec.quality)
            if spec.disp_format == "r32f":
                # r16f's encode counts these among the values past its own range
                disp_stats.clamped += disp_clamped
    report = dict(
        facts,
        size=[int(texture.extent[0]), int(texture.extent[1])],
        levels=len(texture.levels),
        format=spec.format,
        input={"file": str(spec.input), "width": info["width"], "height": info["height"], "bits": info["bits"],
               "channels": info["channels"]},
        counts=_stats_dict(stats),
        summary=f"normalmap {texture.extent[0]}x{texture.extent[1]} {spec.kernel} {spec.convention} "
                f"strength {facts['strength']:.6g}, {len(texture.levels)} level(s)",
    )
    if disp is not None:
        report["displacement"] = {"file": str(displacement_output), "format": spec.disp_format,
                                  "midlevel": spec.midlevel, "scale": spec.scale, "counts": _stats_dict(disp_stats)}
    return report


def run_brdf_lut(spec, output, timer) -> dict:
    """Integrate the split-sum BRDF table and write ``output``; return the report."""
    from .bakers import brdf_lut
    from .formats import container_of, write_texture
    from .formats.atomic import prepare_output

    container = container_of(output, ("ktx2", "exr"))
    prepare_output(output)
    with timer.stage("bake"):
        texture = brdf_lut.bake(spec, container)
    fmt = brdf_lut.storage_format(spec, container)
    with timer.stage("write"):
        write_texture(texture, output, fmt, ktx_metadata=spec.ktx_metadata, zstd_level=spec.zstd)
    table = texture.levels[0]
    return {
        "size": [spec.size, spec.size],
        "samples": spec.samples,
        "format": fmt,
        "definition": "texel (i, j): (A, B) for NdotV = (i + 0.5) / W, perceptual roughness = (j + 0.5) / H; "
                      "integral f_spec cos = F0 A + B (Schlick Fresnel, height-correlated Smith-GGX)",
        "range": {"A": [float(table[..., 0].min()), float(table[..., 0].max())],
                  "B": [float(table[..., 1].min()), float(table[..., 1].max())]},
        "summary": f"brdf-lut {spec.size}x{spec.size}, {spec.samples} samples, {fmt}",
    }


def run_asset(asset_type: str, spec, output, **extra) -> dict:
    """Bake one asset to ``output`` and return its report (with per-stage timings).

    All of the asset's files are renamed into place together, after each has been
    written, verified and fsynced (:func:`texbake.formats.atomic.output_transaction`).

    Parameters
    ----------
    asset_type : {'cube', 'noise3d', 'normalmap', 'brdf_lut'}
        Asset type.
    spec : dataclass
        Validated Spec.
    output : str or os.PathLike
        Output file.
    **extra
        ``displacement_output`` for normal maps.

    Returns
    -------
    dict
        JSON-ready report; ``sha256`` maps each file written to the SHA-256 of the
        bytes written.
    """
    _, finish = stage_asset(asset_type, spec, output, **extra)
    return finish()


def stage_asset(asset_type: str, spec, output, **extra):
    """:func:`run_asset` up to its commit: the asset's files written and verified, not yet
    fsynced or renamed into place.

    A command baking several inputs calls ``finish`` on another thread while it bakes the
    next input, so the disk's fsyncs overlap that bake.

    Parameters
    ----------
    asset_type, spec, output, **extra
        As for :func:`run_asset`.

    Returns
    -------
    report : dict
        The report so far (its ``timings`` are filled by ``finish``).
    finish : callable
        ``finish()`` fsyncs and renames the files (all or none, see
        :meth:`texbake.formats.atomic.OutputTransaction.finish`) and returns the report;
        it raises :class:`~texbake.errors.OutputError` if that fails.
    """
    from .bakers.common import Timer
    from .formats.atomic import output_transaction

    timer = Timer()
    start = time.perf_counter()
    runner = {"cube": run_cube, "noise3d": run_noise3d, "normalmap": run_normalmap,
              "brdf_lut": run_brdf_lut}[asset_type]
    with output_transaction(deferred=True) as transaction:
        report = runner(spec, output, timer, **extra)
    report["output"] = str(output)
    report["sha256"] = transaction.pending_digests()
    staged = time.perf_counter()

    def finish() -> dict:
        transaction.finish()
        done = time.perf_counter()
        report["timings"] = dict(timer.stages, commit=done - staged, total=done - start)
        return report

    return report, finish


def file_digest(path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def action_key_parts(asset_type: str, spec, inputs, outputs) -> dict:
    """What an asset's cache key hashes: the planned spec, input contents, output names, version.

    Parameters
    ----------
    asset_type : str
        Asset type.
    spec : dataclass
        The planned Spec.
    inputs : iterable of path-like
        Input files whose bytes the result depends on.
    outputs : iterable of path-like
        Output files (their names and containers change what is written).

    Returns
    -------
    dict
        JSON-ready; recorded in the manifest so a later run can say what changed.
    """
    from .bakers.common import spec_to_dict

    fields = spec_to_dict(spec)
    # where inputs and outputs live is not what is baked; their bytes and names are
    for name in ("input", "sh", "irradiance"):
        fields.pop(name, None)
    return {
        "type": asset_type,
        "spec": fields,
        "inputs": {Path(p).name: file_digest(p) for p in inputs},
        "outputs": [Path(p).name for p in outputs],
        "texbake": __version__,
    }


def action_key(asset_type: str, spec, inputs, outputs) -> str:
    """Cache key: SHA-256 of :func:`action_key_parts` (see there)."""
    return _key_of(action_key_parts(asset_type, spec, inputs, outputs))


def _key_of(parts: dict) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


def _rebake_reason(previous, parts: dict, outputs, root, force: bool) -> str:
    """Why an asset bakes: what differs from the run its manifest record describes."""
    if force:
        return "--force"
    if not isinstance(previous, dict):
        return "not baked before"
    if previous.get("status") == "failed":
        return "failed last time"
    before = previous.get("key")
    if isinstance(before, dict):
        changes = []
        old_spec, new_spec = before.get("spec", {}), parts["spec"]
        for name in sorted(set(old_spec) | set(new_spec)):
            if old_spec.get(name) != new_spec.get(name):
                changes.append(f"setting {name}: {old_spec.get(name)!r} -> {new_spec.get(name)!r}")
        for name, digest in parts["inputs"].items():
            if before.get("inputs", {}).get(name) != digest:
                changes.append(f"input {name} changed")
        if before.get("outputs") != parts["outputs"]:
            changes.append(f"outputs {before.get('outputs')} -> {parts['outputs']}")
        if before.get("texbake") != parts["texbake"]:
            changes.append(f"texbake {before.get('texbake')} -> {parts['texbake']}")
        if changes:
            return "; ".join(changes)
    recorded = previous.get("sha256") if isinstance(previous.get("sha256"), dict) else {}
    for out in outputs:
        p = Path(out)
        if not p.is_file():
            return f"output {p.name} is missing"
        if recorded.get(_relative(p, root)) != file_digest(p):
            return f"output {p.name} differs from what was written"
    return "its cache key changed"


def _bake_job(asset_type, spec, output, displacement_output=None):
    """Worker entry point: bake one asset, never raise (the error goes in the result)."""
    try:
        extra = {"displacement_output": displacement_output} if displacement_output else {}
        report = run_asset(asset_type, spec, output, **extra)
        return {"ok": True, "report": report}
    except TexbakeError as exc:
        return {"ok": False, "error": exc.message}
    except Exception as exc:  # one asset's crash must not stop the others
        return {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}


def _swap_paths(value, mapping: dict):
    """``value`` (a report: dicts, lists, strings) with every path string in ``mapping`` replaced."""
    if isinstance(value, dict):
        return {_swap_paths(k, mapping): _swap_paths(v, mapping) for k, v in value.items()}
    if isinstance(value, list):
        return [_swap_paths(v, mapping) for v in value]
    if isinstance(value, str):
        for old, new in mapping.items():
            value = value.replace(old, new)
    return value


def bake_detached(asset_type, spec, output, displacement_output, inputs: dict, outputs: list, texbake_version: str):
    """Bake one asset on a machine that shares no files with the caller (a cluster worker).

    The inputs' bytes are written into a private folder under their own names, the
    asset bakes there, and the files it wrote come back as bytes with their intended
    paths; reports and errors name the caller's paths, never the private ones.

    Parameters
    ----------
    asset_type, spec, output, displacement_output
        As for a local bake (paths as the caller sees them).
    inputs : dict
        Input path (as in ``spec``) -> its bytes.
    outputs : list of str
        The caller's output paths; files written next to them (sidecars) come back too.
    texbake_version : str
        The caller's texbake version: a worker running another refuses the task.

    Returns
    -------
    dict
        ``{"ok": True, "report": ..., "files": {path: bytes}}`` or ``{"ok": False, "error": ...}``.
    """
    import socket
    import tempfile

    if texbake_version != __version__:
        return {"ok": False, "error": f"worker {socket.gethostname()} runs texbake {__version__}, the client "
                                      f"{texbake_version}: install the same version on every worker"}
    with tempfile.TemporaryDirectory(prefix="texbake-task-") as private:
        private = Path(private)
        local = {}
        for index, (path, payload) in enumerate(inputs.items()):
            target = private / "in" / str(index) / Path(path).name
            target.parent.mkdir(parents=True)
            target.write_bytes(payload)
            local[str(path)] = str(target)
        folders = {}
        for path in outputs:
            folder = str(Path(path).parent)
            if folder not in folders:
                folders[folder] = private / "out" / str(len(folders))
                folders[folder].mkdir(parents=True)
            local[str(path)] = str(folders[folder] / Path(path).name)
        back = {new: old for old, new in local.items()}
        for folder, mirror in folders.items():
            back[str(mirror)] = folder
        # longest first, so a folder never replaces part of a file path in it
        back = dict(sorted(back.items(), key=lambda item: -len(item[0])))
        fields = {f.name: local.get(str(getattr(spec, f.name)), getattr(spec, f.name))
                  for f in dataclasses.fields(spec) if isinstance(getattr(spec, f.name), (str, os.PathLike))}
        result = _bake_job(asset_type, dataclasses.replace(spec, **fields), local[str(output)],
                           local[str(displacement_output)] if displacement_output else None)
        if not result["ok"]:
            return _swap_paths(result, back)
        files = {}
        for written in result["report"]["sha256"]:
            files[_swap_paths(written, back)] = Path(written).read_bytes()
        return dict(_swap_paths(result, back), files=files)


def _definitions(report: dict) -> dict:
    """What the IBL outputs of an asset mean, for its manifest record."""
    out = {}
    specular = report.get("specular")
    if specular:
        out["specular"] = {k: specular[k] for k in ("model", "levels", "roughness", "shader", "texel_value",
                                                    "estimator")}
    if "sh" in report:
        out["sh"] = {"basis": "real SH bands 0-2 (see the file's basis)", "ringing": report["sh"]["ringing"]}
    if "irradiance" in report:
        out["irradiance"] = {"definition": report["irradiance"]["definition"]}
    if "definition" in report:
        out["definition"] = report["definition"]
    return out


def load_manifest(path) -> tuple:
    """The previous manifest's assets, and what was wrong with the file if anything.

    A missing manifest is no problem; an unreadable, non-JSON or wrongly shaped one is
    treated as absent (every asset re-bakes), with the reason returned for a warning.

    Returns
    -------
    assets : dict
        Asset name -> record (only records that are mappings).
    problem : str or None
    """
    path = Path(path)
    try:
        data = json.loads(path.read_bytes())
    except FileNotFoundError:
        return {}, None
    except (OSError, ValueError) as exc:
        return {}, f"{path}: unreadable manifest ({type(exc).__name__})"
    assets = data.get("assets") if isinstance(data, dict) else None
    if not isinstance(assets, dict):
        return {}, f"{path}: manifest is not a texbake manifest (expected a mapping with an 'assets' mapping)"
    return {name: record for name, record in assets.items() if isinstance(record, dict)}, None


def _relative(path, root) -> str:
    return os.path.relpath(path, root)


def _up_to_date(previous, key: str, outputs, root) -> bool:
    if not isinstance(previous, dict) or previous.get("action_key") != key:
        return False
    recorded = previous.get("sha256")
    if not isinstance(recorded, dict):
        return False
    for out in outputs:
        p = Path(out)
        if not p.is_file() or recorded.get(_relative(p, root)) != file_digest(p):
            return False
    return True


LOCK_NAME = ".texbake.lock"


@contextmanager
def output_lock(folder, *, wait: bool = True, notify=None):
    """Hold an exclusive lock on an output folder for one bake run.

    Two runs into one folder would interleave their outputs and manifests; the
    second waits (saying so through ``notify``) or, with ``wait=False``, fails.

    Parameters
    ----------
    folder : pathlib.Path
        The scene's output folder (created if missing).
    wait : bool
        Block until the other run finishes.
    notify : callable, optional
        Called with one line when the lock is busy.

    Raises
    ------
    OutputError
        If the folder cannot hold the lock file, or it is busy and ``wait`` is off.
    """
    import fcntl

    from .errors import OutputError
    from .formats.atomic import ensure_directory

    ensure_directory(folder)
    lock_path = Path(folder) / LOCK_NAME
    try:
        handle = open(lock_path, "a+b")
    except OSError as exc:
        raise OutputError(f"{lock_path}: cannot open the output folder's lock ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                raise OutputError(f"{folder}: another texbake bake is writing into this folder (--no-wait)") from None
            if notify:
                notify(f"texbake: waiting for another bake of {folder} to finish")
            fcntl.flock(handle, fcntl.LOCK_EX)
        yield
    finally:
        handle.close()


def _compile_notice_once(pending, line: str) -> None:
    """In a ``-j`` worker: print ``line`` on stderr before this process compiles a kernel for a
    large input (``kernels.set_compile_notice``), unless another worker has (``pending``: a
    shared flag, 1 until one prints it)."""
    import sys

    from .kernels import set_compile_notice

    def notice():
        with pending.get_lock():
            if not pending.value:
                return
            pending.value = 0
        print(line, file=sys.stderr, flush=True)

    set_compile_notice(notice)


def bake_scene(scene, *, jobs: int = 1, dry_run: bool = False, force: bool = False, all_assets: bool = False,
               progress=None, wait: bool = True, notify=None, explain=None, executor=None,
               compile_notice: str | None = None) -> tuple:
    """Bake what a scene's effects need; skip what is up to date; write the manifest.

    The run holds the output folder's lock (:func:`output_lock`), removes
    temporaries of killed runs, and rewrites the manifest after every finished
    asset, so a run killed half-way keeps what it finished.

    Parameters
    ----------
    scene : Scene
        From :func:`texbake.scene.load_scene`.
    jobs : int
        Parallel processes (spawned); numba threads are split between them.
    dry_run : bool
        Plan only: write nothing.
    force : bool
        Re-bake even up-to-date assets.
    all_assets : bool
        Bake every asset, not just the ones effects use.
    progress : callable, optional
        Called with ``(name, status, detail)`` as assets finish.
    wait : bool
        Wait for another run holding the output folder (else fail).
    notify : callable, optional
        Called with one line for warnings (a damaged manifest, a busy lock).
    explain : callable, optional
        Called with one line per decision worth knowing with ``-v``: why each asset
        bakes (which setting, input or output changed), output folders created.
    executor : object, optional
        Runs the assets elsewhere instead of ``jobs``: its ``run(tasks, on_result)``
        takes ``(name, (type, spec, output, displacement, inputs, outputs))`` tasks and
        reports :func:`bake_detached` results in completion order; the files they
        carry are written here (:class:`texbake.executors.dask.DaskExecutor`).
    compile_notice : str, optional
        With ``jobs``: a line that the first worker about to compile a kernel for a large
        input prints on stderr, once among them (``kernels.set_compile_notice``; the CLI's
        on a terminal).  In this process the caller registers its own.

    Returns
    -------
    manifest : dict
        Per asset: name, type, files, status, reason, action key, seconds (and
        error); the effects with the assets they use.
    exit_code : int
        0, or 1 if any asset failed.
    """
    from .scene import plan_scene

    plan = plan_scene(scene, all_assets=all_assets)
    if dry_run:
        return _bake_plan(scene, plan, jobs=jobs, dry_run=True, force=force, progress=progress, notify=notify,
                          explain=explain)
    if explain and not scene.output.exists():
        explain(f"texbake: creating output folder {scene.output}")
    with output_lock(scene.output, wait=wait, notify=notify):
        return _bake_plan(scene, plan, jobs=jobs, dry_run=False, force=force, progress=progress, notify=notify,
                          explain=explain, executor=executor, compile_notice=compile_notice)


def _write_returned(files: dict, digests: dict, inputs) -> None:
    """Write the files a detached bake sent back, all renamed into place together."""
    from .errors import OutputError
    from .formats.atomic import output_transaction, prepare_output, write_bytes_atomic

    with output_transaction():
        for path, payload in files.items():
            if hashlib.sha256(payload).hexdigest() != digests.get(path):
                raise OutputError(f"{path}: the bytes received differ from those the worker wrote")
            prepare_output(path, inputs)
            write_bytes_atomic(path, payload)


def _bake_plan(scene, plan, *, jobs, dry_run, force, progress, notify, explain=None, executor=None,
               compile_notice=None) -> tuple:
    from .formats.atomic import remove_stale_temporaries, write_bytes_atomic

    progress = progress or (lambda *args: None)
    manifest_path = scene.output / "manifest.json"
    previous, problem = load_manifest(manifest_path)
    if problem and notify:
        notify(f"texbake: warning: {problem}; treating it as absent, every asset re-bakes")
    if not dry_run:
        folders = {scene.output} | {Path(p).parent for planned in plan for p in planned.outputs}
        for folder in sorted(folders):
            if explain and not folder.exists():
                explain(f"texbake: creating output folder {folder}")
            remove_stale_temporaries(folder)
    entries = {}
    todo = {}
    for planned in plan:
        entry = planned.entry
        record = {"name": entry.name, "type": entry.type, "reason": planned.reason,
                  "files": [_relative(p, scene.output) for p in (planned.outputs or [entry.file])]}
        if planned.action == "skip":
            record.update(status="skipped", files=[])
            entries[entry.name] = record
            progress(entry.name, "skipped", planned.reason)
            continue
        parts = action_key_parts(entry.type, planned.spec, entry.inputs, planned.outputs)
        key = _key_of(parts)
        record["action_key"] = key
        record["key"] = parts
        if not force and _up_to_date(previous.get(entry.name), key, planned.outputs, scene.output):
            record.update(status="up-to-date", seconds=0.0, sha256=previous[entry.name]["sha256"])
            record.update({k: previous[entry.name][k] for k in ("specular", "sh", "irradiance", "definition")
                           if k in previous[entry.name]})
            entries[entry.name] = record
            progress(entry.name, "up-to-date", record["files"][0])
            continue
        record["status"] = "would bake" if dry_run else "pending"
        record["why"] = _rebake_reason(previous.get(entry.name), parts, planned.outputs, scene.output, force)
        if explain:
            explain(f"texbake: {entry.name} bakes: {record['why']}")
        entries[entry.name] = record
        todo[entry.name] = planned

    def manifest(finished_only: bool) -> dict:
        assets = {}
        for name, record in entries.items():
            if finished_only and name in todo and record["status"] == "pending":
                # until this asset finishes, its previous record still describes its files
                if isinstance(previous.get(name), dict):
                    assets[name] = previous[name]
                continue
            assets[name] = record
        return {
            "texbake": __version__,
            "scene": str(scene.path),
            "output": str(scene.output),
            "assets": assets,
            "effects": [dict({"type": e.type, "assets": e.assets}, **e.params)
                        for e in scene.effects],
        }

    def write_manifest(finished_only: bool) -> None:
        payload = json.dumps(manifest(finished_only), indent=2, sort_keys=True) + "\n"
        write_bytes_atomic(manifest_path, payload.encode())

    failed = []

    def on_result(name, result):
        planned = todo[name]
        record = entries[name]
        if result["ok"] and "files" in result:
            try:
                _write_returned(result["files"], result["report"]["sha256"], planned.entry.inputs)
            except TexbakeError as exc:
                result = {"ok": False, "error": exc.message}
        if result["ok"]:
            digests = result["report"]["sha256"]
            record.update(status="baked", seconds=round(result["report"]["timings"]["total"], 4),
                          sha256={_relative(p, scene.output): digests[str(p)] for p in planned.outputs})
            record.update(_definitions(result["report"]))
            progress(name, "baked", f"{record['files'][0]} ({record['seconds']:.2f} s)")
        else:
            failed.append(name)
            record.update(status="failed", error=result["error"])
            record.pop("action_key", None)
            progress(name, "failed", result["error"])
        write_manifest(finished_only=True)

    if not dry_run and todo:
        tasks = [(name, (planned.entry.type, planned.spec, str(planned.entry.file),
                         str(planned.entry.displacement_file) if planned.displacement else None))
                 for name, planned in todo.items()]
        if executor is not None:
            executor.run([(name, (planned.entry.type, planned.spec, str(planned.entry.file),
                                  str(planned.entry.displacement_file) if planned.displacement else None,
                                  [str(p) for p in planned.entry.inputs], [str(p) for p in planned.outputs]))
                          for name, planned in todo.items()], on_result)
        elif jobs > 1 and len(todo) > 1:
            from .executors.local import run_tasks

            setup = None
            if compile_notice:
                import multiprocessing

                setup = (_compile_notice_once, multiprocessing.get_context("spawn").Value("b", 1), compile_notice)
            run_tasks(tasks, _bake_job, jobs=jobs, on_result=on_result, worker_setup=setup)
        else:
            for name, args in tasks:
                on_result(name, _bake_job(*args))
    if not dry_run:
        write_manifest(finished_only=False)
    return manifest(finished_only=False), (1 if failed else 0)
