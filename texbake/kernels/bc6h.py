"""BC6H (unsigned float) block encoder: the one-region modes 11-14.

Every block is encoded in each candidate mode and the mode whose *decoded* texels
(computed exactly as the spec's decoder does) are closest to the input is kept,
so a mode choice can never be worse than it looks.  The error is measured on the
half-float bit patterns, which are close to a scaled log2 of the value: an error
of one unit is one part in 1024 of an octave at any brightness.

Modes (D3D11 functional spec, "BC6H / DXGI_FORMAT_BC6H"; numbering 1-based as
there): 11 stores two 10-bit endpoints; 12, 13 and 14 store an 11-, 12- or 16-bit
endpoint and a signed 9-, 8- or 4-bit delta to the second.  Mode 14 represents
any constant half-float colour exactly.  All use 4-bit indices; texel 0 is the
anchor whose index has an implicit 0 top bit.

Bit layout of one block (LSB first): bits 0-4 the mode; for each channel c the low
10 bits of endpoint 0 at ``5 + 10c``; from ``35 + 10c`` the ``10 - e`` bits of
endpoint 1 (mode 11) or of the delta, then the ``e`` extra high bits of endpoint
0 from the highest down (``e`` = 0, 1, 2, 6); indices from bit 65.
"""

from __future__ import annotations

import numba
import numpy as np

WEIGHTS = np.array([0, 4, 9, 13, 17, 21, 26, 30, 34, 38, 43, 47, 51, 55, 60, 64], dtype=np.int64)
#: (mode header, endpoint bits, delta bits; 0 = the second endpoint is stored directly)
MODES = np.array([[0x03, 10, 0], [0x07, 11, 9], [0x0B, 12, 8], [0x0F, 16, 4]], dtype=np.int64)
#: Modes tried and least-squares refinements per quality (fast, normal, best).
QUALITY_MODES = (1, 4, 4)
QUALITY_REFINES = (1, 2, 4)
HALF_MAX_BITS = 0x7BFF


@numba.njit(cache=True, inline="always")
def _unquantize(q, bits):
    if bits >= 15:
        return q
    if q == 0:
        return 0
    if q == (1 << bits) - 1:
        return 0xFFFF
    return ((q << 16) + 0x8000) >> bits


@numba.njit(cache=True)
def _quantize(value, bits):
    """The ``bits``-bit endpoint whose unquantized value is nearest ``value``."""
    top = (1 << bits) - 1
    guess = int(np.rint(value * top / 65535.0))
    best, best_error = 0, 1e30
    for q in range(max(guess - 1, 0), min(guess + 1, top) + 1):
        error = abs(_unquantize(q, bits) - value)
        if error < best_error:
            best, best_error = q, error
    return best


@numba.njit(cache=True)
def _fit(halves, q0, q1, bits, palette, indices):
    """Pick each texel's index for endpoints ``q0``, ``q1``; return the squared error.

    The palette is computed exactly as the decoder does; each texel's index is first
    guessed by projecting it onto the palette's line, then its neighbours are tried,
    because rounding makes the palette only nearly evenly spaced.
    """
    for c in range(3):
        u0 = _unquantize(q0[c], bits)
        u1 = _unquantize(q1[c], bits)
        for i in range(16):
            w = WEIGHTS[i]
            palette[i, c] = ((((64 - w) * u0 + w * u1 + 32) >> 6) * 31) >> 6
    d0 = palette[15, 0] - palette[0, 0]
    d1 = palette[15, 1] - palette[0, 1]
    d2 = palette[15, 2] - palette[0, 2]
    length = float(d0 * d0 + d1 * d1 + d2 * d2)
    total = 0
    for t in range(16):
        guess = 0
        if length > 0:
            along = ((halves[t, 0] - palette[0, 0]) * d0 + (halves[t, 1] - palette[0, 1]) * d1
                     + (halves[t, 2] - palette[0, 2]) * d2) / length
            guess = min(max(int(along * 15.0 + 0.5), 0), 15)
        best, best_error = 0, 1 << 62
        for i in range(max(guess - 1, 0), min(guess + 1, 15) + 1):
            e0 = palette[i, 0] - halves[t, 0]
            e1 = palette[i, 1] - halves[t, 1]
            e2 = palette[i, 2] - halves[t, 2]
            error = e0 * e0 + e1 * e1 + e2 * e2
            if error < best_error:
                best, best_error = i, error
        indices[t] = best
        total += best_error
    return total


