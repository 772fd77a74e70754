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
