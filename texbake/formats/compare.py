"""Error of one texture against another: what ``inspect --against`` and the bench report.

The metric follows what the texture holds:

* normal maps: angle between the decoded unit normals, mean and 99th percentile,
  in degrees (two-channel maps rebuild z as consumers do);
* HDR colour (float and float-block formats): RMS of the natural-log ratio over
  RGB ("relative RMS in log space"), values floored at 1e-4 of the reference's
  peak so black texels do not dominate;
* everything else: PSNR in dB over the stored [0, 1] values (sRGB colour compared
  in its encoded form, as it is displayed).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from .pixels import srgb_encode

HDR_FLOOR = 1e-4


def _unit_normals(values: np.ndarray, biased: bool) -> np.ndarray:
    xyz = values[..., :3] if values.shape[-1] >= 3 else values[..., :2]
    v = xyz.astype(np.float64) * 2.0 - 1.0 if biased else xyz.astype(np.float64)
    if v.shape[-1] == 2:
        z = np.sqrt(np.maximum(0.0, 1.0 - (v ** 2).sum(-1, keepdims=True)))
        v = np.concatenate([v, z], axis=-1)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def normal_angles(test: np.ndarray, reference: np.ndarray, biased: bool) -> np.ndarray:
    """Per-texel angle in degrees between two normal maps' decoded normals."""
    dots = (_unit_normals(test, biased) * _unit_normals(reference, biased)).sum(-1)
    return np.degrees(np.arccos(np.clip(dots, -1.0, 1.0)))


def log_rms(test: np.ndarray, reference: np.ndarray) -> float:
    """RMS of ``ln(test / reference)`` over RGB, both floored at 1e-4 of the reference peak."""
    ref = reference[..., :3].astype(np.float64)
    floor = max(float(ref.max()) * HDR_FLOOR, 1e-30)
    ratio = np.log(np.maximum(test[..., :3], floor)) - np.log(np.maximum(ref, floor))
    return float(np.sqrt(np.mean(ratio ** 2)))


def psnr(test: np.ndarray, reference: np.ndarray) -> float:
    """PSNR in dB of [0, 1] values (``inf`` when identical)."""
    mse = float(np.mean((np.clip(test, 0, 1).astype(np.float64) - np.clip(reference, 0, 1)) ** 2))
    return float("inf") if mse == 0 else float(10.0 * np.log10(1.0 / mse))


def metric_for(reference) -> str:
    """``angle``, ``log_rms`` or ``psnr``: the metric for a reference Texture.

    Colour is HDR when its format stores floats (``rgba16f``, ``rgb9e5``, ``bc6h``,
    ``astc-*-hdr``...); a file that does not name its format (EXR) counts as HDR when
    a value exceeds 1.
    """
    if reference.semantic == "normal":
        return "angle"
    if reference.semantic != "color":
        return "psnr"
    from .ktx2 import format_by_name

    try:
        fmt = format_by_name(reference.metadata.get("format", ""))
    except ConfigError:
        hdr = any(float(level.max()) > 1.0 for level in reference.levels)
    else:
        hdr = getattr(fmt, "suffix", fmt.encoding) in ("sfloat", "ufloat", "packed")
    return "log_rms" if hdr else "psnr"


def level_error(test: np.ndarray, reference: np.ndarray, metric: str, *, biased: bool = True,
                srgb: bool = False) -> dict:
    """One level's error in ``metric`` (see the module docstring)."""
    if metric == "angle":
        angles = normal_angles(test, reference, biased)
        return {"mean_degrees": float(angles.mean()), "p99_degrees": float(np.percentile(angles, 99)),
                "max_degrees": float(angles.max())}
    if metric == "log_rms":
        return {"log_rms": log_rms(test, reference)}
    channels = min(test.shape[-1], reference.shape[-1])
    a, b = test[..., :channels], reference[..., :channels]
    if srgb and channels >= 3:
        a = np.concatenate([srgb_encode(a[..., :3]), a[..., 3:]], axis=-1)
        b = np.concatenate([srgb_encode(b[..., :3]), b[..., 3:]], axis=-1)
    return {"psnr_db": psnr(a, b)}


def compare_textures(test, reference) -> dict:
    """Error of ``test`` against ``reference`` per mip level, in the metric the reference calls for.

    Parameters
    ----------
    test, reference : Texture
        Same kind and level-0 extent; the levels both have are compared.

    Returns
    -------
    dict
        ``metric``, ``levels`` (one dict per level) and ``level0`` (level 0's figures).

    Raises
    ------
    ConfigError
        If the two textures do not describe the same thing.
    """
    if test.kind != reference.kind or test.extent != reference.extent:
        raise ConfigError(f"against: a {test.kind} {test.extent} cannot be compared with a "
                          f"{reference.kind} {reference.extent}")
    metric = metric_for(reference)
    biased = reference.metadata.get("normal_encoding", "biased") != "signed"
    srgb = reference.colorspace == "srgb" or test.colorspace == "srgb"
    levels = [level_error(t, r, metric, biased=biased, srgb=srgb)
              for t, r in zip(test.levels, reference.levels)]
    return {"metric": metric, "levels": levels, "level0": levels[0]}
