"""BC6H (unsigned float) block encoder: one-region modes 11-14, two-region modes 1, 2, 10.

Every block is encoded in each candidate mode and the mode whose *decoded* texels
(computed exactly as the spec's decoder does) are closest to the input is kept,
so a mode choice can never be worse than it looks.  The error is measured on the
half-float bit patterns, which are close to a scaled log2 of the value: an error
of one unit is one part in 1024 of an octave at any brightness.

Modes (D3D11 functional spec, "BC6H / DXGI_FORMAT_BC6H"; numbering 1-based as
there).  One region, 4-bit indices: 11 stores two 10-bit endpoints; 12, 13 and 14
an 11-, 12- or 16-bit endpoint and a signed 9-, 8- or 4-bit delta to the second
(mode 14 holds any constant colour exactly).  Two regions (one of 32 partitions,
the first 32 of BC7's), 3-bit indices: 1 stores a 10-bit endpoint and three 5-bit
deltas, 2 a 7-bit endpoint and 6-bit deltas, 10 four 6-bit endpoints.  Two-region
modes are tried only where one region leaves a large error (edges, small mips of
a whole face).  Texel 0, and in two-region modes the partition's anchor texel of
region 1, store their index with an implicit 0 top bit; endpoints are oriented
before fitting so that holds.

Bit layouts: the one-region modes in :func:`_pack`; the two-region ones as the
spec's per-bit tables in ``LAYOUTS``; indices follow the header (bit 65 or 82).
"""

from __future__ import annotations

import numpy as np

from ._jit import int_of, max_of, min_of, numba
from ._tasks import run_tasks

WEIGHTS = np.array([0, 4, 9, 13, 17, 21, 26, 30, 34, 38, 43, 47, 51, 55, 60, 64], dtype=np.int64)
WEIGHTS3 = np.array([0, 9, 18, 27, 37, 46, 55, 64], dtype=np.int64)
#: (mode header, endpoint bits, delta bits; 0 = the second endpoint is stored directly)
MODES = np.array([[0x03, 10, 0], [0x07, 11, 9], [0x0B, 12, 8], [0x0F, 16, 4]], dtype=np.int64)
#: Two-region modes 1, 2, 10: (mode header, endpoint bits, delta bits; 0 = direct).
MODES2 = np.array([[0x00, 10, 5], [0x01, 7, 6], [0x1E, 6, 0]], dtype=np.int64)
#: Region-1 texels of the 32 partitions (bit t: texel t = 4 y + x), and each one's anchor.
PARTITIONS = np.array([
    0xCCCC, 0x8888, 0xEEEE, 0xECC8, 0xC880, 0xFEEC, 0xFEC8, 0xEC80, 0xC800, 0xFFEC, 0xFE80, 0xE800, 0xFFE8,
    0xFF00, 0xFFF0, 0xF000, 0xF710, 0x008E, 0x7100, 0x08CE, 0x008C, 0x7310, 0x3100, 0x8CCE, 0x088C, 0x3110,
    0x6666, 0x366C, 0x17E8, 0x0FF0, 0x718E, 0x399C], dtype=np.int64)
ANCHORS = np.array([15, 15, 15, 15, 15, 15, 15, 15, 15, 15, 15, 15, 15, 15, 15, 15,
                    15, 2, 8, 2, 2, 8, 8, 15, 2, 8, 2, 2, 8, 8, 2, 2], dtype=np.int64)
_FIELDS = {"m": 0, "d": 1, "rw": 2, "rx": 3, "ry": 4, "rz": 5, "gw": 6, "gx": 7, "gy": 8, "gz": 9,
           "bw": 10, "bx": 11, "by": 12, "bz": 13}
#: The spec's header layouts of modes 1, 2, 10, bit 0 first: ``field bit`` or ``field first-last``
#: (w, x: region 0's endpoints; y, z: region 1's; d: the partition).
_LAYOUT_TEXT = (
    "m0-1 gy4 by4 bz4 rw0-9 gw0-9 bw0-9 rx0-4 gz4 gy0-3 gx0-4 bz0 gz0-3 bx0-4 bz1 by0-3 ry0-4 bz2 rz0-4 bz3 d0-4",
    "m0-1 gy5 gz4 gz5 rw0-6 bz0 bz1 by4 gw0-6 by5 bz2 gy4 bw0-6 bz3 bz5 bz4 rx0-5 gy0-3 gx0-5 gz0-3 bx0-5 by0-3 "
    "ry0-5 rz0-5 d0-4",
    "m0-4 rw0-5 gz4 bz0 bz1 by4 gw0-5 gy5 by5 bz2 gy4 bw0-5 gz5 bz3 bz5 bz4 rx0-5 gy0-3 gx0-5 gz0-3 bx0-5 by0-3 "
    "ry0-5 rz0-5 d0-4",
)


