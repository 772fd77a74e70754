"""Directions, solid angles and lat-long lookups on the sphere.

The lat-long maps are the ones defined in :mod:`texbake.conventions`, compiled
with numba here rather than restated, so kernels and tests share one definition
(``latlong_u`` restates u for Python callers, held to the bit to ``latlong_uv`` by a test).
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import numba
from ._tasks import run_tasks
from .. import conventions

PRESET_IDS = {name: index for index, name in enumerate(conventions.LATLONG_PRESETS)}

_openexr = numba.njit(cache=True, inline="always")(conventions.openexr_dir_to_uv)
_gltf = numba.njit(cache=True, inline="always")(conventions.gltf_dir_to_uv)
_cmft = numba.njit(cache=True, inline="always")(conventions.cmft_dir_to_uv)


@numba.njit(cache=True)
def latlong_uv(preset, x, y, z):
    """(u, v) of direction (x, y, z) under preset id ``preset``; u in [0, 1)."""
    if preset == 0:
        u, v = _openexr(x, y, z)
    elif preset == 1:
        u, v = _gltf(x, y, z)
    else:
        u, v = _cmft(x, y, z)
    u = u - np.floor(u)
    return u, v


def latlong_u(preset: int, x: float, y: float, z: float) -> float:
    """``latlong_uv``'s u, in Python: for the few directions the cube filters probe before they
    run (a yaw's shift, u's sign), without compiling ``latlong_uv`` (0.12 s of a first run).

    Parameters
    ----------
    preset : int
        Lat-long preset id (``PRESET_IDS``).
    x, y, z : float
        A direction with ``x`` or ``z`` nonzero.

    Returns
    -------
    float
        The same bits as ``latlong_uv(preset, x, y, z)[0]``: ``math.atan2`` is the C library's,
        as the compiled kernels' (numpy's own differed in the last bit for 5% of yaws).
    """
    x, z = float(x), float(z)
    if preset == 0:
        u = 0.5 - math.atan2(x, z) / (2.0 * math.pi)
    elif preset == 1:
        u = 0.5 + math.atan2(z, x) / (2.0 * math.pi)
    else:
        u = 0.5 + math.atan2(x, z) / (2.0 * math.pi)
    return u - math.floor(u)


@numba.njit(cache=True, inline="always")
def _area_element(x, y):
    return np.arctan2(x * y, np.sqrt(x * x + y * y + 1.0))


@numba.njit(cache=True, inline="always")
def rectangle_solid_angle(a, b, h):
    """Exact solid angle of the face-plane square ``[a-h, a+h] x [b-h, b+h]`` (unit distance)."""
    return abs(_area_element(a + h, b + h) - _area_element(a - h, b + h)
               - _area_element(a + h, b - h) + _area_element(a - h, b - h))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _texel_solid_angles(start, stop, size, scale, offset, half, out):
    """Rows ``start`` to ``stop`` of the solid angles of texels ``half`` wide at face-plane
    ``(i * scale + offset, j * scale + offset)``; with ``scale`` 0, at the cube's own texel
    centres ``(2 i + 1) half - 1`` (a scale of 0 in a grid of one texel is its centre either
    way).  One kernel for the cube filter's grids and the mips' and
    GGX chain's: two of them were two compiles in a first run's critical lane."""
    for j in range(start, stop):
        b = (2 * j + 1) * half - 1.0 if scale == 0.0 else j * scale + offset
        for i in range(size):
            a = (2 * i + 1) * half - 1.0 if scale == 0.0 else i * scale + offset
            out[j, i] = rectangle_solid_angle(a, b, half)


def texel_solid_angles(size: int) -> np.ndarray:
    """Exact solid angle of each texel of one cube face (same for all six faces).

    Uses ``A(x, y) = atan2(x y, sqrt(x^2 + y^2 + 1))`` over the texel's corners in
    face-plane coordinates; the 6 N^2 texels sum to 4 pi to rounding.

    Parameters
    ----------
    size : int
        Face size N.

    Returns
    -------
    numpy.ndarray
        ``(N, N)`` float64 steradians, rows top to bottom.
    """
    out = np.empty((size, size), np.float64)
    run_tasks(_texel_solid_angles, size, int(size), 0.0, 0.0, 1.0 / size, out)
    return out


def latlong_row_bands(height: int) -> np.ndarray:
    """``cos theta0 - cos theta1`` of each row of a lat-long image: its solid angle over 2 pi,
    ``(H,)`` float64 (row j spans polar angles ``[pi j / H, pi (j+1) / H]``)."""
    theta = np.linspace(0.0, np.pi, height + 1)
    return np.cos(theta[:-1]) - np.cos(theta[1:])


def latlong_pixel_solid_angles(height: int, width: int) -> np.ndarray:
    """Solid angle of each row's pixels of a lat-long image, ``(H,)`` float64.

    Row j spans polar angles ``[pi j / H, pi (j+1) / H]``; each of its W pixels
    covers ``2 pi / W * (cos theta0 - cos theta1)``.
    """
    return (2.0 * np.pi / width) * latlong_row_bands(height)
