"""Shared fixtures and the tolerance table (one named tolerance per dtype)."""

import numpy as np
import pytest

#: Absolute tolerances by stored type, used across round-trip tests.
TOLERANCE = {
    "float32": 0.0,
    "float16_rel": 2.0**-11,
    "unorm8": 0.5 / 255.0 + 1e-7,
    "unorm16": 0.5 / 65535.0 + 1e-9,
}


@pytest.fixture
def rng():
    """A seeded generator: tests are deterministic."""
    return np.random.default_rng(12345)


def direction_panorama(height, width, preset="openexr"):
    """Panorama whose RGB is the unit direction of each texel centre under ``preset``."""
    from texbake import conventions

    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    x, y, z = conventions.LATLONG_UV_TO_DIR[preset](uu, vv)
    return np.stack([x, y, z], axis=-1).astype(np.float32)