def _layout(text: str) -> list:
    bits = []
    for item in text.split():
        name = item.rstrip("0123456789-")
        first, _, last = item[len(name):].partition("-")
        bits += [(_FIELDS[name], b) for b in range(int(first), int(last or first) + 1)]
    if len(bits) != 82:
        raise AssertionError(f"a two-region header is 82 bits, got {len(bits)}")
    return bits


#: ``(3 modes, 82 bits, (field, bit of the field))``
LAYOUTS = np.array([_layout(text) for text in _LAYOUT_TEXT], dtype=np.int64)
#: Modes tried, least-squares refinements and partitions tried per quality (fast, normal, best).
QUALITY_MODES = (1, 4, 4)
QUALITY_REFINES = (1, 2, 4)
QUALITY_PARTITIONS = (0, 1, 6)
#: One-region squared error (half-float units, summed over the block) above which the
#: two-region modes are tried: about 8 units (0.5%) per texel and channel.
TWO_REGION_ERROR = 3 * 16 * 16 ** 2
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
    guess = int_of(np.rint(value * top / 65535.0))
    best, best_error = 0, 1e30
    for q in range(max_of(guess - 1, 0), min_of(guess + 1, top) + 1):
        error = abs(_unquantize(q, bits) - value)
        if error < best_error:
            best, best_error = q, error
    return best


@numba.njit(cache=True)
def _palette(q0, q1, bits, weights, palette):
    """The decoded colours of an endpoint pair, exactly as the decoder computes them."""
    for c in range(3):
        u0 = _unquantize(q0[c], bits)
        u1 = _unquantize(q1[c], bits)
        for i in range(weights.shape[0]):
            w = weights[i]
            palette[i, c] = ((((64 - w) * u0 + w * u1 + 32) >> 6) * 31) >> 6


@numba.njit(cache=True)
def _fit(halves, palette, levels, regions, region, anchor, indices):
    """Pick the index of each texel of ``region``; return their squared error.

    Each index is guessed by projecting the texel onto the palette's line, then
    its neighbours are tried, because rounding makes the palette only nearly
    evenly spaced.  The ``anchor`` texel's index is kept below ``levels / 2``.
    """
    last = levels - 1
    d0 = palette[last, 0] - palette[0, 0]
    d1 = palette[last, 1] - palette[0, 1]
    d2 = palette[last, 2] - palette[0, 2]
    length = float(d0 * d0 + d1 * d1 + d2 * d2)
    total = 0
    for t in range(16):
        if regions[t] != region:
            continue
        top = levels // 2 - 1 if t == anchor else last
        guess = 0
        if length > 0:
            along = ((halves[t, 0] - palette[0, 0]) * d0 + (halves[t, 1] - palette[0, 1]) * d1
                     + (halves[t, 2] - palette[0, 2]) * d2) / length
            guess = min_of(max_of(int_of(along * last + 0.5), 0), top)
        best, best_error = 0, 1 << 62
        for i in range(max_of(guess - 1, 0), min_of(guess + 1, top) + 1):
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
            delta = min_of(max_of(q1[c] - q0[c], -limit), limit)
            q1[c] = min_of(max_of(q0[c] + delta, 0), top)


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
def _least_squares(targets, indices, weights, regions, region, a, b):
    """Endpoints minimising the squared error of ``region``'s texels for fixed indices."""
    s00 = s01 = s11 = 0.0
    top = weights[weights.shape[0] - 1]
    for t in range(16):
        if regions[t] == region:
            w = weights[indices[t]] / top
            s00 += (1 - w) * (1 - w)
            s01 += (1 - w) * w
            s11 += w * w
    det = s00 * s11 - s01 * s01
    if abs(det) < 1e-9:
        return False
    for c in range(3):
        r0 = r1 = 0.0
        for t in range(16):
            if regions[t] == region:
                w = weights[indices[t]] / top
                r0 += (1 - w) * targets[t, c]
                r1 += w * targets[t, c]
        a[c] = min_of(max_of((s11 * r0 - s01 * r1) / det, 0.0), 65535.0)
        b[c] = min_of(max_of((s00 * r1 - s01 * r0) / det, 0.0), 65535.0)
    return True


