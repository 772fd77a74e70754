"""Test helpers shared across folders (conftest modules shadow each other)."""

import numpy as np


def direction_panorama(height, width, preset="openexr"):
    """Panorama whose RGB is the unit direction of each texel centre under ``preset``."""
    from texbake import conventions

    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    x, y, z = conventions.LATLONG_UV_TO_DIR[preset](uu, vv)
    return np.stack([x, y, z], axis=-1).astype(np.float32)