@numba.njit(cache=True)
def _quantize_pair(a, b, mode, q0, q1):
    """Quantize float endpoints for ``mode``, keeping the delta in range (symmetric,
    so that swapping the endpoints for the anchor bit stays representable)."""
    bits = MODES[mode, 1]
    delta_bits = MODES[mode, 2]
    top = (1 << bits) - 1
    for c in range(3):
        q0[c] = _quantize(a[c], bits)
        q1[c] = _quantize(b[c], bits)
        if delta_bits:
            limit = (1 << (delta_bits - 1)) - 1
            delta = min(max(q1[c] - q0[c], -limit), limit)
            q1[c] = min(max(q0[c] + delta, 0), top)


@numba.njit(cache=True)
def _delta_fits(a, b, mode):
    """Whether the endpoints' span is within (a step of) ``mode``'s delta range."""
    step = 65536.0 / (1 << MODES[mode, 1])
    limit = (1 << (MODES[mode, 2] - 1)) - 1
    for c in range(3):
        if abs(b[c] - a[c]) > (limit + 1) * step:
            return False
    return True


@numba.njit(cache=True)
def _least_squares(targets, indices, a, b):
    """Endpoints minimising the squared error for fixed indices (pre-rounding domain)."""
    s00 = s01 = s11 = 0.0
    for t in range(16):
        w = WEIGHTS[indices[t]] / 64.0
        s00 += (1 - w) * (1 - w)
        s01 += (1 - w) * w
        s11 += w * w
    det = s00 * s11 - s01 * s01
    if abs(det) < 1e-9:
        return False
    for c in range(3):
        r0 = r1 = 0.0
        for t in range(16):
            w = WEIGHTS[indices[t]] / 64.0
            r0 += (1 - w) * targets[t, c]
            r1 += w * targets[t, c]
        a[c] = min(max((s11 * r0 - s01 * r1) / det, 0.0), 65535.0)
        b[c] = min(max((s00 * r1 - s01 * r0) / det, 0.0), 65535.0)
    return True


@numba.njit(cache=True)
def _principal_endpoints(targets, a, b):
    """Endpoints at the extremes of the texels along their principal axis."""
    m0 = m1 = m2 = 0.0
    for t in range(16):
        m0 += targets[t, 0] / 16.0
        m1 += targets[t, 1] / 16.0
        m2 += targets[t, 2] / 16.0
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for t in range(16):
        x0, x1, x2 = targets[t, 0] - m0, targets[t, 1] - m1, targets[t, 2] - m2
        c00 += x0 * x0
        c01 += x0 * x1
        c02 += x0 * x2
        c11 += x1 * x1
        c12 += x1 * x2
        c22 += x2 * x2
    v0 = v1 = v2 = 1.0
    for _ in range(8):
        n0 = c00 * v0 + c01 * v1 + c02 * v2
        n1 = c01 * v0 + c11 * v1 + c12 * v2
        n2 = c02 * v0 + c12 * v1 + c22 * v2
        norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if norm < 1e-12:
            break
        v0, v1, v2 = n0 / norm, n1 / norm, n2 / norm
    low, high = 1e30, -1e30
    for t in range(16):
        p = (targets[t, 0] - m0) * v0 + (targets[t, 1] - m1) * v1 + (targets[t, 2] - m2) * v2
        low = min(low, p)
        high = max(high, p)
    a[0] = min(max(m0 + low * v0, 0.0), 65535.0)
    a[1] = min(max(m1 + low * v1, 0.0), 65535.0)
    a[2] = min(max(m2 + low * v2, 0.0), 65535.0)
    b[0] = min(max(m0 + high * v0, 0.0), 65535.0)
    b[1] = min(max(m1 + high * v1, 0.0), 65535.0)
    b[2] = min(max(m2 + high * v2, 0.0), 65535.0)


