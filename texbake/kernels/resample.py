"""Equirectangular panorama -> cube faces: nearest, bilinear and area filters.

Every output texel is evaluated independently (parallel over 32 x 32 tiles of
the faces, so the result does not depend on the thread count).  A face is
described by its basis (``MAJOR + a U + b V``) and the face-plane coordinate of
texel i, ``a = i * scale + offset``, which covers both GL texel centres and
OpenEXR's border sampling.

Panorama addressing: pixel (c, r) covers u in [c/W, (c+1)/W] and v in
[r/H, (r+1)/H]; every preset stores the polar angle as ``v = theta / pi``.
Columns wrap (the u = 0/1 meridian is seamless).  A bilinear tap above the
first row (or below the last) crosses the pole: it reads the mirrored row
shifted by half a turn in u, which is the correct neighbour on the sphere.

Filters
-------
``nearest``
    The pixel containing the texel-centre direction.
``bilinear``
    Bilinear interpolation between the four nearest pixel centres.  Aliases when
    the face is coarser than the panorama and near the poles, where the
    panorama is oversampled by 1/sin(theta) in longitude.  Each texel's taps are
    tabulated once per (face size, preset, panorama size, yaw): a pixel index and
    16-bit weights (1.5e-5 pixel), computed in float64.
``area``
    The exact, solid-angle-weighted mean of the stored pixels over a
    longitude x latitude box standing in for the texel's footprint:

    * latitude: the polar-angle extent across the texel,
      ``2 h |grad theta|`` about the centre (for a texel containing or touching
      a pole, from the pole to its farthest corner);
    * longitude: chosen so the box's solid angle equals the texel's exact solid
      angle, so the boxes of all texels cover the sphere once on average;
    * at least one pixel and one row: when the face is finer than the
      panorama the box mean is linear interpolation, not blocks.

    Rows are weighted by their solid angle and partial pixels by their overlap,
    so a constant panorama gives that constant exactly.  A panorama at least
    64 times as wide as the faces is first shrunk by a power of two (each pixel
    the solid-angle-weighted mean of those it replaces, so row bands keep their
    energy) until it is 32 to 64 times as wide: a texel still spans eight or
    more rows, so stars and lamps at the texels' edges stay where they were
    (fewer rows let a box share out a star its texel alone should hold).  Sub-texels, each with
    its own box and weighted by its solid angle, replace the single box in two
    places: texels taller than six rows (sub-texels about four rows tall, so
    rotated footprints on the pole faces are followed; from face size 128 up and
    away from the poles such a texel is instead integrated exactly over its
    parallelogram, see below) and texels reaching within four rows of a pole (a
    tenth of a row when the rings of rows around them hold a concentration of
    energy, as below, half a row otherwise, since meridians converge there).
    Texels whose neighbourhood holds a concentration of energy (a pixel whose
    channel magnitudes sum to over 4x the panorama's mean, next to one under half
    of it: a sun's or lamp's edge, but also the sky's edge on a detailed photo)
    are refined: from face size 64 up and away from the poles, by the exact mean
    over the parallelogram the texel's Jacobian maps it to (every pixel weighted
    by its exact overlap); nearer a pole, by the parallelograms of 2 x 2 to 4 x 4
    sub-texels when each of them is far enough from it; below face size 64 and
    far enough from the poles, by the parallelograms of sub-texels of at most
    1/256 of a face; otherwise by exact sub-texel boxes a quarter row tall, or
    for texels within four of their heights of a pole, whose
    footprints reach past their boxes in longitude (their concentration test
    reads their whole rings of rows), a fifth of a row.  Within 40 of its heights
    of a pole, or towards a cube corner, a footprint is the quadrilateral through
    the texel's exact corners instead of its parallelogram: those tile.
    Small bright sources keep their energy within 1% from the matched size down
    to W/64, at a pole, a cube corner or the u = 0/1 seam, for a sun of 3 pixels
    per 1024 columns; a sun of 3 pixels on an 8192-wide panorama within 0.01% at
    a cube corner from W/32 to W/128, and within 0.9% near a pole from ten rows
    out, 1.7% nearer (README).
    Boxes within 3 x 2 pixels that wrap nothing (most texels from the matched
    size up), or within 4 x 3 (most at half that size), are read from a per-yaw
    plan of float32 weights, like bilinear taps (relative error about 1e-6
    against the float64 sums); the rest are summed.  Up to 256 faces, the pole
    faces' costliest texels (those split into sub-texels at a pole, and refined
    ones whose footprint is too near the pole or too wide for a footprint window)
    are read from float64 pixel weights tabulated once by the same sums
    (``pole_tables``).
    Remaining error: the box is a rectangle in longitude and latitude while the
    footprint is a sheared or rotated quadrilateral, so detail at the texel's
    scale leaks in from its neighbours; benchmarks/accuracy_vs_time.py measures
    it against a converged reference (at the matched size, about a fifth of
    bilinear's error on a sharp panorama).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from ._jit import (BORROWS_ARRAYS, argument_kind, call_compiled, claim, compiled_or_cached, entry_point, int_of, link,
                   linked, max_of, min_of, numba, prefetch, ready_here, vectorized)

# after ``._jit``, which loads numba without its BLAS probe
from numba.core import cgutils, types  # noqa: E402  isort: skip
from numba.extending import intrinsic  # noqa: E402  isort: skip
from ._tasks import run_tasks
from .sphere import _texel_solid_angles as sphere_texel_solid_angles
from .sphere import latlong_row_bands, latlong_u, latlong_uv

FILTER_IDS = {"nearest": 0, "bilinear": 1, "area": 2}
#: Output tiles (texels per side) handed to one thread; tiles keep the panorama reads local.
TILE = 32
#: How many texel rows ahead (within its tile) the area filter's first pass asks for a planned
#: texel's pixels (``_jit.prefetch``), whatever the panorama's size: its loads wait on the
#: last-level cache too (by hand, 1024 x 512 real skies, medians of 41 in process beside the
#: code without: 0.92-0.96 of the time at 256 faces, 0.94-0.96 at 128; 2 and 8 rows no better).
PLAN_PREFETCH_ROWS = 4
#: How many texel rows ahead the gather asks for its taps' cache lines (``_jit.prefetch``):
#: its loads waited on memory, and the two threads took 25.7 ms for 4096x2048 -> 1024 faces
#: without, 16.6 ms with 8 rows (18.4 with 2, 20.0 with 16), the same bytes.
PREFETCH_ROWS = 8
#: Panoramas of at least this many float32 values (beyond the 32 MiB last-level cache here) have
#: the area filter's first pass ask for each texel's pixels a texel row ahead: their loads waited
#: on memory (the real skies, medians of 3 alternating runs, two threads: 8192x4096 -> 256
#: 142 -> 121 ms and 165 -> 139 ms, -> 1024 with stored tables 150 -> 121 and 184 -> 152 ms,
#: 4096x2048 -> 512 36 -> 31 ms; the same bytes); from the caches the prefetches only cost (8%
#: of a 1024-wide sky's bake to 128 faces on one thread).
PREFETCH_MIN_VALUES = 8 << 20
#: Widest box, in pixels, whose rows are asked for; wider ones lie near a pole.
PREFETCH_MAX_COLUMNS = 64.0
#: The first pass's options (``_area_tile``' ``pass_options``): ask for each texel's pixels a
#: texel row ahead, and sum tall texels by ``_tall_footprint_mean``.
PREFETCH_TEXELS = 1
TALL_RUNS = 2
#: Texels taller than this many panorama rows are split into sub-texels.
SPLIT_ROWS = 6.0
#: Sub-texel height, in panorama rows, when a tall texel is split.
SPLIT_TARGET_ROWS = 4.0
MAX_SUBTEXELS = 64
#: A texel is refined when its neighbourhood's brightest pixel (sum of channel magnitudes)
#: exceeds this multiple of the panorama's mean and its darkest is below CONTRAST times that.
BRIGHT_FACTOR = 4.0
CONTRAST = 0.5
#: Texels smaller than this many panorama rows are not refined: their box is already the
#: bilinear reconstruction, whose energy is right on average.
REFINE_MIN_ROWS = 0.5
#: Texels reaching within this many rows of a pole are always split, into sub-texels at most
#: POLE_SUB_ROWS rows tall: lines of longitude converge there, and a box follows them only
#: when it is small (a bright source touching a pole needs about a tenth of a row).
POLE_ROWS = 4.0
POLE_SUB_ROWS = 0.1
#: ... unless nothing bright lies beside something dark in the rings of rows around them: then
#: sub-texels half a row tall.  The finer split took two thirds of a pole face's time at W/8; on
#: the real photographs' pole texels the coarser one's error against a converged reference is
#: within 3% of it (0.0092 against 0.0089 at W/4), and smooth skies stay within 1e-4.
POLE_SMOOTH_SUB_ROWS = 0.5
#: A texel whose rows' centre is within this many of its heights of a pole reaches past its box
#: in longitude: the refinement tests its whole rings of rows for a concentration and splits it
#: into sub-texels at most RING_SUB_ROWS tall (with its own box's test and quarter-row sub-texels,
#: a 3-pixel sun two texels from the zenith came out 12% too bright at 128 faces of 4096 wide,
#: and 1.2-2.8% off in three other places; with fifth-row ones within 0.9% in all five, with
#: tenth-row ones within 0.7%, for 40% more time at 64 faces of the 1024-wide real skies).
RING_POLE_RATIO = 4.0
RING_SUB_ROWS = 0.2
#: A footprint within this many of its heights of a pole, or of a texel reaching past QUAD_CORNER
#: in both face coordinates (towards a cube corner), is the quadrilateral through the texel's four
#: exact corners, not its centre's Jacobian parallelogram: neighbours' quadrilaterals share
#: corners and edges, so they tile, where the parallelograms of four texels around a shared corner
#: left a gap or an overlap (a 3-pixel sun there lost 6.7% at 128 faces of 4096 wide, 12 heights
#: from the pole; at a cube corner it gained 3.5% at 64 faces of 4096 wide, 4% of 8192; now within
#: 0.9% and 0.005%).  Elsewhere the gap is small and the corners' trigonometry is saved.
QUAD_POLE_RATIO = 40.0
QUAD_CORNER = 0.5
#: A pole face's texel is turned against the meridians, so its footprint reaches past its box
#: (the same solid angle, aligned with them) by up to sqrt(2) in each direction: the
#: refinement's concentration test reads the box grown by this (with the box alone, two of
#: four texels sharing a corner with a sun 12 of their heights from the pole went unrefined).
POLE_FACE_GROWTH = 1.5
#: A refined texel farther from a pole than this many of its own sizes is integrated exactly
#: over the parallelogram its centre's Jacobian maps it to; nearer, meridians bend the
#: footprint too much for a parallelogram.
FLAT_POLE_RATIO = 10.0
#: ... and only when the texel is small enough for the face-to-sphere map to be nearly linear
#: across it (face size 64 and up): larger parallelograms overlap and leave gaps near the cube's
#: corners, which moves a sun's energy by percents (sub-texels keep it there).
FOOTPRINT_MAX_HALF = 1.0 / 64
#: A refined texel too near a pole for one parallelogram is integrated over k x k sub-texels'
#: parallelograms, k up to this, when each of them is far enough (sub-texel boxes otherwise).
MAX_FOOTPRINT_SPLIT = 4
#: A refined texel larger than REFINED_FOOTPRINT_MAX_HALF (faces under 256) and farther from a
#: pole than FLAT_POLE_RATIO of its sizes is integrated over k x k sub-texels' parallelograms of
#: at most that size, k up to MAX_REFINED_FOOTPRINT_SPLIT (sub-texel boxes otherwise: refine
#: * rows a side, 32 to 64 at faces of 16 to 64, where these take a few dozen parallelograms).
#: Sub-texels of TALL_FOOTPRINT_MAX_HALF moved a sun at a cube corner by 0.6-0.9% of its energy;
#: of 1/256 by 0.05% at most, against up to 0.2% with the boxes.
REFINED_FOOTPRINT_MAX_HALF = 1.0 / 256
MAX_REFINED_FOOTPRINT_SPLIT = 16
#: Texels taller than SPLIT_ROWS are integrated over their parallelogram (instead of split into
#: sub-texel boxes) from face size 128 up: a sun of a few pixels between two such texels loses
#: 0.06% of its energy at 128 and 0.24% at 64, where sub-texels lose none.
TALL_FOOTPRINT_MAX_HALF = 1.0 / 128
#: The area filter shrinks a panorama (by powers of two) while it stays this many times the
#: face size wide.
REDUCED_COLUMNS_PER_TEXEL = 32
#: Blocks up to this many get their concentration flags on the calling thread: a 1024 x 512
#: panorama's 8192 take 12-16 us there, a 4096 x 2048 one's 131072 165-190 us (by hand), and
#: handing ranges to a second thread costs about 40 us.
SERIAL_BLOCK_FLAGS = 1 << 15
#: Side, in pixels, of the blocks whose minimum and maximum drive refinement.
BLOCK = 8
#: Bilinear tap records: the top-left tap's pixel index in the low 32 bits, then the x and y
#: weights of the right and lower taps in 16-bit fixed point (a 1.5e-5 pixel resolution).
WEIGHT_ONE = 65536
PIXEL_MASK = np.uint64(0xFFFFFFFF)
WEIGHT_MASK = np.uint64(0xFFFF)
#: The record of a texel whose taps wrap the u = 0/1 seam or cross a pole (sampled apart).
GENERAL_RECORD = np.uint64(0xFFFFFFFFFFFFFFFF)
FLOAT32_MAX = np.float32(np.finfo(np.float32).max)
#: The area plan's pixel index of a texel its box table handles (see ``area_plan``).
GENERAL_PIXEL = np.uint32(0xFFFFFFFF)
#: A texel's entry in the plan's ``flag_blocks`` where its refinement test is not one block's flag
#: (``area_plan``).
NO_FLAG_BLOCK = np.uint32(0xFFFFFFFF)
#: The area plan's flag, on the pixel index, of a box over 4 x 3 pixels (else 3 x 2).
WIDE_PLAN = np.uint32(0x80000000)
#: ... and of a box over BROAD_COLUMNS x BROAD_ROWS pixels: at W/8, four in five of the boxes
#: beyond 4 x 3 (mostly on the pole faces), whose sums from ``boxes`` were a sixth of the time
#: (by hand, the two real skies in process).
BROAD_PLAN = np.uint32(0x40000000)
BROAD_COLUMNS = 8
BROAD_ROWS = 4
#: The planned texels' pixel indices are below this (the others are summed from ``boxes``),
#: so that the flags above are not taken for part of one.
PLAN_INDEX_LIMIT = 1 << 30
PLANNED_INDEX = np.uint32(PLAN_INDEX_LIMIT - 1)
#: Refined texels whose footprint is within this many pixels square (92-96% of them at W/4,
#: 71-83% at W/8, on the two real skies) are means over a window of precomputed weights, kept
#: between bakes of one size.
FOOTPRINT_WINDOW = 4
#: Footprint records: not computed yet, near a pole, or not within a window.
FOOTPRINT_UNKNOWN = np.uint32(0xFFFFFFFF)
FOOTPRINT_POLE = np.uint32(0xFFFFFFFE)
FOOTPRINT_GENERAL = np.uint32(0xFFFFFFFD)
#: A texel's pixel weights in ``pole_tables``: its first slot (then one slot per kind), or none.
POLE_NONE = np.uint32(0xFFFFFFFF)
POLE_CONCENTRATED = 0
POLE_SMOOTH = 1
POLE_REFINED = 2
POLE_KINDS = 3
#: Entries of a texel's weight list (``_add_entry``): a texel whose list would be longer (at a
#: pole of a panorama many times the face's width, whole rings of rows) is not tabulated.
MAX_LISTED_ENTRIES = 1 << 16
#: A weight list's steps (``_add_entry``), in place of a pixel index: the sum so far is a box's,
#: over this total (``_split_texel``); a parallelogram's, whose mean it now is
#: (``_footprint_mean``); add it to the texel's, times this weight; divide that by this sum.
#: (floats: numba would compile ``_add_entry`` again for each integer literal)
LIST_BOX_TOTAL = -2.0
LIST_FOOTPRINT_TOTAL = -3.0
LIST_OMEGA = -1.0
LIST_END = -4.0
#: Weights a band's pole tables may hold (12 bytes each), so they leave the other tables room.
MAX_POLE_TABLE_ENTRIES = 1 << 20


@numba.njit(cache=True, inline="always")
def _reflect_row(row, height, width):
    """The stored row for ``row`` and the column shift: past a pole, the mirrored row half a turn away."""
    if row < 0:
        return -row - 1, width * 0.5
    if row >= height:
        return 2 * height - 1 - row, width * 0.5
    return row, 0.0


@numba.njit(cache=True)
def _bilinear(pano, u, v, out):
    height, width, channels = pano.shape
    x = u * width - 0.5
    y = v * height - 0.5
    x0 = math.floor(x)
    y0 = math.floor(y)
    fx = x - x0
    fy = y - y0
    # float64, so taps near float32's limit cannot overflow the sum
    acc = np.zeros(channels)
    for dy in range(2):
        wy = fy if dy else 1.0 - fy
        row, shift = _reflect_row(int_of(y0) + dy, height, width)
        for dx in range(2):
            wx = fx if dx else 1.0 - fx
            col = int_of(x0 + dx + shift) % width
            weight = wx * wy
            for c in range(channels):
                acc[c] += weight * pano[row, col, c]
    for c in range(channels):
        out[c] = acc[c]


@numba.njit(cache=True, inline="always")
def _face_direction(major, axis_u, axis_v, face, a, b):
    """``MAJOR + a U + b V`` of ``face`` (not normalised)."""
    return (major[face, 0] + a * axis_u[face, 0] + b * axis_v[face, 0],
            major[face, 1] + a * axis_u[face, 1] + b * axis_v[face, 1],
            major[face, 2] + a * axis_u[face, 2] + b * axis_v[face, 2])


@numba.njit(cache=True, inline="always")
def _tile_origin(task, tiles_y, tiles_x):
    """Face, tile index and first texel (row, column) of parallel task ``task`` over
    TILE x TILE tiles, ``tiles_y`` by ``tiles_x`` per face."""
    face = task // (tiles_y * tiles_x)
    tile = task - face * tiles_y * tiles_x
    return face, tile, (tile // tiles_x) * TILE, (tile % tiles_x) * TILE


@numba.njit(cache=True, inline="always")
def _plane_uv(preset, major, axis_u, axis_v, u_shift, face, a, b):
    """(u, v) of face-plane point (a, b) on ``face``, with the yaw's u shift applied."""
    dx, dy, dz = _face_direction(major, axis_u, axis_v, face, a, b)
    u, v = latlong_uv(preset, dx, dy, dz)
    u = u + u_shift
    return u - math.floor(u), v


@numba.njit(cache=True, inline="always")
def _texel_uv(preset, major, axis_u, axis_v, scale, offset, u_shift, face, j, i):
    """(u, v) of texel (j, i)'s centre on ``face``, with the yaw's u shift applied."""
    return _plane_uv(preset, major, axis_u, axis_v, u_shift, face, i * scale + offset, j * scale + offset)


@numba.njit(cache=True, inline="always")
def _small_square_solid_angle(a, b, step):
    """Solid angle of the face-plane square of side ``step`` centred at (a, b), to O(step^4)
    (sub-texels: the weights cancel in their mean)."""
    r2 = 1.0 + a * a + b * b
    return step * step / (r2 * math.sqrt(r2))


@numba.njit(cache=True, inline="always")
def _weight_bits(fraction):
    return np.uint64(min_of(int_of(fraction * WEIGHT_ONE + 0.5), WEIGHT_ONE - 1))


@numba.njit(cache=True, inline="always")
def _tap_record(u, v, height, width, mode):
    """The packed tap record of a sample at (u, v) (see ``tap_records``)."""
    if mode == 0:
        col = int_of(math.floor(u * width)) % width
        row = min_of(int_of(math.floor(v * height)), height - 1)
        return np.uint64(row * width + col)
    x = u * width - 0.5
    y = v * height - 0.5
    x0 = math.floor(x)
    y0 = math.floor(y)
    if x0 < 0 or y0 < 0 or x0 >= width - 1 or y0 >= height - 1:
        # the taps wrap the u = 0/1 seam or cross a pole
        return GENERAL_RECORD
    pixel = np.uint64(int_of(y0) * width + int_of(x0))
    return pixel | (_weight_bits(x - x0) << np.uint64(32)) | (_weight_bits(y - y0) << np.uint64(48))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _tap_records(start, stop, size, preset, major, axis_u, axis_v, scale, offset, u_shift, height, width, mode, out):
    for task in range(start, stop):
        face = task // size
        j = task - face * size
        for i in range(size):
            u, v = _texel_uv(preset, major, axis_u, axis_v, scale, offset, u_shift, face, j, i)
            out[face, j, i] = _tap_record(u, v, height, width, mode)


@numba.njit(cache=True, inline="always")
def _unflatten_texel(texel, size):
    """(face, row, column) of flat texel index ``texel`` in a ``(6, N, N)`` array."""
    return texel // (size * size), (texel // size) % size, texel % size


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _general_uv(start, stop, texels, size, preset, major, axis_u, axis_v, scale, offset, u_shift, u_out, v_out):
    for k in range(start, stop):
        face, j, i = _unflatten_texel(texels[k], size)
        u_out[k], v_out[k] = _texel_uv(preset, major, axis_u, axis_v, scale, offset, u_shift, face, j, i)


@numba.njit(cache=True, inline="always")
def _lerp_taps(top_left, top_right, bottom_left, bottom_right, fx, fy):
    upper = top_left + fx * (top_right - top_left)
    lower = bottom_left + fx * (bottom_right - bottom_left)
    return upper + fy * (lower - upper)


@numba.njit(cache=True, inline="always")
def _gather_tiles(start, stop, flat, record_flat, out_flat, size, width, channels, mode, overflowed):
    # flat indices: with out[face, j, i, c] and records[face, j, i] the gather took 1.5-2x
    # as long; and no float64 path here, which alone slowed the float32 loop by a third
    # unsigned indices (np.uint64 throughout: numba makes an int64 and a uint64 a float64): a
    # signed one costs a test for a negative index at every read and write
    channels = np.uint64(channels)
    stride = channels * np.uint64(width)
    tiles = (size + TILE - 1) // TILE
    weight_scale = np.float32(1.0 / WEIGHT_ONE)
    for task in range(start, stop):
        face, tile, j_start, i_start = _tile_origin(task, tiles, tiles)
        for j in range(j_start, min_of(size, j_start + TILE)):
            row_start = np.uint64((face * size + j) * size)
            later_row = np.uint64((face * size + min_of(size - 1, j + PREFETCH_ROWS)) * size)
            for i in range(i_start, min_of(size, i_start + TILE)):
                texel = row_start + np.uint64(i)
                later = record_flat[later_row + np.uint64(i)]
                if later != GENERAL_RECORD:
                    later_top = (later & PIXEL_MASK) * channels
                    prefetch(flat, later_top)
                    if mode != 0:
                        prefetch(flat, later_top + stride)
                record = record_flat[texel]
                if record == GENERAL_RECORD:
                    continue  # _gather_general's
                top = (record & PIXEL_MASK) * channels
                target = texel * channels
                if mode == 0:
                    for c in range(channels):
                        out_flat[target + np.uint64(c)] = flat[top + np.uint64(c)]
                    continue
                fx = np.float32((record >> np.uint64(32)) & WEIGHT_MASK) * weight_scale
                fy = np.float32(record >> np.uint64(48)) * weight_scale
                bottom = top + stride
                magnitude = np.float32(0.0)
                for c in range(channels):
                    first = np.uint64(c)
                    second = channels + first
                    value = _lerp_taps(flat[top + first], flat[top + second], flat[bottom + first],
                                       flat[bottom + second], fx, fy)
                    out_flat[target + first] = value
                    magnitude += abs(value)
                if not magnitude <= FLOAT32_MAX:
                    overflowed[task] = True


