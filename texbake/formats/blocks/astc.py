"""ASTC (LDR and HDR) through astc-encoder-py, ARM's astcenc."""

from __future__ import annotations

import numpy as np

from ...errors import ConfigError
from . import worker_count

#: astcenc quality presets per texbake quality.
PRESETS = {"fast": "FAST", "normal": "MEDIUM", "best": "THOROUGH"}


def _astc():
    try:
        import astc_encoder
    except ImportError:  # pragma: no cover - a declared dependency
        raise ConfigError("ASTC needs the 'astc-encoder-py' package: pip install astc-encoder-py") from None
    return astc_encoder


def _context(fmt, quality: str, threads: int):
    astc = _astc()
    profile = astc.ASTCProfile.HDR if fmt.suffix == "sfloat" else (
        astc.ASTCProfile.LDR_SRGB if fmt.suffix == "srgb" else astc.ASTCProfile.LDR)
    config = astc.ASTCConfig(profile, fmt.block[0], fmt.block[1], 1, getattr(astc.ASTCQualityPreset, PRESETS[quality]))
    return astc, astc.ASTCContext(config, worker_count(threads))


def encode_astc(stored: np.ndarray, fmt, quality: str, threads: int = 0) -> bytes:
    """Encode ``(H, W, C)`` twin components (uint8 LDR or float16 HDR) as ASTC blocks.

    astcenc pads partial blocks itself by repeating the edge, as texbake does for BC.
    Its output does not depend on the thread count.
    """
    astc, context = _context(fmt, quality, threads)
    height, width, channels = stored.shape
    if fmt.suffix == "sfloat":
        # astcenc's HDR profile encodes non-negative values; the twin (rgba16f) can hold negatives
        texels = np.ones((height, width, 4), np.float32)
        texels[..., :channels] = np.maximum(stored, 0)
        kind = astc.ASTCType.F32
    else:
        texels = np.zeros((height, width, 4), np.uint8)
        texels[..., :channels] = stored
        if channels < 4:
            texels[..., 3] = 255
        kind = astc.ASTCType.U8
    image = astc.ASTCImage(kind, width, height, 1, np.ascontiguousarray(texels).tobytes())
    return context.compress(image, astc.ASTCSwizzle())


def decode_astc_hdr(payload: bytes, fmt, width: int, height: int) -> np.ndarray:
    """Decode HDR ASTC blocks to ``(H, W, 4)`` float32 with astcenc's decompressor."""
    astc, context = _context(fmt, "fast", 1)
    image = astc.ASTCImage(astc.ASTCType.F32, width, height, 1)
    decoded = context.decompress(payload, image, astc.ASTCSwizzle())
    return np.frombuffer(decoded.data, np.float32).reshape(height, width, 4).copy()
