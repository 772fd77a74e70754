"""GGX prefiltering of cube maps for split-sum image-based lighting.

With n = v = R the GGX lobe's weight of a direction l is ``D(R.h) max(R.l, 0)``,
``h = normalize(l + R)``; it depends on ``R.l`` alone (``R.h = sqrt((1 + R.l) / 2)``),
so the prefilter is a zonal convolution and conserves the sphere's mean.

Three estimators, all evaluated at texel-centre directions:

``adaptive`` (the default)
    The convolution over a pyramid of the source's moments (see
    :class:`MomentPyramid`): deterministic, no sampling noise, no fireflies; cost
    grows with output texels times the nodes a lobe needs, not with the source.
``sampled``
    Importance sampling of D with one fixed Hammersley set per level rotated into
    each texel's frame (Karis 2013), optionally *filtered* (Krivanek and Colbert
    2008): each sample reads the source's seamless mip chain, trilinearly, at the
    level whose texel solid angle matches the sample's share of the lobe.
``direct``
    Every texel of one source level, weighted by the lobe and its exact solid
    angle: the converged reference the other two are measured against.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import BORROWS_ARRAYS, int_of, max_of, min_of, numba
from ._tasks import UNEVEN_RANGES_PER_THREAD, run_tasks
from .. import conventions
from .sphere import texel_solid_angles


@numba.njit(cache=True, inline="always")
def ggx_d(cos_h, alpha2):
    """GGX normal distribution ``D(cos_h)`` for ``alpha^2 = alpha2`` (per steradian)."""
    t = (alpha2 - 1.0) * cos_h * cos_h + 1.0
    return alpha2 / (math.pi * t * t)


def radical_inverse(index: np.ndarray) -> np.ndarray:
    """Van der Corput radical inverse in base 2 of unsigned integers (float64)."""
    bits = np.asarray(index, np.uint64) & np.uint64(0xFFFFFFFF)
    bits = ((bits << np.uint64(16)) | (bits >> np.uint64(16))) & np.uint64(0xFFFFFFFF)
    for shift, mask in ((1, 0x55555555), (2, 0x33333333), (4, 0x0F0F0F0F), (8, 0x00FF00FF)):
        m = np.uint64(mask)
        bits = (((bits & m) << np.uint64(shift)) | ((bits >> np.uint64(shift)) & m)) & np.uint64(0xFFFFFFFF)
    return bits.astype(np.float64) / 4294967296.0


def hammersley(count: int) -> tuple:
    """``count`` stratified points of the unit square: ``((i + 0.5) / count, radical_inverse(i))``."""
    index = np.arange(count)
    return (index + 0.5) / count, radical_inverse(index)


def ggx_sample_table(alpha: float, count: int, base_size: int, levels: int, filtered: bool = True) -> np.ndarray:
    """Light directions importance-sampled from D for n = v = +Z, with FIS levels.

    Parameters
    ----------
    alpha : float
        GGX alpha (perceptual roughness squared), > 0.
    count : int
        Hammersley points drawn; the ones whose ``l`` falls below the horizon are
        dropped (their weight ``n.l`` would be 0).
    base_size : int
        Face size of the source's level 0 (for the texel solid angle of FIS).
    levels : int
        Source mip levels available.
    filtered : bool
        Read each sample at ``0.5 log2(Omega_s / Omega_p) + 1`` (Krivanek-Colbert),
        ``Omega_s = 4 / (count D)``; else at level 0.

    Returns
    -------
    numpy.ndarray
        ``(K, 5)`` float64: local ``l`` (x, y, z), weight ``n.l``, source level.
    """
    u, v = hammersley(count)
    alpha2 = alpha * alpha
    cos_h = np.sqrt((1.0 - u) / (1.0 + (alpha2 - 1.0) * u))
    sin_h = np.sqrt(np.maximum(0.0, 1.0 - cos_h * cos_h))
    phi = 2.0 * math.pi * v
    hx, hy = sin_h * np.cos(phi), sin_h * np.sin(phi)
    lx, ly, lz = 2.0 * cos_h * hx, 2.0 * cos_h * hy, 2.0 * cos_h * cos_h - 1.0
    keep = lz > 0.0
    t = (alpha2 - 1.0) * cos_h * cos_h + 1.0
    density = alpha2 / (math.pi * t * t) / 4.0  # pdf of l for n = v: D / 4
    if filtered:
        omega_sample = 1.0 / (count * density)
        omega_texel = 4.0 * math.pi / (6.0 * base_size * base_size)
        lod = np.clip(0.5 * np.log2(omega_sample / omega_texel) + 1.0, 0.0, levels - 1)
    else:
        lod = np.zeros_like(lz)
    table = np.stack([lx, ly, lz, lz, lod], axis=-1)[keep]
    return np.ascontiguousarray(table)


def padded_faces(faces: np.ndarray) -> np.ndarray:
    """One level's faces with a one-texel border copied from the neighbouring faces.

    A border texel holds the neighbour face's texel across the edge (the texel whose
    centre is nearest the border texel's extended face-plane direction, which is the
    adjacent edge texel); a corner holds the mean of the three texels meeting there,
    as GL's seamless filtering does.  Bilinear taps then never leave a padded face.

    Parameters
    ----------
    faces : numpy.ndarray
        ``(6, n, n, C)``.

    Returns
    -------
    numpy.ndarray
        ``(6, n + 2, n + 2, C)`` float32.
    """
    n = faces.shape[1]
    out = np.zeros((6, n + 2, n + 2, faces.shape[3]), np.float32)
    out[:, 1:-1, 1:-1] = faces
    index = np.arange(-1, n + 1)
    coord = (2.0 * index + 1.0) / n - 1.0
    border_rows = []
    for j in (-1, n):
        border_rows += [(j, i) for i in range(n)]
    for i in (-1, n):
        border_rows += [(j, i) for j in range(n)]
    jj = np.array([r[0] for r in border_rows])
    ii = np.array([r[1] for r in border_rows])
    a, b = coord[ii + 1], coord[jj + 1]
    for face in range(6):
        d = (conventions.FACE_MAJOR[face] + a[:, None] * conventions.FACE_U[face]
             + b[:, None] * conventions.FACE_V[face])
        other, s, t = conventions.direction_to_face(d)
        col = np.clip(np.floor(s * n), 0, n - 1).astype(np.int64)
        row = np.clip(np.floor(t * n), 0, n - 1).astype(np.int64)
        out[face, jj + 1, ii + 1] = faces[other, row, col]
    for face in range(6):
        for j, i, dj, di in ((0, 0, -1, -1), (0, n + 1, -1, 1), (n + 1, 0, 1, -1), (n + 1, n + 1, 1, 1)):
            inner_j, inner_i = j - dj, i - di
            out[face, j, i] = (out[face, inner_j, inner_i] + out[face, j, inner_i] + out[face, inner_j, i]) / 3.0
    return out


def padded_chain(levels: list) -> tuple:
    """Concatenate padded levels into one flat array for the sampled kernel.

    Returns
    -------
    flat : numpy.ndarray
        float32, every padded level's values in order.
    offsets : numpy.ndarray
        int64 start of each level in ``flat``.
    sizes : numpy.ndarray
        int64 unpadded face size of each level.
    """
    padded = [padded_faces(level) for level in levels]
    offsets = np.cumsum([0] + [p.size for p in padded[:-1]]).astype(np.int64)
    flat = np.concatenate([p.ravel() for p in padded]) if padded else np.zeros(0, np.float32)
    return flat, offsets, np.array([level.shape[1] for level in levels], np.int64)


@numba.njit(cache=True, inline="always")
def _texel_direction(major, axis_u, axis_v, face, a, b):
    x = major[face, 0] + a * axis_u[face, 0] + b * axis_v[face, 0]
    y = major[face, 1] + a * axis_u[face, 1] + b * axis_v[face, 1]
    z = major[face, 2] + a * axis_u[face, 2] + b * axis_v[face, 2]
    norm = math.sqrt(x * x + y * y + z * z)
    return x / norm, y / norm, z / norm


@numba.njit(cache=True, inline="always")
def _texel_centre(major, axis_u, axis_v, face, j, i, n):
    """Unit direction of texel (row j, column i) of an ``n x n`` face."""
    return _texel_direction(major, axis_u, axis_v, face, (2 * i + 1.0) / n - 1.0, (2 * j + 1.0) / n - 1.0)


@numba.njit(cache=True, inline="always")
def _select_face(x, y, z):
    """Face (the conventions' tie-break) and the magnitude of the major component."""
    ax, ay, az = abs(x), abs(y), abs(z)
    if ax >= ay and ax >= az:
        return (0 if x >= 0 else 1), ax
    if ay >= az:
        return (2 if y >= 0 else 3), ay
    return (4 if z >= 0 else 5), az


@numba.njit(cache=True, inline="always")
def _padded_taps(offset, size, channels, face, s, t, weight):
    """The bilinear taps at face coords (s, t) in [0, 1] of a padded level: the top-left and
    bottom-left tap indices, and the four weights times ``weight``."""
    stride = size + 2
    x = s * size + 0.5  # +1 for the border, -0.5 to texel centres
    y = t * size + 0.5
    x0 = min_of(max_of(int_of(math.floor(x)), 0), size)
    y0 = min_of(max_of(int_of(math.floor(y)), 0), size)
    fx = min_of(max_of(x - x0, 0.0), 1.0)
    fy = min_of(max_of(y - y0, 0.0), 1.0)
    base = offset + face * stride * stride * channels
    top = base + (y0 * stride + x0) * channels
    bottom = top + stride * channels
    return (top, bottom, weight * (1.0 - fx) * (1.0 - fy), weight * fx * (1.0 - fy), weight * (1.0 - fx) * fy,
            weight * fx * fy)


@numba.njit(cache=True, inline="always")
def _tap_value(flat, top, bottom, channels, c, w00, w01, w10, w11):
    return (w00 * flat[top + c] + w01 * flat[top + channels + c]
            + w10 * flat[bottom + c] + w11 * flat[bottom + channels + c])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _prefilter_sampled(start, stop, flat, offsets, sizes, channels, major, axis_u, axis_v, table, out):
    n = out.shape[1]
    count = table.shape[0]
    top_level = sizes.shape[0] - 1
    acc = np.empty(channels)
    for task in range(start, stop):
        face = task // n
        j = task - face * n
        for i in range(n):
            rx, ry, rz = _texel_centre(major, axis_u, axis_v, face, j, i, n)
            # Duff et al. 2017 branchless orthonormal basis around R
            sign = 1.0 if rz >= 0.0 else -1.0
            q = -1.0 / (sign + rz)
            p = rx * ry * q
            tx, ty, tz = 1.0 + sign * rx * rx * q, sign * p, -sign * rx
            bx, by, bz = p, sign + ry * ry * q, -ry
            for c in range(channels):
                acc[c] = 0.0
            # RGB sums in locals: LLVM cannot keep ``acc`` in registers, since it might alias ``flat``
            red = 0.0
            green = 0.0
            blue = 0.0
            total = 0.0
            for k in range(count):
                lx = table[k, 0] * tx + table[k, 1] * bx + table[k, 2] * rx
                ly = table[k, 0] * ty + table[k, 1] * by + table[k, 2] * ry
                lz = table[k, 0] * tz + table[k, 1] * bz + table[k, 2] * rz
                weight = table[k, 3]
                lod = table[k, 4]
                f, m = _select_face(lx, ly, lz)
                s = 0.5 * ((lx * axis_u[f, 0] + ly * axis_u[f, 1] + lz * axis_u[f, 2]) / m + 1.0)
                t = 0.5 * ((lx * axis_v[f, 0] + ly * axis_v[f, 1] + lz * axis_v[f, 2]) / m + 1.0)
                lower = min_of(int_of(lod), top_level)
                fraction = lod - lower
                # one level, or the two around lod, lower first
                single = lower == top_level or fraction <= 0.0
                for part in range(1 if single else 2):
                    level = lower + part
                    share = weight if single else (weight * fraction if part else weight * (1.0 - fraction))
                    top, bottom, w00, w01, w10, w11 = _padded_taps(offsets[level], sizes[level], channels, f, s, t,
                                                                   share)
                    if channels == 3:
                        red += _tap_value(flat, top, bottom, 3, 0, w00, w01, w10, w11)
                        green += _tap_value(flat, top, bottom, 3, 1, w00, w01, w10, w11)
                        blue += _tap_value(flat, top, bottom, 3, 2, w00, w01, w10, w11)
                    else:
                        for c in range(channels):
                            acc[c] += _tap_value(flat, top, bottom, channels, c, w00, w01, w10, w11)
                total += weight
            if channels == 3:
                acc[0] = red
                acc[1] = green
                acc[2] = blue
            for c in range(channels):
                out[face, j, i, c] = acc[c] / total


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _prefilter_direct(start, stop, source, directions, omega, alpha2, major, axis_u, axis_v, out):
    n, channels = out.shape[1], out.shape[3]
    count = directions.shape[0]
    acc = np.empty(channels)
    for task in range(start, stop):
        face = task // n
        j = task - face * n
        for i in range(n):
            rx, ry, rz = _texel_centre(major, axis_u, axis_v, face, j, i, n)
            for c in range(channels):
                acc[c] = 0.0
            total = 0.0
            for k in range(count):
                cos_l = rx * directions[k, 0] + ry * directions[k, 1] + rz * directions[k, 2]
                if cos_l <= 0.0:
                    continue
                weight = ggx_d(math.sqrt(0.5 * (1.0 + cos_l)), alpha2) * cos_l * omega[k]
                for c in range(channels):
                    acc[c] += weight * source[k, c]
                total += weight
            for c in range(channels):
                out[face, j, i, c] = acc[c] / total if total > 0.0 else 0.0


def _face_tables():
    return (np.ascontiguousarray(conventions.FACE_MAJOR), np.ascontiguousarray(conventions.FACE_U),
            np.ascontiguousarray(conventions.FACE_V))


def prefilter_sampled(chain: tuple, size: int, alpha: float, samples: int, filtered: bool = True) -> np.ndarray:
    """GGX-prefiltered cube of face ``size`` by (filtered) importance sampling.

    Parameters
    ----------
    chain : tuple
        :func:`padded_chain` of the source's seamless mip chain.
    size : int
        Output face size.
    alpha : float
        GGX alpha (> 0).
    samples : int
        Hammersley points per texel.
    filtered : bool
        Filtered importance sampling.

    Returns
    -------
    numpy.ndarray
        ``(6, size, size, C)`` float64.
    """
    flat, offsets, sizes = chain
    channels = flat.size // int(sum(6 * (s + 2) ** 2 for s in sizes))
    table = ggx_sample_table(alpha, samples, int(sizes[0]), len(sizes), filtered)
    out = np.empty((6, size, size, channels), np.float64)
    run_tasks(_prefilter_sampled, 6 * size, flat, offsets, sizes, channels, *_face_tables(), table, out)
    return out


def prefilter_direct(source: np.ndarray, size: int, alpha: float) -> np.ndarray:
    """GGX-prefiltered cube of face ``size`` by direct convolution with ``source``.

    Parameters
    ----------
    source : numpy.ndarray
        ``(6, m, m, C)`` faces (a box mip of the environment).
    size : int
        Output face size.
    alpha : float
        GGX alpha; 1 gives the cosine lobe (irradiance / pi).

    Returns
    -------
    numpy.ndarray
        ``(6, size, size, C)`` float64.
    """
    m = source.shape[1]
    directions = np.ascontiguousarray(conventions.face_directions(m).reshape(-1, 3))
    omega = np.ascontiguousarray(np.broadcast_to(texel_solid_angles(m), (6, m, m)).reshape(-1))
    values = np.ascontiguousarray(source.reshape(-1, source.shape[3]), dtype=np.float64)
    out = np.empty((6, size, size, source.shape[3]), np.float64)
    run_tasks(_prefilter_direct, 6 * size, values, directions, omega, float(alpha) ** 2, *_face_tables(), out)
    return out


# ---------------------------------------------------------------------------
# Adaptive estimator: the convolution over a moment pyramid of the source.
#
# A pyramid node (a block of level-0 texels) stores its solid angle, the sums of
# Omega d and of L Omega d, and L Omega per channel.  The lobe's weight is a
# function of x = R.l alone, w(x) = x / q(x)^2 with q linear in x, so replacing a
# node's texels by one point at the energy-weighted mean of x is exact to first
# order: sum L_i Omega_i w(x_i) = E w(R.p) + O(var x), p = (sum L Omega d) / E.
# A node is used whole once w varies by at most ``tolerance`` across it; a bright
# sun inside a node then still sits at its own position, which is what keeps the
# rough levels free of fireflies.
# ---------------------------------------------------------------------------

#: Largest relative change of the lobe weight across a node used whole.  With the
#: second-order moments, 1.0 keeps every level within 0.5% RMS of the brute-force
#: convolution on the detailed test skies (0.07% at the sharpest level); see
#: ``texbake bench`` (IBL section) for error against time at other values.
ADAPTIVE_TOLERANCE = 1.0
#: Largest angular extent (2 x radius, times the node's brightness over the mean) of
#: a node straddling some texel's horizon, where w has a kink.
HORIZON_RANGE = 0.2
#: Output texels per tile side: one traversal serves a tile, up to about
#: ``TILE_FACTOR * alpha`` across (the lobe's width), at most TILE_MAX.  16 rather
#: than 8 cut the roughness-0.25 level at 128 faces by 20% and its error too (a larger
#: tile refines for all its texels at once); 32 was slower again.
TILE_MAX = 16
TILE_FACTOR = 4.0
#: Nodes the adaptive traversal's stack holds: each popped node gives way to its children (at
#: most 3 x 3), so the stack grows by 8 a level at most, about 100 for the deepest pyramid.
STACK_DEPTH = 512
#: The pyramid's finest texels are about ``alpha / BASE_FACTOR`` wide.
BASE_FACTOR = 1.0


def pyramid_sizes(size: int, base: int) -> list:
    """Face sizes from ``size`` halving (``max(1, n >> 1)``) down to 1, and the index of
    the first one not above ``base``."""
    sizes = [int(size)]
    while sizes[-1] > 1:
        sizes.append(max(1, sizes[-1] >> 1))
    first = next(k for k, s in enumerate(sizes) if s <= base)
    return sizes, first


def _chain_map(n, sizes, first):
    """Index at level ``first`` of each of the ``n`` level-0 rows (or columns).  In numpy
    (integers, so the same indices): as a kernel it was 0.1 s of a first run's critical lane."""
    out = np.arange(n, dtype=np.int64)
    for k in range(first):
        out = (out * sizes[k + 1]) // sizes[k]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _build_base(start, stop, faces, omega0, major, axis_u, axis_v, index_map, base, om, g, e, m, low, g2, m2):
    """Accumulate level-0 texels into the base level's nodes."""
    n = faces.shape[1]
    channels = faces.shape[3]
    # faces own disjoint nodes: parallel, and each node's sum in the same order
    for face in range(start, stop):
        for j in range(n):
            pj = index_map[j]
            for i in range(n):
                pi = index_map[i]
                node = (face * base + pj) * base + pi
                dx, dy, dz = _texel_centre(major, axis_u, axis_v, face, j, i, n)
                w = omega0[j, i]
                om[node] += w
                g[node, 0] += w * dx
                g[node, 1] += w * dy
                g[node, 2] += w * dz
                products = (dx * dx, dy * dy, dz * dz, dx * dy, dx * dz, dy * dz)
                for a in range(6):
                    g2[node, a] += w * products[a]
                for c in range(channels):
                    value = np.float64(faces[face, j, i, c])
                    e[node, c] += value * w
                    m[node, c, 0] += value * w * dx
                    m[node, c, 1] += value * w * dy
                    m[node, c, 2] += value * w * dz
                    for a in range(6):
                        m2[node, c, a] += value * w * products[a]
                    if value < low[node, c]:
                        low[node, c] = value


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _angle(ax, ay, az, bx, by, bz):
    dot = ax * bx + ay * by + az * bz
    return math.acos(min_of(1.0, max_of(-1.0, dot)))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _base_radius(start, stop, n, base, index_map, major, axis_u, axis_v, gn, radius, lowest):
    """Per base node: the largest angle from its centroid direction to a member texel's corner;
    ``lowest`` (every node's 2.0 to begin with) holds the smallest cosine so far."""
    # faces own disjoint nodes, so they run in parallel; the largest angle is the
    # smallest cosine, so one acos per node rather than per corner
    for face in range(start, stop):
        for j in range(n + 1):
            pj_lo = index_map[max_of(j - 1, 0)]
            pj_hi = index_map[min_of(j, n - 1)]
            for i in range(n + 1):
                pi_lo = index_map[max_of(i - 1, 0)]
                pi_hi = index_map[min_of(i, n - 1)]
                cx, cy, cz = _texel_direction(major, axis_u, axis_v, face, 2.0 * i / n - 1.0, 2.0 * j / n - 1.0)
                # a corner belongs to up to four texels, hence up to four nodes
                for pj in (pj_lo, pj_hi):
                    for pi in (pi_lo, pi_hi):
                        node = (face * base + pj) * base + pi
                        dot = cx * gn[node, 0] + cy * gn[node, 1] + cz * gn[node, 2]
                        if dot < lowest[node]:
                            lowest[node] = dot
    for node in range(start * base * base, stop * base * base):
        radius[node] = math.acos(min_of(1.0, max_of(-1.0, lowest[node])))


@numba.njit(cache=True)
def _build_parents(offsets, sizes, first, om, g, e, m, low, gn, radius, g2, m2):
    """Sums, minima and (conservative) radii of every level above the base."""
    levels = sizes.shape[0]
    channels = e.shape[1]
    for k in range(first, levels - 1):
        s, ps = sizes[k], sizes[k + 1]
        for face in range(6):
            for j in range(s):
                for i in range(s):
                    child = offsets[k] + (face * s + j) * s + i
                    parent = offsets[k + 1] + (face * ps + (j * ps) // s) * ps + (i * ps) // s
                    om[parent] += om[child]
                    for a in range(3):
                        g[parent, a] += g[child, a]
                    for a in range(6):
                        g2[parent, a] += g2[child, a]
                    for c in range(channels):
                        e[parent, c] += e[child, c]
                        for a in range(3):
                            m[parent, c, a] += m[child, c, a]
                        for a in range(6):
                            m2[parent, c, a] += m2[child, c, a]
                        if low[child, c] < low[parent, c]:
                            low[parent, c] = low[child, c]
        for node in range(offsets[k + 1], offsets[k + 1] + 6 * ps * ps):
            norm = math.sqrt(g[node, 0] ** 2 + g[node, 1] ** 2 + g[node, 2] ** 2)
            for a in range(3):
                gn[node, a] = g[node, a] / norm
        for face in range(6):
            for j in range(s):
                for i in range(s):
                    child = offsets[k] + (face * s + j) * s + i
                    parent = offsets[k + 1] + (face * ps + (j * ps) // s) * ps + (i * ps) // s
                    reach = radius[child] + _angle(gn[child, 0], gn[child, 1], gn[child, 2],
                                                   gn[parent, 0], gn[parent, 1], gn[parent, 2])
                    if reach > radius[parent]:
                        radius[parent] = reach


class MomentPyramid:
    """Moments of a cube's level 0 summed over nested blocks, base level to 1 x 1.

    Parameters
    ----------
    faces : numpy.ndarray
        ``(6, N, N, C)`` level 0 in KTX orientation.
    base : int
        Face size of the finest level kept (the nodes finest lobes are resolved to);
        its nodes still carry level 0's exact moments.

    Attributes
    ----------
    sizes : numpy.ndarray
        Face size per kept level, finest first.
    offsets : numpy.ndarray
        First node of each kept level.
    omega, direction, radius, energy : numpy.ndarray
        Per node: solid angle; direction of its geometric centroid; angular radius;
        per channel sum L Omega.
    records : numpy.ndarray
        ``(nodes, C + 1, 10)`` float32 per node, for each channel's energy
        distribution and then the geometric one: the centroid p (inside the unit
        ball; the geometric one where the node holds negative values or no energy),
        ``(1 - |p|^2) / 2`` and the centred second moments (xx, yy, zz, xy, xz, yz),
        normalised like p.
    sphere_energy, sphere_first, sphere_second : numpy.ndarray
        Whole-sphere sums of L Omega, L Omega d and L Omega d d^T (6 terms) per channel.
    mean_radiance : float
        Mean positive radiance over the sphere (scale for the horizon rule).
    """

    def __init__(self, faces: np.ndarray, base: int):
        n, channels = faces.shape[1], faces.shape[3]
        all_sizes, first = pyramid_sizes(n, base)
        sizes = np.array(all_sizes[first:], np.int64)
        counts = 6 * sizes * sizes
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        total = int(counts.sum())
        om = np.zeros(total)
        g = np.zeros((total, 3))
        e = np.zeros((total, channels))
        m = np.zeros((total, channels, 3))
        low = np.full((total, channels), np.inf)
        g2 = np.zeros((total, 6))
        m2 = np.zeros((total, channels, 6))
        gn = np.zeros((total, 3))
        radius = np.zeros(total)
        major, axis_u, axis_v = _face_tables()
        index_map = _chain_map(n, np.array(all_sizes, np.int64), first)
        base_size = int(sizes[0])
        run_tasks(_build_base, 6, faces, texel_solid_angles(n), major, axis_u, axis_v, index_map, base_size, om, g, e,
                  m, low, g2, m2)
        count0 = int(counts[0])
        gn[:count0] = g[:count0] / np.linalg.norm(g[:count0], axis=1, keepdims=True)
        # made here, not in the kernel, whose compile of np.full took 0.3 s of a first run's bake;
        # the faces' ranges share it, each node a face's own
        lowest = np.full(total, 2.0)
        run_tasks(_base_radius, 6, n, base_size, index_map, major, axis_u, axis_v, gn, radius, lowest)
        _build_parents(offsets, sizes, 0, om, g, e, m, low, gn, radius, g2, m2)
        top = offsets[-1]
        # raw sums over the whole sphere: degree-2 polynomials (SH bands 0-2) integrate exactly from them
        self.sphere_energy = e[top:].sum(axis=0)
        self.sphere_first = m[top:].sum(axis=0)
        self.sphere_second = m2[top:].sum(axis=0)
        valid = (low >= 0.0) & (e > 0.0)
        centroid = g / om[:, None]
        safe = np.where(e > 0.0, e, 1.0)[..., None]
        light = np.where(valid[..., None], m / safe, centroid[:, None, :])
        spread = g2 / om[:, None]
        light_spread = np.where(valid[..., None], m2 / safe, spread[:, None, :])
        # a node holding negative values has no energy centroid: it is split down to the base
        self.signed = np.ascontiguousarray((low < 0.0).any(axis=1))
        self.sizes, self.offsets = sizes, offsets
        self.omega, self.direction, self.radius = om, gn, radius
        self.energy = np.ascontiguousarray(e)
        self.records = np.empty((total, channels + 1, 10), np.float32)
        _lobe_records(np.concatenate([light, centroid[:, None, :]], axis=1),
                      np.concatenate([light_spread, spread[:, None, :]], axis=1), self.records)
        positive = float(np.maximum(e[top:top + 6], 0.0).sum())
        self.mean_radiance = max(positive / (4.0 * math.pi), 1e-30)


@numba.njit(cache=True)
def _lobe_records(centroid, spread, records):
    """Float32 records ``(px, py, pz, (1 - |p|^2) / 2, centred second moments)`` per node
    and lobe (the channels' energy distributions, then the geometric one)."""
    for node in range(records.shape[0]):
        for c in range(records.shape[1]):
            px, py, pz = centroid[node, c, 0], centroid[node, c, 1], centroid[node, c, 2]
            centre = (px * px, py * py, pz * pz, px * py, px * pz, py * pz)
            records[node, c, 0], records[node, c, 1], records[node, c, 2] = px, py, pz
            records[node, c, 3] = 0.5 * max_of(0.0, 1.0 - centre[0] - centre[1] - centre[2])
            for a in range(6):
                records[node, c, 4 + a] = spread[node, c, a] - centre[a]


@numba.njit(cache=True, inline="always", fastmath=True, error_model="numpy")
def _moment_weight(rx, ry, rz, rxx, ryy, rzz, rxy, rxz, ryz, px, py, pz, inside, cxx, cyy, czz, cxy, cxz, cyz,
                   alpha2, slope, half_diff):
    """E[w(R.l)] over a node from its centroid p and centred second moments c:
    w(x) + w''(x) var(x) / 2, in float32."""
    # 1 - R.p from the distance |R - p| (|R| = 1), not as 1 minus a dot product near 1:
    # float32 then keeps the lobe's peak q = alpha^2 + slope (1 - x) to a few ulps
    dx, dy, dz = rx - px, ry - py, rz - pz
    gap = np.float32(0.5) * (dx * dx + dy * dy + dz * dz) + inside
    x = np.float32(1.0) - gap
    # branch-free (a select, not a jump), so the loop over a tile's texels vectorises
    above = np.float32(x > np.float32(0.0))
    x = x * above
    variance = rxx * cxx + ryy * cyy + rzz * czz + rxy * cxy + rxz * cxz + ryz * cyz
    variance = variance * np.float32(variance > np.float32(0.0))
    inverse = np.float32(1.0) / (alpha2 + slope * gap)
    inverse2 = inverse * inverse
    curvature = inverse2 * inverse * half_diff * (np.float32(-4.0) + np.float32(6.0) * x * half_diff * inverse)
    return above * (x * inverse2 + np.float32(0.5) * curvature * variance)


@numba.njit(cache=True, fastmath=True, error_model="numpy", **BORROWS_ARRAYS)
def _accumulate(node, count, rays, records, omega, energy, alpha2, slope, half_diff, weights, acc):
    """Add one node's three channels and its geometric weight to every texel of a tile."""
    # every node value in a local first: the texel loop then has no loads that could
    # alias its stores, and vectorises.  The weights are float32 (twice the lanes; a
    # relative error of about 1e-6, far below the estimator's); energies and sums stay
    # float64, so no radiance a float32 cube holds can overflow them
    for c in range(4):
        scale = omega[node] if c == 3 else energy[node, c]
        px, py, pz, inside = records[node, c, 0], records[node, c, 1], records[node, c, 2], records[node, c, 3]
        cxx, cyy, czz = records[node, c, 4], records[node, c, 5], records[node, c, 6]
        cxy, cxz, cyz = records[node, c, 7], records[node, c, 8], records[node, c, 9]
        # two arrays per loop, and the float32 weights apart from the float64 sums: LLVM
        # vectorises neither a loop with more run-time alias checks nor one mixing widths
        for t in range(count):
            weights[t] = _moment_weight(rays[0, t], rays[1, t], rays[2, t], rays[3, t], rays[4, t], rays[5, t],
                                        rays[6, t], rays[7, t], rays[8, t], px, py, pz, inside, cxx, cyy, czz, cxy,
                                        cxz, cyz, alpha2, slope, half_diff)
        for t in range(count):
            acc[c, t] += scale * np.float64(weights[t])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _prefilter_adaptive(start, stop, offsets, sizes, omega, records, direction, radius, energy, signed, alpha2,
                        tolerance, horizon_range, mean_radiance, tile, major, axis_u, axis_v, out, visits,
                        stack_level, stack_node, dirs, rays, acc, weights):
    n, channels = out.shape[1], out.shape[3]
    tiles = (n + tile - 1) // tile
    top = sizes.shape[0] - 1
    half_sum = 0.5 * (1.0 + alpha2)
    half_diff = 0.5 * (alpha2 - 1.0)
    slope = 0.5 * (1.0 - alpha2)
    # where the lobe's relative slope peaks: theta = 2 alpha for small alpha
    peak_angle = 2.0 * math.sqrt(alpha2)
    alpha2_32, slope_32, half_diff_32 = np.float32(alpha2), np.float32(slope), np.float32(half_diff)
    for task in range(start, stop):
        face = task // (tiles * tiles)
        rest = task - face * tiles * tiles
        j0 = (rest // tiles) * tile
        i0 = (rest % tiles) * tile
        rows = min_of(tile, n - j0)
        cols = min_of(tile, n - i0)
        count = rows * cols
        for c in range(4):
            for t in range(count):
                acc[c, t] = 0.0
        cx = cy = cz = 0.0
        for t in range(count):
            j = j0 + t // cols
            i = i0 + t % cols
            x, y, z = _texel_centre(major, axis_u, axis_v, face, j, i, n)
            dirs[t, 0], dirs[t, 1], dirs[t, 2] = x, y, z
            rays[0, t], rays[1, t], rays[2, t] = x, y, z
            rays[3, t], rays[4, t], rays[5, t] = x * x, y * y, z * z
            rays[6, t], rays[7, t], rays[8, t] = 2.0 * x * y, 2.0 * x * z, 2.0 * y * z
            cx += x
            cy += y
            cz += z
        norm = math.sqrt(cx * cx + cy * cy + cz * cz)
        cx, cy, cz = cx / norm, cy / norm, cz / norm
        spread = 0.0
        for t in range(count):
            spread = max_of(spread, _angle(cx, cy, cz, dirs[t, 0], dirs[t, 1], dirs[t, 2]))
        depth = 0
        for f in range(6):
            stack_level[depth] = top
            stack_node[depth] = offsets[top] + f
            depth += 1
        visited = 0
        while depth > 0:
            depth -= 1
            level = stack_level[depth]
            node = stack_node[depth]
            visited += 1
            theta = _angle(cx, cy, cz, direction[node, 0], direction[node, 1], direction[node, 2])
            rho = radius[node]
            nearest = max_of(0.0, theta - spread)
            farthest = min_of(math.pi, theta + spread)
            if nearest - rho >= 0.5 * math.pi:
                continue
            whole = level == 0
            if whole or signed[node]:
                pass
            elif nearest - rho < 0.5 * math.pi < farthest + rho:
                # some texel's horizon crosses the node, where w has a kink; bright
                # nodes are split further, or a sun at grazing light would spike
                brightness = 0.0
                for c in range(channels):
                    brightness += abs(energy[node, c])
                brightness /= mean_radiance * omega[node]
                whole = 2.0 * rho * max_of(1.0, brightness) <= horizon_range
            else:
                whole = True
                for probe in range(4):
                    if probe == 0:
                        angle = nearest
                    elif probe == 1:
                        angle = farthest
                    elif probe == 2:
                        angle = 0.5 * (nearest + farthest)
                    else:
                        angle = min_of(max_of(peak_angle, nearest), farthest)
                    x_high = math.cos(max_of(0.0, angle - rho))
                    x_low = math.cos(min_of(math.pi, angle + rho))
                    if (x_high - x_low) * slope > tolerance * (half_sum + half_diff * x_high):
                        whole = False
                        break
            if not whole:
                s = sizes[level]
                cs = sizes[level - 1]
                local = node - offsets[level]
                pf = local // (s * s)
                pj = (local // s) % s
                pi = local % s
                for cj in range((pj * cs + s - 1) // s, ((pj + 1) * cs + s - 1) // s):
                    for ci in range((pi * cs + s - 1) // s, ((pi + 1) * cs + s - 1) // s):
                        stack_level[depth] = level - 1
                        stack_node[depth] = offsets[level - 1] + (pf * cs + cj) * cs + ci
                        depth += 1
                continue
            _accumulate(node, count, rays, records, omega, energy, alpha2_32, slope_32, half_diff_32, weights, acc)
        visits[task] = visited
        for t in range(count):
            j = j0 + t // cols
            i = i0 + t % cols
            for c in range(channels):
                out[face, j, i, c] = acc[c, t] / acc[3, t]


def _adaptive_scratch(tile: int) -> tuple:
    """``_prefilter_adaptive``'s working arrays for one thread (``run_tasks``' ``scratch``), for
    tiles of up to ``tile`` x ``tile`` texels: the traversal's stack of levels and nodes, and a
    tile's directions, ray moments, sums and weights.  Made here, not in the kernel, whose compile
    of their allocators took 0.45 s of a first run's second process."""
    count = tile * tile
    return (np.empty(STACK_DEPTH, np.int64), np.empty(STACK_DEPTH, np.int64), np.empty((count, 3)),
            np.empty((9, count), np.float32), np.empty((4, count)), np.empty(count, np.float32))


def adaptive_base(alpha: float, size: int) -> int:
    """Finest pyramid face a lobe of ``alpha`` needs: ``pi / alpha`` rounded up to a power of two."""
    wanted = BASE_FACTOR * math.pi / max(alpha, 1e-6)
    base = 1
    while base < wanted and base < size:
        base *= 2
    return min(base, size)


def prefilter_adaptive(pyramid: MomentPyramid, size: int, alpha: float, tolerance: float = ADAPTIVE_TOLERANCE,
                       tile: int = 0) -> tuple:
    """GGX-prefiltered cube of face ``size`` by adaptive convolution over ``pyramid``.

    Parameters
    ----------
    pyramid : MomentPyramid
        Moments of the source's level 0.
    size : int
        Output face size.
    alpha : float
        GGX alpha (> 0); 1 is the cosine lobe, so the result is irradiance / pi.
    tolerance : float
        Largest relative change of the lobe weight across a node used whole.
    tile : int
        Output texels per tile side sharing one traversal; 0 picks one about the
        lobe's width.

    Returns
    -------
    faces : numpy.ndarray
        ``(6, size, size, C)`` float64.
    nodes_per_tile : float
        Mean nodes visited per tile (for the report's cost model).
    """
    if not tile:
        texel_angle = 2.0 / size
        tile = int(min(TILE_MAX, max(1, 2 ** math.floor(math.log2(max(1.0, TILE_FACTOR * alpha / texel_angle))))))
    out = np.empty((6, size, size, pyramid.energy.shape[1]), np.float64)
    tiles = (size + tile - 1) // tile
    visits = np.zeros(6 * tiles * tiles, np.int64)
    run_tasks(_prefilter_adaptive, visits.size, pyramid.offsets, pyramid.sizes, pyramid.omega, pyramid.records,
              pyramid.direction, pyramid.radius, pyramid.energy, pyramid.signed, float(alpha) ** 2, float(tolerance),
              HORIZON_RANGE, pyramid.mean_radiance, int(tile), *_face_tables(), out, visits,
              ranges_per_thread=UNEVEN_RANGES_PER_THREAD, scratch=lambda: _adaptive_scratch(tile))
    return out, float(visits.mean())


#: The adaptive GGX chain's kernels, last used first, with the signatures a cube bake calls
#: them with (a test holds these to what a bake compiles): the process compiling ahead
#: (``texbake.warmup``) compiles them from this end while the bake meets them from the other
#: one.  Both baked tiny cubes in the same order, a few milliseconds apart, so that each
#: compiled the whole chain (2.4 s) and neither waited for the other.
_ARRAY_1 = "float64[::1]"
_ARRAY_2 = "float64[:, ::1]"
_ARRAY_3 = "float64[:, :, ::1]"
_INDICES = "int64[::1]"
_FACE_TABLES = f"{_ARRAY_2}, {_ARRAY_2}, {_ARRAY_2}"
_MOMENTS = f"{_ARRAY_1}, {_ARRAY_2}, {_ARRAY_2}, {_ARRAY_3}, {_ARRAY_2}"
CHAIN_AHEAD = (
    ("_prefilter_adaptive", f"(int64, int64, {_INDICES}, {_INDICES}, {_ARRAY_1}, float32[:, :, ::1], {_ARRAY_2}, "
                            f"{_ARRAY_1}, {_ARRAY_2}, bool_[::1], float64, float64, float64, float64, int64, "
                            f"{_FACE_TABLES}, float64[:, :, :, ::1], {_INDICES}, {_INDICES}, {_INDICES}, "
                            f"{_ARRAY_2}, float32[:, ::1], {_ARRAY_2}, float32[::1])"),
    ("_lobe_records", f"({_ARRAY_3}, {_ARRAY_3}, float32[:, :, ::1])"),
    ("_build_parents", f"({_INDICES}, {_INDICES}, int64, {_MOMENTS}, {_ARRAY_2}, {_ARRAY_1}, {_ARRAY_2}, "
                       f"{_ARRAY_3})"),
    ("_base_radius", f"(int64, int64, int64, int64, {_INDICES}, {_FACE_TABLES}, {_ARRAY_2}, {_ARRAY_1}, "
                     f"{_ARRAY_1})"),
    ("_build_base", f"(int64, int64, float32[:, :, :, ::1], {_ARRAY_2}, {_FACE_TABLES}, {_INDICES}, int64, "
                    f"{_MOMENTS}, {_ARRAY_2}, {_ARRAY_3})"),
)


def compile_chain_ahead(skip=None) -> list:
    """Compile the adaptive GGX chain's kernels (``CHAIN_AHEAD``) into numba's cache, or load
    them from it, last used first.

    Parameters
    ----------
    skip : callable, optional
        Called with a kernel's dispatcher and argument types; true leaves that kernel out
        (another process is compiling it).

    Returns
    -------
    list of str
        The names of the kernels left out.
    """
    from numba.core import sigutils

    skipped = []
    for name, signature in CHAIN_AHEAD:
        argument_types = tuple(sigutils.normalize_signature(signature)[0])
        kernel = globals()[name]
        if skip is not None and skip(kernel, argument_types):
            skipped.append(name)
        else:
            kernel.compile(argument_types)
    return skipped
