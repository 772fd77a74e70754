"""The one texture model that flows from bakers to writers to the preview.

A ``Texture`` holds float32 mip levels in a fixed memory layout:

==========  ===================  ==============================================
kind        level shape          notes
==========  ===================  ==============================================
``2d``      ``(H, W, C)``        row 0 is the top row as an image viewer shows it
``cube``    ``(6, N, N, C)``     faces in KTX order +X, -X, +Y, -Y, +Z, -Z,
                                 rows top to bottom (see ``conventions``)
``volume``  ``(D, H, W, C)``     x varies fastest, then y, then z
==========  ===================  ==============================================

Values are always linear-light floats.  ``colorspace`` records how 8-bit storage
should encode them (``srgb`` for colour, ``linear`` for data); the writers apply it.

One exception: a baker whose level would be several times the size of the file (a volume
stored as ``r8`` is a quarter of its float32 level) may hand the writer a
:class:`StoredLevel`, the level already in its storage format, converted a slab at a time
by the writer's own encoder.  Only the KTX2 writer takes them, for that format.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import BakeError

KINDS = ("2d", "cube", "volume")
SEMANTICS = ("color", "normal", "height", "displacement", "data")
COLORSPACES = ("linear", "srgb")


def mip_extent(size: int, level: int) -> int:
    """Size of one dimension at mip ``level``: ``max(1, size >> level)``.

    Parameters
    ----------
    size : int
        Size of the dimension at level 0.
    level : int
        Mip level, 0 for the base.

    Returns
    -------
    int
        The dimension at that level.
    """
    return max(1, size >> level)


def full_chain_length(*sizes: int) -> int:
    """Number of levels of a full mip chain: ``floor(log2(max(sizes))) + 1``.

    Parameters
    ----------
    *sizes : int
        The level-0 dimensions.

    Returns
    -------
    int
        Levels down to 1 texel in every dimension.
    """
    return int(max(sizes)).bit_length()


#: Values per slab when a large array is scanned (a boolean temporary of 4 MiB, not the array's size).
SCAN_CHUNK = 1 << 22


def all_finite(values: np.ndarray) -> bool:
    """Whether every value of ``values`` is finite, scanned in slabs.

    Parameters
    ----------
    values : numpy.ndarray

    Returns
    -------
    bool
    """
    flat = np.asarray(values).reshape(-1)
    return all(np.isfinite(flat[start:start + SCAN_CHUNK]).all() for start in range(0, flat.size, SCAN_CHUNK))


@dataclass
class StoredLevel:
    """A mip level already in its storage format (see the module docstring).

    Parameters
    ----------
    data : numpy.ndarray
        The format's components, as ``texbake.formats.pixels.encode`` returns them.
    format : str
        The storage format's name.
    shape : tuple of int
        The float level's shape the data stands for.
    clamped, negative : int
        What the encoding clamped, and how many of those were negative.
    """

    data: np.ndarray
    format: str
    shape: tuple
    clamped: int = 0
    negative: int = 0

    @property
    def ndim(self) -> int:
        """Dimensions of the float level."""
        return len(self.shape)


@dataclass
class Texture:
    """A baked texture: kind, float32 mip levels, semantic, colour space, metadata.

    Parameters
    ----------
    kind : {'2d', 'cube', 'volume'}
        Texture type.
    levels : list of numpy.ndarray or StoredLevel
        Mip levels, largest first, float32, shaped as the module docstring says (or
        already stored, see :class:`StoredLevel`).
    semantic : {'color', 'normal', 'height', 'displacement', 'data'}
        What the values mean.
    colorspace : {'linear', 'srgb'}
        Encoding for 8-bit storage.  Values themselves are always linear.
    metadata : dict of str to str
        Conventions and provenance, written as EXR attributes or KTX2 keys.
    allow_nonfinite : bool
        Permit NaN/Inf in the levels.  Off by default: no NaN or Inf reaches an
        output unless the user asked for it.
    storage : str, optional
        The storage format the baker chose (what ``texbake.write`` uses by default);
        not written into files.

    Raises
    ------
    BakeError
        If a level has the wrong shape, dtype, channel count, mip size or holds
        non-finite values that were not allowed.
    """

    kind: str
    levels: list
    semantic: str = "color"
    colorspace: str = "linear"
    metadata: dict = field(default_factory=dict)
    allow_nonfinite: bool = False
    storage: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise BakeError(f"texture kind must be one of {KINDS}, got {self.kind!r}")
        if self.semantic not in SEMANTICS:
            raise BakeError(f"texture semantic must be one of {SEMANTICS}, got {self.semantic!r}")
        if self.colorspace not in COLORSPACES:
            raise BakeError(f"texture colorspace must be one of {COLORSPACES}, got {self.colorspace!r}")
        if not self.levels:
            raise BakeError("texture has no levels")
        self.levels = [level if isinstance(level, StoredLevel) else np.ascontiguousarray(level, dtype=np.float32)
                       for level in self.levels]
        self.metadata = {str(k): str(v) for k, v in self.metadata.items()}
        rank = 3 if self.kind == "2d" else 4
        base = self.levels[0]
        if base.ndim != rank:
            raise BakeError(f"{self.kind} texture levels must have {rank} dimensions, got shape {base.shape}")
        if not 1 <= base.shape[-1] <= 4:
            raise BakeError(f"texture must have 1 to 4 channels, got {base.shape[-1]}")
        if self.kind == "cube" and (base.shape[0] != 6 or base.shape[1] != base.shape[2]):
            raise BakeError(f"cube levels must be (6, N, N, C), got {base.shape}")
        if len(self.levels) > full_chain_length(*self.extent):
            raise BakeError(
                f"{len(self.levels)} levels is more than a full chain for {self.extent}"
            )
        for index, level in enumerate(self.levels):
            expected = self.level_shape(index)
            if level.shape != expected:
                raise BakeError(f"mip level {index} has shape {level.shape}, expected {expected}")
            # (a stored level's encoder saw every value and refuses non-finite ones)
            if not self.allow_nonfinite and not isinstance(level, StoredLevel) and not all_finite(level):
                count = int((~np.isfinite(level)).sum())
                raise BakeError(f"mip level {index} holds {count} NaN/Inf values")

    def __repr__(self) -> str:
        width, height, depth = self.extent
        size = f"{width}x{height}x{depth}" if self.kind == "volume" else f"{width}x{height}"
        return (f"Texture(kind={self.kind!r}, size={size}, levels={len(self.levels)}, channels={self.channels}, "
                f"semantic={self.semantic!r}, colorspace={self.colorspace!r})")

    def to_numpy(self, level: int = 0) -> np.ndarray:
        """A copy of one mip level as float32, in the layout of the module docstring.

        Parameters
        ----------
        level : int
            Mip level (0 is the largest).

        Returns
        -------
        numpy.ndarray

        Raises
        ------
        BakeError
            If the level is a :class:`StoredLevel` (read the written file back instead).
        """
        if isinstance(self.levels[level], StoredLevel):
            raise BakeError(f"mip level {level} is stored as {self.levels[level].format}; read the file back")
        return self.levels[level].copy()

    @classmethod
    def from_numpy(cls, levels, kind: str | None = None, semantic: str = "color", colorspace: str = "linear",
                   metadata: dict | None = None) -> "Texture":
        """A Texture from one array or a list of mip levels (validated like any other).

        Parameters
        ----------
        levels : numpy.ndarray or list of numpy.ndarray
            Level 0, or all levels, shaped as the module docstring says.
        kind : {'2d', 'cube', 'volume'}, optional
            Default: ``2d`` for 3-D arrays, ``cube`` for ``(6, N, N, C)``, else ``volume``.
        semantic, colorspace, metadata
            As the constructor.

        Returns
        -------
        Texture
        """
        if isinstance(levels, np.ndarray):
            levels = [levels]
        base = np.asarray(levels[0])
        if kind is None:
            kind = "2d" if base.ndim == 3 else ("cube" if base.ndim == 4 and base.shape[0] == 6
                                                and base.shape[1] == base.shape[2] else "volume")
        return cls(kind, list(levels), semantic=semantic, colorspace=colorspace, metadata=dict(metadata or {}))

    @property
    def channels(self) -> int:
        """Number of channels (1 to 4)."""
        return int(self.levels[0].shape[-1])

    @property
    def extent(self) -> tuple:
        """Level-0 size as ``(width, height, depth)``; depth is 1 unless a volume."""
        base = self.levels[0]
        if self.kind == "2d":
            return (base.shape[1], base.shape[0], 1)
        if self.kind == "cube":
            return (base.shape[2], base.shape[1], 1)
        return (base.shape[2], base.shape[1], base.shape[0])

    def level_shape(self, level: int) -> tuple:
        """Array shape of mip ``level`` under the halving rule.

        Parameters
        ----------
        level : int
            Mip level.

        Returns
        -------
        tuple of int
            The expected array shape.
        """
        width, height, depth = (mip_extent(s, level) for s in self.extent)
        channels = self.channels
        if self.kind == "2d":
            return (height, width, channels)
        if self.kind == "cube":
            return (6, height, width, channels)
        return (depth, height, width, channels)
