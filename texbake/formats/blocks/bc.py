"""BC1, BC4, BC5 and BC7 through etcpak; LDR decoding through texture2ddecoder."""

from __future__ import annotations

import numpy as np

from ...errors import ConfigError
from ..pixels import decode, get_format
from . import pad_to_blocks

#: bc7enc settings per quality: (max partitions, uber level).
BC7_SETTINGS = {"fast": (16, 0), "normal": (64, 0), "best": (64, 2)}


def _etcpak():
    try:
        import etcpak
    except ImportError:  # pragma: no cover - a declared dependency
        raise ConfigError("BC1/BC4/BC5/BC7 need the 'etcpak' package: pip install etcpak") from None
    return etcpak


def _rgba8(stored: np.ndarray) -> np.ndarray:
    """The twin's uint8 components as RGBA8, the only layout etcpak reads."""
    height, width, channels = stored.shape
    if channels == 4:
        return stored
    rgba = np.zeros((height, width, 4), np.uint8)
    rgba[..., :channels] = stored
    rgba[..., 3] = 255
    return rgba


def encode_bc(stored: np.ndarray, fmt, quality: str) -> bytes:
    """Encode ``(H, W, C)`` uint8 twin components; see :func:`texbake.formats.blocks.encode_blocks`."""
    etcpak = _etcpak()
    rgba = np.ascontiguousarray(pad_to_blocks(_rgba8(stored), fmt.block))
    height, width = rgba.shape[:2]
    data = rgba.tobytes()
    if fmt.name.startswith("bc7"):
        params = etcpak.BC7CompressBlockParams()
        params.m_max_partitions, params.m_uber_level = BC7_SETTINGS[quality]
        return etcpak.compress_bc7(data, width, height, params)
    if fmt.name.startswith("bc1"):
        return etcpak.compress_bc1(data, width, height)
    if fmt.name == "bc4":
        return etcpak.compress_bc4(data, width, height)
    return etcpak.compress_bc5(data, width, height)


def decode_ldr(payload: bytes, fmt, width: int, height: int) -> np.ndarray:
    """Decode whole-block LDR data to the twin's linear values, ``(H, W, C)`` float32."""
    try:
        import texture2ddecoder
    except ImportError:  # pragma: no cover - a declared dependency
        raise ConfigError(f"reading {fmt.name} needs the 'texture2ddecoder' package: pip install texture2ddecoder") from None
    if fmt.family == "astc":
        bgra = texture2ddecoder.decode_astc(payload, width, height, *fmt.block)
    else:
        decoder = {"bc1": texture2ddecoder.decode_bc1, "bc4": texture2ddecoder.decode_bc4,
                   "bc5": texture2ddecoder.decode_bc5, "bc7": texture2ddecoder.decode_bc7}[fmt.name.split("-")[0]]
        bgra = decoder(payload, width, height)
    texels = np.frombuffer(bgra, np.uint8).reshape(height, width, 4)[..., [2, 1, 0, 3]]
    twin = get_format(fmt.twin)
    stored = texels[..., :twin.channels].copy()
    if fmt.name.startswith("bc1"):
        stored[..., 3:] = 255  # BC1_RGB: no alpha, whatever the block's mode
    return decode(stored, twin)