# fastmath without 'nnan' / 'ninf', so the overflow test survives; the result still does
# not depend on the thread count, and LLVM may fuse the lerps.
@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract", "nsz", "arcp"})
def _gather(start, stop, pano, records, mode, out, overflowed):
    """Texels of tiles ``start <= task < stop`` from their tap records; a tile where a bilinear
    lerp overflowed float32 is flagged in ``overflowed`` for ``_gather_overflowed``."""
    channels = pano.shape[2]
    flat, record_flat, out_flat = pano.reshape(-1), records.reshape(-1), out.reshape(-1)
    size, width = records.shape[1], pano.shape[1]
    # a literal channel count lets LLVM unroll the common RGB case
    if channels == 3 and mode == 1:
        _gather_tiles(start, stop, flat, record_flat, out_flat, size, width, 3, 1, overflowed)
    else:
        _gather_tiles(start, stop, flat, record_flat, out_flat, size, width, channels, mode, overflowed)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _gather_overflowed(pano, records, out, tasks):
    """The bilinear texels of tiles ``tasks`` whose float32 lerp overflowed (taps near float32's
    limit, where a difference or the magnitude did), again in float64."""
    size = records.shape[1]
    height, width, channels = pano.shape
    flat = pano.reshape(-1)
    stride = channels * width
    tiles = (size + TILE - 1) // TILE
    for task in tasks:
        face, tile, j_start, i_start = _tile_origin(task, tiles, tiles)
        for j in range(j_start, min_of(size, j_start + TILE)):
            for i in range(i_start, min_of(size, i_start + TILE)):
                record = records[face, j, i]
                # the float32 sum, as _gather_tiles made it
                magnitude = np.float32(0.0)
                for c in range(channels):
                    magnitude += abs(out[face, j, i, c])
                if record == GENERAL_RECORD or magnitude <= FLOAT32_MAX:
                    continue
                top = np.int64(record & PIXEL_MASK) * channels
                bottom = top + stride
                fx = np.float64(np.float32((record >> np.uint64(32)) & WEIGHT_MASK) * np.float32(1.0 / WEIGHT_ONE))
                fy = np.float64(np.float32(record >> np.uint64(48)) * np.float32(1.0 / WEIGHT_ONE))
                for c in range(channels):
                    out[face, j, i, c] = _lerp_taps(np.float64(flat[top + c]), np.float64(flat[top + channels + c]),
                                                    np.float64(flat[bottom + c]),
                                                    np.float64(flat[bottom + channels + c]), fx, fy)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _gather_general(start, stop, pano, texels, u, v, out):
    size = out.shape[1]
    for k in range(start, stop):
        face, j, i = _unflatten_texel(texels[k], size)
        _bilinear(pano, u[k], v[k], out[face, j, i])


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _box(preset, height, width, major, axis_u, axis_v, face, a, b, h, omega, minimum):
    """Longitude x latitude box of the face-plane square centred at (a, b), half-size h.

    Returns ``(u, y0, y1, width_px)``: the centre's u at yaw 0, the box's rows
    ``[y0, y1]`` (0 <= y0 < y1 <= H) and its width in pixels.  ``minimum`` is the
    smallest extent in pixels and rows (1 for reconstruction, tiny for exact boxes).
    """
    dx, dy, dz = _face_direction(major, axis_u, axis_v, face, a, b)
    u, v = latlong_uv(preset, dx, dy, dz)
    pole = major[face, 1] != 0.0 and abs(a) <= h and abs(b) <= h
    r2 = rho = half_extent = 0.0
    if pole:
        # the pole lies in (or on the border of) the square: the box runs from the pole
        # to the farthest corner, around as much of the ring as the solid angle needs
        farthest = 0.0
        for corner in range(4):
            ca = a + (h if corner & 1 else -h)
            cb = b + (h if corner & 2 else -h)
            farthest = max_of(farthest, math.atan2(math.sqrt(ca * ca + cb * cb), 1.0))
        if major[face, 1] > 0.0:
            theta0, theta1 = 0.0, farthest
        else:
            theta0, theta1 = math.pi - farthest, math.pi
    else:
        r2 = dx * dx + dy * dy + dz * dz
        rho = math.sqrt(dx * dx + dz * dz)
        along_u = dx * axis_u[face, 0] + dy * axis_u[face, 1] + dz * axis_u[face, 2]
        along_v = dx * axis_v[face, 0] + dy * axis_v[face, 1] + dz * axis_v[face, 2]
        # d theta / da and d theta / db of theta = acos(dy / |d|), without trigonometry
        theta_a = (dy * along_u - axis_u[face, 1] * r2) / (r2 * rho)
        theta_b = (dy * along_v - axis_v[face, 1] * r2) / (r2 * rho)
        half_extent = h * math.sqrt(theta_a * theta_a + theta_b * theta_b)
        theta = v * math.pi
        theta0 = max_of(theta - half_extent, 0.0)
        theta1 = min_of(theta + half_extent, math.pi)
    if theta0 > 0.0 and theta1 < math.pi and not pole:
        # cos(t - e) - cos(t + e) = 2 sin(t) sin(e), and sin(t) = rho / |d|
        band = 2.0 * rho / math.sqrt(r2) * math.sin(half_extent)
    else:
        band = math.cos(theta0) - math.cos(theta1)
    ring = omega / band if band > 0.0 else 2.0 * math.pi
    width_px = min_of(max_of(ring * width / (2.0 * math.pi), minimum), float(width))
    y0 = theta0 * height / math.pi
    y1 = theta1 * height / math.pi
    if y1 - y0 < minimum:
        centre = 0.5 * (y0 + y1)
        y0 = min_of(max_of(centre - 0.5 * minimum, 0.0), height - minimum)
        y1 = y0 + minimum
    return u, y0, y1, width_px


@numba.njit(cache=True, inline="always")
def _texel_rows(a, b, half, height):
    """Approximate height of the face-plane texel at (a, b) in panorama rows."""
    root = math.sqrt(1.0 + a * a + b * b)
    return 2.0 * half / (root * math.sqrt(root)) * height / math.pi


@numba.njit(cache=True, inline="always")
def _pole_reach(height):
    """Face-plane radius of POLE_ROWS rows around a pole on a pole face (inf: all of it)."""
    reach = POLE_ROWS * math.pi / height
    # a pole face reaches 54.7 degrees from its pole: past that, every texel is near it
    return math.tan(reach) if reach < 1.0 else np.inf


@numba.njit(cache=True, inline="always")
def _near_pole(major, face, a, b, half, reach):
    return major[face, 1] != 0.0 and math.sqrt(a * a + b * b) - 1.5 * half < reach


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _box_tables(start, stop, size, preset, height, width, major, axis_u, axis_v, scale, offset, half, omega, row0,
                columns, u_exact, out):
    """Boxes of the first ``columns`` texels of rows row0 to row0 + out.shape[1] of each face,
    but their u, which goes in float64 into ``u_exact`` (``box_tables`` rounds and mirrors it)."""
    reach = _pole_reach(height)
    rows = out.shape[1]
    for task in range(start, stop):
        face = task // rows
        band_row = task - face * rows
        j = row0 + band_row
        b = j * scale + offset
        for i in range(columns):
            a = i * scale + offset
            u, y0, y1, width_px = _box(preset, height, width, major, axis_u, axis_v, face, a, b, half, omega[j, i],
                                       1.0)
            u_exact[face, band_row, i] = u
            out[face, band_row, i, 1] = y0
            out[face, band_row, i, 2] = y1
            # a negative width marks the texels the kernel splits into sub-texel boxes
            split = _near_pole(major, face, a, b, half, reach) or _texel_rows(a, b, half, height) > SPLIT_ROWS
            out[face, band_row, i, 3] = -width_px if split else width_px


@numba.njit(cache=True, inline="always")
def _wrap_column(col, width):
    if col < 0:
        return col + width
    if col >= width:
        return col - width
    return col


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _add_entry(entries, pixel, weight):
    """Append (pixel index, weight) to a weight list (``entries[0]`` holds the count, -1 once
    it overflowed: the list is then void).  Besides pixels, a list holds the steps that turn
    their weighted sums into the texel's mean, as a negative index (``LIST_OMEGA`` and the
    others) with its operand, so that ``_pole_mean`` sums it exactly as the sums summed."""
    count = int_of(entries[0])
    if count < 0:
        return
    if 2 * count + 3 > entries.shape[0]:
        entries[0] = -1.0
        return
    entries[1 + 2 * count] = pixel
    entries[2 + 2 * count] = weight
    entries[0] = count + 1


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _box_sum(pano, row_weight, x_centre, y0, y1, width_px, acc, entries):
    """Add the row-weighted sums of ``pano`` over the box to ``acc``; return the weight.

    The box is ``[x_centre - width_px / 2, x_centre + width_px / 2] x [y0, y1]`` in
    pixels and rows; columns wrap, and ``width_px >= W`` takes whole rows.  The general
    path of the area filter (sub-texels, the u = 0/1 seam, other channel counts); the
    kernel inlines the same sums for its common case.  With a non-empty ``entries`` (a
    weight list, ``_add_entry``) the pixels' weights go there instead of their values
    into ``acc`` (the total is returned either way).
    """
    height, width, channels = pano.shape
    x0 = x_centre - 0.5 * width_px
    x1 = x0 + width_px
    if width_px >= width:
        x0, x1 = 0.0, float(width)
    # x_centre is in [0, W) and width_px <= W, so columns stay within [-W, 2W)
    first = int_of(math.floor(x0))
    last = min_of(int_of(math.floor(x1)), first + width - 1)
    listing = entries.shape[0] > 0
    total = 0.0
    row = min_of(int_of(y0), height - 1)
    while row < height and row < y1:
        row_w = (min_of(y1, row + 1.0) - max_of(y0, float(row))) * row_weight[row]
        if row_w > 0.0:
            for k in range(first, last + 1):
                weight = row_w * (min_of(x1, k + 1.0) - max_of(x0, float(k)))
                col = _wrap_column(k, width)
                if listing:
                    _add_entry(entries, np.float64(row * width + col), weight)
                    continue
                for c in range(channels):
                    acc[c] += weight * pano[row, col, c]
            total += row_w * (x1 - x0)
        row += 1
    return total


@numba.njit(cache=True, inline="always")
def _decode_box(boxes, face, j, i, u_shift, width):
    """A ``box_tables`` record at yaw ``u_shift``: centre column, rows, width, split."""
    u = boxes[face, j, i, 0] + u_shift
    if u >= 1.0:
        u -= 1.0
    width_px = boxes[face, j, i, 3]
    return u * width, boxes[face, j, i, 1], boxes[face, j, i, 2], abs(width_px), width_px < 0.0


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _blocks_concentrated(block_max, block_min, r0, r1, c0, c1, bright):
    """Whether block rows r0..r1 (clamped) and columns c0..c1 (wrapping) hold a bright
    value beside a much darker one."""
    block_rows, block_cols = block_max.shape
    r0 = max_of(r0, 0)
    r1 = min_of(r1, block_rows - 1)
    if c1 - c0 + 1 >= block_cols:
        c0, c1 = 0, block_cols - 1
    peak = -np.inf
    low = np.inf
    for r in range(r0, r1 + 1):
        for k in range(c0, c1 + 1):
            col = k % block_cols
            peak = max_of(peak, block_max[r, col])
            low = min_of(low, block_min[r, col])
    return peak > bright and low < CONTRAST * peak


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _range_concentrated(block_max, block_min, x0, x1, y0, y1, bright):
    """Whether the blocks over pixels [x0, x1] x [y0, y1], grown by one block each way,
    hold a bright value beside a much darker one.  Every ``_is_concentrated`` box inside
    the range reads blocks (and ``block_flag``'s 3 x 3 neighbourhoods) within it, so
    ``False`` here means ``False`` for each of them."""
    return _blocks_concentrated(block_max, block_min, int_of(math.floor(y0 / BLOCK)) - 1,
                                int_of(math.floor(y1 / BLOCK)) + 1, int_of(math.floor(x0 / BLOCK)) - 1,
                                int_of(math.floor(x1 / BLOCK)) + 1, bright)


# inlined: a function of its own costs 0.6 s of first-run compilation
@numba.njit(cache=True, inline="always")
def _ring_concentrated(block_max, block_min, y0, y1, bright):
    """Whether the whole rings of rows around [y0, y1] (grown by the box's height and a row each
    way, since a texel near a pole reaches past its box in longitude and latitude) hold a bright
    value beside a much darker one."""
    margin = (y1 - y0) + 1.0
    # np.int64(0): a literal 0 would compile _blocks_concentrated again, for Literal[int](0)
    return _blocks_concentrated(block_max, block_min, int_of(math.floor((y0 - margin) / BLOCK)),
                                int_of(math.floor((y1 + margin) / BLOCK)), np.int64(0), block_max.shape[1] - 1, bright)


@numba.njit(cache=True, inline="always")
def _within_heights(y0, y1, height, ratio):
    """Whether the centre of a box of rows [y0, y1] lies within ``ratio`` of its heights of a pole."""
    y_centre = 0.5 * (y0 + y1)
    return min_of(y_centre, height - y_centre) < ratio * (y1 - y0)


@numba.njit(cache=True, inline="always")
def _ringed(y0, y1, height):
    """Whether a texel's box of rows [y0, y1] lies within RING_POLE_RATIO of its heights of a pole:
    there its footprint reaches past its box in longitude (meridians converge), so whether it
    sits beside a bright source is a question for its rings of rows (``_ring_concentrated``)."""
    return _within_heights(y0, y1, height, RING_POLE_RATIO)


@numba.njit(cache=True, inline="always")
def _grown_box(major, face, y0, y1, width_px):
    """The rows and width of the box whose blocks the refinement tests for a texel's box away
    from the poles' rings (``_is_concentrated``): a pole face's texel turns against the
    meridians, so its footprint reaches past its box, and its box is grown."""
    growth = POLE_FACE_GROWTH if major[face, 1] != 0.0 else 1.0
    grown = 0.5 * growth * (y1 - y0)
    y_mid = 0.5 * (y0 + y1)
    return y_mid - grown, y_mid + grown, growth * width_px


