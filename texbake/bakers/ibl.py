"""Image-based lighting stages of the cube baker: GGX chain, SH9, irradiance cube.

Definitions (the README's "Image-based lighting" section states them for users):

- GGX chain: level l of L (faces N, N/2, ... down to ``min_face``) holds, at each
  texel-centre direction R, ``integral L(l) D(R.h) max(R.l, 0) dl / integral D(R.h)
  max(R.l, 0) dl`` for perceptual roughness ``r_l = l / (L - 1)``, alpha = r_l^2;
  level 0 is the plain cube.  A shader reads ``textureLod(env, R, r * (L - 1))``.
- SH9: radiance coefficients of level 0 and ``E_lm = A_l L_lm`` (see
  :mod:`texbake.kernels.sh`), in the cube's frame.
- Irradiance cube: the exact cosine convolution divided by pi (GGX at alpha = 1,
  whose D is constant), i.e. the diffuse radiance for albedo 1.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..texture import mip_extent

#: Coarsest base of the moment pyramid: bright nodes at a texel's horizon are split
#: down to it, which bounds the error a sun at grazing light can make there.
MIN_PYRAMID_BASE = 64


def chain_sizes(size: int, min_face: int) -> list:
    """Face sizes of the GGX chain: ``size``, halving, down to ``min_face``.

    At least two levels whenever ``size >= 2`` (so rough reflections exist even for
    a face smaller than ``min_face``); one level for a 1 x 1 face.
    """
    sizes = [int(size)]
    while sizes[-1] > 1 and mip_extent(sizes[-1], 1) >= min_face:
        sizes.append(mip_extent(sizes[-1], 1))
    if len(sizes) == 1 and size >= 2:
        sizes.append(mip_extent(size, 1))
    return sizes


def level_roughness(levels: int) -> list:
    """Perceptual roughness ``l / (L - 1)`` of each level (0 for a single level)."""
    return [0.0] + [level / (levels - 1) for level in range(1, levels)]


def pyramid_base(size: int, min_face: int) -> int:
    """Finest moment-pyramid face the chain's sharpest rough level needs."""
    from ..kernels.ggx import adaptive_base

    sizes = chain_sizes(size, min_face)
    alpha = level_roughness(len(sizes))[1] ** 2 if len(sizes) > 1 else 1.0
    return min(size, max(MIN_PYRAMID_BASE, adaptive_base(alpha, size)))


def estimate_memory(size: int, min_face: int) -> int:
    """Bytes of the GGX stages: the chain in float64 and the moment pyramid (42 float64 per node)."""
    base = pyramid_base(size, min_face)
    chain = sum(6 * s * s * 3 * 12 for s in chain_sizes(size, min_face))
    return int(chain + 6 * base * base * 4 / 3 * 42 * 8)


def warm_up(estimator: str = "adaptive") -> float:
    """Load (or on a first run compile) the kernels an IBL bake uses, on tiny inputs.

    Returns the seconds taken, which the report shows as the ``compile`` stage.
    """
    from ..kernels import ggx

    start = time.perf_counter()
    faces = np.ones((6, 2, 2, 3), np.float32)
    ggx.prefilter_adaptive(ggx.MomentPyramid(faces, 2), 1, 0.5)
    if estimator == "sampled":
        ggx.prefilter_sampled(ggx.padded_chain([faces, faces[:, :1, :1]]), 1, 0.5, 4)
    return time.perf_counter() - start


class IblResult:
    """What :func:`bake_ibl` made: each part is None unless asked for.

    Attributes
    ----------
    levels : list of numpy.ndarray or None
        The GGX chain (float32 cube levels, level 0 the plain cube).
    irradiance : numpy.ndarray or None
        ``(6, n, n, 3)`` float32 irradiance / pi.
    sh : dict or None
        The SH9 document written as JSON.
    report : dict
        ``specular``, ``irradiance`` and ``sh`` entries for the bake report.
    """

    def __init__(self):
        self.levels = None
        self.irradiance = None
        self.sh = None
        self.report = {}


