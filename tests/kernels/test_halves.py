"""float32 -> float16, compiled: bit for bit numpy's rounding, padding like fit_channels."""

import numpy as np
import pytest

from texbake.formats.pixels import FORMATS, encode, fit_channels
from texbake.kernels.halves import to_float16


def numpy_half(values):
    with np.errstate(over="ignore", invalid="ignore"):
        return values.astype(np.float16)


@pytest.mark.parametrize("base", [0x00000000, 0x33000000, 0x38000000, 0x387FC000, 0x3F800000, 0x477FE000,
                                  0x47800000, 0x7F800000])
def test_every_float_around_the_rounding_edges(base):
    """All float32 bit patterns within 2^17 of each edge of half's range (zero, the smallest
    subnormal, the smallest normal, 1, the largest finite, overflow, inf/NaN), both signs."""
    offsets = np.arange(-(1 << 17), 1 << 17, dtype=np.int64)
    bits = np.clip(base + offsets, 0, 0x7FFFFFFF).astype(np.uint32)
    for sign in (0, 0x80000000):
        values = (bits | np.uint32(sign)).view(np.float32)
        np.testing.assert_array_equal(to_float16(values[:, None]).view(np.uint16),
                                      numpy_half(values[:, None]).view(np.uint16))


def test_random_bit_patterns_match_numpy():
    bits = np.random.default_rng(4).integers(0, 2**32, (200_000, 3), dtype=np.uint64).astype(np.uint32)
    values = bits.view(np.float32)
    np.testing.assert_array_equal(to_float16(values).view(np.uint16), numpy_half(values).view(np.uint16))


@pytest.mark.parametrize("have, channels", [(1, 1), (1, 4), (2, 4), (3, 4), (4, 4), (3, 3), (2, 3)])
def test_padding_matches_fit_channels(have, channels):
    values = np.random.default_rng(have).normal(0.0, 100.0, (5, 7, have)).astype(np.float32)
    np.testing.assert_array_equal(to_float16(values, channels).view(np.uint16),
                                  fit_channels(values, channels, "test", np.float16).view(np.uint16))


def test_rgba16f_encode_is_the_reference_conversion():
    faces = np.random.default_rng(2).lognormal(0.0, 3.0, (6, 9, 9, 3)).astype(np.float32)
    faces[0, 0, 0] = 7e4  # clamped to 65504 first
    data, stats = encode(faces, FORMATS["rgba16f"])
    expected = fit_channels(np.clip(faces, -65504, 65504), 4, "rgba16f", np.float16)
    assert stats.clamped == int((faces > 65504).sum()) >= 1 and data.dtype == np.float16
    np.testing.assert_array_equal(data.view(np.uint16), expected.view(np.uint16))


def test_every_half_widens_exactly():
    """All 65536 half bit patterns: bit for bit numpy's widening (NaN payloads kept in the
    top mantissa bits, as numpy's npy_halfbits_to_floatbits keeps them)."""
    from texbake.kernels.halves import from_float16

    bits = np.arange(65536, dtype=np.uint32).astype(np.uint16)
    widened = from_float16(bits.view(np.float16).reshape(256, 256)).reshape(-1).view(np.uint32)
    expected = bits.view(np.float16).astype(np.float32).view(np.uint32)
    nan = np.isnan(expected.view(np.float32))
    np.testing.assert_array_equal(widened[~nan], expected[~nan])
    payload = (bits[nan].astype(np.uint32) & 0x83FF)
    np.testing.assert_array_equal(widened[nan], ((payload & 0x8000) << 16) | 0x7F800000 | ((payload & 0x3FF) << 13))


NUMPY_WHILE_COMPILED_ELSEWHERE = """
import sys
import numpy as np
from texbake.formats.pixels import fit_channels
from texbake.kernels import _jit, halves

_jit.compiled_elsewhere(True)
bits = np.concatenate([np.arange(0x33000000 - 99, 0x48000000, 997), np.arange(0x7F7FFF00, 0x7F800100)])
values = np.concatenate([bits, bits | 0x80000000]).astype(np.uint32).view(np.float32)
with np.errstate(over="ignore", invalid="ignore"):
    for have, channels in ((1, 1), (1, 4), (2, 3), (3, 4), (4, 4)):
        block = np.resize(values, (values.size // have, have))
        expected = fit_channels(block.astype(np.float16), channels, "test", np.float16)
        assert np.array_equal(halves.to_float16(block, channels).view(np.uint16), expected.view(np.uint16)), have
every_half = np.arange(65536, dtype=np.uint32).astype(np.uint16).view(np.float16)
assert np.array_equal(halves.from_float16(every_half).view(np.uint32), every_half.astype(np.float32).view(np.uint32))
print("SIGNATURES", len(halves._to_half_bits.signatures), len(halves._to_float_bits.signatures))
"""


def test_while_another_process_compiles_them_numpy_converts_to_the_same_bits(tmp_path):
    """A first run's bake leaves the half kernels to the process compiling ahead: until they are
    in numba's cache it converts with numpy, bit for bit the kernels' result, compiling nothing;
    once ``compile_ahead`` has cached them (what that process does last), it loads them."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def run(code):
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
        assert result.returncode == 0, result.stderr[-2000:]
        return result.stdout

    assert "SIGNATURES 0 0" in run(NUMPY_WHILE_COMPILED_ELSEWHERE)
    run("from texbake.kernels import halves; halves.compile_ahead()")
    assert "SIGNATURES 1 1" in run(NUMPY_WHILE_COMPILED_ELSEWHERE)
