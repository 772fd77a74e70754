"""Equirectangular panorama -> cube faces: nearest, bilinear and area filters.

One kernel evaluates every output texel independently (parallel over face rows,
so the result does not depend on the thread count).  A face is described by its
basis (``MAJOR + a U + b V``) and the face-plane coordinate of texel i,
``a = i * scale + offset``, which covers both GL texel centres and OpenEXR's
border sampling.

Panorama addressing: pixel (c, r) covers u in [c/W, (c+1)/W] and v in
[r/H, (r+1)/H].  Columns wrap (the u = 0/1 meridian is seamless).  A tap above
the first row (or below the last) crosses the pole: it reads the mirrored row
shifted by half a turn in u, which is the correct neighbour on the sphere.

Filters
-------
``nearest``
    The pixel containing the texel-centre direction.
``bilinear``
    Bilinear interpolation between the four nearest pixel centres.  Aliases when
    the face is coarser than the panorama and near the poles, where the
    panorama is oversampled by 1/sin(theta) in longitude.
``area``
    Integrates the panorama over the texel footprint, solid-angle weighted.
    Texels taller than a panorama row take round(size / row) x round(size / row)
    sub-texel samples; smaller ones take 2 x 2.  Each sample's value is the exact
    mean of the stored pixels over the sample's longitude extent (per-row prefix
    sums, at least one pixel wide) interpolated between rows, so with a
    one-pixel extent it is bilinear, and near the poles it averages the thin
    longitude wedges instead of skipping them.  Texels larger than 0.75 rows that
    hold a concentration of energy (values above 4x the panorama's mean) where the
    samples disagree, or where the footprint plus one pixel differs from the
    estimate, are re-integrated with 16 x 16 or more exact boxes (the sample's own
    latitude and longitude extent, rows weighted by solid angle): small bright
    sources keep their energy to within 1% at the matched size.  Remaining errors:
    the axis-aligned footprint approximation and, when upsampling far past the
    matched size, a small bias of the row interpolation at the poles.
    benchmarks/accuracy_vs_time.py measures the error against a converged reference.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .sphere import latlong_uv

FILTER_IDS = {"nearest": 0, "bilinear": 1, "area": 2}
MAX_SUBSAMPLES = 16
MAX_REFINED = 64
#: Sub-sample contrast (max - min) / (|max| + |min|) above which a texel is refined.
CONTRAST = 0.1
#: Only values above this multiple of the panorama's mean brightness trigger refinement.
BRIGHT_FACTOR = 4.0
#: Texels smaller than this many panorama rows are not refined (see _resample).
REFINE_MIN_ROWS = 0.75


@numba.njit(cache=True, inline="always")
def _reflect_row(row, shift, height, width):
    if row < 0:
        return -row - 1, shift + width * 0.5
    if row >= height:
        return 2 * height - 1 - row, shift + width * 0.5
    return row, shift


@numba.njit(cache=True)
def _nearest(pano, u, v, out):
    height, width, channels = pano.shape
    col = int(math.floor(u * width)) % width
    row = min(int(math.floor(v * height)), height - 1)
    for c in range(channels):
        out[c] = pano[row, col, c]


@numba.njit(cache=True)
def _bilinear(pano, u, v, out):
    height, width, channels = pano.shape
    x = u * width - 0.5
    y = v * height - 0.5
    x0 = math.floor(x)
    y0 = math.floor(y)
    fx = x - x0
    fy = y - y0
    for c in range(channels):
        out[c] = 0.0
    for dy in range(2):
        wy = fy if dy else 1.0 - fy
        row, shift = _reflect_row(int(y0) + dy, 0.0, height, width)
        for dx in range(2):
            wx = fx if dx else 1.0 - fx
            col = int(x0 + dx + shift) % width
            weight = wx * wy
            for c in range(channels):
                out[c] += weight * pano[row, col, c]


@numba.njit(cache=True, inline="always")
def _prefix_at(prefix, row, x, width, c):
    """Integral of row ``row`` from 0 to x (pixel units, x may be outside [0, W])."""
    turns = math.floor(x / width)
    xr = x - turns * width
    i = int(xr)
    if i >= width:
        i = width - 1
    frac = xr - i
    lo = prefix[row, i, c]
    return turns * prefix[row, width, c] + lo + frac * (prefix[row, i + 1, c] - lo)


@numba.njit(cache=True, inline="always")
def _position(x, width):
    """(whole turns, index, fraction) of a row position x in pixels, for prefix lookups."""
    turns = 0.0
    if x < 0.0 or x >= width:
        turns = math.floor(x / width)
        x -= turns * width
    i = int(x)
    if i >= width:
        i = width - 1
    return turns, i, x - i


@numba.njit(cache=True)
def _footprint(pano, prefix, u, v, width_px, out):
    height, width, channels = pano.shape
    x = u * width
    y = v * height - 0.5
    y0 = math.floor(y)
    fy = y - y0
    half = 0.5 * width_px
    for c in range(channels):
        out[c] = 0.0
    for dy in range(2):
        wy = fy if dy else 1.0 - fy
        if wy == 0.0:
            continue
        row, shift = _reflect_row(int(y0) + dy, 0.0, height, width)
        t0, i0, f0 = _position(x + shift - half, width)
        t1, i1, f1 = _position(x + shift + half, width)
        scale = wy / width_px
        for c in range(channels):
            lo = prefix[row, i0, c]
            hi = prefix[row, i1, c]
            low = t0 * prefix[row, width, c] + lo + f0 * (prefix[row, i0 + 1, c] - lo)
            high = t1 * prefix[row, width, c] + hi + f1 * (prefix[row, i1 + 1, c] - hi)
            out[c] += scale * (high - low)


@numba.njit(cache=True)
def _footprint_box(pano, prefix, row_weight, u, v, width_px, height_rows, out):
    """Exact mean of the stored pixels over a u-box x v-box, rows weighted by solid angle."""
    height, width, channels = pano.shape
    x = u * width
    y0 = v * height - 0.5 * height_rows
    y1 = v * height + 0.5 * height_rows
    half = 0.5 * width_px
    for c in range(channels):
        out[c] = 0.0
    total = 0.0
    for r in range(int(math.floor(y0)), int(math.floor(y1)) + 1):
        cover = min(y1, r + 1.0) - max(y0, float(r))
        if cover <= 0.0:
            continue
        row, shift = _reflect_row(r, 0.0, height, width)
        weight = cover * row_weight[row]
        for c in range(channels):
            out[c] += weight * (_prefix_at(prefix, row, x + shift + half, width, c)
                                - _prefix_at(prefix, row, x + shift - half, width, c)) / width_px
        total += weight
    for c in range(channels):
        out[c] /= total


@numba.njit(cache=True)
def _region_mean(pano, prefix, u, v, width_px, height_rows):
    """Unweighted mean of the panorama over a u-box x v-box around (u, v) (detector only)."""
    height, width, channels = pano.shape
    x = u * width
    y0 = v * height - 0.5 * height_rows
    y1 = v * height + 0.5 * height_rows
    total = 0.0
    count = 0.0
    half = 0.5 * width_px
    for r in range(int(math.floor(y0)), int(math.floor(y1)) + 1):
        cover = min(y1, r + 1.0) - max(y0, float(r))
        if cover <= 0.0:
            continue
        row, shift = _reflect_row(r, 0.0, height, width)
        for c in range(channels):
            total += cover * (_prefix_at(prefix, row, x + shift + half, width, c)
                              - _prefix_at(prefix, row, x + shift - half, width, c)) / width_px
        count += cover
    return total / count


@numba.njit(cache=True)
def _texel(pano, prefix, row_weight, face, a0, b0, half, k, preset, rotation, major, axis_u, axis_v, mode, value,
           acc):
    """Weighted mean over k x k sub-texels; returns (min, max) of the sub-sample sums."""
    height, width, channels = pano.shape
    step = 2.0 * half / k
    for c in range(channels):
        acc[c] = 0.0
    weight_sum = 0.0
    lo = np.inf
    hi = -np.inf
    for sj in range(k):
        b = b0 - half + (sj + 0.5) * step if mode >= 2 else b0
        for si in range(k):
            a = a0 - half + (si + 0.5) * step if mode >= 2 else a0
            dx = major[face, 0] + a * axis_u[face, 0] + b * axis_v[face, 0]
            dy = major[face, 1] + a * axis_u[face, 1] + b * axis_v[face, 1]
            dz = major[face, 2] + a * axis_u[face, 2] + b * axis_v[face, 2]
            px = rotation[0, 0] * dx + rotation[0, 1] * dy + rotation[0, 2] * dz
            py = rotation[1, 0] * dx + rotation[1, 1] * dy + rotation[1, 2] * dz
            pz = rotation[2, 0] * dx + rotation[2, 1] * dy + rotation[2, 2] * dz
            u, v = latlong_uv(preset, px, py, pz)
            if mode == 0:
                _nearest(pano, u, v, value)
                weight = 1.0
            elif mode == 1:
                _bilinear(pano, u, v, value)
                weight = 1.0
            else:
                r2 = 1.0 + a * a + b * b
                weight = r2 ** -1.5
                angular = math.sqrt(weight) * step
                sin_theta = math.sqrt((px * px + pz * pz) / r2)
                # A footprint wider than the whole row (at a pole) averages the row.
                ring = 2.0 * math.pi * sin_theta
                width_px = angular * width / ring if angular < ring else float(width)
                if mode == 2:
                    width_px = min(max(width_px, 1.0), float(width))
                    _footprint(pano, prefix, u, v, width_px, value)
                else:
                    # refinement: the sub-texel's own extent, no one-pixel minimum, so the
                    # boxes tile the footprint and the stored pixels are integrated exactly
                    width_px = min(max(width_px, 1e-6), float(width))
                    _footprint_box(pano, prefix, row_weight, u, v, width_px, max(angular * height / math.pi, 1e-6),
                                   value)
            total = 0.0
            for c in range(channels):
                acc[c] += weight * value[c]
                total += value[c]
            lo = min(lo, total)
            hi = max(hi, total)
            weight_sum += weight
    for c in range(channels):
        acc[c] /= weight_sum
    return lo, hi


@numba.njit(cache=True)
def _needs_refinement(pano, prefix, u, v, half, jac0, row_angle, lo, hi, acc, bright):
    """Whether a texel's footprint holds a concentration of energy its coarse samples
    may have misplaced: values brighter than ``bright`` (a multiple of the panorama's
    mean, so ordinary texture detail and noise never qualify) and either disagreeing
    sub-samples or a footprint-plus-one-pixel mean that differs from the estimate.
    """
    height, width, channels = pano.shape
    if hi - lo > CONTRAST * (abs(hi) + abs(lo)) + 1e-30 and max(abs(hi), abs(lo)) > bright:
        return True
    angular = 2.0 * half * jac0 * 1.5
    ring = 2.0 * math.pi * math.sin(math.pi * v)
    width_px = angular * width / ring if angular < ring else float(width)
    width_px = min(width_px + 2.0, float(width))
    around = _region_mean(pano, prefix, u, v, width_px, angular / row_angle + 2.0)
    estimate = 0.0
    for c in range(channels):
        estimate += acc[c]
    if max(abs(around), abs(estimate)) <= bright:
        return False
    return abs(around - estimate) > CONTRAST * (abs(around) + abs(estimate)) + 1e-30


@numba.njit(parallel=True, cache=True)
def _uv_tables(size, preset, major, axis_u, axis_v, scale, offset, u_out, v_out):
    for task in numba.prange(6 * size):
        face = task // size
        j = task - face * size
        b = j * scale + offset
        for i in range(size):
            a = i * scale + offset
            dx = major[face, 0] + a * axis_u[face, 0] + b * axis_v[face, 0]
            dy = major[face, 1] + a * axis_u[face, 1] + b * axis_v[face, 1]
            dz = major[face, 2] + a * axis_u[face, 2] + b * axis_v[face, 2]
            u, v = latlong_uv(preset, dx, dy, dz)
            u_out[face, j, i] = u
            v_out[face, j, i] = v


# fastmath: inputs are validated finite before resampling, and the result still does not
# depend on the thread count; it lets LLVM vectorise the tap arithmetic (about 10% faster).
@numba.njit(parallel=True, cache=True, fastmath=True)
def _gather(pano, u_table, v_table, u_shift, mode, out):
    size = u_table.shape[1]
    height, width, channels = pano.shape
    for task in numba.prange(6 * size):
        face = task // size
        j = task - face * size
        value = np.empty(channels)
        for i in range(size):
            u = u_table[face, j, i] + u_shift
            u -= math.floor(u)
            v = v_table[face, j, i]
            if mode == 0:
                _nearest(pano, u, v, value)
                for c in range(channels):
                    out[face, j, i, c] = value[c]
                continue
            x = u * width - 0.5
            y = v * height - 0.5
            xf = math.floor(x)
            yf = math.floor(y)
            fx = x - xf
            fy = y - yf
            y0 = int(yf)
            if y0 < 0 or y0 + 1 >= height:
                # the taps cross a pole: the general path reflects the row
                _bilinear(pano, u, v, value)
                for c in range(channels):
                    out[face, j, i, c] = value[c]
                continue
            x0 = int(xf)
            x1 = x0 + 1
            if x0 < 0:
                x0 += width
            if x1 >= width:
                x1 -= width
            w00 = (1.0 - fx) * (1.0 - fy)
            w01 = fx * (1.0 - fy)
            w10 = (1.0 - fx) * fy
            w11 = fx * fy
            for c in range(channels):
                out[face, j, i, c] = (w00 * pano[y0, x0, c] + w01 * pano[y0, x1, c]
                                      + w10 * pano[y0 + 1, x0, c] + w11 * pano[y0 + 1, x1, c])


@numba.njit(cache=True)
def _tabulated_subsample(pano, prefix, u_table, v_table, face, jj, ii, a, b, step, u_shift, value):
    """Footprint sample at a tabulated sub-texel centre; returns its solid-angle weight."""
    height, width, channels = pano.shape
    u = u_table[face, jj, ii] + u_shift
    u -= math.floor(u)
    v = v_table[face, jj, ii]
    r2 = 1.0 + a * a + b * b
    weight = 1.0 / (r2 * math.sqrt(r2))
    angular = math.sqrt(weight) * step
    # rotation about +Y keeps latitude, so sin(theta) comes from the latitude row v
    sin_theta = math.sin(math.pi * v)
    ring = 2.0 * math.pi * sin_theta
    width_px = angular * width / ring if angular < ring else float(width)
    width_px = min(max(width_px, 1.0), float(width))
    _footprint(pano, prefix, u, v, width_px, value)
    return weight


@numba.njit(parallel=True, cache=True)
def _area_tabulated(pano, prefix, row_weight, size, preset, rotation, major, axis_u, axis_v, scale, offset, half,
                    u1, v1, u2, v2, u_shift, refine, bright, out):
    height, width, channels = pano.shape
    row_angle = math.pi / height
    for task in numba.prange(6 * size):
        face = task // size
        j = task - face * size
        b0 = j * scale + offset
        value = np.empty(channels)
        acc = np.empty(channels)
        for i in range(size):
            a0 = i * scale + offset
            jac0 = (1.0 + a0 * a0 + b0 * b0) ** -0.75
            ratio = 2.0 * half * jac0 / row_angle
            # Texels larger than a row are refined where they hold detail, so one centre
            # sample is enough elsewhere; smaller ones are never refined and sample the
            # bilinear reconstruction at least 2 x 2 to keep its energy.
            k = int(math.floor(ratio + 0.5)) if ratio >= REFINE_MIN_ROWS else 2
            k = max(1, min(k, MAX_SUBSAMPLES))
            if k == 1:
                for c in range(channels):
                    acc[c] = 0.0
                _tabulated_subsample(pano, prefix, u1, v1, face, j, i, a0, b0, 2.0 * half, u_shift, acc)
                lo = hi = 0.0
            elif k > 2:
                lo, hi = _texel(pano, prefix, row_weight, face, a0, b0, half, k, preset, rotation, major, axis_u,
                                axis_v, 2, value, acc)
            else:
                # k = 2: the four sub-texel centres are the texel centres of the 2N cube
                step = half
                for c in range(channels):
                    acc[c] = 0.0
                weight_sum = 0.0
                lo = np.inf
                hi = -np.inf
                for sj in range(2):
                    for si in range(2):
                        weight = _tabulated_subsample(pano, prefix, u2, v2, face, 2 * j + sj, 2 * i + si,
                                                      a0 - half + (si + 0.5) * step, b0 - half + (sj + 0.5) * step,
                                                      step, u_shift, value)
                        total = 0.0
                        for c in range(channels):
                            acc[c] += weight * value[c]
                            total += value[c]
                        lo = min(lo, total)
                        hi = max(hi, total)
                        weight_sum += weight
                for c in range(channels):
                    acc[c] /= weight_sum
            coarse = refine > 1 and 2.0 * half * jac0 >= REFINE_MIN_ROWS * row_angle
            contrast = False
            if coarse:
                u = u1[face, j, i] + u_shift
                contrast = _needs_refinement(pano, prefix, u - math.floor(u), v1[face, j, i], half, jac0, row_angle,
                                             lo, hi, acc, bright)
            if contrast:
                _texel(pano, prefix, row_weight, face, a0, b0, half, min(max(k, 2) * refine, MAX_REFINED), preset,
                       rotation, major, axis_u, axis_v, 3, value, acc)
            for c in range(channels):
                out[face, j, i, c] = acc[c]


_TABLES = {}
MAX_CACHED_TABLES = 4


def uv_tables(size: int, preset_id: int, layout_key, major, axis_u, axis_v, scale, offset):
    """(u, v) of every texel centre for yaw 0, cached per (size, preset, layout).

    A batch converting many panoramas to the same face size reuses the tables, so
    the per-panorama cost is the gather alone.  Yaw about +Y only shifts u, so it
    is applied at gather time and is not part of the key.
    """
    key = (int(size), int(preset_id), layout_key)
    if key not in _TABLES:
        if len(_TABLES) >= MAX_CACHED_TABLES:
            _TABLES.pop(next(iter(_TABLES)))
        # float32 resolves u to 2.4e-4 pixel at W = 4096 and halves the gather's reads
        u = np.empty((6, size, size), np.float32)
        v = np.empty((6, size, size), np.float32)
        _uv_tables(int(size), int(preset_id), np.ascontiguousarray(major, np.float64),
                   np.ascontiguousarray(axis_u, np.float64), np.ascontiguousarray(axis_v, np.float64),
                   float(scale), float(offset), u, v)
        _TABLES[key] = (u, v)
    return _TABLES[key]


def yaw_u_shift(rotation: np.ndarray, preset_id: int) -> float | None:
    """The u shift equivalent to ``rotation`` if it is a pure rotation about +Y, else None."""
    if not (np.allclose(rotation[1], [0, 1, 0], atol=0) and np.allclose(rotation[:, 1], [0, 1, 0], atol=0)):
        return None
    probe = np.array([0.3, 0.0, 0.8])
    u_rotated, _ = latlong_uv(preset_id, *(rotation @ probe))
    u_plain, _ = latlong_uv(preset_id, *probe)
    return float(u_rotated - u_plain)


def row_prefix_sums(pano: np.ndarray) -> np.ndarray:
    """Per-row prefix sums ``P[r, c] = sum(pano[r, :c])`` in float64, ``(H, W+1, C)``."""
    height, width, channels = pano.shape
    prefix = np.zeros((height, width + 1, channels), dtype=np.float64)
    np.cumsum(pano, axis=1, dtype=np.float64, out=prefix[:, 1:, :])
    return prefix


def resample_faces(pano: np.ndarray, size: int, preset_id: int, rotation: np.ndarray, major: np.ndarray,
                   axis_u: np.ndarray, axis_v: np.ndarray, scale: float, offset: float, half: float,
                   filter_name: str, prefix: np.ndarray | None = None, out: np.ndarray | None = None,
                   refine: int = 8) -> np.ndarray:
    """Sample a lat-long panorama onto six faces.

    Parameters
    ----------
    pano : numpy.ndarray
        ``(H, W, C)`` float32 panorama, finite.
    size : int
        Face size N.
    preset_id : int
        Lat-long preset id (``sphere.PRESET_IDS``).
    rotation : numpy.ndarray
        ``(3, 3)`` world -> panorama rotation about +Y (yaw).
    major, axis_u, axis_v : numpy.ndarray
        ``(6, 3)`` face bases (GL/KTX or OpenEXR, from ``conventions``).
    scale, offset : float
        Face-plane coordinate of texel i is ``i * scale + offset``.
    half : float
        Half-width of a texel footprint in face-plane units.
    filter_name : {'nearest', 'bilinear', 'area'}
        The filter.
    prefix : numpy.ndarray, optional
        Cached :func:`row_prefix_sums` of ``pano`` (area filter only).
    out : numpy.ndarray, optional
        ``(6, N, N, C)`` float32 array to fill (every texel is written).
    refine : int
        Area filter: extra subdivision for texels holding a concentration of energy
        (1 turns the refinement off).

    Returns
    -------
    numpy.ndarray
        ``(6, N, N, C)`` float32.

    Raises
    ------
    ValueError
        If ``rotation`` is not a rotation about +Y.
    """
    mode = FILTER_IDS[filter_name]
    pano32 = np.ascontiguousarray(pano, dtype=np.float32)
    if out is None:
        out = np.empty((6, size, size, pano.shape[2]), dtype=np.float32)
    shift = yaw_u_shift(np.asarray(rotation, np.float64), preset_id)
    if shift is None:
        raise ValueError("resample_faces: only rotations about +Y (yaw) are supported")
    layout_key = (np.asarray(axis_u).tobytes(), np.asarray(axis_v).tobytes(), float(scale), float(offset))
    u1, v1 = uv_tables(size, preset_id, layout_key, major, axis_u, axis_v, scale, offset)
    if mode < 2:
        _gather(pano32, u1, v1, shift, mode, out)
        return out
    if prefix is None:
        prefix = row_prefix_sums(pano32)
    theta = np.linspace(0.0, np.pi, pano.shape[0] + 1)
    row_weight = np.cos(theta[:-1]) - np.cos(theta[1:])
    # the refinement is for concentrations of energy (suns, lamps), not texture detail
    bright = float(BRIGHT_FACTOR * pano32.sum(axis=-1, dtype=np.float64).mean())
    # The 2N grid's centres are the 2 x 2 sub-texel centres: texel i's sub-texel si sits at
    # i * scale + offset - half / 2 + si * half, and scale = 2 half whenever N > 1.
    u2, v2 = uv_tables(2 * size, preset_id, layout_key + ("sub",), major, axis_u, axis_v, half, offset - half / 2)
    _area_tabulated(pano32, prefix, row_weight, int(size), int(preset_id), np.ascontiguousarray(rotation, np.float64),
                    np.ascontiguousarray(major, np.float64), np.ascontiguousarray(axis_u, np.float64),
                    np.ascontiguousarray(axis_v, np.float64), float(scale), float(offset), float(half),
                    u1, v1, u2, v2, shift, int(refine), bright, out)
    return out
