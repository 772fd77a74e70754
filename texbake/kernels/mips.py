"""Mip chains: cube (solid-angle box), volume (wrap-around), normal maps.

Sizes halve as ``max(1, n >> 1)``.  When a dimension halves exactly, each parent
covers two children; otherwise (odd sizes) parents take the children they overlap,
weighted by the overlap length, so every level is an exact box integral of the
one above and a constant stays exactly constant.
"""

from __future__ import annotations

import numpy as np

from ._jit import compiling_here, numba, ready_here
from ._tasks import run_tasks
from ..texture import mip_extent
from .sphere import texel_solid_angles


def overlap_matrix(n_in: int, n_out: int) -> np.ndarray:
    """``(n_out, n_in)`` weights: overlap of output cell o with input cell i, rows sum to 1.

    Parameters
    ----------
    n_in, n_out : int
        Cell counts over the same unit interval.

    Returns
    -------
    numpy.ndarray
        float64 weights.
    """
    edges_in = np.linspace(0.0, 1.0, n_in + 1)
    edges_out = np.linspace(0.0, 1.0, n_out + 1)
    lo = np.maximum(edges_out[:-1, None], edges_in[None, :-1])
    hi = np.minimum(edges_out[1:, None], edges_in[None, 1:])
    weights = np.clip(hi - lo, 0.0, None)
    return weights / weights.sum(axis=1, keepdims=True)


def box_downsample(array: np.ndarray, axes, sizes) -> np.ndarray:
    """Box-filter ``array`` down to ``sizes`` along ``axes`` (float64 result).

    Parameters
    ----------
    array : numpy.ndarray
        Input values.
    axes : sequence of int
        Axes to shrink.
    sizes : sequence of int
        Target size per axis.

    Returns
    -------
    numpy.ndarray
    """
    out = np.asarray(array, dtype=np.float64)
    for axis, size in zip(axes, sizes):
        n = out.shape[axis]
        if n == size:
            continue
        if n == 2 * size:
            moved = np.moveaxis(out, axis, 0)
            out = np.moveaxis(0.5 * (moved[0::2] + moved[1::2]), 0, axis)
        else:
            out = np.moveaxis(np.tensordot(overlap_matrix(n, size), np.moveaxis(out, axis, 0), axes=(1, 0)), 0, axis)
    return out


def wrap_downsample(array: np.ndarray, axes, sizes) -> np.ndarray:
    """Halve along ``axes`` with the [1, 3, 3, 1] / 8 filter and wrap-around borders.

    The filter reaches one texel past each parent's two children, so a tileable
    texture's last and first texels are blended: the mip tiles like the base.
    Odd sizes fall back to the box filter (wrap-free, exact partition).

    Parameters
    ----------
    array : numpy.ndarray
        Input values.
    axes : sequence of int
        Axes to shrink.
    sizes : sequence of int
        Target sizes.

    Returns
    -------
    numpy.ndarray
        float64.
    """
    out = np.asarray(array, dtype=np.float64)
    for axis, size in zip(axes, sizes):
        n = out.shape[axis]
        if n == size:
            continue
        if n != 2 * size or n < 4:
            out = box_downsample(out, [axis], [size])
            continue
        moved = np.moveaxis(out, axis, 0)
        left = np.roll(moved, 1, axis=0)[0::2]
        right = np.roll(moved, -1, axis=0)[1::2]
        out = np.moveaxis((left + 3.0 * moved[0::2] + 3.0 * moved[1::2] + right) * 0.125, 0, axis)
    return out


