"""Height field -> tangent-space normals: one 3x3 gradient kernel, named weights.

Every kernel is ``derivative [-1, 0, 1]`` (along the axis) times a smoothing
profile (across it), divided by its gain on a unit ramp, so ``h = x`` gives a
slope of exactly 1 whatever the kernel: switching kernels never changes strength.

=========  ==============  ====
kernel     smoothing       gain
=========  ==============  ====
central    [0, 1, 0]       2
sobel      [1, 2, 1]       8
scharr     [3, 10, 3]      32
prewitt    [1, 1, 1]       6
=========  ==============  ====

Frame: +X right, +Y up the image (OpenGL) or down (DirectX), +Z out.  With
``dh/dx`` per texel to the right and ``dh/drow`` per texel downwards, the OpenGL
normal is ``normalize(-s dh/dx, +s dh/drow, 1)``; DirectX negates y.
"""

from __future__ import annotations

import math

import numba
import numpy as np

DERIVATIVE = np.array([-1.0, 0.0, 1.0])
KERNELS = {
    "central": np.array([0.0, 1.0, 0.0]),
    "sobel": np.array([1.0, 2.0, 1.0]),
    "scharr": np.array([3.0, 10.0, 3.0]),
    "prewitt": np.array([1.0, 1.0, 1.0]),
}


def ramp_gain(name: str) -> float:
    """Response of kernel ``name`` to a unit ramp before normalisation (2 x sum of smoothing)."""
    return 2.0 * float(KERNELS[name].sum())


@numba.njit(cache=True, inline="always")
def _index(i, n, wrap):
    if wrap:
        return i % n
    return min(max(i, 0), n - 1)


# fastmath: the height is validated finite and the kernel has no reductions, so the
# result does not depend on the thread count; it lets LLVM vectorise the row loop.
@numba.njit(parallel=True, cache=True, fastmath=True)
def _normals(height, smooth, gain, strength, green_sign, wrap, out):
    rows, cols = height.shape
    s0, s1, s2 = smooth[0], smooth[1], smooth[2]
    for r in numba.prange(rows):
        up = _index(r - 1, rows, wrap)
        down = _index(r + 1, rows, wrap)
        for c in range(cols):
            left = _index(c - 1, cols, wrap)
            right = _index(c + 1, cols, wrap)
            gx = (s0 * (height[up, right] - height[up, left])
                  + s1 * (height[r, right] - height[r, left])
                  + s2 * (height[down, right] - height[down, left]))
            grow = (s0 * (height[down, left] - height[up, left])
                    + s1 * (height[down, c] - height[up, c])
                    + s2 * (height[down, right] - height[up, right]))
            nx = -strength * (gx / gain)
            ny = green_sign * strength * (grow / gain)
            nz = 1.0
            m = max(abs(nx), abs(ny))
            if m > 1e100:
                # Scale by the largest component first so huge slopes neither overflow
                # nor flush the z term to zero.
                nx /= m
                ny /= m
                nz /= m
            inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
            out[r, c, 0] = nx * inv
            out[r, c, 1] = ny * inv
            out[r, c, 2] = nz * inv


def height_to_normals(height: np.ndarray, kernel: str = "sobel", strength: float = 1.0,
                      convention: str = "opengl", wrap: bool = True) -> np.ndarray:
    """Unit tangent-space normals of a height field.

    Parameters
    ----------
    height : numpy.ndarray
        ``(H, W)`` heights (float64 for full precision), row 0 at the top.
    kernel : {'central', 'sobel', 'scharr', 'prewitt'}
        Gradient kernel, unit ramp gain.
    strength : float
        ``s``: height units per texel (a height step of 1/s over one texel is 45 deg).
    convention : {'opengl', 'directx'}
        Direction of +Y in the image.
    wrap : bool
        Tileable borders (the border texel sees the opposite edge) or clamped.

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` float32 unit vectors; exactly (0, 0, 1) where the height is flat.
    """
    from ..conventions import NORMAL_CONVENTIONS

    h = np.ascontiguousarray(height, dtype=np.float64)
    out = np.empty(h.shape + (3,), dtype=np.float32)
    _normals(h, KERNELS[kernel], ramp_gain(kernel), float(strength), NORMAL_CONVENTIONS[convention], bool(wrap), out)
    return out


def displacement(height: np.ndarray, midlevel: float, scale: float) -> np.ndarray:
    """Scalar displacement ``(h - midlevel) * scale`` in float64.

    Parameters
    ----------
    height : numpy.ndarray
        Heights.
    midlevel : float
        Height that does not move.
    scale : float
        Multiplier (world units per height unit).

    Returns
    -------
    numpy.ndarray
    """
    return (np.asarray(height, dtype=np.float64) - midlevel) * scale
