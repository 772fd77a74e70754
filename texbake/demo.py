"""The bundled demo's inputs, generated procedurally and deterministically.

``sky`` is ``data/demo_sky.exr``: a 512 x 256 lat-long HDR sky (openexr preset) with
a blue zenith, pale horizon, brown ground, a sun of 2000 at azimuth +X / elevation
35 deg, and three coloured landmarks on the horizon (red at +Z, green 30 deg towards
+X, blue 60 deg towards -X) so a mirrored or rotated cube map is obvious.  ``rock``
is ``data/rock_height.png``: running-bond bricks with mortar grooves plus tileable
rock noise.  In the package so the bench runs from an installed texbake too.
"""

from __future__ import annotations

import numpy as np

from . import conventions


def sky(height=256, width=512):
    """The demo sky, ``(height, width, 3)`` float32 linear radiance."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    x, y, z = conventions.openexr_uv_to_dir(uu, vv)
    d = np.stack([x, y, z], -1)
    up = np.clip(y, 0, 1)[..., None]
    zenith, horizon = np.array([0.12, 0.28, 0.75]), np.array([0.85, 0.9, 1.0])
    colour = horizon + (zenith - horizon) * up ** 0.6
    ground = np.array([0.25, 0.17, 0.09]) * (0.6 + 0.4 * np.clip(-y, 0, 1))[..., None]
    colour = np.where((y < 0)[..., None], ground, colour)
    sun_dir = np.array([np.cos(np.radians(35)), np.sin(np.radians(35)), 0.0])
    cos_angle = d @ sun_dir
    colour = colour + np.where(cos_angle > np.cos(np.radians(2.5)), 2000.0, 0.0)[..., None]
    colour = colour + 3.0 * np.exp((cos_angle - 1) * 40)[..., None] * np.array([1.0, 0.85, 0.6])
    lon = np.degrees(np.arctan2(x, z))  # 0 at +Z, +90 at +X (openexr frame)
    elevation = np.degrees(np.arcsin(np.clip(y, -1, 1)))
    for centre, half_width, top, rgb in ((0.0, 6.0, 25.0, (3.0, 0.15, 0.1)), (30.0, 4.0, 15.0, (0.1, 2.0, 0.2)),
                                         (-60.0, 5.0, 40.0, (0.15, 0.25, 3.0))):
        inside = (np.abs(lon - centre) < half_width) & (elevation > -2) & (elevation < top)
        colour = np.where(inside[..., None], np.array(rgb), colour)
    return colour.astype(np.float32)


def rock(size=256):
    """The demo height field, ``(size, size)`` float64 in [0, 1], tileable."""
    from texbake.bakers.noise3d import Noise3DSpec, field_values

    y, x = np.mgrid[0:size, 0:size] / size
    rows, cols = 8, 4
    row = np.floor(y * rows)
    shifted = x * cols + 0.5 * (row % 2)
    fx = shifted - np.floor(shifted)
    fy = y * rows - row
    groove = np.minimum(np.minimum(fx, 1 - fx) * 4.0 / cols * rows, np.minimum(fy, 1 - fy)) * 8.0
    bricks = np.clip(groove, 0, 1) ** 0.5
    spec = Noise3DSpec(size=(size, size, 1), period=(8, 8, 1), octaves=5, seed=2026).validate()
    noise = field_values(spec)[0]
    height = 0.15 + 0.6 * bricks + 0.12 * noise
    return np.clip(height, 0, 1)
