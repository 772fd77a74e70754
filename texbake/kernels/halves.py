"""float32 -> IEEE half conversion, compiled.

numpy converts to float16 through a generic per-value routine (about 6 ns a value here, a
sixth of a 1024 cube's whole process); this is the same rounding (to nearest, ties to even,
with numpy's NaN and subnormal handling, so the bits are identical) in straight integer code,
about 3x faster.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _half_bits(f):
    """The half-precision bits of the float32 with bits ``f`` (numpy's npy_floatbits_to_halfbits)."""
    sign = np.uint16((f >> np.uint32(16)) & np.uint32(0x8000))
    exponent = f & np.uint32(0x7F800000)
    if exponent >= np.uint32(0x47800000):
        significand = f & np.uint32(0x007FFFFF)
        if exponent == np.uint32(0x7F800000) and significand != 0:
            bits = np.uint32(0x7C00) + (significand >> np.uint32(13))
            if bits == np.uint32(0x7C00):
                bits += np.uint32(1)  # a NaN whose payload sits below half's bits stays a NaN
            return sign + np.uint16(bits)
        return sign + np.uint16(0x7C00)
    if exponent <= np.uint32(0x38000000):
        if exponent < np.uint32(0x33000000):
            return sign
        shift = np.uint32(113) - (exponent >> np.uint32(23))
        significand = (np.uint32(0x00800000) + (f & np.uint32(0x007FFFFF))) >> shift
        if (significand & np.uint32(0x3FFF)) != np.uint32(0x1000) or (f & np.uint32(0x7FF)) != 0:
            significand += np.uint32(0x1000)
        return sign + np.uint16(significand >> np.uint32(13))
    half_exponent = (exponent - np.uint32(0x38000000)) >> np.uint32(13)
    significand = f & np.uint32(0x007FFFFF)
    if (significand & np.uint32(0x3FFF)) != np.uint32(0x1000):
        significand += np.uint32(0x1000)
    # a carry out of the significand bumps the exponent, up to infinity: the right answer
    return sign + np.uint16((significand >> np.uint32(13)) + half_exponent)


# one thread: the conversion is as fast as the fresh output's pages can be touched, and a
# parallel loop would cost another half second of first-run compilation
@numba.njit(cache=True)
def _to_half_bits(bits, alpha, out):
    have = bits.shape[1]
    channels = out.shape[1]
    for k in range(bits.shape[0]):
        for c in range(have):
            out[k, c] = _half_bits(bits[k, c])
        for c in range(have, channels):
            out[k, c] = 0
        if alpha and channels == 4 and have < 4:
            out[k, 3] = 0x3C00  # 1.0


def to_float16(values: np.ndarray, channels: int | None = None) -> np.ndarray:
    """``values`` (float32, last axis channels) as float16, rounded exactly as
    ``values.astype(np.float16)``, padded to ``channels`` (missing colour 0, missing alpha 1).

    Parameters
    ----------
    values : numpy.ndarray
        float32 ``(..., C)``.
    channels : int, optional
        Channels of the result (at least C); default C.

    Returns
    -------
    numpy.ndarray
        float16 ``(..., channels)``, C-contiguous.
    """
    values = np.asarray(values)
    have = values.shape[-1]
    channels = have if channels is None else int(channels)
    flat = np.ascontiguousarray(values, dtype=np.float32).reshape(-1, have)
    out = np.empty((flat.shape[0], channels), np.uint16)
    _to_half_bits(flat.view(np.uint32), channels == 4, out)
    return out.view(np.float16).reshape(values.shape[:-1] + (channels,))
