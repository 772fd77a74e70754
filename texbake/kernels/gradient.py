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

import numpy as np

from ._jit import max_of, min_of, numba
from ._tasks import run_tasks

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
    return min_of(max_of(i, 0), n - 1)


# fastmath: the height is validated finite and the kernel has no reductions, so the
# result does not depend on the thread count; it lets LLVM vectorise the row loop.
@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
def _normals(start, stop, height, smooth, gain, strength, green_sign, wrap, bias, out, lowest_z):
    rows, cols = height.shape
    channels = out.shape[2]
    s0, s1, s2 = smooth[0], smooth[1], smooth[2]
    for r in range(start, stop):
        lowest = np.float32(1.0)
        up = _index(r - 1, rows, wrap)
        down = _index(r + 1, rows, wrap)
        for c in range(cols):
            left = _index(c - 1, cols, wrap)
            right = _index(c + 1, cols, wrap)
            # float64 differences whatever the stored type: float32 heights widen exactly
            up_left, up_mid, up_right = np.float64(height[up, left]), np.float64(height[up, c]), \
                np.float64(height[up, right])
            down_left, down_mid, down_right = np.float64(height[down, left]), np.float64(height[down, c]), \
                np.float64(height[down, right])
            gx = (s0 * (up_right - up_left)
                  + s1 * (np.float64(height[r, right]) - np.float64(height[r, left]))
                  + s2 * (down_right - down_left))
            grow = (s0 * (down_left - up_left)
                    + s1 * (down_mid - up_mid)
                    + s2 * (down_right - up_right))
            nx = -strength * (gx / gain)
            ny = green_sign * strength * (grow / gain)
            nz = 1.0
            m = max_of(abs(nx), abs(ny))
            if m > 1e100:
                # Scale by the largest component first so huge slopes neither overflow
                # nor flush the z term to zero.
                nx /= m
                ny /= m
                nz /= m
            inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
            x = np.float32(nx * inv)
            y = np.float32(ny * inv)
            z = np.float32(nz * inv)
            lowest = min_of(lowest, z) if c else z
            if bias:
                # float32, like the numpy expression it replaces (x 0.5 is exact, so a fused
                # multiply-add rounds the same)
                x = x * np.float32(0.5) + np.float32(0.5)
                y = y * np.float32(0.5) + np.float32(0.5)
                z = z * np.float32(0.5) + np.float32(0.5)
            out[r, c, 0] = x
            out[r, c, 1] = y
            if channels > 2:
                out[r, c, 2] = z
            if channels > 3:
                out[r, c, 3] = np.float32(1.0)
        lowest_z[r] = lowest


def height_to_normals(height: np.ndarray, kernel: str = "sobel", strength: float = 1.0,
                      convention: str = "opengl", wrap: bool = True) -> np.ndarray:
    """Unit tangent-space normals of a height field.

    Parameters
    ----------
    height : numpy.ndarray
        ``(H, W)`` heights (float32 or float64, both read in float64), row 0 at the top.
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
    normals, _ = stored_normals(height, kernel, strength, convention, wrap)
    return normals


def stored_normals(height: np.ndarray, kernel: str = "sobel", strength: float = 1.0, convention: str = "opengl",
                   wrap: bool = True, channels: int = 3, biased: bool = False):
    """Normals as a normal map stores them, in one pass: biased to ``n / 2 + 1/2`` or not,
    x and y only, or x, y, z and an alpha of 1.

    Parameters
    ----------
    height, kernel, strength, convention, wrap
        As for :func:`height_to_normals`.
    channels : {2, 3, 4}
        x, y (two), x, y, z (three), x, y, z, 1 (four).
    biased : bool
        Store ``n * 0.5 + 0.5`` (rounded in float32) instead of ``n``.

    Returns
    -------
    values : numpy.ndarray
        ``(H, W, channels)`` float32.
    lowest_z : float
        The smallest z of the unit normals (its arccos is the steepest slope).
    """
    from ..conventions import NORMAL_CONVENTIONS

    if channels not in (2, 3, 4):
        raise ValueError(f"stored_normals: channels must be 2, 3 or 4, got {channels}")
    # float32 heights stay float32 (the kernel widens each one exactly); the rest float64
    h = np.ascontiguousarray(height, dtype=np.float32 if np.asarray(height).dtype == np.float32 else np.float64)
    out = np.empty(h.shape + (channels,), dtype=np.float32)
    lowest = np.empty(h.shape[0], np.float32)
    run_tasks(_normals, h.shape[0], h, KERNELS[kernel], ramp_gain(kernel), float(strength),
              NORMAL_CONVENTIONS[convention], bool(wrap), bool(biased), out, lowest)
    return out, float(lowest.min()) if lowest.size else 1.0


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