@numba.njit(cache=True)
def _principal_endpoints(targets, regions, region, anchor, a, b):
    """Endpoints at the extremes of ``region``'s texels along their principal axis,
    ``a`` the one nearer the anchor texel."""
    m0 = m1 = m2 = 0.0
    count = 0
    for t in range(16):
        if regions[t] == region:
            m0 += targets[t, 0]
            m1 += targets[t, 1]
            m2 += targets[t, 2]
            count += 1
    m0, m1, m2 = m0 / count, m1 / count, m2 / count
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for t in range(16):
        if regions[t] == region:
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
    low, high, anchor_p = 1e30, -1e30, 0.0
    for t in range(16):
        if regions[t] == region:
            p = (targets[t, 0] - m0) * v0 + (targets[t, 1] - m1) * v1 + (targets[t, 2] - m2) * v2
            low = min_of(low, p)
            high = max_of(high, p)
            if t == anchor:
                anchor_p = p
    if anchor_p - low > high - anchor_p:
        low, high = high, low  # the anchor's index must be in the lower half
    a[0] = min_of(max_of(m0 + low * v0, 0.0), 65535.0)
    a[1] = min_of(max_of(m1 + low * v1, 0.0), 65535.0)
    a[2] = min_of(max_of(m2 + low * v2, 0.0), 65535.0)
    b[0] = min_of(max_of(m0 + high * v0, 0.0), 65535.0)
    b[1] = min_of(max_of(m1 + high * v1, 0.0), 65535.0)
    b[2] = min_of(max_of(m2 + high * v2, 0.0), 65535.0)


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
def _quantize_regions(a, b, mode, q):
    """Quantize two regions' float endpoints ``a[r], b[r]`` into ``q[0..3]`` (w, x, y, z)
    for two-region ``mode``, keeping deltas from w in range (clamped, symmetric)."""
    bits = MODES2[mode, 1]
    delta_bits = MODES2[mode, 2]
    top = (1 << bits) - 1
    for c in range(3):
        q[0, c] = _quantize(a[0, c], bits)
        q[1, c] = _quantize(b[0, c], bits)
        q[2, c] = _quantize(a[1, c], bits)
        q[3, c] = _quantize(b[1, c], bits)
        if delta_bits:
            limit = (1 << (delta_bits - 1)) - 1
            for k in range(1, 4):
                q[k, c] = min_of(max_of(q[0, c] + min_of(max_of(q[k, c] - q[0, c], -limit), limit), 0), top)


@numba.njit(cache=True)
def _pack_two_regions(mode, shape, q, indices, out):
    words = np.zeros(2, np.uint64)
    delta_bits = MODES2[mode, 2]
    for position in range(82):
        field = LAYOUTS[mode, position, 0]
        bit = LAYOUTS[mode, position, 1]
        if field == 0:
            value = MODES2[mode, 0]
        elif field == 1:
            value = shape
        else:
            channel, which = (field - 2) // 4, (field - 2) % 4
            value = q[which, channel]
            if which and delta_bits:
                value = (value - q[0, channel]) & ((1 << delta_bits) - 1)
        _put(words, position, 1, (value >> bit) & 1)
    position = 82
    for t in range(16):
        count = 2 if t == 0 or t == ANCHORS[shape] else 3
        _put(words, position, count, indices[t])
        position += count
    for k in range(16):
        out[k] = np.uint8((words[k >> 3] >> np.uint64(8 * (k & 7))) & np.uint64(0xFF))


