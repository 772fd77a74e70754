"""Solid-texture materials built from tileable noise: wood and marble, colour ramps.

Both keep the tile periodic.  Coordinates ``t`` are tile fractions in [0, 1).

wood
    Rings around the x axis (grain along x) on a periodic pseudo-radius, the torus
    chord distance ``rho = sqrt(sin^2(pi t_y) + sin^2(pi t_z)) / pi``: smooth,
    periodic in y and z, close to the Euclidean radius near the axis.  The ring
    phase ``rings * pi * rho + distortion * n`` is folded into a triangle profile.
marble
    ``0.5 + 0.5 sin(2 pi (k . t) + distortion * n)`` with an integer wave vector k
    (whole stripe cycles per tile).

The material field is then stretched to span [0, 1] over the baked block, so both
end colours of the ramp occur, and mapped through the ramp in linear light.
"""

from __future__ import annotations

import numpy as np

DEFAULT_RAMPS = {
    "wood": [[0.0, [0.45, 0.25, 0.09]], [0.55, [0.26, 0.12, 0.04]], [1.0, [0.09, 0.035, 0.012]]],
    "marble": [[0.0, [0.93, 0.92, 0.89]], [0.6, [0.76, 0.75, 0.73]], [0.85, [0.36, 0.36, 0.38]],
               [1.0, [0.06, 0.06, 0.08]]],
}
DEFAULT_DISTORTION = {"wood": 1.5, "marble": 4.0}


def tile_coordinates(size, start=(0, 0, 0), count=None):
    """Voxel-centre tile fractions ``(n + 0.5) / N`` per axis (x, y, z)."""
    count = count or size
    return [(np.arange(s0, s0 + c) + 0.5) / n for n, s0, c in zip(size, start, count)]


def grid_coordinates(coords):
    """Broadcastable (tx, ty, tz) for a ``(D, H, W)`` block from per-axis arrays."""
    tx, ty, tz = coords
    return tx[None, None, :], ty[None, :, None], tz[:, None, None]


def wood_field(noise: np.ndarray, coords, rings: float, distortion: float) -> np.ndarray:
    """Ring profile in [0, 1]; ``coords`` = (tx, ty, tz) broadcastable against ``noise``."""
    _, ty, tz = coords
    rho = np.sqrt(np.sin(np.pi * ty) ** 2 + np.sin(np.pi * tz) ** 2) / np.pi
    phase = rings * np.pi * rho + distortion * noise
    frac = phase - np.floor(phase)
    return 1.0 - np.abs(2.0 * frac - 1.0)


def marble_field(noise: np.ndarray, coords, wave, distortion: float) -> np.ndarray:
    """Stripe profile in [0, 1] with integer wave vector ``wave`` (cycles per tile)."""
    tx, ty, tz = coords
    linear = wave[0] * tx + wave[1] * ty + wave[2] * tz
    return 0.5 + 0.5 * np.sin(2.0 * np.pi * linear + distortion * noise)


def stretch(field: np.ndarray, lo=None, hi=None) -> np.ndarray:
    """Map ``lo..hi`` (default the field's min..max) onto 0..1 (a constant field maps to 0)."""
    lo = float(field.min()) if lo is None else lo
    hi = float(field.max()) if hi is None else hi
    if hi <= lo:
        return np.zeros_like(field)
    return (field - lo) / (hi - lo)


def apply_ramp(values: np.ndarray, ramp) -> np.ndarray:
    """Colour ramp lookup: linear interpolation between ``[position, [r, g, b]]`` stops.

    Parameters
    ----------
    values : numpy.ndarray
        Positions in [0, 1].
    ramp : list
        Stops sorted by position; positions in [0, 1].

    Returns
    -------
    numpy.ndarray
        ``values.shape + (3,)`` linear RGB.
    """
    positions = np.array([stop[0] for stop in ramp], dtype=np.float64)
    colours = np.array([stop[1] for stop in ramp], dtype=np.float64)
    flat = values.reshape(-1)
    out = np.stack([np.interp(flat, positions, colours[:, c]) for c in range(3)], axis=-1)
    return out.reshape(values.shape + (3,))
