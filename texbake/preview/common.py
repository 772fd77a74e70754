"""What the effects share: results, the comparison metric, CPU samplers, shader snippets.

The CPU samplers here are written independently of the bakers' kernels, so a check
compares two implementations rather than one implementation with itself.

Metric: per sample pixel the largest absolute channel difference between the GL
render and the CPU reference (display units); a check passes when the mean is at
most ``tolerance`` and the 95th percentile at most ``tolerance_p95``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import math

import numpy as np

from .. import conventions

VERSION = "#version 330\n"
TONEMAP_GLSL = "vec3 tonemap(vec3 c) { c = max(c, vec3(0.0)); return c / (1.0 + c); }\n"
MIN_SAMPLES = 64


@dataclass
class EffectResult:
    """A rendered effect and its check."""

    name: str
    image: np.ndarray  # (H, W, 3) display values in [0, 1], linear light
    check: dict
    settings: dict = field(default_factory=dict)
    assets: list = field(default_factory=list)
    seconds: float = 0.0


def tonemap(values: np.ndarray) -> np.ndarray:
    """Reinhard per channel, the same as the shaders' ``tonemap``."""
    values = np.maximum(values, 0.0)
    return values / (1.0 + values)


def compare(rendered: np.ndarray, expected: np.ndarray, tolerance: float, tolerance_p95: float, reference: str) -> dict:
    """Check summary for ``(M, C)`` rendered vs expected sample values.

    Parameters
    ----------
    rendered, expected : numpy.ndarray
        Values at the same sample pixels.
    tolerance, tolerance_p95 : float
        Limits for the mean and the 95th percentile of the per-pixel error.
    reference : str
        What the expected values were computed from.

    Returns
    -------
    dict
        pixels, mean/max/p95 error, tolerances, passed, reference.
    """
    error = np.abs(np.asarray(rendered, float) - np.asarray(expected, float)).max(axis=-1)
    count = int(error.size)
    if count < MIN_SAMPLES:
        return {"pixels": count, "passed": False, "status": "fail",
                "reason": f"only {count} sample pixels (need {MIN_SAMPLES})", "reference": reference}
    mean, p95, worst = float(error.mean()), float(np.quantile(error, 0.95)), float(error.max())
    passed = bool(mean <= tolerance and p95 <= tolerance_p95)
    return {"pixels": count, "mean_error": mean, "p95_error": p95, "max_error": worst, "tolerance": tolerance,
            "tolerance_p95": tolerance_p95, "passed": passed, "status": "pass" if passed else "fail",
            "reference": reference}


def unchecked(reason: str) -> dict:
    """Check summary of a render that had nothing independent to be compared with.

    It is neither a pass nor a failure: ``passed`` is None and ``status`` says why.
    """
    return {"status": "unchecked", "passed": None, "pixels": 0, "reference": None, "reason": reason}


def grid_step(size, step: int) -> int:
    """``step`` for renders of 256 x 256 and more, proportionally denser below (at least
    every pixel), so a small render still yields the sample pixels a check needs."""
    return min(step, max(1, int(step * math.sqrt(size[0] * size[1]) / 256)))


def sample_grid(size, step: int = 2) -> np.ndarray:
    """Candidate sample pixels: every ``step``-th pixel, ``(M, 2)`` (column, row)."""
    width, height = size
    cols, rows = np.meshgrid(np.arange(step // 2, width, step), np.arange(step // 2, height, step))
    return np.stack([cols.ravel(), rows.ravel()], -1)


def at_pixels(image: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Values of a top-row-first image at ``(M, 2)`` (column, row) pixels."""
    return image[pixels[:, 1], pixels[:, 0]]


def sample_latlong(pano: np.ndarray, directions: np.ndarray, preset: str, yaw: float) -> np.ndarray:
    """Bilinear lookup of a lat-long panorama in world directions (numpy, independent).

    Columns wrap; taps beyond the top or bottom row read the mirrored row half a
    turn away (the neighbour across the pole).
    """
    height, width = pano.shape[:2]
    u, v = conventions.direction_to_latlong(directions, preset, yaw)
    x = u * width - 0.5
    y = v * height - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    out = np.zeros((len(directions), pano.shape[2]))
    for dy, wy in ((0, 1 - fy), (1, fy)):
        row = (y0 + dy).astype(np.int64)
        shift = np.where((row < 0) | (row >= height), width // 2, 0)
        row = np.where(row < 0, -row - 1, np.where(row >= height, 2 * height - 1 - row, row))
        for dx, wx in ((0, 1 - fx), (1, fx)):
            col = (x0.astype(np.int64) + dx + shift) % width
            out += wx * wy * pano[row, col]
    return out


def sample_2d_wrap(image: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Bilinear lookup with GL_REPEAT; texel (i, j) centred at ((i+0.5)/W, (j+0.5)/H)."""
    height, width = image.shape[:2]
    x = s * width - 0.5
    y = t * height - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    a = image[y0 % height, x0 % width]
    b = image[y0 % height, (x0 + 1) % width]
    c = image[(y0 + 1) % height, x0 % width]
    d = image[(y0 + 1) % height, (x0 + 1) % width]
    return (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d)


def mat(m: np.ndarray) -> bytes:
    """A numpy matrix as GLSL column-major float32 bytes."""
    return np.ascontiguousarray(np.asarray(m, np.float32).T).tobytes()
