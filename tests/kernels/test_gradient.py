"""The fused normal kernel: what it stores is exactly what the separate numpy passes stored."""

import numpy as np
import pytest

from texbake.kernels import gradient


@pytest.fixture
def heights():
    rng = np.random.default_rng(11)
    return (rng.integers(0, 65536, (37, 53)) / 65535.0).astype(np.float32)


@pytest.mark.parametrize("channels, biased", [(2, True), (2, False), (3, False), (4, True), (4, False)])
def test_stored_values_match_the_separate_passes(heights, channels, biased):
    normals = gradient.height_to_normals(heights.astype(np.float64), "sobel", 7.0, "directx", False)
    value = normals * np.float32(0.5) + np.float32(0.5) if biased else normals
    if channels == 2:
        expected = value[..., :2]
    elif channels == 3:
        expected = value
    else:
        expected = np.concatenate([value, np.ones(value.shape[:2] + (1,), np.float32)], axis=-1)
    stored, lowest = gradient.stored_normals(heights, "sobel", 7.0, "directx", False, channels, biased)
    assert stored.dtype == np.float32 and stored.shape == heights.shape + (channels,)
    np.testing.assert_array_equal(stored.view(np.uint32), np.ascontiguousarray(expected).view(np.uint32))
    assert lowest == float(normals[..., 2].min())


def test_float32_heights_are_read_exactly(heights):
    """float32 heights widen exactly: the same normals as their float64 copy, bit for bit."""
    for kernel in gradient.KERNELS:
        a = gradient.height_to_normals(heights, kernel, 3.0, "opengl", True)
        b = gradient.height_to_normals(heights.astype(np.float64), kernel, 3.0, "opengl", True)
        np.testing.assert_array_equal(a.view(np.uint32), b.view(np.uint32))


def test_channel_count_checked(heights):
    with pytest.raises(ValueError, match="channels must be 2, 3 or 4"):
        gradient.stored_normals(heights, channels=1)
