"""Running bakes: one asset (read -> bake -> write) and whole scene plans.

``run_asset`` is the single path every command takes, so ``texbake cube`` and a
``type: cube`` asset in a scene produce the same bytes for the same spec.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

from . import __version__
from .errors import ConfigError, TexbakeError

ASSET_TYPES = ("cube", "noise3d", "normalmap")


def spec_class(asset_type: str):
    """The Spec dataclass of an asset type.

    Parameters
    ----------
    asset_type : {'cube', 'noise3d', 'normalmap'}
        Asset type.

    Returns
    -------
    type
    """
    if asset_type == "cube":
        from .bakers.cube import CubeSpec

        return CubeSpec
    if asset_type == "noise3d":
        from .bakers.noise3d import Noise3DSpec

        return Noise3DSpec
    if asset_type == "normalmap":
        from .bakers.normalmap import NormalMapSpec

        return NormalMapSpec
    raise ConfigError(f"type: expected one of {', '.join(ASSET_TYPES)}, got {asset_type!r}")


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
        stats = write_texture(texture, output, spec.format, overflow=spec.overflow, ktx_metadata=spec.ktx_metadata)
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
        stats = write_texture(texture, output, noise3d.output_format(spec), ktx_metadata=spec.ktx_metadata)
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
        disp = normalmap.bake_displacement(spec, height) if displacement_output else None
    with timer.stage("write"):
        stats = write_texture(texture, output, spec.format, overflow="clamp", ktx_metadata=spec.ktx_metadata)
        disp_stats = None
        if disp is not None:
            disp_stats = write_texture(disp, displacement_output, spec.disp_format, overflow=spec.overflow,
                                       ktx_metadata=spec.ktx_metadata)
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


def action_key(asset_type: str, spec, inputs) -> str:
    """Cache key: spec after defaults, input file contents, texbake version.

    Parameters
    ----------
    asset_type : str
        Asset type.
    spec : dataclass
        The Spec.
    inputs : iterable of path-like
        Input files whose bytes the result depends on.

    Returns
    -------
    str
        Hex SHA-256.
    """
    from .bakers.common import spec_to_dict

    fields = spec_to_dict(spec)
    for name in ("input",):
        fields.pop(name, None)
    payload = {
        "type": asset_type,
        "spec": fields,
        "inputs": [file_digest(p) for p in inputs],
        "texbake": __version__,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


__all__ = ["ASSET_TYPES", "run_asset", "action_key", "spec_class", "file_digest", "TexbakeError",
           "dataclasses", "os"]