@numba.njit(cache=True)
def _put(words, position, count, value):
    for k in range(count):
        if (value >> k) & 1:
            bit = position + k
            words[bit >> 6] |= np.uint64(1) << np.uint64(bit & 63)


@numba.njit(cache=True)
def _pack(mode, q0, q1, indices, out):
    words = np.zeros(2, np.uint64)
    bits = MODES[mode, 1]
    extra = bits - 10
    _put(words, 0, 5, MODES[mode, 0])
    for c in range(3):
        _put(words, 5 + 10 * c, 10, q0[c])
        second = q1[c] if MODES[mode, 2] == 0 else (q1[c] - q0[c]) & ((1 << (10 - extra)) - 1)
        _put(words, 35 + 10 * c, 10 - extra, second)
        for k in range(extra):
            _put(words, 45 - extra + 10 * c + k, 1, (q0[c] >> (bits - 1 - k)) & 1)
    _put(words, 65, 3, indices[0])
    for t in range(1, 16):
        _put(words, 64 + 4 * t, 4, indices[t])
    for k in range(16):
        out[k] = np.uint8((words[k >> 3] >> np.uint64(8 * (k & 7))) & np.uint64(0xFF))


@numba.njit(cache=True)
def _encode_block(halves, quality, out):
    targets = np.empty((16, 3))
    for t in range(16):
        for c in range(3):
            # the decoder's last step is (x * 31) >> 6: aim at the middle of its bucket
            targets[t, c] = (halves[t, c] + 0.5) * 64.0 / 31.0
    a = np.empty(3)
    b = np.empty(3)
    principal_a = np.empty(3)
    principal_b = np.empty(3)
    q0 = np.empty(3, np.int64)
    q1 = np.empty(3, np.int64)
    best_q0 = np.empty(3, np.int64)
    best_q1 = np.empty(3, np.int64)
    indices = np.empty(16, np.int64)
    best_indices = np.empty(16, np.int64)
    palette = np.empty((16, 3), np.int64)
    _principal_endpoints(targets, principal_a, principal_b)
    best_error, best_mode = 1 << 62, 0
    for mode in range(QUALITY_MODES[quality]):
        a[:] = principal_a
        b[:] = principal_b
        if mode and not _delta_fits(a, b, mode):
            continue
        for step in range(QUALITY_REFINES[quality] + 1):
            _quantize_pair(a, b, mode, q0, q1)
            error = _fit(halves, q0, q1, MODES[mode, 1], palette, indices)
            if error < best_error:
                best_error, best_mode = error, mode
                best_q0[:] = q0
                best_q1[:] = q1
                best_indices[:] = indices
            if error == 0 or not _least_squares(targets, indices, a, b):
                break
        if best_error == 0:
            break
    if best_indices[0] >= 8:
        # the anchor's top index bit is implicit 0: swap the endpoints (the weights are symmetric)
        for c in range(3):
            best_q0[c], best_q1[c] = best_q1[c], best_q0[c]
        for t in range(16):
            best_indices[t] = 15 - best_indices[t]
    _pack(best_mode, best_q0, best_q1, best_indices, out)


@numba.njit(cache=True, parallel=True)
def encode(blocks, quality):
    """Encode blocks of half-float bit patterns.

    Parameters
    ----------
    blocks : numpy.ndarray
        ``(N, 16, 3)`` int64 unsigned half-float bits (0 to 0x7BFF), texels row-major.
    quality : int
        0 fast (mode 11, one refinement), 1 normal (modes 11-14), 2 best (more refinement).

    Returns
    -------
    numpy.ndarray
        ``(N, 16)`` uint8 BC6H blocks.
    """
    count = blocks.shape[0]
    out = np.empty((count, 16), np.uint8)
    for n in numba.prange(count):
        _encode_block(blocks[n], quality, out[n])
    return out
