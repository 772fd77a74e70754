"""Running bakes: one asset (read -> bake -> write) and whole scene plans.

``run_asset`` is the single path every command takes, so ``texbake cube`` and a
``type: cube`` asset in a scene produce the same bytes for the same spec.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

from . import __version__
from .errors import ConfigError, TexbakeError

def _stats_dict(stats) -> dict:
    return {"clamped": stats.clamped, "negative_clamped": stats.negative}


def run_cube(spec, output, timer) -> dict:
    """Read a panorama, bake a cube map, write ``output``; return the report."""
    from .bakers import cube
    from .formats import container_of, write_texture
    from .formats.atomic import prepare_output
    from .formats.image import read_image

    container = container_of(output)
    if container not in ("ktx2", "exr"):
        raise ConfigError(f"{output}: cube maps are written as .ktx2 or .exr")
    prepare_output(output, [spec.input])
    with timer.stage("read"):
        pixels, info = read_image(spec.input, role="color")
    with timer.stage("bake"):
        pano, counts = cube.prepare_panorama(pixels, spec, spec.input)
        texture = cube.bake(spec, pano, layout="ktx" if container == "ktx2" else "openexr")
    with timer.stage("write"):
        stats = write_texture(texture, output, spec.format, overflow=spec.overflow, ktx_metadata=spec.ktx_metadata,
                              zstd_level=spec.zstd)
    size = texture.levels[0].shape[1]
    return {
        "size": size,
        "levels": len(texture.levels),
        "filter": spec.filter,
        "latlong": spec.latlong,
        "yaw": spec.yaw,
        "format": spec.format,
        "input": {"file": str(spec.input), "width": info["width"], "height": info["height"], "bits": info["bits"]},
        "counts": dict(counts, **_stats_dict(stats)),
        "summary": f"cube {size}x{size} x6, {len(texture.levels)} level(s), {spec.filter}, {spec.latlong}, "
                   f"{spec.format}, clamped {stats.clamped}, non-finite {counts['nonfinite']}",
    }


def run_noise3d(spec, output, timer) -> dict:
    """Bake a tileable noise volume and write ``output``; return the report."""
    from .bakers import noise3d
    from .formats import container_of, write_texture
    from .formats.atomic import prepare_output

    if container_of(output) not in ("ktx2", "exr"):
        raise ConfigError(f"{output}: volumes are written as .ktx2 or .exr")
    prepare_output(output)
    with timer.stage("bake"):
        texture, facts = noise3d.bake(spec)
    with timer.stage("write"):
        stats = write_texture(texture, output, noise3d.output_format(spec), ktx_metadata=spec.ktx_metadata,
                              zstd_level=spec.zstd)
    width, height, depth = texture.extent
    return dict(
        facts,
        size=[width, height, depth],
        levels=len(texture.levels),
        format=noise3d.output_format(spec),
        counts=_stats_dict(stats),
        summary=f"noise3d {width}x{height}x{depth} {spec.noise} {spec.fractal} {spec.material}, "
                f"{len(texture.levels)} level(s), range [{facts['min']:.4f}, {facts['max']:.4f}]",
    )


def run_normalmap(spec, output, timer, displacement_output=None) -> dict:
    """Read a height field, bake its normal (and displacement) map; return the report."""
    from .bakers import normalmap
    from .formats import container_of, write_texture
    from .formats.atomic import prepare_output
    from .formats.image import read_image

    container_of(output)
    prepare_output(output, [spec.input])
    if displacement_output:
        if container_of(displacement_output) == "image" and spec.disp_format != "r16":
            raise ConfigError(f"{displacement_output}: PNG/TIFF displacement needs --disp-format r16")
        prepare_output(displacement_output, [spec.input, output])
        if Path(displacement_output).resolve() == Path(output).resolve():
            raise ConfigError(f"{displacement_output}: displacement output must differ from the normal map output")
    with timer.stage("read"):
        pixels, info = read_image(spec.input, role="data")
    with timer.stage("bake"):
        height = normalmap.prepare_height(pixels, spec, spec.input)
        texture, facts = normalmap.bake(spec, height)
        disp, disp_clamped = normalmap.bake_displacement(spec, height) if displacement_output else (None, 0)
    with timer.stage("write"):
        stats = write_texture(texture, output, spec.format, overflow="clamp", ktx_metadata=spec.ktx_metadata,
                              zstd_level=spec.zstd)
        disp_stats = None
        if disp is not None:
            disp_stats = write_texture(disp, displacement_output, spec.disp_format, overflow=spec.overflow,
                                       ktx_metadata=spec.ktx_metadata, zstd_level=spec.zstd)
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


def run_asset(asset_type: str, spec, output, **extra) -> dict:
    """Bake one asset to ``output`` and return its report (with per-stage timings).

    Parameters
    ----------
    asset_type : {'cube', 'noise3d', 'normalmap'}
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
        JSON-ready report.
    """
    from .bakers.common import Timer

    timer = Timer()
    start = time.perf_counter()
    runner = {"cube": run_cube, "noise3d": run_noise3d, "normalmap": run_normalmap}[asset_type]
    report = runner(spec, output, timer, **extra)
    report["output"] = str(output)
    report["timings"] = dict(timer.stages, total=time.perf_counter() - start)
    return report


def file_digest(path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def action_key(asset_type: str, spec, inputs, outputs) -> str:
    """Cache key: spec after defaults and planning, input contents, outputs, version.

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
    str
        Hex SHA-256.
    """
    from .bakers.common import spec_to_dict

    fields = spec_to_dict(spec)
    fields.pop("input", None)
    payload = {
        "type": asset_type,
        "spec": fields,
        "inputs": [file_digest(p) for p in inputs],
        "outputs": [Path(p).name for p in outputs],
        "texbake": __version__,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def _bake_job(asset_type, spec, outputs):
    """Worker entry point: bake one asset, never raise (the error goes in the result)."""
    try:
        extra = {"displacement_output": str(outputs[1])} if len(outputs) > 1 else {}
        report = run_asset(asset_type, spec, str(outputs[0]), **extra)
        return {"ok": True, "report": report}
    except TexbakeError as exc:
        return {"ok": False, "error": exc.message}
    except Exception as exc:  # one asset's crash must not stop the others
        return {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}


def _worker_init(threads: int) -> None:
    os.environ["NUMBA_NUM_THREADS"] = str(threads)


def load_manifest(path) -> dict:
    """The previous manifest, or an empty one if missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def _relative(path, root) -> str:
    return os.path.relpath(path, root)