@numba.njit(cache=True, inline="always")
def _centre_block(x_centre, y0, y1, width_px, block_rows, block_cols):
    """The block of a box's centre (row, column) where the box plus a pixel lies within the
    3 x 3 blocks around it, so that ``_block_flags``' flag of that block is the box's test;
    (-1, -1) where it does not."""
    if 0.5 * width_px + 1.0 <= BLOCK and 0.5 * (y1 - y0) + 1.0 <= BLOCK:
        return (min_of(int_of(0.5 * (y0 + y1)) // BLOCK, block_rows - 1),
                min_of(int_of(x_centre) // BLOCK, block_cols - 1))
    return -1, -1


# forced inline: in the refinement compiled on its own (``_area_entries``) LLVM kept it a call
# per texel, and the refinement ran 25-30% slower at 256 faces on the real skies
@numba.njit(cache=True, forceinline=True, **BORROWS_ARRAYS)
def _is_concentrated(block_max, block_min, block_flag, x_centre, y0, y1, width_px, bright):
    """Whether the blocks around a box (plus one pixel) hold a bright value beside a much
    darker one: the edge of a sun or lamp, where the box's shape decides the energy."""
    block_rows, block_cols = block_max.shape
    row, col = _centre_block(x_centre, y0, y1, width_px, block_rows, block_cols)
    if row >= 0:
        return block_flag[row, col]
    half_width = 0.5 * width_px + 1.0
    return _blocks_concentrated(block_max, block_min, int_of(math.floor((y0 - 1.0) / BLOCK)),
                                int_of(math.floor((y1 + 1.0) / BLOCK)),
                                int_of(math.floor((x_centre - half_width) / BLOCK)),
                                int_of(math.floor((x_centre + half_width) / BLOCK)), bright)


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _split_texel(pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half, k, u_shift, minimum, acc,
                 scratch, entries):
    """Mean over k x k sub-texels, each its own box, weighted by its solid angle: into ``acc``,
    and with a non-empty weight list ``entries`` (``_add_entry``) its pixels' weights and the
    steps appended to it."""
    height, width, channels = pano.shape
    step = 2.0 * half / k
    sub_half = 0.5 * step
    listing = entries.shape[0] > 0
    for c in range(channels):
        acc[c] = 0.0
    weight_sum = 0.0
    for sj in range(k):
        b = b0 - half + (sj + 0.5) * step
        for si in range(k):
            a = a0 - half + (si + 0.5) * step
            omega = _small_square_solid_angle(a, b, step)
            u, y0, y1, width_px = _box(preset, height, width, major, axis_u, axis_v, face, a, b, sub_half, omega,
                                       minimum)
            u += u_shift
            u -= math.floor(u)
            for c in range(channels):
                scratch[c] = 0.0
            total = _box_sum(pano, row_weight, u * width, y0, y1, width_px, scratch, entries)
            if listing:
                _add_entry(entries, LIST_BOX_TOTAL, total)
                _add_entry(entries, LIST_OMEGA, omega)
            for c in range(channels):
                acc[c] += omega * scratch[c] / total
            weight_sum += omega
    if listing:
        _add_entry(entries, LIST_END, weight_sum)
    for c in range(channels):
        acc[c] /= weight_sum


# The planned boxes' indices are unsigned (np.uint64 throughout: numba makes an int64 and a
# uint64 a float64): a signed index costs a test for a negative one at every read, a third of
# these reads' instructions.
@numba.njit(cache=True, inline="always")
def _planned_box(flat, top, bottom, channels, c, column_0, column_1, column_2, lower):
    second = channels + c
    third = channels + second
    upper_sum = column_0 * flat[top + c] + column_1 * flat[top + second] + column_2 * flat[top + third]
    lower_sum = column_0 * flat[bottom + c] + column_1 * flat[bottom + second] + column_2 * flat[bottom + third]
    return upper_sum + lower * (lower_sum - upper_sum)


@numba.njit(cache=True, inline="always")
def _plan_columns(x0, x1, first, width_px, weights, face, j, i):
    """Store the first two columns' shares of a box within 3 columns from ``first``.

    The kernel takes the third column's share as 1 minus these, in float32; so where the box
    ends in the first or second column, that column's share is stored as the same difference,
    and the columns past the end get exactly 0 (a rounding residual of 1e-8 there would carry
    that much of a sun beside the box into it)."""
    if x1 <= first + 1.0:
        weights[face, j, i, 0] = 1.0
        weights[face, j, i, 1] = 0.0
        return
    column_0 = np.float32((first + 1.0 - x0) / width_px)
    weights[face, j, i, 0] = column_0
    weights[face, j, i, 1] = np.float32(1.0) - column_0 if x1 <= first + 2.0 else np.float32(1.0 / width_px)


@numba.njit(cache=True, inline="always")
def _plan_wide_box(x0, x1, y0, y1, first, row, width, width_px, row_weight, pixels, weights, face, j, i):
    """The plan of a box within 4 x 3 pixels from (row, first): the shares of its second to
    fourth columns and of its second and third rows, exactly 0 past its end.  The kernel adds
    each share times the difference from the first column (row), so a flat region stays flat
    to the bit and nothing past the box's end is read into it."""
    weights[face, j, i, 0] = max_of(min_of(x1, first + 2.0) - (first + 1.0), 0.0) / width_px
    weights[face, j, i, 1] = max_of(min_of(x1, first + 3.0) - (first + 2.0), 0.0) / width_px
    weights[face, j, i, 2] = max_of(x1 - (first + 3.0), 0.0) / width_px
    row_0 = (min_of(y1, row + 1.0) - y0) * row_weight[row]
    row_1 = max_of(min_of(y1, row + 2.0) - (row + 1.0), 0.0) * row_weight[row + 1]
    row_2 = max_of(y1 - (row + 2.0), 0.0) * row_weight[row + 2]
    total = row_0 + row_1 + row_2
    weights[face, j, i, 3] = np.float32(row_1 / total)
    weights[face, j, i, 4] = np.float32(row_2 / total)
    pixels[face, j, i] = np.uint32(row * width + first) | WIDE_PLAN


@numba.njit(cache=True, inline="always")
def _plan_broad_box(x0, x1, y0, y1, first, row, width, width_px, row_weight, pixels, weights, face, j, i):
    """The plan of a box within BROAD_COLUMNS x BROAD_ROWS pixels from (row, first): a whole
    column's share, the box's extent in pixels past its first column (the kernel takes each
    later column's share from the two, exactly 0 past the box's end) and the shares of its
    second to fourth rows, exactly 0 past its end.  Added as differences from the first column
    (row), as ``_plan_wide_box``'s."""
    weights[face, j, i, 0] = 1.0 / width_px
    weights[face, j, i, 1] = x1 - (first + 1.0)
    row_0 = (min_of(y1, row + 1.0) - y0) * row_weight[row]
    row_1 = max_of(min_of(y1, row + 2.0) - (row + 1.0), 0.0) * row_weight[row + 1]
    row_2 = max_of(min_of(y1, row + 3.0) - (row + 2.0), 0.0) * row_weight[row + 2]
    row_3 = max_of(y1 - (row + 3.0), 0.0) * row_weight[row + 3]
    total = row_0 + row_1 + row_2 + row_3
    weights[face, j, i, 2] = np.float32(row_1 / total)
    weights[face, j, i, 3] = np.float32(row_2 / total)
    weights[face, j, i, 4] = np.float32(row_3 / total)
    pixels[face, j, i] = np.uint32(row * width + first) | BROAD_PLAN


def _splat(builder, value, lanes):
    """(Intrinsics' code.) A vector of ``lanes`` copies of the scalar ``value``."""
    from llvmlite import ir

    vector = ir.Constant(ir.VectorType(value.type, lanes), [0.0] * lanes)
    for lane in range(lanes):
        vector = builder.insert_element(vector, value, ir.IntType(32)(lane))
    return vector


@intrinsic
def _broad_box_lanes(typingctx, flat, top, stride, share, extent, row_1, row_2, row_3):
    """A broad box (``_plan_broad_box``) of the float32 RGB pixels ``flat`` from index ``top``,
    ``stride`` values a row, in four lanes (a pixel's red, green and blue and the next pixel's
    red, as ``_planned_box_lanes``).  In each row, its first column plus each later column's
    share of the difference from it, in column order; then the first row plus each later row's
    share (``row_1`` to ``row_3``) of the difference from it.  A column's share is its part of
    the box's ``extent`` past the first column (at most 1) times a whole column's ``share``,
    exactly 0 past the end: the extent and the integers below 8 subtract exactly in float32.

    In vector registers, each lane operation for operation as numba's scalar code of the same
    sums: two rows to a register, so that the rows' sums do not wait on each other, a column at
    a time in a loop.  Written as scalars and left to LLVM's vectorizer, the 128 lanes took
    _area_tile's compile from 2.9 to 5.1 s; as straight vector code, LLVM loaded every column
    first and spilled them to the stack (2-3% slower; both by hand)."""
    if not (isinstance(flat, types.Array) and flat.ndim == 1 and flat.layout == "C" and flat.dtype == types.float32
            and all(isinstance(value, types.Integer) for value in (top, stride))
            and all(value == types.float32 for value in (share, extent, row_1, row_2, row_3))):
        return None

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        array = context.make_array(signature.args[0])(context, builder, args[0])
        first, step = (context.cast(builder, value, kind, types.int64)
                       for value, kind in zip(args[1:3], signature.args[1:3]))
        share_value, extent_value, *row_shares = args[3:]
        single, index, word = ir.FloatType(), ir.IntType(64), ir.IntType(32)
        four = ir.VectorType(single, 4)
        both = ir.Constant(ir.VectorType(word, 8), list(range(8)))

        def lanes_at(at):
            return builder.load(builder.bitcast(builder.gep(array.data, [at]), four.as_pointer()), align=4)

        def pair_at(at):
            # the four lanes of a row and of the next in one register
            return builder.shuffle_vector(lanes_at(at), lanes_at(builder.add(at, step)), both)

        lower_start = builder.add(first, builder.add(step, step))
        firsts = (pair_at(first), pair_at(lower_start))
        sums = [cgutils.alloca_once_value(builder, vector) for vector in firsts]
        zero, one = single(0.0), single(1.0)
        with cgutils.for_range(builder, index(BROAD_COLUMNS - 1)) as loop:
            # column loop.index + 1: min(max(extent - loop.index, 0), 1) * share, as numba's min and max
            past = builder.fsub(extent_value, builder.sitofp(loop.index, single))
            past = builder.select(builder.fcmp_ordered(">", zero, past), zero, past)
            past = builder.select(builder.fcmp_ordered("<", one, past), one, past)
            part = _splat(builder, builder.fmul(past, share_value), 8)
            offset = builder.mul(builder.add(loop.index, index(1)), index(3))
            for pair, start in enumerate((first, lower_start)):
                pixels = pair_at(builder.add(start, offset))
                builder.store(builder.fadd(builder.load(sums[pair]),
                                           builder.fmul(part, builder.fsub(pixels, firsts[pair]))), sums[pair])
        upper_pair, lower_pair = (builder.load(pointer) for pointer in sums)
        four_lanes = [ir.Constant(ir.VectorType(word, 4), list(range(4 * half, 4 * half + 4))) for half in range(2)]
        rows = [builder.shuffle_vector(pair, pair, mask) for pair in (upper_pair, lower_pair) for mask in four_lanes]
        box = rows[0]
        for row, row_share in enumerate(row_shares, start=1):
            box = builder.fadd(box, builder.fmul(_splat(builder, row_share, 4), builder.fsub(rows[row], rows[0])))
        values = [builder.extract_element(box, word(lane)) for lane in range(4)]
        return context.make_tuple(builder, signature.return_type, values)

    return types.UniTuple(types.float32, 4)(flat, top, stride, share, extent, row_1, row_2, row_3), codegen


@numba.njit(cache=True, inline="always")
def _planned_row(flat, base, channels, column_1, column_2, column_3):
    first = flat[base]
    second = base + channels
    third = second + channels
    return (first + column_1 * (flat[second] - first) + column_2 * (flat[third] - first)
            + column_3 * (flat[third + channels] - first))


@numba.njit(cache=True, inline="always")
def _planned_wide_box(flat, top, stride, channels, c, column_1, column_2, column_3, row_1, row_2):
    upper = _planned_row(flat, top + c, channels, column_1, column_2, column_3)
    middle = _planned_row(flat, top + stride + c, channels, column_1, column_2, column_3)
    lower = _planned_row(flat, top + stride + stride + c, channels, column_1, column_2, column_3)
    return upper + row_1 * (middle - upper) + row_2 * (lower - upper)


@numba.njit(cache=True, inline="always")
def _planned_box_lanes(flat, top, bottom, column_0, column_1, column_2, lower, lanes):
    """``_planned_box`` of a pixel's red, green and blue and of the next pixel's red, into
    ``lanes``: LLVM's SLP vectorizer (``vectorized``) makes four lanes one vector, where it left
    three scalar (the plan keeps the box's last pixel off the panorama's, ``_area_plan``).  All
    four are read before any is stored: ``lanes`` might alias ``flat`` for all LLVM knows."""
    three = np.uint64(3)
    red = _planned_box(flat, top, bottom, three, np.uint64(0), column_0, column_1, column_2, lower)
    green = _planned_box(flat, top, bottom, three, np.uint64(1), column_0, column_1, column_2, lower)
    blue = _planned_box(flat, top, bottom, three, np.uint64(2), column_0, column_1, column_2, lower)
    dropped = _planned_box(flat, top, bottom, three, three, column_0, column_1, column_2, lower)
    lanes[0] = red
    lanes[1] = green
    lanes[2] = blue
    lanes[3] = dropped


@numba.njit(cache=True, inline="always")
def _planned_wide_box_lanes(flat, top, stride, column_1, column_2, column_3, row_1, row_2, lanes):
    """``_planned_wide_box`` in four lanes, as ``_planned_box_lanes``."""
    three = np.uint64(3)
    red = _planned_wide_box(flat, top, stride, three, np.uint64(0), column_1, column_2, column_3, row_1, row_2)
    green = _planned_wide_box(flat, top, stride, three, np.uint64(1), column_1, column_2, column_3, row_1, row_2)
    blue = _planned_wide_box(flat, top, stride, three, np.uint64(2), column_1, column_2, column_3, row_1, row_2)
    dropped = _planned_wide_box(flat, top, stride, three, three, column_1, column_2, column_3, row_1, row_2)
    lanes[0] = red
    lanes[1] = green
    lanes[2] = blue
    lanes[3] = dropped


@numba.njit(cache=True, inline="always")
def _stored_in_range(lanes, out, face, j, i):
    """Store a planned box's red, green and blue (``lanes``) as the texel's; whether they stayed
    within float32's range (else its float32 sums overflowed, and the caller sums it in float64)."""
    magnitude = np.float32(0.0)
    for c in range(3):
        out[face, j, i, c] = lanes[c]
        magnitude += abs(lanes[c])
    return magnitude <= FLOAT32_MAX


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _area_plan(start, stop, boxes, u_shift, height, width, row_weight, major, block_rows, block_cols, pixels, weights,
               reach, flag_blocks):
    rows, size = boxes.shape[1:3]
    tiles_y = (rows + TILE - 1) // TILE
    tiles_x = (size + TILE - 1) // TILE
    # the tile kernel reads one value past a planned box's last pixel (``_planned_box_lanes``),
    # which must not be the panorama's last
    last_pixel = height * width - 1
    named = flag_blocks.shape[0] > 0
    for task in range(start, stop):
        face, tile, j_start, i_start = _tile_origin(task, tiles_y, tiles_x)
        # the pixels (plus one) every box of the tile reaches, for one concentration test per tile
        reach_x0 = np.inf
        reach_x1 = -np.inf
        reach_y0 = np.inf
        reach_y1 = -np.inf
        for j in range(j_start, min_of(rows, j_start + TILE)):
            for i in range(i_start, min_of(size, i_start + TILE)):
                x_centre, y0, y1, width_px, split = _decode_box(boxes, face, j, i, u_shift, width)
                ringed = _ringed(y0, y1, height)
                # the block whose flag is the refinement's test of the texel, from the same operations
                if named:
                    flag_blocks[face, j, i] = NO_FLAG_BLOCK
                if named and not split and not ringed:
                    grown_y0, grown_y1, grown_width = _grown_box(major, face, y0, y1, width_px)
                    block_row, block_col = _centre_block(x_centre, grown_y0, grown_y1, grown_width, block_rows,
                                                         block_cols)
                    if block_row >= 0:
                        flag_blocks[face, j, i] = np.uint32(block_row * block_cols + block_col)
                if ringed:
                    # the rings the refinement's test reads for it (``_ring_concentrated``)
                    margin = (y1 - y0) + 1.0
                    reach_x0 = min_of(reach_x0, -1.0)
                    reach_x1 = max_of(reach_x1, width + 1.0)
                    reach_y0 = min_of(reach_y0, y0 - margin)
                    reach_y1 = max_of(reach_y1, y1 + margin)
                # grown as the refinement grows a pole face's texel's box (on every face: no face
                # axes here, and a tile passing the test only has its texels tested one by one)
                grown_x = 0.5 * POLE_FACE_GROWTH * width_px + 1.0
                grown_y = 0.5 * POLE_FACE_GROWTH * (y1 - y0) + 1.0
                reach_x0 = min_of(reach_x0, x_centre - grown_x)
                reach_x1 = max_of(reach_x1, x_centre + grown_x)
                reach_y0 = min_of(reach_y0, 0.5 * (y0 + y1) - grown_y)
                reach_y1 = max_of(reach_y1, 0.5 * (y0 + y1) + grown_y)
                x0 = x_centre - 0.5 * width_px
                x1 = x0 + width_px
                first = int_of(math.floor(x0))
                row = min_of(int_of(y0), height - 1)
                if split or first < 0 or row * width + first >= PLAN_INDEX_LIMIT:
                    pixels[face, j, i] = GENERAL_PIXEL
                    continue
                if x1 - first > 4.0 or y1 - row > 3.0:
                    # all of its columns in the row (the last's fourth lane reads one pixel more)
                    if (x1 - first > BROAD_COLUMNS or y1 - row > BROAD_ROWS or first + BROAD_COLUMNS > width
                            or row + BROAD_ROWS > height
                            or (row + BROAD_ROWS - 1) * width + first + BROAD_COLUMNS - 1 >= last_pixel):
                        pixels[face, j, i] = GENERAL_PIXEL
                    else:
                        _plan_broad_box(x0, x1, y0, y1, first, row, width, width_px, row_weight, pixels, weights,
                                        face, j, i)
                    continue
                if x1 - first > 3.0 or y1 - row > 2.0:
                    if first + 3 >= width or row + 2 >= height or (row + 2) * width + first + 3 >= last_pixel:
                        pixels[face, j, i] = GENERAL_PIXEL
                    else:
                        _plan_wide_box(x0, x1, y0, y1, first, row, width, width_px, row_weight, pixels, weights,
                                       face, j, i)
                    continue
                if first + 2 >= width or row + 1 >= height or (row + 1) * width + first + 2 >= last_pixel:
                    pixels[face, j, i] = GENERAL_PIXEL
                    continue
                # the box's overlap with the 3 x 2 pixels from (row, first); zero past its end
                _plan_columns(x0, x1, first, width_px, weights, face, j, i)
                row_0 = (min_of(y1, row + 1.0) - y0) * row_weight[row]
                row_1 = max_of(y1 - (row + 1.0), 0.0) * row_weight[row + 1]
                pixels[face, j, i] = row * width + first
                weights[face, j, i, 2] = row_1 / (row_0 + row_1)
        reach[face, tile, 0] = reach_x0
        reach[face, tile, 1] = reach_x1
        reach[face, tile, 2] = reach_y0
        reach[face, tile, 3] = reach_y1


@numba.njit(cache=True, inline="always")
def _ramp_integral(f, column):
    """Integral over x up to ``f`` of the share of pixel column ``column`` left of x."""
    d = f - column
    if d <= 0.0:
        return 0.0
    if d >= 1.0:
        return d - 0.5
    return 0.5 * d * d


@numba.njit(cache=True, inline="always")
def _mean_share(f0, f1, inverse, column):
    """Mean, over a strip whose edge runs linearly from x = f0 to x = f1, of the share of
    pixel column ``column`` left of the edge; ``inverse`` is ``_edge_inverse(f0, f1)``."""
    if inverse == 0.0:
        return min_of(max_of(0.5 * (f0 + f1) - column, 0.0), 1.0)
    return (_ramp_integral(f1, column) - _ramp_integral(f0, column)) * inverse


@numba.njit(cache=True, inline="always")
def _edge_inverse(f0, f1):
    """1 / (f1 - f0), or 0 for an edge too steep to divide by (taken as vertical)."""
    return 0.0 if abs(f1 - f0) < 1e-7 else 1.0 / (f1 - f0)


@numba.njit(cache=True, inline="always")
def _parallelogram(major, axis_u, axis_v, face, a, b, half, u_sign, height, width, y_c):
    """The texel's footprint as the parallelogram its centre's Jacobian maps the face-plane
    square to, in panorama pixels: ``(ok, ax, ay, bx, by, reach_y)``, its edge vectors (the
    one with the larger row extent first) and its half-height in rows.  ``ok`` is False
    where a parallelogram is not a fair stand-in for the footprint: near a pole, whose
    meridians bend it."""
    dx, dy, dz = _face_direction(major, axis_u, axis_v, face, a, b)
    r2 = dx * dx + dy * dy + dz * dz
    rho2 = dx * dx + dz * dz
    rho = math.sqrt(rho2)
    along_u = dx * axis_u[face, 0] + dy * axis_u[face, 1] + dz * axis_u[face, 2]
    along_v = dx * axis_v[face, 0] + dy * axis_v[face, 1] + dz * axis_v[face, 2]
    # the texel's edge vectors in pixels: d(phi)/da = (z U_x - x U_z) / rho^2, and theta as in _box
    x_scale = u_sign * 2.0 * half * width / (2.0 * math.pi * rho2)
    y_scale = 2.0 * half * height / (math.pi * r2 * rho)
    ax = (dz * axis_u[face, 0] - dx * axis_u[face, 2]) * x_scale
    bx = (dz * axis_v[face, 0] - dx * axis_v[face, 2]) * x_scale
    ay = (dy * along_u - axis_u[face, 1] * r2) * y_scale
    by = (dy * along_v - axis_v[face, 1] * r2) * y_scale
    reach_y = 0.5 * (abs(ay) + abs(by))
    # the footprint's half-size in rows of arc (a pixel's width is sin(theta) rows of arc)
    extent = max_of(reach_y, 0.5 * (abs(ax) + abs(bx)) * rho / math.sqrt(r2))
    ok = min_of(y_c, height - y_c) >= FLAT_POLE_RATIO * 2.0 * extent
    # the row direction's parameter: the edge with the larger row extent (never zero off a pole)
    if abs(ay) < abs(by):
        ax, ay, bx, by = bx, by, ax, ay
    return ok, ax, ay, bx, by, reach_y


@numba.njit(cache=True, inline="always")
def _azimuth_and_row(major, axis_u, axis_v, face, a, b, height):
    """phi = atan2(x, z) of the face-plane point (a, b), and its panorama row theta * H / pi."""
    dx, dy, dz = _face_direction(major, axis_u, axis_v, face, a, b)
    return math.atan2(dx, dz), math.atan2(math.sqrt(dx * dx + dz * dz), dy) * height / math.pi


# a function of its own, one corner a turn of its loop: unrolled and inlined at each use, the
# quadrilaterals doubled the footprint sums' compile (0.9 -> 1.9 s of a first run's second lane;
# inlined once, 0.1 s more than called)
@numba.njit(cache=True, **BORROWS_ARRAYS)
def _footprint_quad(major, axis_u, axis_v, face, a, b, half, u_sign, height, width, x_c, y_c, reach_y):
    """``(quad, corners)``: whether the footprint at ``(x_c, y_c)`` is near enough a pole
    (QUAD_POLE_RATIO) or a cube corner (QUAD_CORNER) to be the quadrilateral through the texel's
    exact corners, and those corners in pixels, ``(x0, y0, ..., x3, y3)`` in order around the
    square (columns unwrapped to lie around ``x_c``)."""
    x0 = y0 = x1 = y1 = x2 = y2 = x3 = y3 = 0.0
    near_corner = abs(a) + half > QUAD_CORNER and abs(b) + half > QUAD_CORNER
    if min_of(y_c, height - y_c) >= QUAD_POLE_RATIO * 2.0 * reach_y and not near_corner:
        return False, (x0, y0, x1, y1, x2, y2, x3, y3)
    phi_c, _ = _azimuth_and_row(major, axis_u, axis_v, face, a, b, height)
    x_scale = u_sign * width / (2.0 * math.pi)
    for corner in range(4):
        # (-, -), (+, -), (+, +), (-, +): around the square
        da = half if corner == 1 or corner == 2 else -half
        db = half if corner >= 2 else -half
        phi, y = _azimuth_and_row(major, axis_u, axis_v, face, a + da, b + db, height)
        x = x_c + _phi_step(phi - phi_c) * x_scale
        if corner == 0:
            x0, y0 = x, y
        elif corner == 1:
            x1, y1 = x, y
        elif corner == 2:
            x2, y2 = x, y
        else:
            x3, y3 = x, y
    return True, (x0, y0, x1, y1, x2, y2, x3, y3)


@numba.njit(cache=True, inline="always")
def _phi_step(step):
    """An azimuth difference the short way round, in (-pi, pi]."""
    if step > math.pi:
        return step - 2.0 * math.pi
    if step <= -math.pi:
        return step + 2.0 * math.pi
    return step


@numba.njit(cache=True, inline="always")
def _sorted_rows(y0, y1, y2, y3):
    """Four rows in ascending order."""
    low_a, high_a = min_of(y0, y1), max_of(y0, y1)
    low_b, high_b = min_of(y2, y3), max_of(y2, y3)
    first, last = min_of(low_a, low_b), max_of(high_a, high_b)
    middle_low, middle_high = max_of(low_a, low_b), min_of(high_a, high_b)
    return first, min_of(middle_low, middle_high), max_of(middle_low, middle_high), last


@numba.njit(cache=True, inline="always")
def _quad_section(y, corners):
    """The x interval of the convex quadrilateral ``corners`` at row ``y`` (clamped into it)."""
    y = min_of(max_of(y, min_of(corners[1], corners[3], corners[5], corners[7])),
            max_of(corners[1], corners[3], corners[5], corners[7]))
    left, right = np.inf, -np.inf
    for edge in range(4):
        xa, ya = corners[2 * edge], corners[2 * edge + 1]
        xb, yb = corners[(2 * edge + 2) % 8], corners[(2 * edge + 3) % 8]
        if ya == yb:
            if y == ya:
                left, right = min_of(left, xa, xb), max_of(right, xa, xb)
        elif (y - ya) * (y - yb) <= 0.0:
            x = xa + (y - ya) * (xb - xa) / (yb - ya)
            left, right = min_of(left, x), max_of(right, x)
    return left, right


@numba.njit(cache=True, inline="always")
def _piece_row(ya, yb, y_from, from_left, from_right, left_slope, right_slope):
    """A pixel row's part ``ya`` to ``yb`` of a quadrilateral's piece from row ``y_from``, whose
    sides start at ``from_left`` and ``from_right`` and move by their slopes a row: where each side
    starts and ends in it, their ``_edge_inverse``, the left side's rightmost and the right side's
    leftmost point, and the columns covered all the way down the part, ``covered_0`` to
    ``covered_1`` (from the first at or right of both left ends to the last left of both right
    starts)."""
    left0 = from_left + (ya - y_from) * left_slope
    left1 = from_left + (yb - y_from) * left_slope
    right0 = from_right + (ya - y_from) * right_slope
    right1 = from_right + (yb - y_from) * right_slope
    left_end = max_of(left0, left1)
    right_start = min_of(right0, right1)
    return (left0, left1, right0, right1, _edge_inverse(left0, left1), _edge_inverse(right0, right1), left_end,
            right_start, int_of(math.ceil(left_end)), int_of(math.floor(right_start)))


@numba.njit(cache=True, inline="always")
def _corner_sections(corners):
    """The convex quadrilateral ``corners``' corner rows in order, ``(top, upper, lower,
    bottom)``, then its cross-section at each (``_quad_section``), left and right: a piece's sides
    come from the two rows bounding it (one section a corner row, none a pixel row; a loop, as
    ``_footprint_quad``'s corners, so that the section is inlined once)."""
    top, upper, lower, bottom = _sorted_rows(corners[1], corners[3], corners[5], corners[7])
    left_0 = right_0 = left_1 = right_1 = left_2 = right_2 = left_3 = right_3 = 0.0
    for corner_row in range(4):
        y = top if corner_row == 0 else upper if corner_row == 1 else lower if corner_row == 2 else bottom
        left, right = _quad_section(y, corners)
        if corner_row == 0:
            left_0, right_0 = left, right
        elif corner_row == 1:
            left_1, right_1 = left, right
        elif corner_row == 2:
            left_2, right_2 = left, right
        else:
            left_3, right_3 = left, right
    return top, upper, lower, bottom, left_0, right_0, left_1, right_1, left_2, right_2, left_3, right_3


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _quadrilateral_sum(pano, row_weight, corners, out, row_0, column_0, entries):
    """Sum over the convex quadrilateral ``corners`` (``(x0, y0, ..., x3, y3)`` in pixels, in
    order around it: a texel's parallelogram or its exact corners, ``_footprint_sum``) of its
    pixels, each weighted by its exact overlap and its row's solid angle; returns the total weight.

    With a non-empty ``entries`` (a weight list, ``_add_entry``) the pixels' weights are
    appended to it.  Otherwise, with a negative ``row_0``, the weighted pixels' red, green and
    blue go into ``out`` (NaN returned for a panorama of other channels); with another row_0,
    their weights do instead, pixel (row, column) at ``(row -
    row_0) * FOOTPRINT_WINDOW + column - column_0``, and the return is -1 where a pixel is
    outside that window.  ``out`` is zeroed first.  Between its corners' rows both sides of
    the cross-section move linearly, so a pixel's overlap is the integral of a clamped linear
    function: exact, without clipping."""
    height, width, channels = pano.shape
    listing = entries.shape[0] > 0
    window = row_0 >= 0 and not listing
    out[:] = 0.0
    # RGB sums in registers: through ``out`` each add waits for the last one's store.  Sums for
    # three channels alone (the tile kernels' panoramas): a loop for other counts cost 0.35 s of
    # the helpers' compile; they decline (NaN), as a footprint at a pole does
    rgb = not listing and not window
    if rgb and (channels != 3 or out.shape[0] < 3):
        return math.nan
    red = 0.0
    green = 0.0
    blue = 0.0
    top, upper, lower, bottom, left_0, right_0, left_1, right_1, left_2, right_2, left_3, right_3 = _corner_sections(
        corners)
    total = 0.0
    for row in range(int_of(math.floor(top)), int_of(math.floor(bottom)) + 1):
        y_low = max_of(float(row), top)
        y_high = min_of(row + 1.0, bottom)
        if y_high <= y_low:
            continue
        for piece in range(3):
            # the row's pieces between the corners' rows
            if piece == 0:
                ya, yb = y_low, min_of(y_high, upper)
                y_from, y_to, from_left, to_left, from_right, to_right = top, upper, left_0, left_1, right_0, right_1
            elif piece == 1:
                ya, yb = max_of(y_low, upper), min_of(y_high, lower)
                y_from, y_to, from_left, to_left, from_right, to_right = upper, lower, left_1, left_2, right_1, right_2
            else:
                ya, yb = max_of(y_low, lower), y_high
                y_from, y_to, from_left, to_left, from_right, to_right = lower, bottom, left_2, left_3, right_2, right_3
            if yb <= ya:
                continue
            # yb > ya within [y_from, y_to], so the piece has a height to divide by
            left_slope = (to_left - from_left) / (y_to - y_from)
            right_slope = (to_right - from_right) / (y_to - y_from)
            (left0, left1, right0, right1, inverse_left, inverse_right, left_end, right_start, covered_0,
             covered_1) = _piece_row(ya, yb, y_from, from_left, from_right, left_slope, right_slope)
            piece_w = (yb - ya) * row_weight[row]
            for col in range(int_of(math.floor(min_of(left0, left1))), int_of(math.floor(max_of(right0, right1))) + 1):
                if covered_0 <= col < covered_1:
                    weight = piece_w
                else:
                    share = 1.0 if col + 1.0 <= right_start else _mean_share(right0, right1, inverse_right, col)
                    if col < left_end:
                        share -= _mean_share(left0, left1, inverse_left, col)
                    if share <= 0.0:
                        continue
                    weight = piece_w * share
                if rgb:
                    wrapped = np.uint64(_wrap_column(col, width))
                    # rows and columns are within the panorama here: unsigned, no wrap-around checks
                    red += weight * pano[np.uint64(row), wrapped, np.uint64(0)]
                    green += weight * pano[np.uint64(row), wrapped, np.uint64(1)]
                    blue += weight * pano[np.uint64(row), wrapped, np.uint64(2)]
                elif listing:
                    _add_entry(entries, np.float64(row * width + _wrap_column(col, width)), weight)
                elif window:
                    window_row = row - row_0
                    window_column = col - column_0
                    if not (0 <= window_row < FOOTPRINT_WINDOW and 0 <= window_column < FOOTPRINT_WINDOW):
                        return -1.0
                    out[window_row * FOOTPRINT_WINDOW + window_column] += weight
                total += weight
    if rgb:
        out[0] = red
        out[1] = green
        out[2] = blue
    return total


@intrinsic
def _run_rgb(typingctx, pano, row, first, stop):
    """Red, green and blue summed over pixels ``first`` to ``stop`` (exclusive) of row ``row`` of
    the float32 RGB panorama ``pano`` (columns within it), in float64: in vector registers, a
    pixel's channels (and the next pixel's red, dropped) in one load, even and odd pixels in
    sums of their own so that each add waits for the one two pixels back."""
    if not (isinstance(pano, types.Array) and pano.ndim == 3 and pano.layout == "C" and pano.dtype == types.float32
            and all(isinstance(value, types.Integer) for value in (row, first, stop))):
        return None

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        array = context.make_array(signature.args[0])(context, builder, args[0])
        row_index, first_column, stop_column = (context.cast(builder, value, kind, types.int64)
                                                for value, kind in zip(args[1:], signature.args[1:]))
        double, index, word = ir.DoubleType(), ir.IntType(64), ir.IntType(32)
        quad = ir.VectorType(double, 4)
        zeros = ir.Constant(quad, [0.0] * 4)
        height, width = (builder.extract_value(array.shape, k) for k in range(2))
        size = builder.mul(builder.mul(height, width), index(3))
        even = cgutils.alloca_once_value(builder, zeros)
        odd = cgutils.alloca_once_value(builder, zeros)
        row_base = builder.mul(builder.add(builder.mul(row_index, width), first_column), index(3))
        count = builder.sub(stop_column, first_column)
        pairs = builder.sdiv(count, index(2))

        def add_pixel(sums, base):
            lanes = builder.fpext(_pixel_lanes(builder, array, base, size), quad)
            builder.store(builder.fadd(builder.load(sums), lanes), sums)

        with cgutils.for_range(builder, pairs) as loop:
            base = builder.add(row_base, builder.mul(loop.index, index(6)))
            add_pixel(even, base)
            add_pixel(odd, builder.add(base, index(3)))
        with builder.if_then(builder.icmp_signed(">", count, builder.mul(pairs, index(2)))):
            add_pixel(even, builder.add(row_base, builder.mul(pairs, index(6))))
        result = builder.fadd(builder.load(even), builder.load(odd))
        values = [builder.extract_element(result, word(lane)) for lane in range(3)]
        return context.make_tuple(builder, signature.return_type, values)

    return types.UniTuple(types.float64, 3)(pano, row, first, stop), codegen


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _quadrilateral_runs(pano, row_weight, corners, out):
    """``_quadrilateral_sum``'s red, green and blue sums into ``out`` and its total weight, for a
    quadrilateral within the panorama's columns (no wrap) and rows, faster: its pieces one at a
    time, each piece's slopes once, in each pixel row the columns the piece covers all the way
    down summed before they are weighted, and a piece with upright sides (a side face's: its
    azimuth does not change along the face's v) its columns' shares once for all its rows.  The
    same overlaps, other roundings (up to about 2e-14 of the mean), so only for sums that no
    weight list repeats: a tall texel's first pass."""
    top, upper, lower, bottom, left_0, right_0, left_1, right_1, left_2, right_2, left_3, right_3 = _corner_sections(
        corners)
    red = 0.0
    green = 0.0
    blue = 0.0
    total = 0.0
    for piece in range(3):
        if piece == 0:
            y_from, y_to, from_left, to_left, from_right, to_right = top, upper, left_0, left_1, right_0, right_1
        elif piece == 1:
            y_from, y_to, from_left, to_left, from_right, to_right = upper, lower, left_1, left_2, right_1, right_2
        else:
            y_from, y_to, from_left, to_left, from_right, to_right = lower, bottom, left_2, left_3, right_2, right_3
        if y_to <= y_from:
            continue
        left_slope = (to_left - from_left) / (y_to - y_from)
        right_slope = (to_right - from_right) / (y_to - y_from)
        first_col = int_of(math.floor(from_left))
        covered_0 = int_of(math.ceil(from_left))
        covered_1 = int_of(math.floor(from_right))
        if left_slope == 0.0 and right_slope == 0.0 and covered_0 < covered_1:
            # upright sides (a side face's texel, between its slanted top and bottom): every row
            # of the piece has the same columns and shares, the edges' as ``_mean_share`` has them
            left_share = 1.0 - min_of(max_of(from_left - first_col, 0.0), 1.0) if first_col < covered_0 else 0.0
            right_share = min_of(max_of(from_right - covered_1, 0.0), 1.0)
            shares = (covered_1 - covered_0) + left_share + right_share
            at_left = np.uint64(first_col)
            at_right = np.uint64(covered_1)
            for row in range(int_of(math.floor(y_from)), int_of(math.floor(y_to)) + 1):
                ya = max_of(float(row), y_from)
                yb = min_of(row + 1.0, y_to)
                if yb <= ya:
                    continue
                piece_w = (yb - ya) * row_weight[row]
                at_row = np.uint64(row)
                row_red, row_green, row_blue = _run_rgb(pano, row, covered_0, covered_1)
                red += piece_w * (row_red + left_share * pano[at_row, at_left, np.uint64(0)]
                                  + right_share * pano[at_row, at_right, np.uint64(0)])
                green += piece_w * (row_green + left_share * pano[at_row, at_left, np.uint64(1)]
                                    + right_share * pano[at_row, at_right, np.uint64(1)])
                blue += piece_w * (row_blue + left_share * pano[at_row, at_left, np.uint64(2)]
                                   + right_share * pano[at_row, at_right, np.uint64(2)])
                total += piece_w * shares
            continue
        for row in range(int_of(math.floor(y_from)), int_of(math.floor(y_to)) + 1):
            ya = max_of(float(row), y_from)
            yb = min_of(row + 1.0, y_to)
            if yb <= ya:
                continue
            (left0, left1, right0, right1, inverse_left, inverse_right, left_end, right_start, covered_0,
             covered_1) = _piece_row(ya, yb, y_from, from_left, from_right, left_slope, right_slope)
            piece_w = (yb - ya) * row_weight[row]
            first_col = int_of(math.floor(min_of(left0, left1)))
            last_col = int_of(math.floor(max_of(right0, right1)))
            at_row = np.uint64(row)
            if covered_0 >= covered_1:
                # a narrow piece: each column's share from both edges
                for col in range(first_col, last_col + 1):
                    share = 1.0 if col + 1.0 <= right_start else _mean_share(right0, right1, inverse_right, col)
                    if col < left_end:
                        share -= _mean_share(left0, left1, inverse_left, col)
                    if share > 0.0:
                        weight = piece_w * share
                        red += weight * pano[at_row, np.uint64(col), np.uint64(0)]
                        green += weight * pano[at_row, np.uint64(col), np.uint64(1)]
                        blue += weight * pano[at_row, np.uint64(col), np.uint64(2)]
                        total += weight
                continue
            # left of the covered columns the right edge is past every column's right side, and
            # right of them the left edge short of every column's left side; the row's shares
            # summed before its weight (one multiply a row, and the adds of a row their own chain)
            row_red, row_green, row_blue = _run_rgb(pano, row, covered_0, covered_1)
            shares = float(covered_1 - covered_0)
            for col in range(first_col, covered_0):
                share = max_of(1.0 - _mean_share(left0, left1, inverse_left, col), 0.0)
                row_red += share * pano[at_row, np.uint64(col), np.uint64(0)]
                row_green += share * pano[at_row, np.uint64(col), np.uint64(1)]
                row_blue += share * pano[at_row, np.uint64(col), np.uint64(2)]
                shares += share
            for col in range(covered_1, last_col + 1):
                share = max_of(_mean_share(right0, right1, inverse_right, col), 0.0)
                row_red += share * pano[at_row, np.uint64(col), np.uint64(0)]
                row_green += share * pano[at_row, np.uint64(col), np.uint64(1)]
                row_blue += share * pano[at_row, np.uint64(col), np.uint64(2)]
                shares += share
            red += piece_w * row_red
            green += piece_w * row_green
            blue += piece_w * row_blue
            total += piece_w * shares
    out[0] = red
    out[1] = green
    out[2] = blue
    return total


@numba.njit(cache=True, inline="always")
def _footprint_corners(major, axis_u, axis_v, face, a, b, half, u_sign, height, width, x_c, y_c):
    """``(ok, corners)``: the texel's footprint at ``(x_c, y_c)`` in pixels, its parallelogram
    (``_parallelogram``) or near a pole or a cube corner its exact quadrilateral
    (``_footprint_quad``), ``(x0, y0, ..., x3, y3)`` around it; ``ok`` False near a pole, where
    neither stands in for it."""
    ok, ax, ay, bx, by, reach_y = _parallelogram(major, axis_u, axis_v, face, a, b, half, u_sign, height, width,
                                                 y_c)
    if not ok:
        return False, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    quad, corners = _footprint_quad(major, axis_u, axis_v, face, a, b, half, u_sign, height, width, x_c, y_c,
                                    reach_y)
    if not quad:
        # the parallelogram x_c + s a + t b, |s|, |t| <= 1/2, corner by corner around it
        corners = (x_c - 0.5 * ax - 0.5 * bx, y_c - 0.5 * ay - 0.5 * by, x_c + 0.5 * ax - 0.5 * bx,
                   y_c + 0.5 * ay - 0.5 * by, x_c + 0.5 * ax + 0.5 * bx, y_c + 0.5 * ay + 0.5 * by,
                   x_c - 0.5 * ax + 0.5 * bx, y_c - 0.5 * ay + 0.5 * by)
    return True, corners


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _footprint_sum(pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c, out, entries,
                   window_mode):
    """``_footprint_mean`` and ``_footprint_window`` in one function (two cost a first run's
    lane 0.3 s more to compile): ``(code, total)``, the code 1 for a mean into ``out`` (0 where
    none), or with ``window_mode`` 1 the window's record, its unnormalised weights in ``out``."""
    height, width, channels = pano.shape
    ok, corners = _footprint_corners(major, axis_u, axis_v, face, a, b, half, u_sign, height, width, x_c, y_c)
    if not ok:
        return (np.int64(FOOTPRINT_POLE) if window_mode else np.int64(0)), 0.0
    if window_mode:
        row_0 = int_of(math.floor(min_of(corners[1], corners[3], corners[5], corners[7])))
        column_0 = int_of(math.floor(min_of(corners[0], corners[2], corners[4], corners[6])))
        if row_0 < 0 or row_0 + FOOTPRINT_WINDOW > height or column_0 < 0 or column_0 + FOOTPRINT_WINDOW > width:
            return np.int64(FOOTPRINT_GENERAL), 0.0
        total = _quadrilateral_sum(pano, row_weight, corners, out, row_0, column_0, entries)
        if not total > 0.0:
            return np.int64(FOOTPRINT_GENERAL), 0.0
        return np.int64(row_0 * width + column_0), total
    # -height, not a literal -1, which numba would compile a specialisation of its own for
    total = _quadrilateral_sum(pano, row_weight, corners, out, -height, -width, entries)
    if not total > 0.0:
        return np.int64(0), 0.0
    if entries.shape[0] > 0:
        _add_entry(entries, LIST_FOOTPRINT_TOTAL, total)
    for c in range(channels):
        out[c] /= total
    return np.int64(1), total


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _tall_footprint_mean(pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c, out):
    """``_footprint_mean`` of a tall texel's first pass (an RGB panorama, no weight list), its
    sums by ``_quadrilateral_runs`` where the footprint lies within the panorama's columns and
    rows: the same overlaps, other roundings.  Linked into the first pass only for bakes that
    have such texels (``link_tall_sums``): its compile is theirs alone."""
    height, width, channels = pano.shape
    ok, corners = _footprint_corners(major, axis_u, axis_v, face, a, b, half, u_sign, height, width, x_c, y_c)
    if not ok:
        return False
    if not (channels == 3 and out.shape[0] >= 3 and min_of(corners[0], corners[2], corners[4], corners[6]) >= 0.0
            and max_of(corners[0], corners[2], corners[4], corners[6]) < width
            and min_of(corners[1], corners[3], corners[5], corners[7]) >= 0.0
            and max_of(corners[1], corners[3], corners[5], corners[7]) < height):
        # across the u = 0/1 seam: the columns wrap, as ``_quadrilateral_sum``'s do
        code, _ = _call_footprint_sum((pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c,
                                       out, out[:0], np.int64(0)))
        return code == 1
    total = _quadrilateral_runs(pano, row_weight, corners, out)
    if not total > 0.0:
        return False
    for c in range(3):
        out[c] /= total
    return True


@numba.njit(cache=True, inline="always")
def _footprint_mean(pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c, acc, entries):
    """Mean over the texel's footprint (``_parallelogram``, or near a pole ``_footprint_quad``),
    each pixel weighted by its exact overlap and its row's solid angle (``_quadrilateral_sum``).

    ``(x_c, y_c)`` is the footprint's centre in pixels and ``u_sign`` the sign of du/dphi for
    phi = atan2(x, z).  Returns False (``acc`` untouched) near a pole, where a parallelogram
    is not a fair stand-in for the footprint.  With a non-empty weight list ``entries``
    (``_add_entry``), the pixels' weights and the total are appended to it as well.
    """
    # np.int64: a literal would make each mode a specialisation of its own
    code, _ = _call_footprint_sum((pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c, acc,
                                   entries, np.int64(0)))
    return code == 1


@numba.njit(cache=True, inline="always")
def _footprint_window(pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c, window,
                      weights):
    """``_footprint_mean``'s weights where the footprint lies within FOOTPRINT_WINDOW x
    FOOTPRINT_WINDOW pixels of one side of the u = 0/1 seam: into ``weights`` (float32, each
    pixel's share, row by row), for ``_windowed_rgb``; ``window`` is float64 scratch of the
    same size.  Returns the first pixel's index, FOOTPRINT_GENERAL where the footprint needs
    ``_footprint_mean`` and FOOTPRINT_POLE where it is near a pole (``_footprint_mean`` fails
    there)."""
    # an empty slice of the window: no weight list, and no array of another type to compile for
    record, total = _call_footprint_sum((pano, row_weight, major, axis_u, axis_v, face, a, b, half, u_sign, x_c, y_c,
                                         window, window[:0], np.int64(1)))
    if record < np.int64(FOOTPRINT_GENERAL):
        for k in range(FOOTPRINT_WINDOW * FOOTPRINT_WINDOW):
            weights[k] = np.float32(window[k] / total)
    return np.uint32(record)


def _pixel_lanes(builder, flat_array, base, size):
    """(Intrinsics' code.) The four float32 lanes from ``flat_array``'s value ``base`` on (a
    pixel's red, green and blue and the next pixel's red), a vector load, but at the last
    pixel, whose three channels come alone (0 in the fourth lane): nothing past the array."""
    from llvmlite import ir

    four = ir.VectorType(ir.FloatType(), 4)
    index, word = ir.IntType(64), ir.IntType(32)
    lanes = cgutils.alloca_once_value(builder, ir.Constant(four, [0.0] * 4))
    with builder.if_else(builder.icmp_signed("<", builder.add(base, index(3)), size), likely=True) as (within, last):
        with within:
            builder.store(builder.load(builder.bitcast(builder.gep(flat_array.data, [base]), four.as_pointer()),
                                       align=4), lanes)
        with last:
            loaded = ir.Constant(four, [0.0] * 4)
            for lane in range(3):
                channel = builder.load(builder.gep(flat_array.data, [builder.add(base, index(lane))]))
                loaded = builder.insert_element(loaded, channel, word(lane))
            builder.store(loaded, lanes)
    return builder.load(lanes)


@intrinsic
def _window_sums(typingctx, flat, top, stride, weights):
    """The sums of ``_windowed_rgb``: red, green and blue times the window's float32 ``weights``
    and the weights' own sum, all in float64, over the float32 RGB pixels ``flat`` from index
    ``top``, ``stride`` values a row.  In vector registers, a pixel's three channels (and the next
    pixel's red, but at the last pixel) in one load, each lane operation for operation as
    numba's scalar code of the same sums, so the same bytes; a zero weight's terms are added
    too, exactly nothing with finite pixels (the sums start at +0)."""
    if not (isinstance(flat, types.Array) and flat.ndim == 1 and flat.layout == "C" and flat.dtype == types.float32
            and isinstance(weights, types.Array) and weights.ndim == 1 and weights.dtype == types.float32
            and all(isinstance(value, types.Integer) for value in (top, stride))):
        return None

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        flat_array, weight_array = (context.make_array(signature.args[k])(context, builder, args[k]) for k in (0, 3))
        first, step = (context.cast(builder, value, kind, types.int64)
                       for value, kind in zip(args[1:3], signature.args[1:3]))
        double, index, word = ir.DoubleType(), ir.IntType(64), ir.IntType(32)
        quad = ir.VectorType(double, 4)
        zeros = ir.Constant(quad, [0.0] * 4)
        size = builder.extract_value(flat_array.shape, 0)
        sums = cgutils.alloca_once_value(builder, zeros)
        weight_sum = cgutils.alloca_once_value(builder, double(0.0))
        with cgutils.for_range(builder, index(FOOTPRINT_WINDOW * FOOTPRINT_WINDOW)) as loop:
            weight = builder.fpext(builder.load(builder.gep(weight_array.data, [loop.index])), double)
            builder.store(builder.fadd(builder.load(weight_sum), weight), weight_sum)
            row = builder.udiv(loop.index, index(FOOTPRINT_WINDOW))
            column = builder.urem(loop.index, index(FOOTPRINT_WINDOW))
            base = builder.add(first, builder.add(builder.mul(row, step), builder.mul(column, index(3))))
            term = builder.fmul(_splat(builder, weight, 4), builder.fpext(_pixel_lanes(builder, flat_array, base, size), quad))
            builder.store(builder.fadd(builder.load(sums), term), sums)
        result = builder.load(sums)
        values = [builder.extract_element(result, word(lane)) for lane in range(3)] + [builder.load(weight_sum)]
        return context.make_tuple(builder, signature.return_type, values)

    return types.UniTuple(types.float64, 4)(flat, top, stride, weights), codegen


@numba.njit(cache=True, inline="always")
def _windowed_rgb(flat, top, stride, weights, out, face, j, i):
    """The window's mean of red, green and blue from its weights (``_footprint_window``), over
    the weights as stored, so a flat window stays flat to the bit; in float64 as
    ``_footprint_mean``'s, so pixels near float32's limit cannot overflow it, and never negative
    where the pixels are not.  The three sums and the weights' in registers, side by side."""
    red, green, blue, weight_sum = _window_sums(flat, top, stride, weights)
    out[face, j, i, 0] = red / weight_sum
    out[face, j, i, 1] = green / weight_sum
    out[face, j, i, 2] = blue / weight_sum


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _split_footprint_mean(pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half, u_sign, u_shift,
                          k_first, k_last, acc, scratch, entries):
    """Mean over k x k sub-texels' parallelograms (``_footprint_mean``), each weighted by its solid
    angle, for the smallest k from ``k_first`` to ``k_last`` whose sub-texels are all far enough from
    the pole; False (``acc`` undefined) when even the finest split is too near it.  With a
    non-empty weight list ``entries`` (``_add_entry``), the pixels' weights and the steps are
    appended to it as well (none are, on False).

    A parallelogram stands in for a footprint when the texel is small against its distance from
    the pole, so halving the texel halves the distance it needs: most texels too near for one
    parallelogram are a few of their sizes away, where four or nine suffice."""
    height, width, channels = pano.shape
    listing = entries.shape[0] > 0
    start = entries[0] if listing else 0.0
    for k in range(k_first, k_last + 1):
        step = 2.0 * half / k
        for c in range(channels):
            acc[c] = 0.0
        if listing:
            # a split that failed leaves nothing behind
            entries[0] = start
        weight_sum = 0.0
        for sub in range(k * k):
            b = b0 - half + (sub // k + 0.5) * step
            a = a0 - half + (sub % k + 0.5) * step
            u, v = _plane_uv(preset, major, axis_u, axis_v, u_shift, face, a, b)
            if not _footprint_mean(pano, row_weight, major, axis_u, axis_v, face, a, b, 0.5 * step, u_sign,
                                   u * width, v * height, scratch, entries):
                break
            omega = _small_square_solid_angle(a, b, step)
            if listing:
                _add_entry(entries, LIST_OMEGA, omega)
            for c in range(channels):
                acc[c] += omega * scratch[c]
            weight_sum += omega
        else:
            if listing:
                _add_entry(entries, LIST_END, weight_sum)
            for c in range(channels):
                acc[c] /= weight_sum
            return True
    if listing:
        entries[0] = start
    return False


@numba.njit(cache=True, inline="always")
def _pole_split(rows, reduction, concentrated):
    """Sub-texels a side and the boxes' smallest extent for a texel reaching within POLE_ROWS
    of a pole, split in the first pass (finer where its rings of rows hold a concentration)."""
    sub_rows = POLE_SUB_ROWS if concentrated else POLE_SMOOTH_SUB_ROWS
    k = min_of(max_of(int_of(math.ceil(rows * reduction / sub_rows)), 2), MAX_SUBTEXELS)
    return k, (1e-6 if rows >= REFINE_MIN_ROWS else 1.0)


@numba.njit(cache=True, inline="always")
def _parallelogram_split(half):
    """Sub-texels a side for a refined texel too large for one parallelogram: the fewest whose
    parallelograms are at most REFINED_FOOTPRINT_MAX_HALF, or MAX_REFINED_FOOTPRINT_SPLIT + 1 for
    a texel within that size (one too near a pole for its parallelogram: sub-texel boxes)."""
    if half <= REFINED_FOOTPRINT_MAX_HALF:
        return MAX_REFINED_FOOTPRINT_SPLIT + 1
    return int_of(math.ceil(half / REFINED_FOOTPRINT_MAX_HALF - 1e-9))


@numba.njit(cache=True, inline="always")
def _refine_split(refine, reduction, rows, ringed):
    """Sub-texels a side of a refined texel that no parallelogram stands in for (``rows`` are
    the shrunk panorama's: sub-texels keep their height in the input's rows).  Near a pole
    (``ringed``, ``_ringed``) at most RING_SUB_ROWS tall."""
    per_row = max_of(refine, 1.0 / RING_SUB_ROWS) if ringed else refine
    return min_of(max_of(int_of(math.ceil(per_row * reduction * rows)), 2), MAX_SUBTEXELS)


@numba.njit(cache=True, inline="always")
def _pole_split_sums(pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half, rows, reduction,
                     concentrated, u_shift, acc, scratch, entries):
    """The first pass's mean of a texel reaching within POLE_ROWS of a pole (``_pole_split``)
    into ``acc``, or with a non-empty ``entries`` its weight list (``_add_entry``); False where
    the list would be longer than ``entries`` holds."""
    listing = entries.shape[0] > 0
    if listing:
        entries[0] = 0.0
    k, minimum = _pole_split(rows, reduction, concentrated)
    _call_split_texel((pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half, k, u_shift, minimum, acc,
                       scratch, entries))
    return not listing or entries[0] > 0.0


@numba.njit(cache=True, inline="always")
def _refined_sums(pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half, u_sign, u_shift, x_c, y_c,
                  record, refine, reduction, rows, ringed, acc, scratch, entries):
    """The refined mean of a texel whose footprint has no window (``record`` FOOTPRINT_GENERAL
    or FOOTPRINT_POLE) into ``acc``: its parallelogram, or its sub-texels' parallelograms, or
    sub-texel boxes (``ringed``: ``_refine_split``).  With a non-empty ``entries``, its weight list
    (``_add_entry``) too; False where that would be longer than ``entries`` holds."""
    listing = entries.shape[0] > 0
    if listing:
        entries[0] = 0.0
    if record != FOOTPRINT_POLE and _footprint_mean(pano, row_weight, major, axis_u, axis_v, face, a0, b0, half,
                                                    u_sign, x_c, y_c, acc, entries):
        if listing:
            # one parallelogram's mean: times a weight of 1 over a weight sum of 1, exactly itself
            _add_entry(entries, LIST_OMEGA, 1.0)
            _add_entry(entries, LIST_END, 1.0)
        return not listing or entries[0] > 0.0
    if listing:
        entries[0] = 0.0
    if _call_split_footprint_mean((pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half, u_sign, u_shift,
                                   np.int64(2), np.int64(MAX_FOOTPRINT_SPLIT), acc, scratch, entries)):
        return not listing or entries[0] > 0.0
    if listing:
        entries[0] = 0.0
    _call_split_texel((pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half,
                       _refine_split(refine, reduction, rows, ringed), u_shift, 1e-6, acc, scratch, entries))
    return not listing or entries[0] > 0.0


@numba.njit(cache=True, inline="always")
def _tabulated(pole_slots, face, row, i):
    """Whether the pole tables hold some kind of the texel (``_pole_mean``)."""
    return pole_slots.shape[0] > 0 and pole_slots[face, row, i] != POLE_NONE


@intrinsic
def _listed_rgb(typingctx, pixels, weights, flat, begin, end):
    """Red, green and blue (float64) of weight list entries ``begin`` to ``end`` (``_pole_mean``)
    over the float32 RGB pixels ``flat``: in vector registers, a pixel's three channels (and the
    next pixel's red, but at the last pixel) in one load, each lane operation for operation as
    numba's scalar code of the same steps, so the same bytes.  The scalar loop spent about 25
    instructions an entry (1.5x the time, by hand, on a real sky's pole tables)."""
    if not (isinstance(flat, types.Array) and flat.ndim == 1 and flat.layout == "C" and flat.dtype == types.float32
            and isinstance(pixels, types.Array) and pixels.dtype == types.int32 and pixels.ndim == 1
            and isinstance(weights, types.Array) and weights.dtype == types.float64 and weights.ndim == 1
            and all(isinstance(v, types.Integer) for v in (begin, end))):
        return None

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        pixel_array, weight_array, flat_array = (context.make_array(kind)(context, builder, value)
                                                 for kind, value in zip(signature.args[:3], args[:3]))
        first, last = (context.cast(builder, value, kind, types.int64)
                       for value, kind in zip(args[3:], signature.args[3:]))
        double, index, word, flag = ir.DoubleType(), ir.IntType(64), ir.IntType(32), ir.IntType(1)
        quad = ir.VectorType(double, 4)
        zeros = ir.Constant(quad, [0.0] * 4)

        def is_step(pixel, step):
            return builder.icmp_signed("==", pixel, word(int(step)))

        # the steps' state, as _pole_mean's scalars: the part summed since the last OMEGA, the
        # texel's value, the box's total weight, and whether the part is a mean already
        part = cgutils.alloca_once_value(builder, zeros)
        value = cgutils.alloca_once_value(builder, zeros)
        total = cgutils.alloca_once_value(builder, double(1.0))
        divided = cgutils.alloca_once_value(builder, flag(0))
        size = builder.extract_value(flat_array.shape, 0)
        with cgutils.for_range_slice(builder, first, last, index(1), inc=True) as (k, _):
            pixel = builder.load(builder.gep(pixel_array.data, [k]))
            weight = builder.load(builder.gep(weight_array.data, [k]))
            with builder.if_else(builder.icmp_signed(">=", pixel, word(0)), likely=True) as (on_pixel, on_step):
                with on_pixel:
                    base = builder.mul(builder.sext(pixel, index), index(3))
                    lanes = _pixel_lanes(builder, flat_array, base, size)
                    term = builder.fmul(_splat(builder, weight, 4), builder.fpext(lanes, quad))
                    builder.store(builder.fadd(builder.load(part), term), part)
                with on_step:
                    with builder.if_then(is_step(pixel, LIST_BOX_TOTAL)):
                        builder.store(weight, total)
                        builder.store(flag(0), divided)
                    with builder.if_then(is_step(pixel, LIST_FOOTPRINT_TOTAL)):
                        builder.store(builder.fdiv(builder.load(part), _splat(builder, weight, 4)), part)
                        builder.store(flag(1), divided)
                    with builder.if_then(is_step(pixel, LIST_OMEGA)):
                        weighted = builder.fmul(_splat(builder, weight, 4), builder.load(part))
                        undivided = builder.fdiv(weighted, _splat(builder, builder.load(total), 4))
                        shared = builder.select(builder.load(divided), weighted, undivided)
                        builder.store(builder.fadd(builder.load(value), shared), value)
                        builder.store(zeros, part)
                    with builder.if_then(is_step(pixel, LIST_END)):
                        builder.store(builder.fdiv(builder.load(value), _splat(builder, weight, 4)), value)
        result = builder.load(value)
        values = [builder.extract_element(result, word(lane)) for lane in range(3)]
        return context.make_tuple(builder, signature.return_type, values)

    return types.UniTuple(types.float64, 3)(pixels, weights, flat, begin, end), codegen


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _pole_mean(pole_slots, pole_offsets, pole_pixels, pole_weights, flat, channels, face, row, i, kind, acc):
    """The texel's value of ``kind`` (POLE_CONCENTRATED, POLE_SMOOTH or POLE_REFINED) from its
    weight list as tabulated (``pole_tables``) into ``acc``, operation for operation as the
    sums that listed it compute it, so the bytes are theirs; False where none is tabulated."""
    if not _tabulated(pole_slots, face, row, i):
        return False
    slot = np.int64(pole_slots[face, row, i]) + kind
    begin = pole_offsets[slot]
    end = pole_offsets[slot + 1]
    if begin == end:
        return False
    if channels == 3:
        # the three channels in one pass, as _listed_channel takes each: the same bytes
        acc[0], acc[1], acc[2] = _listed_rgb(pole_pixels, pole_weights, flat, begin, end)
        return True
    for c in range(channels):
        acc[c] = _listed_channel(pole_pixels, pole_weights, flat, channels, c, begin, end)
    return True


@numba.njit(cache=True, inline="always")
def _listed_channel(pole_pixels, pole_weights, flat, channels, c, begin, end):
    """Channel ``c``'s mean over list entries ``begin`` to ``end`` (``_pole_mean``), one channel
    a pass with its sums in registers: through arrays indexed by channel, each term's add
    waited for the last one's store (half of the reader's time)."""
    value = 0.0
    part = 0.0
    total = 1.0
    divided = False
    for k in range(begin, end):
        pixel = pole_pixels[k]
        weight = pole_weights[k]
        if pixel >= 0:
            part += weight * flat[np.int64(pixel) * channels + c]
        elif pixel == LIST_BOX_TOTAL:
            total = weight
            divided = False
        elif pixel == LIST_FOOTPRINT_TOTAL:
            # a parallelogram's mean is taken before its weight (``_split_footprint_mean``)
            part /= weight
            divided = True
        elif pixel == LIST_OMEGA:
            value += weight * part if divided else weight * part / total
            part = 0.0
        else:
            value /= weight
    return value


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _prefetch_footprint(flat, boxes, face, band_row, i, u_shift, height, width, channels):
    """Ask for the cache lines of texel ``(band_row, i)``'s box (``_jit.prefetch``), each row's
    first, middle and last: a line is 16 float32, a 10-pixel row's three, and the CPU's own
    prefetcher follows on in wider ones.  A tile's next texel row comes a tile's width of texels
    later, time enough for memory.  Called through a cell (``link_prefetch``): inlined, it made
    every first run compile 0.12 s more of ``_area_tile``; now the first bake of a panorama that
    large compiles it (or the second process of a first run, last, or ``texbake warmup``)."""
    x_centre, y0, y1, width_px, _ = _decode_box(boxes, face, band_row, i, u_shift, width)
    first = int_of(x_centre - 0.5 * width_px) - 1
    last = int_of(x_centre + 0.5 * width_px) + 1
    if width_px > PREFETCH_MAX_COLUMNS or first < 0 or last >= width:
        return
    end = np.uint64((last - first) * channels)
    for row in range(int_of(y0), min_of(int_of(y1) + 1, height)):
        start = np.uint64(row * width + first) * np.uint64(channels)
        prefetch(flat, start)
        prefetch(flat, start + end // np.uint64(2))
        prefetch(flat, start + end)


@vectorized
@numba.njit(cache=True, **BORROWS_ARRAYS)
def _area_tile(pano, pano_flat, row_weight, block_max, block_min, bright, size, preset, major, axis_u, axis_v, scale,
               offset, half, boxes, pixels, weights, pole_slots, pole_offsets, pole_pixels, pole_weights, u_shift,
               u_sign, reduction, reach, pass_options, face, row0, j_start, i_start, acc, scratch, lanes, exact,
               out):
    """First pass over one tile of an RGB panorama; marks in ``exact`` the texels that need no
    refinement.

    Rows ``j`` are the face's; the tables hold a band of them from ``row0``.  A texel split at a
    pole is read from the pole tables where they hold it (``pole_tables``: the same bytes).  With
    PREFETCH_TEXELS in ``pass_options`` the pixels of the texel below are asked for
    (``_prefetch_footprint``), and with TALL_RUNS tall texels are summed by
    ``_tall_footprint_mean``."""
    height, width, channels = pano.shape
    no_entries = acc[:0]
    j_stop = min_of(size, j_start + TILE)
    i_stop = min_of(size, i_start + TILE)
    for j in range(j_start, j_stop):
        b0 = j * scale + offset
        below = pass_options & PREFETCH_TEXELS != 0 and j + 1 < j_stop
        later_row = min_of(j + PLAN_PREFETCH_ROWS, j_stop - 1) - row0
        for i in range(i_start, i_stop):
            if below:
                # a planned texel's rows here, another's box through the cell (an inlined box
                # took 0.12 s more to compile, and a call costs as much as a planned texel)
                pixel = pixels[face, j + 1 - row0, i]
                if pixel == GENERAL_PIXEL:
                    _call_prefetch_footprint((pano_flat, boxes, face, j + 1 - row0, i, u_shift, height, width,
                                              channels))
                else:
                    top = np.uint64(pixel & PLANNED_INDEX) * np.uint64(channels)
                    prefetch(pano_flat, top)
                    prefetch(pano_flat, top + np.uint64((width + 3) * channels))
            later_pixel = pixels[face, later_row, i]
            if later_pixel != GENERAL_PIXEL:
                later_top = np.uint64(later_pixel & PLANNED_INDEX) * np.uint64(channels)
                prefetch(pano_flat, later_top)
                prefetch(pano_flat, later_top + np.uint64(width * channels))
            pixel = pixels[face, j - row0, i]
            if pixel != GENERAL_PIXEL and pixel >= WIDE_PLAN:
                top = np.uint64(pixel ^ WIDE_PLAN) * np.uint64(channels)
                column_1 = weights[face, j - row0, i, 0]
                column_2 = weights[face, j - row0, i, 1]
                column_3 = weights[face, j - row0, i, 2]
                row_1 = weights[face, j - row0, i, 3]
                row_2 = weights[face, j - row0, i, 4]
                _planned_wide_box_lanes(pano_flat, top, np.uint64(width * 3), column_1, column_2, column_3, row_1,
                                        row_2, lanes)
                if _stored_in_range(lanes, out, face, j, i):
                    continue
            elif pixel != GENERAL_PIXEL and pixel >= BROAD_PLAN:
                top = np.uint64(pixel ^ BROAD_PLAN) * np.uint64(channels)
                lanes[0], lanes[1], lanes[2], lanes[3] = _broad_box_lanes(
                    pano_flat, top, np.uint64(width * 3), weights[face, j - row0, i, 0], weights[face, j - row0, i, 1],
                    weights[face, j - row0, i, 2], weights[face, j - row0, i, 3], weights[face, j - row0, i, 4])
                if _stored_in_range(lanes, out, face, j, i):
                    continue
            elif pixel != GENERAL_PIXEL:
                # the common case, planned: a box within 3 x 2 pixels, weights precomputed
                top = np.uint64(pixel) * np.uint64(channels)
                bottom = top + np.uint64(width * channels)
                column_0 = weights[face, j - row0, i, 0]
                column_1 = weights[face, j - row0, i, 1]
                column_2 = np.float32(1.0) - column_0 - column_1
                lower = weights[face, j - row0, i, 2]
                _planned_box_lanes(pano_flat, top, bottom, column_0, column_1, column_2, lower, lanes)
                if _stored_in_range(lanes, out, face, j, i):
                    continue
                # pixels near float32's limit overflowed the float32 sums: sum this box in float64
            a0 = i * scale + offset
            x_centre, y0, y1, width_px, split = _decode_box(boxes, face, j - row0, i, u_shift, width)
            x0 = x_centre - 0.5 * width_px
            x1 = x0 + width_px
            first = int_of(math.floor(x0))
            last = int_of(math.floor(x1))
            pole_split = split and _near_pole(major, face, a0, b0, half, reach)
            if split and not pole_split and half <= TALL_FOOTPRINT_MAX_HALF and (_call_tall_footprint_mean((
                    pano, row_weight, major, axis_u, axis_v, face, a0, b0, half, u_sign, x_centre, 0.5 * (y0 + y1),
                    acc)) if pass_options & TALL_RUNS else _footprint_mean(
                    pano, row_weight, major, axis_u, axis_v, face, a0, b0, half, u_sign, x_centre,
                    0.5 * (y0 + y1), acc, no_entries)):
                # a tall texel's parallelogram is exact where sub-texel boxes only approach it,
                # and it needs no refinement
                exact[j - j_start, i - i_start] = True
            elif pole_split:
                concentrated = _ring_concentrated(block_max, block_min, y0, y1, bright)
                # (the reader is linked only where there are tables: ``link_pole_reader``)
                if not (_tabulated(pole_slots, face, j - row0, i) and _call_pole_mean((
                        pole_slots, pole_offsets, pole_pixels, pole_weights, pano_flat, channels, face, j - row0, i,
                        POLE_CONCENTRATED if concentrated else POLE_SMOOTH, acc))):
                    _pole_split_sums(pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half,
                                     _texel_rows(a0, b0, half, height), reduction, concentrated, u_shift, acc, scratch,
                                     no_entries)
            elif split:
                k = min_of(int_of(math.ceil(_texel_rows(a0, b0, half, height) / SPLIT_TARGET_ROWS)), MAX_SUBTEXELS)
                _call_split_texel((pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half, k, u_shift,
                                   1.0, acc, scratch, no_entries))
            elif first >= 0 and last < width and (last < width - 1 or y1 <= height - 1):
                # the common case, inline: no wrap, so each row is a partial first pixel,
                # whole pixels and a partial last pixel (the same weights in every row); in
                # four lanes, as a planned box (``_planned_box_lanes``), the fourth reading past
                # the box's last pixel: never past the panorama's, as the test above makes sure
                if last == first:
                    w_first = x1 - x0
                    w_last = 0.0
                else:
                    w_first = first + 1.0 - x0
                    w_last = x1 - last
                red = green = blue = dropped = 0.0
                total = 0.0
                row = min_of(int_of(y0), height - 1)
                while row < height and row < y1:
                    row_w = (min_of(y1, row + 1.0) - max_of(y0, float(row))) * row_weight[row]
                    # unsigned indices, as the plan's: a signed one costs each of the four loads
                    # its own test for a negative index, and the four no longer make one vector load
                    at = np.uint64(row * width + first) * np.uint64(3)
                    row_red = w_first * pano_flat[at]
                    row_green = w_first * pano_flat[at + np.uint64(1)]
                    row_blue = w_first * pano_flat[at + np.uint64(2)]
                    row_dropped = w_first * pano_flat[at + np.uint64(3)]
                    for col in range(first + 1, last):
                        at = np.uint64(row * width + col) * np.uint64(3)
                        row_red += pano_flat[at]
                        row_green += pano_flat[at + np.uint64(1)]
                        row_blue += pano_flat[at + np.uint64(2)]
                        row_dropped += pano_flat[at + np.uint64(3)]
                    if w_last > 0.0:
                        at = np.uint64(row * width + last) * np.uint64(3)
                        row_red += w_last * pano_flat[at]
                        row_green += w_last * pano_flat[at + np.uint64(1)]
                        row_blue += w_last * pano_flat[at + np.uint64(2)]
                        row_dropped += w_last * pano_flat[at + np.uint64(3)]
                    red += row_w * row_red
                    green += row_w * row_green
                    blue += row_w * row_blue
                    dropped += row_w * row_dropped
                    total += row_w
                    row += 1
                total *= x1 - x0
                # all four stored, or LLVM drops the fourth lane and the vectorizer the other three
                lanes[0] = red / total
                lanes[1] = green / total
                lanes[2] = blue / total
                lanes[3] = dropped / total
                for c in range(3):
                    out[face, j, i, c] = lanes[c]
                continue
            else:
                for c in range(channels):
                    acc[c] = 0.0
                # float64 arguments, as _split_texel's: one specialisation of _box_sum, not two
                total = _box_sum(pano, row_weight, x_centre, np.float64(y0), np.float64(y1), np.float64(width_px),
                                 acc, no_entries)
                for c in range(channels):
                    acc[c] /= total
            for c in range(channels):
                out[face, j, i, c] = acc[c]


@numba.njit(cache=True, **BORROWS_ARRAYS)
def _refine_tile(pano, pano_flat, row_weight, block_max, block_min, block_flag, flag_blocks, preset, major, axis_u,
                 axis_v, scale, offset, half, boxes, footprints, footprint_weights, pole_slots, pole_offsets,
                 pole_pixels, pole_weights, u_shift, u_sign, refine, reduction, bright, reach, face, row0, j_start,
                 i_start, j_stop, i_stop, acc, scratch, window, texel_weights, exact, out):
    """Refinement of one tile's texels next to a bright source, over the first pass's values
    (an RGB panorama, as ``_area_tile``'s).

    ``footprints`` and ``footprint_weights`` (``footprint_tables``) keep the footprint
    windows of the band's texels between bakes, filled as texels are first refined; empty,
    each is made anew in ``texel_weights``.  ``flag_blocks`` is the plan's (``area_plan``): a
    texel that names a block whose flag is down is not refined (an empty ``flag_blocks`` names
    none).  A texel whose footprint has no window (too near a pole for one parallelogram, or
    too wide) is read from the pole tables where they hold it (``pole_tables``: the same
    bytes)."""
    height, width, channels = pano.shape
    no_entries = acc[:0]
    block_flag_flat = block_flag.reshape(-1)
    named = flag_blocks.shape[0] > 0
    kept = footprints.shape[0] > 0
    for j in range(j_start, j_stop):
        b0 = j * scale + offset
        for i in range(i_start, i_stop):
            if exact[j - j_start, i - i_start]:
                continue
            # most texels of a tile that passed its test fail their own: those whose test is one
            # block's flag, the plan names (``_area_plan``), and they end here
            block = flag_blocks[face, j - row0, i] if named else NO_FLAG_BLOCK
            if block != NO_FLAG_BLOCK:
                if not block_flag_flat[block]:
                    continue
                # a window kept from an earlier bake is that of a flat texel tall enough to
                # refine, with no pole list (``_pole_weights`` lists those without a window)
                if kept and footprints[face, j - row0, i] < FOOTPRINT_GENERAL:
                    _windowed_rgb(pano_flat, np.int64(footprints[face, j - row0, i]) * 3, width * 3,
                                  footprint_weights[face, j - row0, i], out, face, j, i)
                    continue
            a0 = i * scale + offset
            x_centre, y0, y1, width_px, split = _decode_box(boxes, face, j - row0, i, u_shift, width)
            # (texels around a pole are split finer than any refinement already)
            if split and _near_pole(major, face, a0, b0, half, reach):
                continue
            ringed = _ringed(y0, y1, height)
            if ringed:
                concentrated = _ring_concentrated(block_max, block_min, y0, y1, bright)
            else:
                # (one inlined test for both kinds of face: a second copy cost 0.3 s of the
                # refinement's compile)
                grown_y0, grown_y1, grown_width = _grown_box(major, face, y0, y1, width_px)
                concentrated = _is_concentrated(block_max, block_min, block_flag, x_centre, grown_y0, grown_y1,
                                                grown_width, bright)
            if not concentrated:
                continue
            rows = _texel_rows(a0, b0, half, height)
            if rows < REFINE_MIN_ROWS:
                continue
            flat = not split and half <= FOOTPRINT_MAX_HALF
            # (the slot looked up here first: most refined texels have none, and a call passes
            # every array as words on the stack)
            if flat and _tabulated(pole_slots, face, j - row0, i) and _call_pole_mean((
                    pole_slots, pole_offsets, pole_pixels, pole_weights, pano_flat, channels, face, j - row0, i,
                    np.int64(POLE_REFINED), acc)):
                for c in range(channels):
                    out[face, j, i, c] = acc[c]
                continue
            record = FOOTPRINT_GENERAL
            weights = texel_weights
            if flat:
                record = footprints[face, j - row0, i] if kept else FOOTPRINT_UNKNOWN
                if kept:
                    weights = footprint_weights[face, j - row0, i]
                if record == FOOTPRINT_UNKNOWN:
                    record = _footprint_window(pano, row_weight, major, axis_u, axis_v, face, a0, b0, half, u_sign,
                                               x_centre, 0.5 * (y0 + y1), window, weights)
                    if kept:
                        footprints[face, j - row0, i] = record
            if record < FOOTPRINT_GENERAL:
                _windowed_rgb(pano_flat, np.int64(record) * 3, width * 3, weights, out, face, j, i)
                continue
            if flat:
                _refined_sums(pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half, u_sign, u_shift,
                              x_centre, 0.5 * (y0 + y1), record, refine, reduction, rows, ringed, acc, scratch,
                              no_entries)
            else:
                # a texel too tall or too large for one parallelogram: where it is far enough from the
                # poles for its size, its sub-texels' parallelograms (exact, a few dozen at most),
                # otherwise sub-texel boxes (refine * rows a side: a thousand and more at a face of 64)
                k = _parallelogram_split(half)
                if k > MAX_REFINED_FOOTPRINT_SPLIT or _within_heights(y0, y1, height, FLAT_POLE_RATIO) or not (
                        _call_split_footprint_mean((pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half,
                                                    u_sign, u_shift, k, max_of(k, MAX_FOOTPRINT_SPLIT), acc, scratch,
                                                    no_entries))):
                    _call_split_texel((pano, row_weight, preset, major, axis_u, axis_v, face, a0, b0, half,
                                       _refine_split(refine, reduction, rows, ringed), u_shift, 1e-6, acc, scratch,
                                       no_entries))
            for c in range(channels):
                out[face, j, i, c] = acc[c]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _area(start, stop, pano, row_weight, block_max, block_min, block_flag, size, preset, major, axis_u, axis_v, scale,
          offset, half, boxes, pixels, weights, reach_table, flag_blocks, footprints, footprint_weights, pole_slots,
          pole_offsets, pole_pixels, pole_weights, u_shift, u_sign, refine, reduction, bright, pass_options, row0, out,
          tile_entry, refine_entry, counter, acc, scratch, window, texel_weights, exact, lanes):
    height, width, channels = pano.shape
    pano_flat = pano.reshape(-1)
    reach = _pole_reach(height)
    # the tables cover rows row0 to row0 + boxes.shape[1] of each face
    tiles_y = (boxes.shape[1] + TILE - 1) // TILE
    tiles_x = (size + TILE - 1) // TILE
    # a tile at a time from the counter the threads share, up to ``stop`` (``run_tasks``'
    # ``claims``: each thread's one call spans them all, ``start`` 0)
    while True:
        task = claim(counter)
        if task >= stop:
            break
        face, tile, band_row, i_start = _tile_origin(task, tiles_y, tiles_x)
        j_start = row0 + band_row
        exact[:, :] = False
        # both tile kernels through their machine code's address (``_area_entries``): called
        # directly, numba links each into this loop and optimises and emits it a second time,
        # 1.5-2.3 s of a first run (the same bytes and speed, paired in process)
        if not call_compiled(tile_entry[0], tile_entry[1], (
                pano, pano_flat, row_weight, block_max, block_min, bright, size, preset, major, axis_u, axis_v,
                scale, offset, half, boxes, pixels, weights, pole_slots, pole_offsets, pole_pixels, pole_weights,
                u_shift, u_sign, reduction, reach, pass_options, face, row0, j_start, i_start, acc, scratch, lanes,
                exact, out)):
            raise TypeError("_area: _area_tile's entry point is for other argument types")
        j_stop = min_of(size, j_start + TILE)
        i_stop = min_of(size, i_start + TILE)
        if refine <= 0 or not _range_concentrated(block_max, block_min, reach_table[face, tile, 0],
                                                  reach_table[face, tile, 1], reach_table[face, tile, 2],
                                                  reach_table[face, tile, 3], bright):
            continue
        # a texel's own test looks at blocks within its reach, so none passes in a tile that failed
        if not call_compiled(refine_entry[0], refine_entry[1], (
                pano, pano_flat, row_weight, block_max, block_min, block_flag, flag_blocks, preset, major, axis_u,
                axis_v, scale, offset, half, boxes, footprints, footprint_weights, pole_slots, pole_offsets,
                pole_pixels, pole_weights, u_shift, u_sign, refine, reduction, bright, reach, face, row0, j_start,
                i_start, j_stop, i_stop, acc, scratch, window, texel_weights, exact, out)):
            raise TypeError("_area: _refine_tile's entry point is for other argument types")


def _area_scratch(channels: int) -> tuple:
    """``_area``'s working arrays, for one thread's ranges (``run_tasks``' ``scratch``): a
    texel's sums, a sub-texel's, a footprint window's weights in float64 and float32, a tile's
    texels that need no refinement, and a planned texel's four lanes (``_planned_box_lanes``).
    Made here, not in ``_area``: typing and lowering an allocator for each of their three types
    made ``_area``'s compile, on a first run's bake's path, 1.23-1.63 s against 0.81-0.98 s now
    (compiled alone, two runs each)."""
    return (np.empty(channels), np.empty(channels), np.empty(FOOTPRINT_WINDOW * FOOTPRINT_WINDOW),
            np.empty(FOOTPRINT_WINDOW * FOOTPRINT_WINDOW, np.float32), np.empty((TILE, TILE), np.bool_),
            np.empty(4, np.float32))


#: The tile kernels' entry points, by the kinds of ``_area``'s arrays.
_AREA_ENTRIES = {}


def _area_entries(arguments) -> tuple:
    """``_area_tile``'s and ``_refine_tile``'s entry points (``call_compiled``) for ``_area``
    called with ``arguments`` (all but its task range and those two), the kernels compiled
    or loaded from numba's cache on first need, and ``_area`` itself in between: on a first
    run the refinement is the one another process may still be compiling (``warmup``)."""
    kind = tuple(argument_kind(argument) for argument in arguments)
    entries = _AREA_ENTRIES.get(kind)
    if entries is not None:
        return entries
    (pano, row_weight, block_max, block_min, block_flag, _, _, major, axis_u, axis_v, _, _, _, boxes, pixels, weights,
     _, flag_blocks, footprints, footprint_weights, *poles, _, _, _, _, _, _, _, out) = arguments
    typeof = numba.typeof
    real, whole = numba.float64, numba.int64
    channels = pano.shape[2]
    # the types of the working arrays (``_area_scratch``) and of the flat panorama
    pano_flat = typeof(pano.reshape(-1))
    acc, _, window, texel_weights, exact, lanes = (typeof(array) for array in _area_scratch(channels))
    pano_t, row_t, max_t, min_t, flag_t = (typeof(a) for a in (pano, row_weight, block_max, block_min, block_flag))
    bases_t = tuple(typeof(a) for a in (major, axis_u, axis_v))
    poles_t = tuple(typeof(a) for a in poles)
    tile = (pano_t, pano_flat, row_t, max_t, min_t, real, whole, whole, *bases_t, real, real, real, typeof(boxes),
            typeof(pixels), typeof(weights), *poles_t, real, real, real, real, whole, whole, whole, whole, whole, acc,
            acc, lanes, exact, typeof(out))
    refine = (pano_t, pano_flat, row_t, max_t, min_t, flag_t, typeof(flag_blocks), whole, *bases_t, real, real, real,
              typeof(boxes), typeof(footprints), typeof(footprint_weights), *poles_t, real, real, real, real, real,
              real, whole, whole, whole, whole, whole, whole, acc, acc, window, texel_weights, exact, typeof(out))
    tile_entry = entry_point(_area_tile, tile)
    _area.compile(tuple(typeof(value) for value in (0, 1, *arguments, tile_entry, tile_entry, np.zeros(1, np.int64),
                                                    *_area_scratch(channels))))
    refine_entry = entry_point(_refine_tile, refine)
    # last: on a first run the other process compiles these meanwhile
    link_area_helpers(pole_reader=False)
    entries = _AREA_ENTRIES[kind] = (tile_entry, refine_entry)
    return entries


@numba.njit(cache=True, inline="always")
def _table_room(pixels, weights, needed):
    """``pixels`` and ``weights`` with room for ``needed`` entries (doubled when short)."""
    if needed <= pixels.shape[0]:
        return pixels, weights
    grown = max_of(2 * pixels.shape[0], needed)
    more_pixels = np.empty(grown, np.int32)
    more_weights = np.empty(grown, np.float64)
    # element by element: a slice assignment compiles numba's shape-error formatting (2 s)
    for k in range(pixels.shape[0]):
        more_pixels[k] = pixels[k]
        more_weights[k] = weights[k]
    return more_pixels, more_weights


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pole_weights(pano, row_weight, preset, major, axis_u, axis_v, scale, offset, half, boxes, u_shift, u_sign,
                  refine, reduction, row0, slots):
    """The weight lists of the band's pole-face texels whose sums the kernel would otherwise redo
    at every bake (``pole_tables``): fills ``slots`` and returns the slots' offsets, pixels and
    weights."""
    height, width, channels = pano.shape
    faces, rows, size = slots.shape
    reach = _pole_reach(height)
    acc = np.empty(channels)
    scratch = np.empty(channels)
    entries = np.empty(1 + 2 * MAX_LISTED_ENTRIES)
    window = np.empty(FOOTPRINT_WINDOW * FOOTPRINT_WINDOW)
    texel_weights = np.empty(FOOTPRINT_WINDOW * FOOTPRINT_WINDOW, np.float32)
    offsets = np.zeros(1 + POLE_KINDS * faces * rows * size, np.int64)
    pixels = np.empty(1 << 16, np.int32)
    weights = np.empty(1 << 16, np.float64)
    texels = 0
    for face in range(faces):
        if major[face, 1] == 0.0:
            continue
        for band_row in range(rows):
            b0 = (row0 + band_row) * scale + offset
            for i in range(size):
                if offsets[POLE_KINDS * texels] >= MAX_POLE_TABLE_ENTRIES:
                    break
                a0 = i * scale + offset
                x_centre, y0, y1, width_px, split = _decode_box(boxes, face, band_row, i, u_shift, width)
                texel_rows = _texel_rows(a0, b0, half, height)
                pole_split = split and _near_pole(major, face, a0, b0, half, reach)
                record = FOOTPRINT_UNKNOWN
                if refine > 0.0 and not split and half <= FOOTPRINT_MAX_HALF and texel_rows >= REFINE_MIN_ROWS:
                    # the kernel's own test, where the parallelogram's bounds say a window may not
                    # hold it (one it finds otherwise is only not tabulated: the same bytes)
                    y_c = 0.5 * (y0 + y1)
                    ok, ax, ay, bx, by, reach_y = _parallelogram(major, axis_u, axis_v, face, a0, b0, half, u_sign,
                                                                 height, width, y_c)
                    reach_x = 0.5 * (abs(ax) + abs(bx))
                    row_0 = math.floor(y_c - reach_y)
                    column_0 = math.floor(x_centre - reach_x)
                    if (not ok or math.floor(y_c + reach_y) - row_0 >= FOOTPRINT_WINDOW
                            or math.floor(x_centre + reach_x) - column_0 >= FOOTPRINT_WINDOW or row_0 < 0
                            or column_0 < 0 or row_0 + FOOTPRINT_WINDOW > height
                            or column_0 + FOOTPRINT_WINDOW > width):
                        record = _footprint_window(pano, row_weight, major, axis_u, axis_v, face, a0, b0, half,
                                                   u_sign, x_centre, y_c, window, texel_weights)
                listed = record == FOOTPRINT_GENERAL or record == FOOTPRINT_POLE
                if not (pole_split or listed):
                    continue
                first = POLE_KINDS * texels
                slots[face, band_row, i] = first
                for kind in range(POLE_KINDS):
                    slot = first + kind
                    offsets[slot + 1] = offsets[slot]
                    if kind == POLE_REFINED:
                        if not (listed and _refined_sums(pano, row_weight, preset, major, axis_u, axis_v, face,
                                                         a0, b0, half, u_sign, u_shift, x_centre, 0.5 * (y0 + y1),
                                                         record, refine, reduction, texel_rows,
                                                         _ringed(y0, y1, height), acc, scratch, entries)):
                            continue
                    elif not (pole_split and _pole_split_sums(pano, row_weight, preset, major, axis_u, axis_v,
                                                              face, a0, b0, half, texel_rows, reduction,
                                                              kind == POLE_CONCENTRATED, u_shift, acc, scratch,
                                                              entries)):
                        continue
                    count = int_of(entries[0])
                    end = offsets[slot]
                    pixels, weights = _table_room(pixels, weights, end + count)
                    for k in range(count):
                        pixels[end + k] = np.int32(entries[1 + 2 * k])
                        weights[end + k] = entries[2 + 2 * k]
                    offsets[slot + 1] = end + count
                texels += 1
    total = offsets[POLE_KINDS * texels]
    return offsets[:POLE_KINDS * texels + 1].copy(), pixels[:total].copy(), weights[:total].copy()


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _reduce(start, stop, pano, factor, row_weight, out):
    height, width, channels = out.shape
    # float64 sums: the mean of finite float32 values stays finite, the sum might not
    sums = np.empty((width, channels))
    for reduced_row in range(start, stop):
        sums[:, :] = 0.0
        band = 0.0
        for row in range(reduced_row * factor, (reduced_row + 1) * factor):
            weight = row_weight[row]
            band += weight
            # each sum takes its pixels in the same order as a column-by-column loop would, but
            # the sums of one step are independent of each other (no add waits on the last)
            for k in range(factor):
                for column in range(width):
                    for c in range(channels):
                        sums[column, c] += weight * pano[row, column * factor + k, c]
        scale = 1.0 / (band * factor)
        for column in range(width):
            for c in range(channels):
                out[reduced_row, column, c] = sums[column, c] * scale


@intrinsic
def _rgb_block_statistics(typingctx, flat, first, stride, rows):
    """The magnitudes' maximum, minimum and sum (in ``_block_extremes``' order) over a block 8
    RGB pixels wide and ``rows`` high: ``flat`` (float32 or float64) from index ``first`` (its
    first pixel's red), ``stride`` values a row.  Four pixels' magnitudes at a time in vector
    registers, each lane operation for operation as a scalar's (``abs`` of each channel in
    float64, then red + green + blue), the channels picked out of three vector loads by
    shuffles: LLVM's vectorizers left the scalar loop scalar."""
    if not (isinstance(flat, types.Array) and flat.ndim == 1 and flat.layout == "C"
            and flat.dtype in (types.float32, types.float64)
            and all(isinstance(t, types.Integer) for t in (first, stride, rows))):
        return None

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        array = context.make_array(signature.args[0])(context, builder, args[0])
        first_value, stride_value, row_count = (context.cast(builder, value, kind, types.int64)
                                                for value, kind in zip(args[1:], signature.args[1:]))
        word, index = ir.IntType(32), ir.IntType(64)
        four = ir.VectorType(context.get_data_type(signature.args[0].dtype), 4)
        four_double = ir.VectorType(ir.DoubleType(), 4)

        def intrinsic_function(name, kind, arity):
            return cgutils.get_or_insert_function(builder.module, ir.FunctionType(kind, [kind] * arity), name)

        fabs = intrinsic_function("llvm.fabs.v4f64", four_double, 1)

        # compare and select, where llvm.maxnum's NaN rules took a compare and a blend more
        # (each lowers to one vmaxpd or vminpd); magnitudes of finite pixels are never NaN
        def vector_max(a, b):
            return builder.select(builder.fcmp_ordered(">", a, b), a, b)

        def vector_min(a, b):
            return builder.select(builder.fcmp_ordered("<", a, b), a, b)
        peak = cgutils.alloca_once_value(builder, ir.Constant(four_double, [-math.inf] * 4))
        low = cgutils.alloca_once_value(builder, ir.Constant(four_double, [math.inf] * 4))
        total = cgutils.alloca_once_value(builder, ir.Constant(four_double, [0.0] * 4))
        with cgutils.for_range(builder, row_count) as loop:
            start = builder.gep(array.data, [builder.add(first_value, builder.mul(loop.index, stride_value))])
            halves = []
            for half in range(2):
                parts = [builder.load(builder.bitcast(builder.gep(start, [index(12 * half + 4 * k)]),
                                                      four.as_pointer()), align=4) for k in range(3)]

                def channel(from_two, from_third):
                    pair = builder.shuffle_vector(parts[0], parts[1], ir.Constant(ir.VectorType(word, 4), from_two))
                    picked = builder.shuffle_vector(pair, parts[2], ir.Constant(ir.VectorType(word, 4), from_third))
                    if four != four_double:
                        picked = builder.fpext(picked, four_double)
                    return builder.call(fabs, [picked])

                red = channel([0, 3, 6, 0], [0, 1, 2, 5])
                green = channel([1, 4, 7, 0], [0, 1, 2, 6])
                blue = channel([2, 5, 0, 0], [0, 1, 4, 7])
                halves.append(builder.fadd(builder.fadd(red, green), blue))
            left, right = halves
            builder.store(vector_max(builder.load(peak), vector_max(left, right)), peak)
            builder.store(vector_min(builder.load(low), vector_min(left, right)), low)
            builder.store(builder.fadd(builder.load(total), builder.fadd(left, right)), total)

        def lanes(pointer):
            vector = builder.load(pointer)
            return [builder.extract_element(vector, word(k)) for k in range(4)]

        scalar_max = intrinsic_function("llvm.maxnum.f64", ir.DoubleType(), 2)
        scalar_min = intrinsic_function("llvm.minnum.f64", ir.DoubleType(), 2)
        peaks, lows, totals = lanes(peak), lanes(low), lanes(total)
        values = (builder.call(scalar_max, [builder.call(scalar_max, peaks[:2]), builder.call(scalar_max, peaks[2:])]),
                  builder.call(scalar_min, [builder.call(scalar_min, lows[:2]), builder.call(scalar_min, lows[2:])]),
                  builder.fadd(builder.fadd(totals[0], totals[2]), builder.fadd(totals[1], totals[3])))
        return context.make_tuple(builder, signature.return_type, values)

    return types.UniTuple(types.float64, 3)(flat, first, stride, rows), codegen


@numba.njit(cache=True, inline="always")
def _magnitude(pano, row, col, channels):
    """A pixel's magnitude, |red| + |green| + |blue| in float64 (the channels' sum for other
    counts), so signed data (directions, vectors) never looks like a sun."""
    if channels == 3:
        return (abs(np.float64(pano[row, col, 0])) + abs(np.float64(pano[row, col, 1]))
                + abs(np.float64(pano[row, col, 2])))
    value = 0.0
    for c in range(channels):
        value += abs(pano[row, col, c])
    return value


@numba.njit(cache=True, inline="always")
def _lane_part(pano, row, col, width, channels, peak, low):
    """Column ``col``'s magnitude in a block lane (0 past the panorama's width) and the
    extremes with it."""
    if col >= width:
        return 0.0, peak, low
    value = _magnitude(pano, row, col, channels)
    return value, max_of(peak, value), min_of(low, value)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _block_extremes(start, stop, pano, block_max, block_min, block_sum, counter):
    """Each 8 x 8 block's largest, smallest and summed pixel magnitude (``_magnitude``), a row
    of blocks at a time from ``counter`` (``run_tasks``' ``claims``), up to ``stop``: the calling
    thread takes rows while the pool's wakes (about 40 us), where two halves made it wait.

    The sum's order, which ``_numpy_block_extremes`` follows: in each of the block's rows,
    lane k (0-3) is the magnitude of column k plus that of column k + 4 (0 for columns past
    the panorama's width); each lane adds its rows in turn, from 0; the sum is (lane 0 +
    lane 2) + (lane 1 + lane 3): the order of the vector registers (``_rgb_block_statistics``).
    """
    height, width, channels = pano.shape
    block_rows, block_cols = block_max.shape
    flat = pano.reshape(-1)
    while True:
        br = claim(counter)
        if br >= stop:
            break
        top = br * BLOCK
        rows = min_of(height, top + BLOCK) - top
        for bc in range(block_cols):
            left = bc * BLOCK
            if channels == 3 and left + BLOCK <= width:
                peak, low, total = _rgb_block_statistics(flat, (top * width + left) * 3, width * 3, rows)
            else:
                peak = -np.inf
                low = np.inf
                lane_0 = lane_1 = lane_2 = lane_3 = 0.0
                for row in range(top, top + rows):
                    for k in range(4):
                        first, peak, low = _lane_part(pano, row, left + k, width, channels, peak, low)
                        second, peak, low = _lane_part(pano, row, left + k + 4, width, channels, peak, low)
                        part = first + second
                        if k == 0:
                            lane_0 += part
                        elif k == 1:
                            lane_1 += part
                        elif k == 2:
                            lane_2 += part
                        else:
                            lane_3 += part
                total = (lane_0 + lane_2) + (lane_1 + lane_3)
            block_max[br, bc] = peak
            block_min[br, bc] = low
            block_sum[br, bc] = total


@numba.njit(cache=True, inline="always")
def _flag_of(block_max, block_min, above, row, below, left, col, right, bright):
    """Whether the 3 x 3 blocks of rows ``above``, ``row``, ``below`` and columns ``left``, ``col``,
    ``right`` are concentrated (a row or column given twice at an edge changes no extreme)."""
    peak = max_of(max_of(max_of(block_max[above, left], block_max[above, col]), block_max[above, right]),
                  max_of(max_of(block_max[row, left], block_max[row, col]), block_max[row, right]),
                  max_of(max_of(block_max[below, left], block_max[below, col]), block_max[below, right]))
    low = min_of(min_of(min_of(block_min[above, left], block_min[above, col]), block_min[above, right]),
                 min_of(min_of(block_min[row, left], block_min[row, col]), block_min[row, right]),
                 min_of(min_of(block_min[below, left], block_min[below, col]), block_min[below, right]))
    return (peak > bright) & (low < CONTRAST * peak)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _block_flags(start, stop, block_max, block_min, bright, flags):
    """flags[r, c]: the 3 x 3 blocks around block (r, c) (columns wrapping) are concentrated.

    The columns between the first and the last without a wrap, so that LLVM takes several
    blocks a vector instruction (maxima and minima are exact in any order): 55-98 us for a
    1024 x 512 sky's flags, sliding each column's extremes along the row, against 12-16 us (by
    hand, medians of 301 in process)."""
    block_rows, block_cols = block_max.shape
    last = block_cols - 1
    for r in range(start, stop):
        above = max_of(r - 1, 0)
        below = min_of(r + 1, block_rows - 1)
        flags[r, 0] = _flag_of(block_max, block_min, above, r, below, last, 0, min_of(1, last), bright)
        for c in range(1, last):
            flags[r, c] = _flag_of(block_max, block_min, above, r, below, c - 1, c, c + 1, bright)
        if last > 0:
            flags[r, last] = _flag_of(block_max, block_min, above, r, below, last - 1, last, 0, bright)


def _numpy_block_extremes(pano, block_max, block_min, block_sum) -> None:
    """``_block_extremes`` with numpy, for a first run while another process compiles it
    (``_jit.compiled_elsewhere``): the same values, each block's sum added in the same order,
    so the same bits (the kernel's compile was 0.3 s of a first cube's 4).  One band of blocks
    at a time: temporaries of a band's size."""
    height, width, channels = pano.shape
    block_rows, block_cols = block_max.shape
    padded_width = block_cols * BLOCK
    for br in range(block_rows):
        band = pano[br * BLOCK:(br + 1) * BLOCK]
        if channels == 3:
            magnitude = (np.abs(band[..., 0].astype(np.float64)) + np.abs(band[..., 1].astype(np.float64))
                         + np.abs(band[..., 2].astype(np.float64)))
        else:
            magnitude = np.zeros(band.shape[:2])
            for c in range(channels):
                magnitude += np.abs(band[..., c]).astype(np.float64)
        rows = magnitude.shape[0]
        # the padding neither wins a max or min nor changes a sum (0.0 added to one >= 0)
        values = np.zeros((rows, padded_width))
        values[:, :width] = magnitude
        blocks = values.reshape(rows, block_cols, BLOCK)
        lanes = np.zeros((block_cols, 4))
        for row in range(rows):
            lanes += blocks[row, :, :4] + blocks[row, :, 4:]
        values[:, width:] = -np.inf
        block_max[br] = blocks.max(axis=(0, 2))
        values[:, width:] = np.inf
        block_min[br] = blocks.min(axis=(0, 2))
        block_sum[br] = (lanes[:, 0] + lanes[:, 2]) + (lanes[:, 1] + lanes[:, 3])


def _numpy_block_flags(block_max, block_min, bright, flags) -> None:
    """``_block_flags`` with numpy (see ``_numpy_block_extremes``): maxima and minima, exact."""
    rows = block_max.shape[0]
    # columns wrap, rows do not
    peak = np.full((rows + 2, block_max.shape[1] + 2), -np.inf)
    low = np.full(peak.shape, np.inf)
    peak[1:-1] = np.concatenate([block_max[:, -1:], block_max, block_max[:, :1]], axis=1)
    low[1:-1] = np.concatenate([block_min[:, -1:], block_min, block_min[:, :1]], axis=1)
    near_peak = np.full(block_max.shape, -np.inf)
    near_low = np.full(block_max.shape, np.inf)
    for dr in range(3):
        for dc in range(3):
            np.maximum(near_peak, peak[dr:dr + rows, dc:dc + block_max.shape[1]], out=near_peak)
            np.minimum(near_low, low[dr:dr + rows, dc:dc + block_max.shape[1]], out=near_low)
    flags[...] = (near_peak > bright) & (near_low < CONTRAST * near_peak)


def compile_block_statistics_ahead() -> None:
    """Compile ``_block_extremes`` and ``_block_flags`` (or load them from numba's cache) for
    the argument types the area filter calls them with; what a first run's bake takes numpy's
    way to instead, while the other process compiles these."""
    pano = np.zeros((1, 1, 3), np.float32)
    blocks = [np.zeros((1, 1)) for _ in range(3)]
    _block_extremes(0, 1, pano, *blocks, np.zeros(1, np.int64))
    _block_flags(0, 1, blocks[0], blocks[1], 1.0, np.zeros((1, 1), np.bool_))


#: The area filter's per-texel helpers and its refinement, with the signatures the kernels
#: call them with (a test holds these to what a bake compiles; the helpers the tile kernels
#: call through cells, ``_call_footprint_sum`` and the others, take these as theirs): the
#: process compiling ahead (``texbake.warmup``) compiles them while the bake compiles the
#: tables, the first pass and its task loop, so that the bake loads them from numba's cache.
_ARRAY_3 = "float32[:, :, ::1]"
_VECTOR = "float64[::1]"
_BASES = "float64[:, ::1], float64[:, ::1], float64[:, ::1]"
_BLOCKS = "float64[:, ::1], float64[:, ::1]"
AREA_AHEAD = (
    # the helpers first and the refinement after (it inlines the concentration test): the bake
    # meets the refinement after the task loop and links the helpers last (``_area_entries``),
    # by when this process has about done (a default cube's two processes end within 0.2 s);
    # then the pole tables' reader and builder, which a first bake does without
    ("_footprint_sum", f"({_ARRAY_3}, {_VECTOR}, {_BASES}, int64, float64, float64, float64, float64, float64, "
                       f"float64, {_VECTOR}, {_VECTOR}, int64)"),
    ("_is_concentrated", f"({_BLOCKS}, bool_[:, ::1], float64, float64, float64, float64, float64)"),
    # the task loop's per-tile test: here, not in the bake's compile of ``_area``, which loads it
    ("_range_concentrated", f"({_BLOCKS}, float64, float64, float64, float64, float64)"),
    ("_split_texel", f"({_ARRAY_3}, {_VECTOR}, int64, {_BASES}, int64, float64, float64, float64, int64, float64, "
                     f"float64, {_VECTOR}, {_VECTOR}, {_VECTOR})"),
    ("_split_footprint_mean", f"({_ARRAY_3}, {_VECTOR}, int64, {_BASES}, int64, float64, float64, float64, float64, "
                              f"float64, int64, int64, {_VECTOR}, {_VECTOR}, {_VECTOR})"),
    ("_refine_tile", f"({_ARRAY_3}, float32[::1], {_VECTOR}, {_BLOCKS}, bool_[:, ::1], uint32[:, :, ::1], int64, "
                     f"{_BASES}, float64, float64, float64, float32[:, :, :, ::1], uint32[:, :, ::1], "
                     f"float32[:, :, :, ::1], uint32[:, :, ::1], int64[::1], int32[::1], {_VECTOR}, float64, "
                     f"float64, float64, float64, float64, float64, int64, int64, int64, int64, int64, int64, "
                     f"{_VECTOR}, {_VECTOR}, {_VECTOR}, float32[::1], bool_[:, ::1], float32[:, :, :, ::1])"),
    ("_pole_mean", f"(uint32[:, :, ::1], int64[::1], int32[::1], {_VECTOR}, float32[::1], int64, int64, int64, "
                   f"int64, int64, {_VECTOR})"),
    # last: a first run does without it too (``_pole_builder_ready``)
    ("_pole_weights", f"({_ARRAY_3}, {_VECTOR}, int64, {_BASES}, float64, float64, float64, float32[:, :, :, ::1], "
                      f"float64, float64, float64, float64, int64, uint32[:, :, ::1])"),
)


# the per-texel helpers several kernels call, through cells (``_jit.linked``): each compiled
# once, not again inside every caller, and a caller's compile does not wait for them
_call_footprint_sum = linked("texbake_footprint_sum", dict(AREA_AHEAD)["_footprint_sum"],
                             numba.types.Tuple((numba.int64, numba.float64)))
_call_split_texel = linked("texbake_split_texel", dict(AREA_AHEAD)["_split_texel"], numba.types.none)
_call_split_footprint_mean = linked("texbake_split_footprint_mean", dict(AREA_AHEAD)["_split_footprint_mean"],
                                    numba.types.boolean)
_call_pole_mean = linked("texbake_pole_mean", dict(AREA_AHEAD)["_pole_mean"], numba.types.boolean)
#: ``_prefetch_footprint``'s arguments.  Not in AREA_AHEAD, whose helpers every first bake calls:
#: the process compiling ahead compiles it last, with the pole tables' reader, for later runs.
PREFETCH_SIGNATURE = "(float32[::1], float32[:, :, :, ::1], int64, int64, int64, float64, int64, int64, int64)"
_call_prefetch_footprint = linked("texbake_prefetch_footprint", PREFETCH_SIGNATURE, numba.types.none)
#: ``_tall_footprint_mean``'s arguments.  Not in AREA_AHEAD either: only bakes of tall texels
#: (faces of 128 or more from a panorama at least about 19 times as wide: 6 pi) call it.
TALL_SIGNATURE = (f"({_ARRAY_3}, {_VECTOR}, {_BASES}, int64, float64, float64, float64, float64, float64, float64, "
                  f"{_VECTOR})")
_call_tall_footprint_mean = linked("texbake_tall_footprint_mean", TALL_SIGNATURE, numba.types.boolean)


def link_area_helpers(pole_reader: bool = True) -> None:
    """Compile the area filter's linked helpers (or load them from numba's cache) and fill
    their cells: before any kernel that calls them runs (``_area``, ``_pole_weights``).

    Parameters
    ----------
    pole_reader : bool
        The pole tables' reader too (``link_pole_reader``).
    """
    for caller, helper in ((_call_footprint_sum, _footprint_sum), (_call_split_texel, _split_texel),
                           (_call_split_footprint_mean, _split_footprint_mean)):
        link(caller, helper)
    if pole_reader:
        link_pole_reader()


def link_pole_reader() -> None:
    """Fill the pole tables' reader's cell (``_pole_mean``), compiled or loaded from numba's
    cache (once: ``link`` leaves a filled cell alone): before a bake reads pole tables.  The
    kernels call it only for a tabulated texel, so a bake without tables, as every first bake of
    a size is, neither needs nor compiles it (0.2-0.3 s of a first run's second process, which
    the bake waited for at its end).  The second process compiles it last, for later runs."""
    link(_call_pole_mean, _pole_mean)


def link_prefetch() -> None:
    """Fill the cell of the first pass's prefetch (``_prefetch_footprint``), compiled or loaded
    from numba's cache: before a bake of a panorama of PREFETCH_MIN_VALUES or more."""
    link(_call_prefetch_footprint, _prefetch_footprint)


def has_tall_texels(height: int, half: float) -> bool:
    """Whether the area filter's first pass may meet a texel it integrates over its
    parallelogram for its height (faces of ``half`` from a panorama of ``height`` rows, as
    shrunk): one of half TALL_FOOTPRINT_MAX_HALF or less and taller than SPLIT_ROWS, where the
    tallest, at a face's centre, is ``2 half height / pi`` rows (``_texel_rows``).

    Parameters
    ----------
    height : int
        The panorama's rows (after ``reduced_panorama``).
    half : float
        The texels' half-width in face-plane units.

    Returns
    -------
    bool
    """
    return half <= TALL_FOOTPRINT_MAX_HALF and 2.0 * half * height / math.pi > SPLIT_ROWS


def link_tall_sums() -> None:
    """Fill the cell of the first pass's sums over tall texels (``_tall_footprint_mean``),
    compiled or loaded from numba's cache: before a bake that has such texels.  Its compile
    (1.5-2 s by hand on the AMD host) comes after the compile notice for large inputs."""
    link(_call_tall_footprint_mean, _tall_footprint_mean, notice=True)


def compile_area_ahead(builder: bool = True) -> None:
    """Compile the area filter's per-texel helpers (``AREA_AHEAD``) into numba's cache, or
    load them from it.

    Parameters
    ----------
    builder : bool
        Also the pole tables' reader and builder (last), which no first bake needs: it has no
        pole tables; and the prefetch of big panoramas (``link_prefetch``) and the sums over
        tall texels (``link_tall_sums``).
    """
    from numba.core import sigutils

    for name, signature in AREA_AHEAD if builder else AREA_AHEAD[:-2]:
        # numba's cache index is keyed by the signature as given: a tuple of types, as a call's
        argument_types, _ = sigutils.normalize_signature(signature)
        globals()[name].compile(tuple(argument_types))
    if builder:
        link_prefetch()
        link_tall_sums()


_TABLES = {}
#: What the tables kept in memory may add up to, least recently used out first.
MAX_CACHED_TABLE_BYTES = 64 << 20
#: The area filter's boxes and plan, bytes a texel.
TABLE_BYTES_PER_TEXEL = 40
#: What the plan's flag blocks add where the tables are kept (``area_plan``), bytes a texel.
FLAG_BLOCK_BYTES_PER_TEXEL = 4
#: Area-filter tables stay in memory between bakes up to this size for all six faces (256 faces);
#: bigger ones are built or loaded from the store a band at a time, so they never outweigh the
#: faces they make (at 2048 faces all of them are 960 MiB).
MAX_KEPT_AREA_TABLE_BYTES = 17 << 20
#: About what one band of area-filter tables may take.
BAND_TABLE_BYTES = 10 << 20
#: Tables kept between processes: an object with ``load(key) -> tuple | None`` and
#: ``save(key, arrays)``, installed by the callers that own files (see ``set_table_store``).
_STORE = [None]
#: How many tables this process built and how many it loaded from the store.
TABLE_COUNTS = {"built": 0, "loaded": 0}


def set_table_store(store) -> None:
    """Keep built tables in ``store`` and look there before building one (None: memory only).

    Parameters
    ----------
    store : object or None
        With ``load(key)`` returning a tuple of arrays or None, and ``save(key, arrays)``.
    """
    _STORE[0] = store


def _cached(key, build, keep: bool = True, persist: bool = True, buildable=None):
    """The tuple of arrays ``build()`` makes for ``key``: from memory, the store (when
    ``persist``), or built; kept in memory for the next call when ``keep``.  None where it
    would have to be built and ``buildable()`` says it cannot be yet."""
    if key in _TABLES:
        # most recently used last, so eviction takes the oldest use
        value = _TABLES[key] = _TABLES.pop(key)
        return value
    store = _STORE[0] if persist else None
    value = store.load(key) if store is not None else None
    if value is None:
        if buildable is not None and not buildable():
            return None
        value = build()
        # (what is never stored is not counted: the counts tell what the store saved)
        TABLE_COUNTS["built"] += int(persist)
        if store is not None:
            store.save(key, value)
    else:
        TABLE_COUNTS["loaded"] += 1
    size = sum(array.nbytes for array in value)
    if keep and size <= MAX_CACHED_TABLE_BYTES:
        while _TABLES and size + sum(array.nbytes for entry in _TABLES.values() for array in entry) > MAX_CACHED_TABLE_BYTES:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = value
    return value


def tap_records(size: int, preset_id: int, pano_shape, layout_key, major, axis_u, axis_v, scale, offset,
                u_shift: float, mode: int):
    """Packed tap records for the nearest (``mode`` 0) or bilinear (1) gather.

    One uint64 per texel: the pixel index of the sample (nearest) or of the top-left
    tap (bilinear) in the low 32 bits, then the bilinear x and y weights in 16-bit
    fixed point.  Texels whose taps wrap the u = 0/1 seam or cross a pole hold
    ``GENERAL_RECORD`` and are sampled apart, from their (u, v).  Cached per (size,
    preset, panorama size, layout, yaw, filter), so a batch converting many
    panoramas of one size reuses them and pays for the gather alone.

    Returns
    -------
    records : numpy.ndarray
        ``(6, N, N)`` uint64.
    general : tuple of numpy.ndarray
        Flat texel indices (int64) of the ``GENERAL_RECORD`` texels and their u and v.
    """
    height, width = int(pano_shape[0]), int(pano_shape[1])
    if height * width >= int(PIXEL_MASK):
        raise ValueError(f"resample_faces: a {width} x {height} panorama has too many pixels for 32-bit tap records")
    geometry = (int(preset_id), np.ascontiguousarray(major, np.float64), np.ascontiguousarray(axis_u, np.float64),
                np.ascontiguousarray(axis_v, np.float64), float(scale), float(offset), float(u_shift))

    def build():
        records = np.empty((6, size, size), np.uint64)
        run_tasks(_tap_records, 6 * size, int(size), *geometry, height, width, int(mode), records)
        texels = np.flatnonzero(records.reshape(-1) == GENERAL_RECORD)
        u = np.empty(texels.size, np.float64)
        v = np.empty(texels.size, np.float64)
        run_tasks(_general_uv, texels.size, texels, int(size), *geometry, u, v)
        return records, texels, u, v

    records, texels, u, v = _cached(("taps", int(size), int(preset_id), height, width, layout_key, float(u_shift),
                                     int(mode)), build)
    return records, (texels, u, v)


def band_rows(size: int) -> int:
    """Face rows per band of area-filter tables: whole tiles, about ``BAND_TABLE_BYTES`` of
    tables a band (a whole face up to 1024)."""
    tile_rows = max(1, BAND_TABLE_BYTES // (TABLE_BYTES_PER_TEXEL * size * TILE))
    return min(size, tile_rows * TILE)


def mirrors_faces(size: int, scale: float, offset: float, axis_u: np.ndarray) -> bool:
    """Whether ``box_tables`` makes half of each face as the mirror image of the other: the
    face-plane coordinates ``i * scale + offset`` of ``size`` texels are symmetric about the middle
    column (the GL and OpenEXR grids), and every face's u axis is horizontal, so that the plane of
    its major and v axes, across which a = 0 mirrors, holds the poles' axis (a meridian plane).

    Parameters
    ----------
    size : int
        Face size N.
    scale, offset : float
        The grid, as ``resample_faces`` takes it.
    axis_u : numpy.ndarray
        ``(F, 3)`` the faces' u axes.

    Returns
    -------
    bool
    """
    return (abs((size - 1) * scale + 2.0 * offset) <= 1e-9 * abs(offset)
            and not np.any(np.asarray(axis_u, np.float64)[:, 1]))


def _box_columns(size: int, scale: float, offset: float, axis_u: np.ndarray) -> int:
    """How many columns of each face ``_box_tables`` computes: up to the middle one where
    ``box_tables`` mirrors the rest (``mirrors_faces``), else all."""
    return (size + 1) // 2 if mirrors_faces(size, scale, offset, axis_u) else size


def box_tables(size: int, preset_id: int, pano_shape, layout_key, faces: tuple, row0: int, rows: int, major,
               axis_u, axis_v, scale, offset, half, solid_angles):
    """The area filter's per-texel boxes of rows ``row0`` to ``row0 + rows`` of faces
    ``faces = (first, stop)``, ``(F, rows, N, 4)`` float32 records (u at yaw 0, first row, last
    row, width in pixels, negated for texels split into sub-texels), cached per (size, preset,
    panorama size, layout, faces, band); independent of yaw.

    ``major``, ``axis_u`` and ``axis_v`` are those faces' ``(F, 3)`` bases; ``solid_angles()``
    returns the ``(N, N)`` texel solid angles (asked for only when the table is built).
    """
    height, width = int(pano_shape[0]), int(pano_shape[1])

    def build():
        # one packed record per texel keeps the kernel's reads in one stream
        boxes = np.empty((faces[1] - faces[0], rows, size, 4), np.float32)
        u_exact = np.empty(boxes.shape[:3])
        columns = _box_columns(size, scale, offset, axis_u)
        run_tasks(_box_tables, boxes.shape[0] * rows, int(size), int(preset_id), height, width,
                  np.ascontiguousarray(major, np.float64), np.ascontiguousarray(axis_u, np.float64),
                  np.ascontiguousarray(axis_v, np.float64), float(scale), float(offset), float(half), solid_angles(),
                  int(row0), int(columns), u_exact, boxes)
        boxes[:, :, :columns, 0] = u_exact[:, :, :columns]
        if columns < size:
            # the texels right of the middle column are the mirror images of those left of it,
            # across the plane of the face's major and v axes, a meridian plane: the same height
            # above the equator and distance from the axis, so the same rows, width and split, and
            # u reflected about the plane's (that of major + v / 2, off the axis on the pole faces
            # too), in float64 before it rounds to float32
            plane_u = np.array([latlong_u(int(preset_id), *(np.asarray(m, np.float64) + 0.5 * np.asarray(v)))
                                for m, v in zip(major, axis_v)])
            mirrors = slice(size - 1 - columns, None, -1)
            # whole 16-byte records, then their u: a tenth of the time of copying three floats of four
            records = boxes.view(np.dtype((np.void, 16)))
            records[:, :, columns:] = records[:, :, mirrors]
            u = 2.0 * plane_u[:, None, None] - u_exact[:, :, mirrors]
            u -= np.floor(u)
            boxes[:, :, columns:, 0] = u
        return (boxes,)

    return _cached(box_table_key(size, preset_id, pano_shape, layout_key, faces, row0, rows, half), build,
                   keeps_area_tables(size))[0]


def keeps_area_tables(size: int) -> bool:
    """Whether the area filter keeps its tables for ``size`` faces in memory between bakes."""
    return 6 * (TABLE_BYTES_PER_TEXEL + FLAG_BLOCK_BYTES_PER_TEXEL) * size * size <= MAX_KEPT_AREA_TABLE_BYTES


def box_table_key(size, preset_id, pano_shape, layout_key, faces, row0, rows, half):
    return ("box", int(size), int(preset_id), int(pano_shape[0]), int(pano_shape[1]), layout_key,
            (int(faces[0]), int(faces[1])), int(row0), int(rows), float(half))


def area_plan(boxes: np.ndarray, box_key, pano_shape, u_shift: float, row_weight: np.ndarray, major: np.ndarray):
    """The area filter's fast path for one yaw, kept in memory with the box table it comes from
    (not in the table store: ``_cached``'s ``persist``).

    Most texels' boxes lie within 3 x 2 pixels without wrapping; for those the plan
    holds the top-left pixel index and the box's weights (the first two columns'
    shares, and the lower row's), so the kernel reads them like bilinear taps.  Boxes
    within 4 x 3 pixels (most of them at half the matched size) hold the index with
    ``WIDE_PLAN`` set and the shares of the second to fourth columns and of the second
    and third rows; boxes within 8 x 4 pixels, the index with ``BROAD_PLAN`` set, a whole
    column's share, the box's extent past its first column and the shares of its second to
    fourth rows (``_plan_broad_box``).  The others, and boxes whose first pixel's index reaches
    ``PLAN_INDEX_LIMIT``, hold ``GENERAL_PIXEL`` and are summed from ``boxes``.  Also returns each
    32 x 32 tile's reach in pixels, for the per-tile concentration test, and each texel's block
    whose flag (``_block_flags``) is its own test, for the refinement.

    Returns
    -------
    pixels : numpy.ndarray
        ``(F, R, N)`` uint32, for the ``F`` faces and ``R`` rows of ``boxes``.
    weights : numpy.ndarray
        ``(F, R, N, 5)`` float32.
    reach : numpy.ndarray
        ``(F, tiles, 4)`` float64: first and last column, first and last row of each tile.
    flag_blocks : numpy.ndarray
        ``(F, R, N)`` uint32: the flat index of a texel's block in the panorama's 8 x 8 blocks,
        or ``NO_FLAG_BLOCK`` where its test reads more blocks (or none: a texel at a pole).
        Empty, ``(0, 0, 0)``, where the tables are not kept (``keeps_area_tables``): a plan made
        anew at every bake took as long to name the blocks as the refinement's tests they save
        (4096 x 2048 real skies to 1024 faces, by hand: the plan 51 against 65-72 ms a bake).
    """
    height, width = int(pano_shape[0]), int(pano_shape[1])
    if height * width >= int(WIDE_PLAN):
        raise ValueError(f"resample_faces: a {width} x {height} panorama has too many pixels for 31-bit indices")
    faces, rows, size = boxes.shape[:3]
    keep = keeps_area_tables(size)

    def build():
        tiles = -(-rows // TILE) * -(-size // TILE)
        pixels = np.empty((faces, rows, size), np.uint32)
        weights = np.zeros((faces, rows, size, 5), np.float32)
        reach = np.empty((faces, tiles, 4), np.float64)
        flag_blocks = np.empty((faces, rows, size) if keep else (0, 0, 0), np.uint32)
        run_tasks(_area_plan, faces * tiles, boxes, float(u_shift), height, width, row_weight, major,
                  -(-height // BLOCK), -(-width // BLOCK), pixels, weights, reach, flag_blocks)
        return pixels, weights, reach, flag_blocks

    # not in the table store: it comes from the boxes in a fifth of their time, and writing it
    # took longer than building it (2048 faces: 576 MB, 0.88 s with fsync, against 0.14 s)
    return _cached(("plan",) + box_key + (float(u_shift),), build, keep, persist=False)


_NO_FOOTPRINTS = (np.empty((0, 0, 0), np.uint32),
                  np.empty((0, 0, 0, FOOTPRINT_WINDOW * FOOTPRINT_WINDOW), np.float32))


def footprint_tables(box_key, u_shift: float, shape):
    """The area filter's footprint windows of a band of texels, kept between bakes.

    A refined texel's mean over its parallelogram footprint (``_footprint_mean``) depends on
    the panorama's values only through the window of pixels it covers, so its weights are
    kept: a batch of panoramas of one size (or one panorama baked again) pays for each
    texel's geometry once.  The kernel fills them as texels are first refined, and reads
    them back after; every refined texel is a mean over its window's weights, so the
    result is the same whether they were kept or not.  Kept in memory only (not in the
    table store: mostly unfilled), and only for face sizes whose tables are kept.

    Parameters
    ----------
    box_key : tuple
        ``box_table_key`` of the band.
    u_shift : float
        The yaw's u shift.
    shape : tuple
        ``(faces, rows, size)`` of the band.

    Returns
    -------
    footprints : numpy.ndarray
        ``(F, R, N)`` uint32: each texel's first window pixel, or FOOTPRINT_UNKNOWN (not yet
        refined), FOOTPRINT_POLE or FOOTPRINT_GENERAL; empty where nothing is kept.
    weights : numpy.ndarray
        ``(F, R, N, FOOTPRINT_WINDOW^2)`` float32 shares of the window's pixels.

    Notes
    -----
    The kernel writes into them: a bake holds them until ``release_footprint_tables``, and
    another bake of the band in the process meanwhile (threads of a library user) gets none
    and makes its windows anew, to the same bytes.
    """
    faces, rows, size = (int(n) for n in shape)
    if not keeps_area_tables(size):
        return _NO_FOOTPRINTS
    key = _footprint_key(box_key, u_shift)
    with _FOOTPRINTS_LOCK:
        if key in _FOOTPRINTS_HELD:
            return _NO_FOOTPRINTS
        _FOOTPRINTS_HELD.add(key)

    def build():
        return (np.full((faces, rows, size), FOOTPRINT_UNKNOWN, np.uint32),
                np.zeros((faces, rows, size, FOOTPRINT_WINDOW * FOOTPRINT_WINDOW), np.float32))

    try:
        return _cached(key, build, persist=False)
    except BaseException:
        release_footprint_tables(box_key, u_shift)
        raise


#: The footprint tables a bake is filling (``footprint_tables``), and the lock over that set.
_FOOTPRINTS_HELD: set = set()
_FOOTPRINTS_LOCK = threading.Lock()


def _footprint_key(box_key, u_shift: float) -> tuple:
    return ("footprints",) + tuple(box_key) + (float(u_shift),)


def release_footprint_tables(box_key, u_shift: float) -> None:
    """Let the next bake of the band fill the footprint tables ``footprint_tables`` gave this
    one (nothing where it gave none)."""
    with _FOOTPRINTS_LOCK:
        _FOOTPRINTS_HELD.discard(_footprint_key(box_key, u_shift))


_NO_POLE_WEIGHTS = (np.empty((0, 0, 0), np.uint32), np.zeros(1, np.int64), np.empty(0, np.int32),
                    np.empty(0, np.float64))


def pole_tables(pano: np.ndarray, boxes: np.ndarray, box_key, row0: int, u_shift: float, row_weight: np.ndarray, bases,
                preset_id: int, scale: float, offset: float, half: float, u_sign: float, refine: float,
                reduction: int):
    """The weight lists of a band's costliest pole-face texels, kept like its plan.

    The kernel takes some texels as the mean of a weight list (``_add_entry``) that depends on
    the geometry alone: a texel reaching within POLE_ROWS rows of a pole (up to MAX_SUBTEXELS^2
    sub-texel boxes), and a refined texel whose footprint has no window (``footprint_tables``):
    too near the pole for one parallelogram (up to MAX_FOOTPRINT_SPLIT^2 sub-parallelograms, or
    sub-texel boxes), or too wide for the window (most of a pole face at W/8).  Each is made
    anew at every bake, with its own trigonometry, unless tabulated here once (both of the first
    pass's splits, the finer one for rings of rows that hold a concentration of energy, and the
    refinement's); the kernel sums a tabulated list term for term as it sums its own, so the
    bytes do not depend on which texels are tabulated, or whether any are.  Only for face sizes
    whose tables are kept in memory (bigger ones would build them for every band of every
    bake), up to MAX_POLE_TABLE_ENTRIES weights a band; kept in the table store like the
    others, and built only once the builder is compiled (``_pole_builder_ready``).

    Parameters
    ----------
    pano : numpy.ndarray
        The ``(H, W, C)`` float32 panorama the kernel reads (only its shape counts).
    boxes : numpy.ndarray
        The band's ``box_tables``.
    box_key : tuple
        Its ``box_table_key``.
    row0 : int
        Its first face row.
    u_shift : float
        The yaw's u shift.
    row_weight : numpy.ndarray
        The panorama's row solid-angle weights.
    bases : tuple of numpy.ndarray
        The band's faces' ``(F, 3)`` major, u and v axes.
    preset_id, scale, offset, half, u_sign, refine, reduction
        As ``_area`` takes them.

    Returns
    -------
    slots : numpy.ndarray
        ``(F, R, N)`` uint32: each texel's first slot (``POLE_KINDS`` of them a texel, by
        kind), or POLE_NONE; empty where the band has no such texel.
    offsets : numpy.ndarray
        int64, slot s's list is entries ``offsets[s]`` to ``offsets[s + 1]`` (none: not
        tabulated, the kernel sums it itself).
    pixels : numpy.ndarray
        int32 pixel indices, or a step (``LIST_OMEGA`` and the others).
    weights : numpy.ndarray
        float64 weights, or the step's operand.
    """
    faces, rows, size = boxes.shape[:3]
    # only where the tables stay in memory, so that bakes share them: bigger faces' would be
    # built again for every band of every bake, for the few texels that need them
    if not (keeps_area_tables(size) and np.any(bases[0][:, 1] != 0.0)):
        return _NO_POLE_WEIGHTS
    key = ("pole",) + tuple(box_key) + (float(u_shift), float(refine), int(reduction))

    def build():
        slots = np.full((faces, rows, size), POLE_NONE, np.uint32)
        link_area_helpers()
        offsets, pixels, weights = _pole_weights(pano, row_weight, int(preset_id), *bases, float(scale),
                                                 float(offset), float(half), boxes, float(u_shift), float(u_sign),
                                                 float(refine), float(reduction), int(row0), slots)
        return slots, offsets, pixels, weights

    tables = _cached(key, build, True, buildable=lambda: _pole_builder_ready(key))
    return _NO_POLE_WEIGHTS if tables is None else tables


#: How many times this process asked for each pole table it could not build yet.
_POLE_ASKED: dict = {}


def _pole_builder_ready(key) -> bool:
    """Whether ``_pole_weights`` can build a pole table now: compiled or in numba's cache, or
    asked for the same table a second time (a process baking one face size again, which the
    tables then pay back); else the bake sums those texels itself, to the same bytes, and a
    first run does not compile the builder (about 2 s; ``texbake warmup`` does)."""
    try:
        from numba.core import sigutils

        argument_types, _ = sigutils.normalize_signature(dict(AREA_AHEAD)["_pole_weights"])
    except Exception:  # noqa: BLE001 - numba's internals moved: judge by the asks alone
        argument_types = None
    cached = argument_types is not None and compiled_or_cached(_pole_weights, argument_types)
    _POLE_ASKED[key] = _POLE_ASKED.get(key, 0) + 1
    return cached or _POLE_ASKED[key] >= 2


_YAW_SHIFTS: dict = {}
_ROW_BANDS: dict = {}


def _row_bands(height: int) -> np.ndarray:
    """``latlong_row_bands(height)``, made once a height (the kernels only read it)."""
    if height not in _ROW_BANDS:
        if len(_ROW_BANDS) > 64:
            _ROW_BANDS.clear()
        _ROW_BANDS[height] = latlong_row_bands(height)
    return _ROW_BANDS[height]


def yaw_u_shift(rotation: np.ndarray, preset_id: int) -> float | None:
    """The u shift in [0, 1) equivalent to ``rotation`` if it is a rotation about +Y, else None."""
    # remembered: a bake at W/8 takes a few milliseconds, of which this took a twentieth
    key = (np.asarray(rotation, np.float64).tobytes(), int(preset_id))
    if key not in _YAW_SHIFTS:
        if len(_YAW_SHIFTS) > 256:
            _YAW_SHIFTS.clear()
        _YAW_SHIFTS[key] = _yaw_u_shift(np.asarray(rotation, np.float64), int(preset_id))
    return _YAW_SHIFTS[key]


def _yaw_u_shift(rotation: np.ndarray, preset_id: int) -> float | None:
    if not (np.allclose(rotation[1], [0, 1, 0], atol=0) and np.allclose(rotation[:, 1], [0, 1, 0], atol=0)):
        return None
    probe = np.array([0.3, 0.0, 0.8])
    u_rotated = latlong_u(preset_id, *(rotation @ probe))
    u_plain = latlong_u(preset_id, *probe)
    shift = float(u_rotated - u_plain)
    return shift - math.floor(shift)


def reduction_factor(height: int, width: int, size: int) -> int:
    """The power of two the area filter shrinks a panorama by before it meets ``size`` faces.

    As long as the panorama stays at least REDUCED_COLUMNS_PER_TEXEL times the face size wide
    (and both sides stay whole), a texel spans several reduced pixels, so its box mean moves by
    a small part of a pixel while its cost stops growing with the input.
    """
    factor = 1
    while (height % (2 * factor) == 0 and width % (2 * factor) == 0
           and width // (2 * factor) >= REDUCED_COLUMNS_PER_TEXEL * size):
        factor *= 2
    return factor


def reduced_panorama(pano: np.ndarray, factor: int) -> np.ndarray:
    """``pano`` shrunk by ``factor`` in both directions: each pixel the solid-angle-weighted mean
    of the ``factor x factor`` pixels it replaces, so every row band keeps its energy exactly."""
    if factor == 1:
        return pano
    height, width, channels = pano.shape
    out = np.empty((height // factor, width // factor, channels), np.float32)
    run_tasks(_reduce, out.shape[0], pano, factor, latlong_row_bands(height), out)
    return out


#: Quarter turns about +Y, as exact integer matrices: ``_QUARTER_TURNS[k] @ d`` turns d by k * 90 degrees.
_QUARTER_TURNS = tuple(np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float64)
                       for c, s in ((1, 0), (0, 1), (-1, 0), (0, -1)))


def side_face_turns(major: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray, preset_id: int) -> list:
    """For each face, the face it is a quarter turn of about +Y (the first such) and the u shift
    of that turn; ``(face, 0.0)`` for a face that is no other's turn (the poles').

    The turned face's basis is the other's, turned, exactly (axes of 0 and +-1), so its texels'
    directions are the other's with their x and z exchanged or negated: the same latitude, rows
    and widths, and longitude moved by the turn, which the area filter takes like a yaw.

    Parameters
    ----------
    major, axis_u, axis_v : numpy.ndarray
        ``(6, 3)`` float64 face bases.
    preset_id : int
        The lat-long preset (the sign of the u shift).

    Returns
    -------
    list of tuple
        ``(source face, u shift in [0, 1))`` for each face.
    """
    turns = []
    for face in range(6):
        match = next(((source, turn) for source in range(face) for turn in _QUARTER_TURNS[1:]
                      if all(np.array_equal(turn @ basis[source], basis[face]) for basis in (major, axis_u, axis_v))),
                     None)
        if match is None:
            turns.append((face, 0.0))
        else:
            # a quarter of a turn, exactly (the probe's atan2 lands within an ulp)
            turns.append((match[0], (round(yaw_u_shift(match[1], preset_id) * 4.0) % 4) / 4.0))
    return turns


def _u_sign(preset_id: int) -> float:
    """The sign of du / dphi under a preset, phi = atan2(x, z) the azimuth about +Y."""
    u_east = latlong_u(preset_id, 0.01, 0.0, 1.0)
    u_centre = latlong_u(preset_id, 0.0, 0.0, 1.0)
    step = u_east - u_centre
    return 1.0 if step - math.floor(step + 0.5) > 0.0 else -1.0


def _area_band(pano32, row_weight, block_max, block_min, block_flag, size, preset_id, bases, scale, offset, half,
               boxes, box_key, row0, u_shift, u_sign, refine, factor, bright, pass_options, out) -> None:
    """The area filter's bake of one band of ``boxes`` (faces ``bases``, rows from ``row0``) at
    ``u_shift`` into ``out``: its plan, footprint windows and pole tables, then the kernel."""
    if pano32.shape[2] != 3:
        # the tile kernels read three channels a pixel (``resample_faces`` groups other counts)
        raise ValueError(f"_area_band: the panorama has {pano32.shape[2]} channels; the tile kernels take 3")
    pixels, weights, reach, flag_blocks = area_plan(boxes, box_key, pano32.shape, u_shift, row_weight, bases[0])
    footprints, footprint_weights = (footprint_tables(box_key, u_shift, boxes.shape[:3]) if refine > 0
                                     else _NO_FOOTPRINTS)
    try:
        poles = pole_tables(pano32, boxes, box_key, row0, u_shift, row_weight, bases, preset_id, scale, offset, half,
                            u_sign, refine, factor)
        if poles[0].shape[0] > 0:
            link_pole_reader()
        # a tile at a time from a shared counter, one call a thread: the pole faces' tiles
        # cost several times the others', and a range's call from Python costs 14 us
        arguments = (pano32, row_weight, block_max, block_min, block_flag, int(size), int(preset_id), *bases,
                     float(scale), float(offset), float(half), boxes, pixels, weights, reach, flag_blocks,
                     footprints, footprint_weights, *poles, float(u_shift), float(u_sign), float(refine),
                     float(factor), bright, pass_options, int(row0), out)
        rows = boxes.shape[1]
        run_tasks(_area, boxes.shape[0] * -(-rows // TILE) * -(-size // TILE), *arguments, *_area_entries(arguments),
                  scratch=lambda: _area_scratch(pano32.shape[2]), claims=True)
    finally:
        if footprints.shape[0] > 0:
            release_footprint_tables(box_key, u_shift)


def resample_faces(pano: np.ndarray, size: int, preset_id: int, rotation: np.ndarray, major: np.ndarray,
                   axis_u: np.ndarray, axis_v: np.ndarray, scale: float, offset: float, half: float,
                   filter_name: str, out: np.ndarray | None = None, refine: float = 4.0) -> np.ndarray:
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
    out : numpy.ndarray, optional
        C-contiguous ``(6, N, N, C)`` float32 array to fill (every texel is written).  The area
        filter bakes other channel counts than three as groups of three (the last channel
        repeated), each in a temporary of the faces' size, its refinement's tests on all channels.
    refine : float
        Area filter: sub-texels per panorama row for texels next to a concentration
        of energy (0 turns the refinement off).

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
    height, width, channels = pano32.shape
    if out is None:
        out = np.empty((6, size, size, channels), dtype=np.float32)
    elif out.shape != (6, size, size, channels) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"resample_faces: out must be a C-contiguous (6, {size}, {size}, {channels}) float32 array")
    shift = yaw_u_shift(np.asarray(rotation, np.float64), preset_id)
    if shift is None:
        raise ValueError("resample_faces: only rotations about +Y (yaw) are supported")
    major64, axis_u64, axis_v64 = (np.ascontiguousarray(m, np.float64) for m in (major, axis_u, axis_v))
    layout_key = (axis_u64.tobytes(), axis_v64.tobytes(), float(scale), float(offset))
    if mode < 2:
        records, general = tap_records(size, preset_id, pano32.shape, layout_key, major64, axis_u64, axis_v64, scale,
                                       offset, shift, mode)
        tiles = -(-size // TILE)
        overflowed = np.zeros(6 * tiles * tiles, np.bool_)
        run_tasks(_gather, 6 * tiles * tiles, pano32, records, mode, out, overflowed)
        if overflowed.any():
            _gather_overflowed(pano32, records, out, np.flatnonzero(overflowed))
        if general[0].size:
            run_tasks(_gather_general, general[0].size, pano32, *general, out)
        return out
    factor = reduction_factor(height, width, size)
    pano32 = reduced_panorama(pano32, factor)
    # the per-texel helpers are compiled for writable arrays, one signature each (``_jit.linked``)
    if not pano32.flags.writeable:
        pano32 = pano32.copy()
    major64, axis_u64, axis_v64 = (m if m.flags.writeable else m.copy() for m in (major64, axis_u64, axis_v64))
    height, width, channels = pano32.shape
    row_weight = _row_bands(height)
    block_shape = (-(-height // BLOCK), -(-width // BLOCK))
    block_max = np.empty(block_shape, np.float64)
    block_min = np.empty(block_shape, np.float64)
    block_sum = np.empty(block_shape, np.float64)
    if ready_here(_block_extremes, 0, 1, pano32, block_max, block_min, block_sum, np.zeros(1, np.int64),
                  values=pano32.size):
        run_tasks(_block_extremes, block_shape[0], pano32, block_max, block_min, block_sum, claims=True)
    else:
        _numpy_block_extremes(pano32, block_max, block_min, block_sum)
    # the refinement is for concentrations of energy (suns, lamps), not texture detail
    bright = float(BRIGHT_FACTOR * block_sum.sum() / (height * width))
    block_flag = np.empty(block_shape, np.bool_)
    if ready_here(_block_flags, 0, 1, block_max, block_min, bright, block_flag, values=pano32.size):
        if block_max.size <= SERIAL_BLOCK_FLAGS:
            _block_flags(0, block_shape[0], block_max, block_min, bright, block_flag)
        else:
            run_tasks(_block_flags, block_shape[0], block_max, block_min, bright, block_flag)
    else:
        _numpy_block_flags(block_max, block_min, bright, block_flag)
    solid_angles = []

    def texel_solid_angles():
        if not solid_angles:
            # only the columns ``_box_tables`` reads: where it mirrors every face, those up to the
            # middle (NaN past it, where it reads none)
            columns = _box_columns(size, scale, offset, axis_u64)
            computed = np.empty((size, columns), np.float64)
            run_tasks(sphere_texel_solid_angles, size, int(columns), float(scale), float(offset), float(half),
                      computed)
            if columns < size:
                whole = np.full((size, size), np.nan)
                whole[:, :columns] = computed
                computed = whole
            solid_angles.append(computed)
        return solid_angles[0]

    u_sign = _u_sign(preset_id)
    if channels == 3:
        _area_faces(pano32, row_weight, block_max, block_min, block_flag, bright, size, preset_id, layout_key,
                    major64, axis_u64, axis_v64, scale, offset, half, shift, u_sign, refine, factor,
                    texel_solid_angles, out)
        return out
    # the tile kernels are compiled for three channels alone (a second copy of their loops for
    # other counts cost 0.55 s of a first run's compiling): other counts go three at a time, the
    # last channel repeated to fill a group, with the refinement's tests on all of them as above
    rgb = np.empty((6, size, size, 3), np.float32)
    for first in range(0, channels, 3):
        group = [min(c, channels - 1) for c in range(first, first + 3)]
        _area_faces(np.ascontiguousarray(pano32[..., group]), row_weight, block_max, block_min, block_flag, bright,
                    size, preset_id, layout_key, major64, axis_u64, axis_v64, scale, offset, half, shift, u_sign,
                    refine, factor, texel_solid_angles, rgb)
        count = min(3, channels - first)
        out[..., first:first + count] = rgb[..., :count]
    return out


def _area_faces(pano32, row_weight, block_max, block_min, block_flag, bright, size, preset_id, layout_key, major64,
                axis_u64, axis_v64, scale, offset, half, shift, u_sign, refine, factor, texel_solid_angles,
                out) -> None:
    """The area filter's bake of an RGB panorama (``resample_faces``' statistics of it, or of
    the panorama it is three channels of) into ``out``, band by band of its tables."""
    pass_options = PREFETCH_TEXELS if pano32.size >= PREFETCH_MIN_VALUES else 0
    if pass_options:
        link_prefetch()
    if has_tall_texels(pano32.shape[0], half):
        link_tall_sums()
        pass_options |= TALL_RUNS
    # tables kept in memory are all six faces' at once (one parallel loop over every tile);
    # bigger ones a band of one face at a time: all of them take 40 bytes a texel, more than
    # the faces they make, so the side faces that are one face turned about +Y are baked from
    # its band of boxes as that face at their yaw plus the turn (``side_face_turns``)
    if keeps_area_tables(size):
        groups, step = [((0, 6), [(0, shift)])], size
    else:
        groups = {}
        for face, (source, turn) in enumerate(side_face_turns(major64, axis_u64, axis_v64, preset_id)):
            turned = shift + turn
            groups.setdefault(source, []).append((face, turned - math.floor(turned)))
        groups, step = [((source, source + 1), members) for source, members in groups.items()], band_rows(size)
    for faces, members in groups:
        bases = tuple(m[faces[0]:faces[1]] for m in (major64, axis_u64, axis_v64))
        for row0 in range(0, size, step):
            rows = min(step, size - row0)
            band = (faces, row0, rows)
            boxes = box_tables(size, preset_id, pano32.shape, layout_key, *band, *bases, scale, offset, half,
                               texel_solid_angles)
            box_key = box_table_key(size, preset_id, pano32.shape, layout_key, *band, half)
            for first_face, band_shift in members:
                _area_band(pano32, row_weight, block_max, block_min, block_flag, size, preset_id, bases, scale,
                           offset, half, boxes, box_key, row0, band_shift, u_sign, refine, factor, bright, pass_options,
                           out[first_face:first_face + faces[1] - faces[0]])
            del boxes