def bake_ibl(level0: np.ndarray, spec, frame: dict, version: str, timer=None, sh=None, irradiance=None) -> IblResult:
    """The IBL stages ``spec`` asks for, from a cube's level 0.

    Parameters
    ----------
    level0 : numpy.ndarray
        ``(6, N, N, 3)`` float32 faces (KTX orientation, texel centres).
    spec : CubeSpec
        ``specular``, ``min_face``, ``estimator``, ``samples``, ``sh``,
        ``irradiance``, ``irradiance_size``.
    frame : dict
        The cube's lat-long preset and yaw (recorded in the SH file).
    version : str
        texbake's version (recorded in the SH file).
    timer : Timer, optional
        Receives the ``ggx``, ``irradiance`` and ``sh`` stages.
    sh, irradiance : bool, optional
        Compute the SH9 / the irradiance cube; default: whether ``spec`` names a file.

    Returns
    -------
    IblResult
    """
    from ..kernels import ggx

    sh = bool(spec.sh) if sh is None else sh
    irradiance = bool(spec.irradiance) if irradiance is None else irradiance

    result = IblResult()
    size = level0.shape[1]

    if timer is None:
        from .common import Timer

        timer = Timer()
    stage = timer.stage

    pyramid = None
    needs_pyramid = (spec.specular == "ggx" and spec.estimator == "adaptive") or sh or irradiance
    if needs_pyramid:
        with stage("pyramid"):
            base = pyramid_base(size, spec.min_face) if spec.specular == "ggx" else min(size, MIN_PYRAMID_BASE)
            pyramid = ggx.MomentPyramid(level0, base)
    if spec.specular == "ggx":
        with stage("ggx"):
            result.levels, result.report["specular"] = _specular_chain(level0, spec, pyramid)
    if irradiance:
        with stage("irradiance"):
            faces, _ = ggx.prefilter_adaptive(pyramid, spec.irradiance_size, 1.0)
        result.irradiance = faces.astype(np.float32)
        result.report["irradiance"] = {
            "size": spec.irradiance_size,
            "definition": "exact cosine-weighted irradiance / pi at texel centres (the diffuse radiance for "
                          "albedo 1), by adaptive convolution, not from the SH9"}
    if sh:
        with stage("sh"):
            result.sh, ringing = _sh_document(pyramid, frame, version)
        result.report["sh"] = {"ringing": ringing}
    return result


@dataclass
class CubeSet:
    """A cube map and the image-based-lighting set baked from it.

    Attributes
    ----------
    cube : Texture
        The cube map: its box mips, or the GGX chain with ``specular='ggx'``.
    sh : dict or None
        The SH9 document (what ``--sh`` writes as JSON).
    irradiance : Texture or None
        The irradiance / pi cube.
    report : dict
        Definitions, per-level estimator and seconds, SH9 ringing.
    """

    cube: object
    sh: dict | None
    irradiance: object | None
    report: dict


def bake_cube_set(spec, pano, version: str, *, storage: str = "ktx", sh: bool = False,
                  irradiance: bool = False, timer=None) -> CubeSet:
    """The one path from a prepared panorama to a cube and its IBL set (CLI, scenes, Python API).

    Parameters
    ----------
    spec : CubeSpec
        Validated options.
    pano : numpy.ndarray or list
        ``(H, W, 3)`` float32 from :func:`texbake.bakers.cube.prepare_panorama`, or a list
        holding it alone, which :func:`texbake.bakers.cube.bake` empties once the faces are
        resampled (the panorama's memory then goes before the mips are made).
    version : str
        texbake's version (recorded in the SH document).
    storage : {'ktx', 'openexr'}
        Cube orientation (a GGX chain needs ``ktx``).
    sh, irradiance : bool
        Also compute the SH9 coefficients / the irradiance cube.
    timer : Timer, optional
        Receives the ``bake``, ``compile``, ``pyramid``, ``ggx``, ``irradiance`` and ``sh`` stages.

    Returns
    -------
    CubeSet
        Textures carry the spec's format as ``storage``.
    """
    from ..texture import Texture
    from . import cube as cube_baker
    from .common import Timer

    if spec.layout != "gl" and storage != "ktx":
        raise ConfigError(f"layout: {spec.layout} is a KTX2 cube layout; OpenEXR cubes have their own orientation")
    timer = timer or Timer()
    with timer.stage("bake"):
        texture = cube_baker.bake(spec, pano, storage=storage)
    texture.storage = spec.format
    if spec.specular == "none" and not sh and not irradiance:
        return _laid_out(CubeSet(texture, None, None, {}), spec.layout)
    # loading the kernels (compiling them on a first run) is not the stages' cost; after the
    # cube, so that a first run's process compiling ahead has them ready (texbake.warmup)
    with timer.stage("compile"):
        warm_up(spec.estimator if spec.specular == "ggx" else "adaptive")
    result = bake_ibl(texture.levels[0], spec, {"latlong": spec.latlong, "yaw": float(spec.yaw)}, version, timer,
                      sh=sh, irradiance=irradiance)
    if result.levels is not None:
        texture.levels = result.levels
        texture.metadata.update(specular="ggx", roughness_levels="l/(levels-1)")
    irradiance_texture = None
    if result.irradiance is not None:
        irradiance_texture = Texture("cube", [result.irradiance], semantic="color", colorspace="linear",
                                     metadata=dict(texture.metadata, specular="none",
                                                   irradiance="cosine-convolved / pi"), storage=spec.format)
    return _laid_out(CubeSet(texture, result.sh, irradiance_texture, result.report), spec.layout)


