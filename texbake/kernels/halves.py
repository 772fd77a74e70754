"""float32 <-> IEEE half conversion, compiled.

numpy converts to float16 through a generic per-value routine (about 6 ns a value here, a
sixth of a 1024 cube's whole process); this is the same rounding (to nearest, ties to even,
with numpy's NaN and subnormal handling, so the bits are identical) in straight integer code,
about 3x faster.  The way back (reading half EXRs) is exact either way; numpy's takes 3x as
long as this one.

While a second process compiles these kernels for later runs (a first run's, see
``texbake.warmup.compiling_ahead`` and ``_jit.compiled_elsewhere``), and for up to
``_jit.NUMPY_WAY_VALUES`` values whatever the case, numpy converts instead until they are in
numba's cache: the same bits, in milliseconds where compiling them here took 1-2 s.
"""

from __future__ import annotations

import numpy as np

from ._jit import numba, ready_here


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


@numba.njit(cache=True, inline="always")
def _normal_half_bits(f):
    """``_half_bits(f)`` for floats that are normal halves (exponent from 2^-14 to 2^15), without
    a branch; other floats give garbage, and True as the second value."""
    exponent = f & np.uint32(0x7F800000)
    significand = f & np.uint32(0x007FFFFF)
    significand += np.uint32(0) if (significand & np.uint32(0x3FFF)) == np.uint32(0x1000) else np.uint32(0x1000)
    bits = ((f >> np.uint32(16)) & np.uint32(0x8000)) + (significand >> np.uint32(13)) + (
        (exponent - np.uint32(0x38000000)) >> np.uint32(13))
    outside = (exponent <= np.uint32(0x38000000)) | (exponent >= np.uint32(0x47800000))
    return np.uint16(bits), outside


# one thread: the conversion is as fast as the fresh output's pages can be touched.  Values
# in half's normal range convert without a branch (so the loop vectorises); a second pass
# redoes the others exactly if there are any.
@numba.njit(cache=True)
def _to_half_bits(bits, alpha, out):
    have = bits.shape[1]
    channels = out.shape[1]
    rest = np.uint16(0x3C00) if alpha and channels == 4 else np.uint16(0)  # missing alpha is 1.0
    others = False
    if have == 3 and channels == 4:
        for k in range(bits.shape[0]):
            red, outside_r = _normal_half_bits(bits[k, 0])
            green, outside_g = _normal_half_bits(bits[k, 1])
            blue, outside_b = _normal_half_bits(bits[k, 2])
            out[k, 0] = red
            out[k, 1] = green
            out[k, 2] = blue
            out[k, 3] = rest
            others |= outside_r | outside_g | outside_b
    else:
        for k in range(bits.shape[0]):
            for c in range(have):
                value, outside = _normal_half_bits(bits[k, c])
                out[k, c] = value
                others |= outside
            for c in range(have, channels):
                out[k, c] = np.uint16(0x3C00) if c == 3 and alpha else np.uint16(0)
    if others:
        for k in range(bits.shape[0]):
            for c in range(have):
                f = bits[k, c]
                exponent = f & np.uint32(0x7F800000)
                if exponent <= np.uint32(0x38000000) or exponent >= np.uint32(0x47800000):
                    out[k, c] = _half_bits(f)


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
    bits, alpha = flat.view(np.uint32), channels == 4
    if ready_here(_to_half_bits, bits, alpha, out, values=bits.size):
        _to_half_bits(bits, alpha, out)
    else:
        halves = out.view(np.float16)
        with np.errstate(over="ignore"):  # beyond half's range is infinity, as the kernel makes it
            halves[:, :have] = flat
        halves[:, have:] = 0.0
        if alpha and have < 4:
            halves[:, 3] = 1.0
    return out.view(np.float16).reshape(values.shape[:-1] + (channels,))


@numba.njit(cache=True, inline="always")
def _float_bits(h):
    """The float32 bits of the half with bits ``h`` (numpy's npy_halfbits_to_floatbits)."""
    h = np.uint32(h)
    sign = (h & np.uint32(0x8000)) << np.uint32(16)
    exponent = h & np.uint32(0x7C00)
    if exponent == np.uint32(0x7C00):
        return sign | np.uint32(0x7F800000) | ((h & np.uint32(0x03FF)) << np.uint32(13))
    if exponent == 0:
        significand = h & np.uint32(0x03FF)
        if significand == 0:
            return sign
        # subnormal: normalise (at most ten shifts, and rare)
        shift = np.uint32(0)
        significand <<= np.uint32(1)
        while (significand & np.uint32(0x0400)) == 0:
            significand <<= np.uint32(1)
            shift += np.uint32(1)
        return sign | ((np.uint32(112) - shift) << np.uint32(23)) | ((significand & np.uint32(0x03FF)) << np.uint32(13))
    return sign | (((h & np.uint32(0x7FFF)) + np.uint32(0x1C000)) << np.uint32(13))


@numba.njit(cache=True)
def _to_float_bits(halves, out):
    # Normal numbers, infinities and NaNs without a branch, so the loop vectorises; zeros and
    # subnormals (rare in images) are redone exactly in a second pass if there are any.
    low = np.uint32(0)
    for k in range(halves.shape[0]):
        h = np.uint32(halves[k])
        magnitude = h & np.uint32(0x7FFF)
        bits = (magnitude + np.uint32(0x1C000)) << np.uint32(13)
        special = np.uint32(0x7F800000) | ((h & np.uint32(0x03FF)) << np.uint32(13))
        out[k] = ((h & np.uint32(0x8000)) << np.uint32(16)) | (special if magnitude >= np.uint32(0x7C00) else bits)
        low |= np.uint32(magnitude < np.uint32(0x0400))
    if low:
        for k in range(halves.shape[0]):
            if (halves[k] & np.uint16(0x7C00)) == 0:
                out[k] = _float_bits(halves[k])


def from_float16(values: np.ndarray) -> np.ndarray:
    """``values`` (float16) as float32, exactly ``values.astype(np.float32)``.

    Parameters
    ----------
    values : numpy.ndarray
        float16, any shape.

    Returns
    -------
    numpy.ndarray
        float32 of the same shape, C-contiguous.
    """
    flat = np.ascontiguousarray(values, dtype=np.float16).reshape(-1)
    out = np.empty(flat.shape[0], np.uint32)
    halves = flat.view(np.uint16)
    if ready_here(_to_float_bits, halves, out, values=halves.size):
        _to_float_bits(halves, out)
    else:
        out.view(np.float32)[:] = flat
    return out.view(np.float32).reshape(np.shape(values))


def compile_ahead() -> None:
    """Compile both conversions (or load them from numba's cache) for the argument types the
    image readers and writers call them with."""
    _to_half_bits(np.zeros((1, 3), np.uint32), True, np.zeros((1, 4), np.uint16))
    _to_float_bits(np.zeros(1, np.uint16), np.zeros(1, np.uint32))