@numba.njit(cache=True)
def _two_regions(halves, targets, quality, shape, best_error, out):
    """Encode with partition ``shape`` in each two-region mode; write ``out`` and return
    the error if one beats ``best_error``, else return ``best_error``."""
    regions = np.empty(16, np.int64)
    for t in range(16):
        regions[t] = (PARTITIONS[shape] >> t) & 1
    anchors = (0, ANCHORS[shape])
    a = np.empty((2, 3))
    b = np.empty((2, 3))
    start_a = np.empty((2, 3))
    start_b = np.empty((2, 3))
    q = np.empty((4, 3), np.int64)
    palette = np.empty((8, 3), np.int64)
    indices = np.empty(16, np.int64)
    for region in range(2):
        _principal_endpoints(targets, regions, region, anchors[region], start_a[region], start_b[region])
    for mode in range(3):
        if mode == 1 and quality < 2:
            continue  # 7-bit endpoints rarely beat mode 1's 10 bits; tried at best only
        a[:] = start_a
        b[:] = start_b
        for step in range(QUALITY_REFINES[quality]):
            _quantize_regions(a, b, mode, q)
            error = 0
            for region in range(2):
                _palette(q[2 * region], q[2 * region + 1], MODES2[mode, 1], WEIGHTS3, palette)
                error += _fit(halves, palette, 8, regions, region, anchors[region], indices)
            if error < best_error:
                best_error = error
                _pack_two_regions(mode, shape, q, indices, out)
            refined = True
            for region in range(2):
                refined &= _least_squares(targets, indices, WEIGHTS3, regions, region, a[region], b[region])
            if error == 0 or not refined:
                break
    return best_error


@numba.njit(cache=True)
def _partition_order(targets, order):
    """The ``len(order)`` partitions whose two regions spread least (sum of squared
    distances to each region's mean): a cheap ranking; these are encoded exactly."""
    spread = np.empty(32)
    for shape in range(32):
        total = 0.0
        for region in range(2):
            count = 0
            s0 = s1 = s2 = q = 0.0
            for t in range(16):
                if ((PARTITIONS[shape] >> t) & 1) == region:
                    x0, x1, x2 = targets[t, 0], targets[t, 1], targets[t, 2]
                    s0 += x0
                    s1 += x1
                    s2 += x2
                    q += x0 * x0 + x1 * x1 + x2 * x2
                    count += 1
            total += q - (s0 * s0 + s1 * s1 + s2 * s2) / count
        spread[shape] = total
    for k in range(order.shape[0]):  # the few smallest, in order
        best = 0
        for shape in range(1, 32):
            if spread[shape] < spread[best]:
                best = shape
        order[k] = best
        spread[best] = np.inf


@numba.njit(cache=True)
def _encode_block(halves, quality, out):
    targets = np.empty((16, 3))
    for t in range(16):
        for c in range(3):
            # the decoder's last step is (x * 31) >> 6: aim at the middle of its bucket
            targets[t, c] = (halves[t, c] + 0.5) * 64.0 / 31.0
    one_region = np.zeros(16, np.int64)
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
    _principal_endpoints(targets, one_region, 0, 0, principal_a, principal_b)
    best_error, best_mode = 1 << 62, 0
    # most precise first: a delta mode that fits holds both endpoints more finely than
    # mode 11, so below best quality the first mode that fits is the only one tried
    for mode in range(QUALITY_MODES[quality] - 1, -1, -1):
        a[:] = principal_a
        b[:] = principal_b
        if mode and not _delta_fits(a, b, mode):
            continue
        if quality < 2 and best_error < 1 << 62:
            break
        for step in range(QUALITY_REFINES[quality] + 1):
            _quantize_pair(a, b, mode, q0, q1)
            _palette(q0, q1, MODES[mode, 1], WEIGHTS, palette)
            error = _fit(halves, palette, 16, one_region, 0, 0, indices)
            if error < best_error:
                best_error, best_mode = error, mode
                best_q0[:] = q0
                best_q1[:] = q1
                best_indices[:] = indices
            if error == 0 or not _least_squares(targets, indices, WEIGHTS, one_region, 0, a, b):
                break
        if best_error == 0:
            break
    _pack(best_mode, best_q0, best_q1, best_indices, out)
    if best_error > TWO_REGION_ERROR and QUALITY_PARTITIONS[quality]:
        order = np.empty(QUALITY_PARTITIONS[quality], np.int64)
        _partition_order(targets, order)
        for k in range(order.shape[0]):
            best_error = _two_regions(halves, targets, quality, order[k], best_error, out)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _encode_blocks(start, stop, blocks, quality, out):
    for n in range(start, stop):
        _encode_block(blocks[n], quality, out[n])


def encode(blocks: np.ndarray, quality: int) -> np.ndarray:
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
    out = np.empty((blocks.shape[0], 16), np.uint8)
    run_tasks(_encode_blocks, blocks.shape[0], blocks, int(quality), out)
    return out
