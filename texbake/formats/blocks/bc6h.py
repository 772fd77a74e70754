"""BC6H (unsigned float): texbake's encoder; decoding through OpenImageIO's DDS reader."""

from __future__ import annotations

import os
import struct
import tempfile

import numpy as np

from ...errors import FormatError
from ..pixels import HALF_MAX, EncodeStats
from . import pad_to_blocks

_QUALITY_INDEX = {"fast": 0, "normal": 1, "best": 2}
_DXGI_BC6H_UF16 = 95


def encode_bc6h(level: np.ndarray, quality: str):
    """Encode ``(H, W, C)`` linear float32 RGB as BC6H blocks.

    Negative values become 0 and values above 65504 are clamped to it (BC6H UFLOAT
    stores unsigned half floats); both are counted.

    Returns
    -------
    payload : bytes
    stats : EncodeStats
    """
    from ...kernels import bc6h

    rgb = np.asarray(level[..., :3], dtype=np.float32)
    if rgb.shape[-1] < 3:
        rgb = np.concatenate([rgb] + [rgb[..., :1]] * (3 - rgb.shape[-1]), axis=-1)
    stats = EncodeStats(negative=int(np.count_nonzero(rgb < 0)))
    stats.clamped = stats.negative + int(np.count_nonzero(rgb > HALF_MAX))
    halves = np.clip(rgb, 0.0, HALF_MAX).astype(np.float16).view(np.uint16)
    padded = pad_to_blocks(halves, (4, 4))
    height, width = padded.shape[:2]
    blocks = (padded.reshape(height // 4, 4, width // 4, 4, 3).transpose(0, 2, 1, 3, 4)
              .reshape(-1, 16, 3).astype(np.int64))
    return bc6h.encode(blocks, _QUALITY_INDEX[quality]).tobytes(), stats


def _dds(payload: bytes, width: int, height: int) -> bytes:
    """A minimal DDS file (DX10 header) around BC6H_UF16 blocks."""
    flags = 0x1 | 0x2 | 0x4 | 0x1000 | 0x80000  # caps, height, width, pixel format, linear size
    header = struct.pack("<4s7I44x", b"DDS ", 124, flags, height, width, len(payload), 0, 1)
    pixel_format = struct.pack("<2I4s5I", 32, 0x4, b"DX10", 0, 0, 0, 0, 0)
    caps = struct.pack("<5I", 0x1000, 0, 0, 0, 0)
    dx10 = struct.pack("<5I", _DXGI_BC6H_UF16, 3, 0, 1, 0)  # 2D texture, one array element
    return header + pixel_format + caps + dx10 + payload


def decode_bc6h(payload: bytes, width: int, height: int) -> np.ndarray:
    """Decode whole-block BC6H data to ``(H, W, 3)`` float32 (OpenImageIO, bcdec)."""
    import OpenImageIO as oiio

    with tempfile.TemporaryDirectory(prefix="texbake-bc6h-") as folder:
        path = os.path.join(folder, "level.dds")
        with open(path, "wb") as handle:
            handle.write(_dds(payload, width, height))
        image = oiio.ImageInput.open(path)
        if image is None:
            raise FormatError(f"BC6H: OpenImageIO cannot decode the blocks ({oiio.geterror()})")
        try:
            pixels = image.read_image(0, 0, 0, 3, "float")
        finally:
            image.close()
    return np.asarray(pixels, dtype=np.float32).reshape(height, width, 3)