def _up_to_date(previous: dict, key: str, outputs, root) -> bool:
    if not previous or previous.get("action_key") != key:
        return False
    recorded = previous.get("sha256", {})
    for out in outputs:
        p = Path(out)
        if not p.is_file() or recorded.get(_relative(p, root)) != file_digest(p):
            return False
    return True


def bake_scene(scene, *, jobs: int = 1, dry_run: bool = False, force: bool = False, all_assets: bool = False,
               progress=None) -> tuple:
    """Bake what a scene's effects need; skip what is up to date; write the manifest.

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

    Returns
    -------
    manifest : dict
        Per asset: name, type, files, status, reason, action key, seconds (and
        error); the effects with the assets they use.
    exit_code : int
        0, or 1 if any asset failed.
    """
    from .scene import plan_scene

    progress = progress or (lambda *args: None)
    manifest_path = scene.output / "manifest.json"
    previous = load_manifest(manifest_path).get("assets", {})
    entries = {}
    todo = []
    for planned in plan_scene(scene, all_assets=all_assets):
        entry = planned.entry
        record = {"name": entry.name, "type": entry.type, "reason": planned.reason,
                  "files": [_relative(p, scene.output) for p in (planned.outputs or [entry.file])]}
        if planned.action == "skip":
            record.update(status="skipped", files=[])
            entries[entry.name] = record
            progress(entry.name, "skipped", planned.reason)
            continue
        key = action_key(entry.type, planned.spec, entry.inputs, planned.outputs)
        record["action_key"] = key
        if not force and _up_to_date(previous.get(entry.name), key, planned.outputs, scene.output):
            record.update(status="up-to-date", seconds=0.0, sha256=previous[entry.name].get("sha256", {}))
            entries[entry.name] = record
            progress(entry.name, "up-to-date", record["files"][0])
            continue
        record["status"] = "would bake" if dry_run else "pending"
        entries[entry.name] = record
        todo.append((entry, planned))

    failed = False
    if not dry_run and todo:
        scene.output.mkdir(parents=True, exist_ok=True)
        start_times = {}
        if jobs > 1 and len(todo) > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            threads = max(1, (os.cpu_count() or 1) // jobs)
            with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                     initializer=_worker_init, initargs=(threads,)) as pool:
                futures = {}
                for entry, planned in todo:
                    start_times[entry.name] = time.perf_counter()
                    futures[entry.name] = pool.submit(_bake_job, entry.type, planned.spec, planned.outputs)
                results = {name: future.result() for name, future in futures.items()}
        else:
            results = {}
            for entry, planned in todo:
                start_times[entry.name] = time.perf_counter()
                results[entry.name] = _bake_job(entry.type, planned.spec, planned.outputs)
        for entry, planned in todo:
            result = results[entry.name]
            record = entries[entry.name]
            if result["ok"]:
                record.update(status="baked", seconds=round(result["report"]["timings"]["total"], 4),
                              sha256={_relative(p, scene.output): file_digest(p) for p in planned.outputs})
                progress(entry.name, "baked", f"{record['files'][0]} ({record['seconds']:.2f} s)")
            else:
                failed = True
                record.update(status="failed", error=result["error"])
                record.pop("action_key", None)
                progress(entry.name, "failed", result["error"])
    manifest = {
        "texbake": __version__,
        "scene": str(scene.path),
        "output": str(scene.output),
        "assets": entries,
        "effects": [dict({"type": e.type, "assets": [e.asset] if e.asset else []}, **e.params) for e in scene.effects],
    }
    if not dry_run:
        from .formats.atomic import write_bytes_atomic

        write_bytes_atomic(manifest_path, (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode())
    return manifest, (1 if failed else 0)
