"""Run the preview: read baked files back, render each effect, check it, write results.

Outputs in the preview directory: ``<effect>-<asset>.png`` (sRGB 8-bit), ``sheet.png``
(all renders, labelled with effect, asset and verdict) and ``report.json`` (per
effect: asset files, GL renderer, render time, pixels compared, mean/p95/max
error, tolerances, pass/fail).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError


@dataclass
class EffectJob:
    """One effect to render: its type, parameters, asset files and source references."""

    type: str
    params: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)


def jobs_from_scene(scene) -> list:
    """Effect jobs for a loaded scene, with the sources the CPU references need."""
    from ..scene import plan_scene

    planned = {p.entry.name: p for p in plan_scene(scene)}
    jobs = []
    for effect in scene.effects:
        job = EffectJob(effect.type, dict(effect.params))
        if effect.asset:
            entry = scene.assets[effect.asset]
            spec = planned[effect.asset].spec or entry.spec
            job.files["asset"] = entry.file
            job.source = {"name": effect.asset, "spec": spec}
            if effect.type == "displacement":
                job.files["displacement"] = entry.displacement_file
            if effect.type == "ibl":
                job.files["lut"] = scene.assets[effect.params["lut"]].file
                if effect.params["diffuse"] == "sh":
                    job.files["sh"] = entry.sh_file
                else:
                    job.files["irradiance"] = entry.irradiance_file
        jobs.append(job)
    return jobs


def _require(path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: baked file is missing; run 'texbake bake' on the scene first")
    return path


#: What each effect needs of its file: texture kind, and a phrase for the message.
_NEEDS = {"envmap": ("cube", "a cube map"), "ibl": ("cube", "a cube map"), "solid": ("volume", "a 3D texture"),
          "bump": ("2d", "a 2D normal map"), "displacement": ("2d", "a 2D normal map")}
_KIND_NAMES = {"cube": "a cube map", "volume": "a 3D texture", "2d": "a 2D texture"}


def _check_kind(path, texture, effect: str, role: str = "asset") -> None:
    from ..errors import ConfigError

    if role == "displacement":
        wanted, phrase = "2d", "a 2D displacement map"
    else:
        wanted, phrase = _NEEDS[effect]
    if texture.kind != wanted:
        raise ConfigError(f"{path} is {_KIND_NAMES[texture.kind]}, the {effect} effect needs {phrase}")
    if role == "asset" and effect in ("bump", "displacement") and texture.semantic not in ("normal", "color"):
        raise ConfigError(f"{path} is a {texture.semantic} map, the {effect} effect needs {phrase}")


def _render_job(job: EffectJob, size):
    from ..bakers import normalmap as normalmap_baker
    from ..formats import read_texture
    from ..formats.image import read_image
    from . import bump, displacement, envmap, lattice, solid

    if job.type == "lattice":
        return lattice.render(size, tuple(job.params.get("repeat", (8, 8))), tuple(job.params.get("bar", (0.5, 0.5))))
    spec = job.source.get("spec")
    path = _require(job.files["asset"])
    texture = read_texture(path)
    _check_kind(path, texture, job.type)
    if job.type == "envmap":
        levels = _gl_layout(texture.levels, spec)
        if texture.metadata.get("cube_convention") == "openexr":
            levels = [exr_cube_to_ktx(texture.levels[0])]
        source = None
        if spec is not None:
            pano, _ = read_image(spec.input, role="color")
            source = {"pano": pano[..., :3] if pano.shape[2] >= 3 else np.repeat(pano[..., :1], 3, 2),
                      "latlong": spec.latlong, "yaw": float(spec.yaw), "filter": spec.filter,
                      "specular": getattr(spec, "specular", "none")}
        result = envmap.render(size, levels, float(job.params.get("roughness", 0.0)), source)
    elif job.type == "ibl":
        result = _render_ibl(job, size, texture, spec)
    elif job.type == "solid":
        reference = None
        if spec is not None:
            from ..bakers.noise3d import evaluate

            reference = lambda coords: evaluate(spec, coords)  # noqa: E731
        result = solid.render(size, texture.levels, float(job.params.get("scale", 1.0)), reference)
    else:
        settings = bump.decode_settings(texture.metadata, texture.channels, getattr(spec, "convention", None))
        height = normals = None
        if spec is not None:
            from ..kernels import gradient

            pixels, _ = read_image(spec.input, role="data")
            height = normalmap_baker.prepare_height(pixels, spec, spec.input)
            normals = gradient.height_to_normals(height, spec.kernel, spec.texel_strength(height.shape[1]),
                                                 "opengl", spec.wrap).astype(np.float64)
        if job.type == "bump":
            result = bump.render(size, texture.levels, settings, normals)
        else:
            disp_path = _require(job.files["displacement"])
            disp = read_texture(disp_path)
            _check_kind(disp_path, disp, job.type, "displacement")
            try:
                result = displacement.render(size, disp, texture.levels, settings, height,
                                             getattr(spec, "midlevel", None), getattr(spec, "scale", None))
            except FormatError as exc:
                raise FormatError(f"{disp_path}: {exc.message}") from None
            result.assets.append(str(disp_path))
    result.assets.insert(0, str(path))
    return result


def _render_ibl(job, size, texture, spec):
    from ..errors import ConfigError
    from ..formats import read_texture
    from ..formats.image import read_image
    from . import ibl

    lut_path = _require(job.files["lut"])
    lut = read_texture(lut_path)
    if lut.kind != "2d" or lut.channels < 2:
        raise ConfigError(f"{lut_path} is not a BRDF table (a 2d texture with A and B channels)")
    diffuse = job.params.get("diffuse", "sh")
    sh_irradiance = irradiance_levels = None
    extra = [str(lut_path)]
    if diffuse == "sh":
        sh_path = _require(job.files["sh"])
        try:
            document = json.loads(sh_path.read_bytes())
            sh_irradiance = np.asarray(document["irradiance"], float)
            if sh_irradiance.shape != (9, 3) or not np.isfinite(sh_irradiance).all():
                raise ValueError
        except (ValueError, KeyError, TypeError):
            raise FormatError(f"{sh_path}: not a texbake SH9 file (expected 'irradiance': 9 x 3 finite numbers)") from None
        extra.append(str(sh_path))
    else:
        irradiance_path = _require(job.files["irradiance"])
        irradiance_texture = read_texture(irradiance_path)
        _check_kind(irradiance_path, irradiance_texture, "ibl")
        irradiance_levels = _gl_layout(irradiance_texture.levels, spec)
        extra.append(str(irradiance_path))
    source = None
    if spec is not None:
        pano, _ = read_image(spec.input, role="color")
        source = {"pano": pano[..., :3] if pano.shape[2] >= 3 else np.repeat(pano[..., :1], 3, 2),
                  "latlong": spec.latlong, "yaw": float(spec.yaw), "filter": spec.filter}
    result = ibl.render(size, _gl_layout(texture.levels, spec), lut.levels[0], diffuse, sh_irradiance,
                        irradiance_levels, source)
    result.assets.extend(extra)
    return result


def _cpu_decoded(assets) -> dict:
    """Block-compressed assets among ``assets``, with the decoder that read them.

    moderngl has no compressed-texture upload, so these files are decoded on the CPU
    (by a decoder independent of texbake's encoders) and uploaded as float: the
    render and its check see exactly the texels a GPU's decoder would produce.
    """
    from ..formats.blocks import BLOCK_BY_VK_FORMAT
    from ..formats.ktx2 import IDENTIFIER

    decoded = {}
    for asset in assets:
        if not str(asset).lower().endswith(".ktx2"):
            continue
        try:
            with open(asset, "rb") as handle:
                head = handle.read(16)
        except OSError:
            continue
        block = BLOCK_BY_VK_FORMAT.get(int.from_bytes(head[12:16], "little")) if head[:12] == IDENTIFIER else None
        if block is not None:
            decoded[str(asset)] = f"{block.name}: decoded by {block.decoder}, uploaded as float (moderngl has no compressed upload)"
    return decoded


def _gl_layout(levels, spec) -> list:
    """A cube's levels in the GL layout the renders and references use (a ``threejs``
    layout is the GL one mirrored in x)."""
    from ..conventions import mirror_cube_x

    if getattr(spec, "layout", "gl") == "threejs":
        return [mirror_cube_x(level) for level in levels]
    return levels


def _image_names(jobs) -> list:
    """``<effect>-<asset>.png`` per job (``<effect>.png`` without an asset), with an
    index where two jobs would still share a name."""
    import re

    stems = []
    for job in jobs:
        asset = job.source.get("name") or (Path(job.files["asset"]).stem if "asset" in job.files else "")
        asset = re.sub(r"[^A-Za-z0-9_.-]", "_", asset)
        stems.append(f"{job.type}-{asset}" if asset else job.type)
    names = []
    for index, stem in enumerate(stems):
        names.append(f"{stem}-{index}.png" if stems.count(stem) > 1 else f"{stem}.png")
    return names


def exr_cube_to_ktx(strip: np.ndarray) -> np.ndarray:
    """Resample an OpenEXR cube (its orientation, border sampling) into KTX faces.

    For each KTX texel-centre direction, OpenEXR's own ``faceAndPixelPosition``
    gives the face and the position in it (``(d / |major| + 1) / 2 * (N - 1)``),
    ``pixelPosition`` places that in the strip; the strip face is read bilinearly.
    """
    from .. import conventions

    faces, size = strip.shape[0], strip.shape[1]
    d = conventions.face_directions(size).reshape(-1, 3)
    last = max(size - 1, 0)
    face, _, _ = conventions.direction_to_face(d)
    axis = face // 2
    major = np.abs(np.take_along_axis(d, axis[:, None], 1)[:, 0])
    first = np.where(axis == 0, d[:, 1], d[:, 0]) / major
    second = np.where(axis == 2, d[:, 1], d[:, 2]) / major
    pif_x, pif_y = (first + 1) / 2 * last, (second + 1) / 2 * last
    # CubeMap::pixelPosition, per face: (column, row) inside the face
    col = np.select([face == 0, face == 1, face == 4], [pif_y, last - pif_y, last - pif_x], pif_x)
    row = np.select([face == 0, face == 1, face == 2, face == 3], [last - pif_x, last - pif_x, last - pif_y, pif_y],
                    last - pif_y)
    x0 = np.clip(np.floor(col), 0, max(last - 1, 0)).astype(int)
    y0 = np.clip(np.floor(row), 0, max(last - 1, 0)).astype(int)
    x1, y1 = np.minimum(x0 + 1, last), np.minimum(y0 + 1, last)
    fx, fy = (col - x0)[:, None], (row - y0)[:, None]
    out = ((1 - fy) * ((1 - fx) * strip[face, y0, x0] + fx * strip[face, y0, x1])
           + fy * ((1 - fx) * strip[face, y1, x0] + fx * strip[face, y1, x1]))
    return out.reshape(faces, size, size, -1).astype(np.float32)


def run_preview(jobs, output_dir, size=(256, 256), check: bool = True) -> tuple:
    """Render every job, write PNGs, the contact sheet and the report.

    Parameters
    ----------
    jobs : list of EffectJob
        What to render.
    output_dir : path-like
        Where results go (created).
    size : tuple
        Render size (width, height).
    check : bool
        Fail (exit 1) when a check fails.

    Returns
    -------
    report : dict
    exit_code : int
    """
    from ..formats.atomic import write_bytes_atomic
    from ..formats.image import write_image
    from ..formats.pixels import srgb_encode
    from . import gl
    from .sheet import contact_sheet

    from ..formats.atomic import ensure_directory

    out = ensure_directory(output_dir)
    renderer = gl.renderer_string()
    results, entries = [], []
    names = _image_names(jobs)
    for job, name in zip(jobs, names):
        start = time.perf_counter()
        result = _render_job(job, size)
        result.seconds = time.perf_counter() - start
        image = np.rint(srgb_encode(np.clip(result.image, 0, 1)) * 255).astype(np.uint8)
        png = out / name
        write_image(png, image)
        results.append((result, image))
        check = dict(result.check)
        check.setdefault("status", "pass" if check.get("passed") else "fail")
        entry = {"effect": job.type, "assets": result.assets, "settings": result.settings, "image": png.name,
                 "renderer": renderer, "render_seconds": round(result.seconds, 4), **check}
        decoded = _cpu_decoded(result.assets)
        if decoded:
            entry["decoded_on_cpu"] = decoded
        entries.append(entry)
    sheet = contact_sheet([(r, img) for r, img in results])
    write_image(out / "sheet.png", sheet)
    failed = [e["image"][:-4] for e in entries if e["status"] == "fail"]
    unchecked = [e["image"][:-4] for e in entries if e["status"] == "unchecked"]
    report = {"renderer": renderer, "size": list(size), "effects": entries, "passed": not failed, "failed": failed,
              "unchecked": unchecked}
    write_bytes_atomic(out / "report.json", (json.dumps(report, indent=2, sort_keys=True) + "\n").encode())
    return report, (1 if failed and check else 0)