def cube_mip_chain(level0: np.ndarray, count: int | None = None) -> list:
    """Seamless cube mip chain: each parent is the solid-angle-weighted mean of its children.

    Parameters
    ----------
    level0 : numpy.ndarray
        ``(6, N, N, C)`` faces in KTX orientation with texel-centre sampling.
    count : int, optional
        Number of levels, default the full chain to 1x1.

    Returns
    -------
    list of numpy.ndarray
        float32 levels, level 0 first.
    """
    size = level0.shape[1]
    count = count or int(size).bit_length()
    levels = [np.ascontiguousarray(level0, dtype=np.float32)]
    # float64 from level 1 on, so a long chain does not accumulate float32 rounding
    current = levels[0]
    if count >= 3 and size % 4 == 0 and size >= 4:
        # levels 1 and 2 in one pass: level 1's float64 means (half the faces' bytes) are never
        # all held at once
        channels = current.shape[3]
        stored_1 = np.empty((6, size // 2, size // 2, channels), np.float32)
        mean_2 = np.empty((6, size // 4, size // 4, channels), np.float64)
        stored_2 = np.empty(mean_2.shape, np.float32)
        omega_0, omega_1 = texel_solid_angles(size), texel_solid_angles(size // 2)
        arguments = (current, omega_0, omega_1, stored_1, mean_2, stored_2)
        if _compiled_way(_quarter_cube, arguments):
            run_tasks(_quarter_cube, 6 * (size // 4), *arguments)
        else:
            mean_1 = _halved(current, omega_0)
            stored_1[...] = mean_1
            mean_2[...] = _halved(mean_1, omega_1)
            stored_2[...] = mean_2
        levels += [stored_1, stored_2]
        current = mean_2
    for level in range(len(levels), count):
        child_size = current.shape[1]
        parent = mip_extent(size, level)
        omega = texel_solid_angles(child_size)
        if child_size == 2 * parent:
            mean = np.empty((6, parent, parent, current.shape[3]), np.float64)
            stored = np.empty(mean.shape, np.float32)
            if _compiled_way(_halve_cube, (current, omega, mean, stored)):
                run_tasks(_halve_cube, 6 * parent, current, omega, mean, stored)
            else:
                mean[...] = _halved(current, omega)
                stored[...] = mean
            current = mean
        else:
            omega = omega[None, :, :, None]
            weighted = box_downsample(current * omega, (1, 2), (parent, parent))
            weight = box_downsample(np.broadcast_to(omega, (1, child_size, child_size, 1)), (1, 2), (parent, parent))
            current = weighted / weight
            stored = current.astype(np.float32)
        levels.append(stored)
    return levels


#: Up to how many child values a cube level is halved with numpy while the kernels are not
#: cached (``_jit.ready_here``): a default cube's levels, in milliseconds, where compiling the
#: two kernels took a first run 1-2 s; bigger levels compile, numpy's temporaries being several
#: times their size.
NUMPY_HALVING_VALUES = 1 << 22


def _compiled_way(kernel, arguments) -> bool:
    """Whether to halve ``arguments[0]`` with ``kernel`` (``run_tasks(kernel, count, *arguments)``)
    rather than with ``_halved``."""
    size = arguments[0].size
    if size > NUMPY_HALVING_VALUES:
        compiling_here(kernel, 0, 1, *arguments)
        return True
    return ready_here(kernel, 0, 1, *arguments, values=size)


def _halved(child: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``_halve_cube``'s float64 means with numpy: the same operations in the same order, so
    the same bits."""
    w00, w01 = omega[0::2, 0::2, None], omega[0::2, 1::2, None]
    w10, w11 = omega[1::2, 0::2, None], omega[1::2, 1::2, None]
    values = child.astype(np.float64)
    top = w00 * values[:, 0::2, 0::2] + w01 * values[:, 0::2, 1::2]
    bottom = w10 * values[:, 1::2, 0::2] + w11 * values[:, 1::2, 1::2]
    return (top + bottom) / (w00 + w01 + w10 + w11)


@numba.njit(cache=True, inline="always")
def _parent_weights(omega, j, i):
    """The solid angles of parent (j, i)'s 2 x 2 children, and their sum."""
    w00 = omega[2 * j, 2 * i]
    w01 = omega[2 * j, 2 * i + 1]
    w10 = omega[2 * j + 1, 2 * i]
    w11 = omega[2 * j + 1, 2 * i + 1]
    return w00, w01, w10, w11, w00 + w01 + w10 + w11


@numba.njit(cache=True, inline="always")
def _parent_value(child, face, j, i, c, weights):
    """Channel c of parent (j, i): the solid-angle-weighted mean of its children (float64)."""
    w00, w01, w10, w11, total = weights
    top = w00 * np.float64(child[face, 2 * j, 2 * i, c]) + w01 * np.float64(child[face, 2 * j, 2 * i + 1, c])
    bottom = (w10 * np.float64(child[face, 2 * j + 1, 2 * i, c])
              + w11 * np.float64(child[face, 2 * j + 1, 2 * i + 1, c]))
    return (top + bottom) / total


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _halve_cube(start, stop, child, omega, mean, stored):
    """Parent texel = solid-angle-weighted mean of its 2 x 2 children (float64)."""
    faces, size, _, channels = mean.shape
    for task in range(start, stop):
        face = task // size
        j = task - face * size
        for i in range(size):
            weights = _parent_weights(omega, j, i)
            for c in range(channels):
                value = _parent_value(child, face, j, i, c, weights)
                mean[face, j, i, c] = value
                stored[face, j, i, c] = value


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _quarter_cube(start, stop, child, omega_child, omega_mid, mid_stored, mean, stored):
    """Two ``_halve_cube`` steps at once: each parent of 4 x 4 children through its 2 x 2
    middle texels, whose float64 means are the ones ``_halve_cube`` would make."""
    faces, size, _, channels = mean.shape
    mid = np.empty((1, 2, 2, channels))
    for task in range(start, stop):
        face = task // size
        j = task - face * size
        for i in range(size):
            for dj in range(2):
                for di in range(2):
                    weights = _parent_weights(omega_child, 2 * j + dj, 2 * i + di)
                    for c in range(channels):
                        value = _parent_value(child, face, 2 * j + dj, 2 * i + di, c, weights)
                        mid[0, dj, di, c] = value
                        mid_stored[face, 2 * j + dj, 2 * i + di, c] = value
            weights = _parent_weights(omega_mid, j, i)
            for c in range(channels):
                # mid holds this parent's children at (0..1, 0..1), its (j, i) at (0, 0)
                value = _parent_value(mid, 0, 0, 0, c, weights)
                mean[face, j, i, c] = value
                stored[face, j, i, c] = value


def volume_mip_chain(level0: np.ndarray, count: int | None = None, wrap: bool = True) -> list:
    """3D mip chain of a ``(D, H, W, C)`` volume, wrap-around filtered when ``wrap``.

    Parameters
    ----------
    level0 : numpy.ndarray
        The volume.
    count : int, optional
        Levels, default full chain.
    wrap : bool
        Use the wrap-around [1,3,3,1] filter (tileable volumes) instead of a box.

    Returns
    -------
    list of numpy.ndarray
        float32 levels.
    """
    depth, height, width = level0.shape[:3]
    count = count or int(max(depth, height, width)).bit_length()
    levels = [np.ascontiguousarray(level0, dtype=np.float32)]
    current = level0.astype(np.float64)
    shrink = wrap_downsample if wrap else box_downsample
    for level in range(1, count):
        sizes = (mip_extent(depth, level), mip_extent(height, level), mip_extent(width, level))
        current = shrink(current, (0, 1, 2), sizes)
        levels.append(current.astype(np.float32))
    return levels


def streams_in_slabs(shape) -> bool:
    """Whether the next level of a ``(D, H, W, ...)`` volume's wrap-around chain can be made
    a slab of z slices at a time with the bits of :func:`wrap_downsample` (depth even from 4,
    and no odd side, whose box weights go through a matrix product)."""
    depth, height, width = shape[:3]
    return depth >= 4 and depth % 2 == 0 and all(n == 1 or n % 2 == 0 for n in (height, width))


class WrapHalver:
    """The next level of :func:`volume_mip_chain`'s wrap-around chain, from a volume seen
    once, a slab of z slices at a time, in order (see :func:`streams_in_slabs`).

    Parameters
    ----------
    shape : tuple of int
        ``(D, H, W, C)`` of the volume.
    last_slice : numpy.ndarray
        ``(1, H, W, C)`` float64: slice ``D - 1``, the first slab's wrap-around neighbour.
    """

    def __init__(self, shape, last_slice: np.ndarray):
        depth, height, width, channels = shape
        self.sides = (mip_extent(height, 1), mip_extent(width, 1))
        self.out = np.empty((depth // 2,) + self.sides + (channels,))
        self.tail = np.asarray(last_slice, np.float64)
        self.pending = None
        self.first = None
        self.made = 0

    def add(self, slab: np.ndarray) -> None:
        """The next slab: float64, an even number of z slices."""
        if self.first is None:
            self.first = slab[:1].copy()
        if self.pending is not None:
            self._parents(slab[:1])
        self.pending = slab

    def finish(self) -> np.ndarray:
        """The next level, float64 ``(D/2, H', W', C)``."""
        self._parents(self.first)
        return self.out

    def _parents(self, following) -> None:
        # children 2k - 1 .. 2k + 2 of every parent k of the pending slab, in wrap_downsample's
        # order of operations along z, then its own y and x passes over the slab
        child = np.concatenate([self.tail, self.pending, following])
        end = child.shape[0]
        along_z = (child[0:end - 2:2] + 3.0 * child[1:end - 1:2] + 3.0 * child[2:end:2] + child[3::2]) * 0.125
        parents = wrap_downsample(along_z, (1, 2), self.sides)
        self.out[self.made:self.made + parents.shape[0]] = parents
        self.made += parents.shape[0]
        self.tail = self.pending[-1:]


def wrap_chain_below(level1: np.ndarray, count: int, slab_values: int = 1 << 19) -> list:
    """Levels 1 to ``count - 1`` of :func:`volume_mip_chain` (wrap) from level 1's float64
    values, each next level made a slab at a time while the sizes allow it.

    Parameters
    ----------
    level1 : numpy.ndarray
        ``(D, H, W, C)`` float64 level 1.
    count : int
        Levels of the whole chain, level 0 included.
    slab_values : int
        About how many values a slab holds.

    Returns
    -------
    list of numpy.ndarray
        float32 levels 1 to ``count - 1``.
    """
    levels = [level1.astype(np.float32)]
    current = level1
    while len(levels) < count - 1 and streams_in_slabs(current.shape):
        depth = current.shape[0]
        step = max(2, slab_values // max(1, int(np.prod(current.shape[1:]))) // 2 * 2)
        halver = WrapHalver(current.shape, current[-1:])
        for z in range(0, depth, step):
            halver.add(current[z:z + step])
        current = halver.finish()
        levels.append(current.astype(np.float32))
    if len(levels) < count - 1:
        # what is left is small: the whole-volume chain from the current level
        levels += volume_mip_chain(current, count - len(levels), wrap=True)[1:]
    return levels


def normal_mip_chain(normals: np.ndarray, count: int | None = None, keep_length: bool = False) -> list:
    """Normal-map mips from averaged unnormalised vectors, renormalised per level.

    Each level's vector is the mean of the level-0 unit normals over its footprint
    (a box chain), so its length ``|mean| <= 1`` measures how much the normals
    vary there (Toksvig).  The stored xyz is that mean renormalised.

    Parameters
    ----------
    normals : numpy.ndarray
        ``(H, W, 3)`` unit normals.
    count : int, optional
        Levels, default full chain.
    keep_length : bool
        Append ``|mean|`` as a fourth channel.

    Returns
    -------
    list of numpy.ndarray
        float32 ``(h, w, 3)`` or ``(h, w, 4)`` levels.
    """
    height, width = normals.shape[:2]
    count = count or int(max(height, width)).bit_length()
    mean = normals.astype(np.float64)
    levels = []
    for level in range(count):
        if level:
            mean = box_downsample(mean, (0, 1), (mip_extent(height, level), mip_extent(width, level)))
        length = np.sqrt((mean * mean).sum(axis=-1, keepdims=True))
        unit = np.where(length > 0, mean / np.where(length > 0, length, 1.0), np.array([0.0, 0.0, 1.0]))
        if keep_length:
            unit = np.concatenate([unit, np.minimum(length, 1.0)], axis=-1)
        levels.append(unit.astype(np.float32))
    return levels