def _laid_out(cube_set: CubeSet, layout: str) -> CubeSet:
    """The set's cubes in ``layout`` (every stage is computed in the GL layout)."""
    from .. import conventions

    for texture in (cube_set.cube, cube_set.irradiance):
        if texture is not None:
            if layout == "threejs":
                texture.levels = [conventions.mirror_cube_x(level) for level in texture.levels]
            texture.metadata["cube_layout"] = layout
    return cube_set


def _specular_chain(level0: np.ndarray, spec, pyramid) -> tuple:
    from ..kernels import ggx
    from ..kernels import mips as mip_kernels

    size = level0.shape[1]
    sizes = chain_sizes(size, spec.min_face)
    roughness = level_roughness(len(sizes))
    levels = [np.ascontiguousarray(level0, np.float32)]
    per_level = [{"level": 0, "face": size, "roughness": 0.0, "alpha": 0.0, "estimator": "copy", "seconds": 0.0}]
    chain = ggx.padded_chain(mip_kernels.cube_mip_chain(level0)) if spec.estimator == "sampled" and len(sizes) > 1 else None
    for level in range(1, len(sizes)):
        alpha = roughness[level] ** 2
        begin = time.perf_counter()
        entry = {"level": level, "face": sizes[level], "roughness": roughness[level], "alpha": alpha,
                 "estimator": spec.estimator}
        if spec.estimator == "adaptive":
            faces, visits = ggx.prefilter_adaptive(pyramid, sizes[level], alpha)
            entry.update(nodes_per_tile=round(visits, 1), tolerance=ggx.ADAPTIVE_TOLERANCE)
        else:
            faces = ggx.prefilter_sampled(chain, sizes[level], alpha, spec.samples, filtered=True)
            entry.update(samples=spec.samples, filtered_importance_sampling=True)
        levels.append(faces.astype(np.float32))
        entry["seconds"] = round(time.perf_counter() - begin, 6)
        per_level.append(entry)
    report = {
        "model": "ggx",
        "levels": len(sizes),
        "min_face": spec.min_face,
        "roughness": "level l holds perceptual roughness l / (levels - 1), alpha = roughness^2",
        "shader": "textureLod(env, R, roughness * (levels - 1))",
        "texel_value": "the normalised GGX integral (n = v = R) at the texel-centre direction",
        "estimator": spec.estimator,
        "per_level": per_level,
    }
    if pyramid is not None:
        report["pyramid_base"] = int(pyramid.sizes[0])
    return levels, report


def _sh_document(pyramid, frame: dict, version: str) -> tuple:
    from .. import conventions
    from ..kernels import ggx, sh

    radiance = sh.project_moments(pyramid.sphere_energy, pyramid.sphere_first, pyramid.sphere_second)
    irradiance = sh.irradiance_coefficients(radiance)
    check_size = 16
    exact = ggx.prefilter_adaptive(pyramid, check_size, 1.0)[0] * math.pi
    from_sh = sh.evaluate(irradiance, conventions.face_directions(check_size))
    scale = max(float(np.abs(exact).max()), 1e-30)
    error = from_sh - exact
    ringing = {
        "compared_at": f"texel centres of a {check_size} x {check_size} cube",
        "max_abs_error_relative_to_max": float(np.abs(error).max() / scale),
        "rms_relative_error": float(np.sqrt((error ** 2).mean() / max((exact ** 2).mean(), 1e-300))),
        "min_sh_irradiance": float(from_sh.min()),
        "negative_texels": int((from_sh < 0).any(axis=-1).sum()),
    }
    document = {
        "texbake": version,
        "frame": dict(frame, directions="cube-map directions of the KTX/GL faces (+X, -X, +Y, -Y, +Z, -Z)"),
        "basis": {
            "order": list(sh.SH_ORDER),
            "functions": [f.format(**{k: f"{v:.9f}" for k, v in sh.SH_CONSTANTS.items()}) for f in sh.SH_FORMULAS],
            "constants": sh.SH_CONSTANTS,
            "condon_shortley_phase": False,
            "band_factors": {"A0": math.pi, "A1": 2 * math.pi / 3, "A2": math.pi / 4},
        },
        "radiance": radiance.tolist(),
        "irradiance": irradiance.tolist(),
        "evaluate": "E(n) = sum_k irradiance[k][c] * Y_k(n); the diffuse radiance for albedo 1 is E(n) / pi",
        "ringing": ringing,
    }
    return document, ringing
