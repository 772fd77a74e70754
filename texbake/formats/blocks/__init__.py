"""GPU block-compressed formats: the table, and one encode/decode entry point.

Who encodes what:

* BC1, BC4, BC5, BC7: ``etcpak`` (BC7 through its bc7enc).
* ASTC 4x4 and 6x6, LDR and HDR: ``astc-encoder-py`` (ARM's astcenc).
* BC6H (unsigned): texbake's own encoder, :mod:`texbake.kernels.bc6h`.

Decoding, for ``inspect``, the preview and the tests, goes through decoders that
share no code with the encoders: ``texture2ddecoder`` for BC1/4/5/7 and LDR ASTC,
OpenImageIO's DDS reader (bcdec) for BC6H, and astcenc's decompressor for HDR ASTC
(the reference codec; texture2ddecoder clamps to 8 bits).

Values reach an encoder in the storage representation of the block format's
*twin*, the uncompressed format it stands in for (``bc5`` for ``rg8``, ``bc6h``
for ``rgba16f``), so the bakers store exactly what they store for the twin.
Edge blocks are padded by repeating the last row and column; the padding is
cropped on decode and never read back as data.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ...errors import ConfigError
from ..pixels import encode, get_format

QUALITIES = ("fast", "normal", "best")
DEFAULT_QUALITY = "normal"


@dataclass(frozen=True)
class BlockFormat:
    """One block-compressed storage format.

    Attributes
    ----------
    name : str
        texbake's name (``bc7-srgb``).
    vk_format : int
        ``VkFormat`` enum value.
    block : tuple of int
        Texel block width and height.
    block_bytes : int
        Bytes per block.
    twin : str
        The uncompressed format whose values it stores (``pixels.FORMATS``).
    model : int
        Khronos Data Format colour model (BC1A 128 ... BC7 134, ASTC 162).
    samples : tuple
        ``(bit offset, bit length, channel id)`` of each DFD sample.
    suffix : str
        ``unorm``, ``srgb``, ``ufloat`` or ``sfloat``.
    """

    name: str
    vk_format: int
    block: tuple
    block_bytes: int
    twin: str
    model: int
    samples: tuple
    suffix: str
    type_size: int = 1
    encoding: str = "block"

    @property
    def texel_bytes(self) -> int:
        """Bytes of one block: the unit KTX2 aligns levels to."""
        return self.block_bytes

    @property
    def channels(self) -> int:
        """Channels a decode returns (the twin's)."""
        return get_format(self.twin).channels

    @property
    def family(self) -> str:
        """``bc``, ``bc6h`` or ``astc``: which encoder module."""
        if self.model == 162:
            return "astc"
        return "bc6h" if self.model == 133 else "bc"

    @property
    def decoder(self) -> str:
        """The independent decoder texbake reads this format with."""
        if self.family == "bc6h":
            return "OpenImageIO DDS reader (bcdec)"
        return "astcenc decompressor" if self.suffix == "sfloat" else "texture2ddecoder"

    def level_bytes(self, width: int, height: int) -> int:
        """Bytes of one ``width`` x ``height`` image: whole blocks, rounded up."""
        blocks_x = -(-width // self.block[0])
        blocks_y = -(-height // self.block[1])
        return blocks_x * blocks_y * self.block_bytes


_ONE = ((0, 64, 0),)
_WIDE = ((0, 128, 0),)
_FLOAT, _SIGNED = 0x80, 0x40

BLOCK_FORMATS = {
    f.name: f
    for f in (
        BlockFormat("bc1", 131, (4, 4), 8, "rgba8", 128, _ONE, "unorm"),
        BlockFormat("bc1-srgb", 132, (4, 4), 8, "rgba8-srgb", 128, _ONE, "srgb"),
        BlockFormat("bc4", 139, (4, 4), 8, "r8", 131, _ONE, "unorm"),
        BlockFormat("bc5", 141, (4, 4), 16, "rg8", 132, ((0, 64, 0), (64, 64, 1)), "unorm"),
        BlockFormat("bc6h", 143, (4, 4), 16, "rgba16f", 133, ((0, 128, _FLOAT),), "ufloat"),
        BlockFormat("bc7", 145, (4, 4), 16, "rgba8", 134, _WIDE, "unorm"),
        BlockFormat("bc7-srgb", 146, (4, 4), 16, "rgba8-srgb", 134, _WIDE, "srgb"),
        BlockFormat("astc-4x4", 157, (4, 4), 16, "rgba8", 162, _WIDE, "unorm"),
        BlockFormat("astc-4x4-srgb", 158, (4, 4), 16, "rgba8-srgb", 162, _WIDE, "srgb"),
        BlockFormat("astc-6x6", 165, (6, 6), 16, "rgba8", 162, _WIDE, "unorm"),
        BlockFormat("astc-6x6-srgb", 166, (6, 6), 16, "rgba8-srgb", 162, _WIDE, "srgb"),
        BlockFormat("astc-4x4-hdr", 1000066000, (4, 4), 16, "rgba16f", 162, ((0, 128, _FLOAT | _SIGNED),), "sfloat"),
        BlockFormat("astc-6x6-hdr", 1000066004, (6, 6), 16, "rgba16f", 162, ((0, 128, _FLOAT | _SIGNED),), "sfloat"),
    )
}
BLOCK_BY_VK_FORMAT = {f.vk_format: f for f in BLOCK_FORMATS.values()}


def is_block_format(name) -> bool:
    """Whether ``name`` is a block-compressed format."""
    return str(name).lower() in BLOCK_FORMATS


def get_block_format(name: str) -> BlockFormat:
    """Look up a block format by name.

    Raises
    ------
    ConfigError
        Listing the known block formats.
    """
    try:
        return BLOCK_FORMATS[str(name).lower()]
    except KeyError:
        raise ConfigError(f"format: expected one of {', '.join(BLOCK_FORMATS)}, got {name!r}") from None


def check_quality(quality: str) -> str:
    """Validate a ``quality`` setting; return it lower-cased."""
    value = str(quality).lower()
    if value not in QUALITIES:
        raise ConfigError(f"quality: expected one of {', '.join(QUALITIES)}, got {quality!r}")
    return value


def worker_count(threads: int = 0) -> int:
    """Encoder workers: ``threads``, else ``NUMBA_NUM_THREADS`` (which ``-j`` and the
    cluster set per process), else every core."""
    if threads:
        return int(threads)
    try:
        configured = int(os.environ.get("NUMBA_NUM_THREADS", "0"))
    except ValueError:
        configured = 0
    return configured if configured > 0 else (os.cpu_count() or 1)


def pad_to_blocks(image: np.ndarray, block) -> np.ndarray:
    """Repeat the last row and column so both sides are whole blocks."""
    height, width = image.shape[:2]
    pad_y = -height % block[1]
    pad_x = -width % block[0]
    if not (pad_x or pad_y):
        return np.ascontiguousarray(image)
    return np.pad(image, ((0, pad_y), (0, pad_x)) + ((0, 0),) * (image.ndim - 2), mode="edge")


def encode_blocks(level: np.ndarray, fmt: BlockFormat, quality: str = DEFAULT_QUALITY, threads: int = 0):
    """Encode one 2D image (a level, face or slice) into blocks.

    Parameters
    ----------
    level : numpy.ndarray
        ``(H, W, C)`` float32 in the twin format's value representation.
    fmt : BlockFormat
        Target format.
    quality : {'fast', 'normal', 'best'}
        Encoder effort (the README's "GPU block-compressed formats" says what each does).
    threads : int
        Workers (threads; processes for BC7, whose encoder holds Python's lock), 0 for
        ``NUMBA_NUM_THREADS`` or all cores; the bytes do not depend on it.

    Returns
    -------
    payload : bytes
        ``ceil(W / bw) * ceil(H / bh)`` blocks, row-major.
    stats : EncodeStats
        What the conversion to the twin's range clamped.
    """
    quality = check_quality(quality)
    twin = get_format(fmt.twin)
    if level.ndim == 2:
        level = level[..., None]
    if fmt.family == "bc6h":
        from .bc6h import encode_bc6h

        return encode_bc6h(level, quality)
    stored, stats = encode(level, twin, "clamp")
    if fmt.family == "astc":
        from .astc import encode_astc

        return encode_astc(stored, fmt, quality, threads), stats
    from .bc import encode_bc

    return encode_bc(stored, fmt, quality, threads), stats


def decode_blocks(payload: bytes, fmt: BlockFormat, width: int, height: int) -> np.ndarray:
    """Decode one 2D image's blocks with an independent decoder.

    Parameters
    ----------
    payload : bytes
        Exactly ``fmt.level_bytes(width, height)`` bytes.
    fmt : BlockFormat
        Their format.
    width, height : int
        Image size in texels (the padding is cropped).

    Returns
    -------
    numpy.ndarray
        ``(height, width, fmt.channels)`` float32 in the twin's value representation
        decoded to linear (sRGB formats give linear colour).
    """
    if len(payload) != fmt.level_bytes(width, height):
        raise ConfigError(f"{fmt.name}: {len(payload)} bytes for a {width}x{height} image, "
                          f"expected {fmt.level_bytes(width, height)}")
    padded_w = width + (-width % fmt.block[0])
    padded_h = height + (-height % fmt.block[1])
    if fmt.family == "bc6h":
        from .bc6h import decode_bc6h

        rgb = decode_bc6h(payload, padded_w, padded_h)
        values = np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=-1)
    elif fmt.suffix == "sfloat":
        from .astc import decode_astc_hdr

        values = decode_astc_hdr(payload, fmt, padded_w, padded_h)
    else:
        from .bc import decode_ldr

        values = decode_ldr(payload, fmt, padded_w, padded_h)
    values = values[:height, :width, :fmt.channels]
    return np.ascontiguousarray(values, dtype=np.float32)
