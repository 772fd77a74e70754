"""Pixel formats: the table of storage formats and float <-> bytes codecs.

Float to storage conversion is explicit and counted:

* UNORM rounds to nearest (``rint``), so 0.5 is stored as 128 in 8 bit and a flat
  normal (0, 0, 1) encodes as (128, 128, 255).  Values outside [0, 1] are clamped
  and counted.
* sRGB formats apply the sRGB transfer to R, G, B (alpha stays linear), then round.
* Half floats: values beyond +-65504 are clamped (policy ``clamp``, counted) or
  refused (policy ``error``); numpy's own cast would turn them into Inf silently.
* ``rgb9e5`` and ``b10g11r11`` are unsigned: negatives become 0 and are counted;
  values above 65408 (rgb9e5), 65024 (11-bit) and 64512 (10-bit) are clamped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

HALF_MAX = 65504.0
RGB9E5_MAX = 511.0 / 512.0 * 65536.0
UF11_MAX = 65024.0
UF10_MAX = 64512.0


@dataclass(frozen=True)
class PixelFormat:
    """One storage format.

    Attributes
    ----------
    name : str
        texbake's name (``rgba16f``).
    vk_format : int
        ``VkFormat`` enum value.
    channels : int
        Stored channels.
    type_size : int
        KTX2 ``typeSize``: bytes per component (1 for 8-bit, 4 for packed 32-bit).
    texel_bytes : int
        Bytes per texel.
    encoding : str
        ``unorm``, ``srgb``, ``sfloat`` or ``packed``.
    """

    name: str
    vk_format: int
    channels: int
    type_size: int
    texel_bytes: int
    encoding: str

    @property
    def component_dtype(self):
        """numpy dtype of one stored component (packed formats: uint32 words)."""
        if self.encoding == "sfloat":
            return np.dtype("<f2") if self.type_size == 2 else np.dtype("<f4")
        if self.encoding == "packed":
            return np.dtype("<u4")
        return np.dtype("<u1") if self.type_size == 1 else np.dtype("<u2")


FORMATS = {
    f.name: f
    for f in (
        PixelFormat("r8", 9, 1, 1, 1, "unorm"),
        PixelFormat("rg8", 16, 2, 1, 2, "unorm"),
        PixelFormat("rgba8", 37, 4, 1, 4, "unorm"),
        PixelFormat("rgba8-srgb", 43, 4, 1, 4, "srgb"),
        PixelFormat("r16", 70, 1, 2, 2, "unorm"),
        PixelFormat("rgba16", 91, 4, 2, 8, "unorm"),
        PixelFormat("r16f", 76, 1, 2, 2, "sfloat"),
        PixelFormat("rg16f", 83, 2, 2, 4, "sfloat"),
        PixelFormat("rgba16f", 97, 4, 2, 8, "sfloat"),
        PixelFormat("r32f", 100, 1, 4, 4, "sfloat"),
        PixelFormat("rgba32f", 109, 4, 4, 16, "sfloat"),
        PixelFormat("b10g11r11", 122, 3, 4, 4, "packed"),
        PixelFormat("rgb9e5", 123, 3, 4, 4, "packed"),
    )
}
BY_VK_FORMAT = {f.vk_format: f for f in FORMATS.values()}


def get_format(name: str) -> PixelFormat:
    """Look up a format by name.

    Parameters
    ----------
    name : str
        A key of ``FORMATS``.

    Returns
    -------
    PixelFormat

    Raises
    ------
    ConfigError
        Listing the known formats.
    """
    try:
        return FORMATS[str(name).lower()]
    except KeyError:
        raise ConfigError(f"format: expected one of {', '.join(FORMATS)}, got {name!r}") from None


@dataclass
class EncodeStats:
    """What the conversion to storage had to change."""

    clamped: int = 0
    negative: int = 0

    def add(self, other: "EncodeStats") -> None:
        """Accumulate another level's counts."""
        self.clamped += other.clamped
        self.negative += other.negative


#: Values per slab when unorm/sRGB encoding works through a large array (8 MiB of float64).
UNORM_CHUNK_VALUES = 1 << 20


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (IEC 61966-2-1 piecewise curve)."""
    x = np.clip(linear, 0.0, 1.0).astype(np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded [0, 1] -> linear [0, 1]."""
    x = np.asarray(encoded, dtype=np.float64)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def fit_channels(values: np.ndarray, channels: int, format_name: str, dtype=None) -> np.ndarray:
    """Pad a ``(..., C)`` array to ``channels``: missing colour = 0, missing alpha = 1.

    Parameters
    ----------
    values : numpy.ndarray
        Texel data, last axis channels.
    channels : int
        Channels the format stores.
    format_name : str
        For the error message.
    dtype : numpy.dtype, optional
        Result type (converted while padding, in one allocation); default ``values``'s.

    Returns
    -------
    numpy.ndarray

    Raises
    ------
    ConfigError
        If the texture has more channels than the format stores.
    """
    dtype = values.dtype if dtype is None else np.dtype(dtype)
    have = values.shape[-1]
    if have > channels:
        raise ConfigError(f"format {format_name} stores {channels} channel(s), the texture has {have}")
    if have == channels:
        return values.astype(dtype, copy=False)
    # empty, then every channel written once: zeros would touch the whole array twice
    out = np.empty(values.shape[:-1] + (channels,), dtype=dtype)
    out[..., :have] = values
    out[..., have:] = 0.0
    if channels == 4:
        out[..., 3] = 1.0
    return out


def _encode_ufloat(values: np.ndarray, mantissa_bits: int) -> np.ndarray:
    """Round non-negative float64 values to an unsigned 5-bit-exponent float code."""
    mant, exp = np.frexp(values)
    exponent = np.maximum(exp - 1, -14)
    quantum = np.ldexp(1.0, exponent - mantissa_bits)
    m = np.rint(values / quantum)
    carry = m >= 2 ** (mantissa_bits + 1)
    exponent = np.where(carry, exponent + 1, exponent)
    m = np.where(carry, m / 2, m)
    normal = m >= 2**mantissa_bits
    code = np.where(normal, ((exponent + 15) << mantissa_bits) | (m.astype(np.int64) - 2**mantissa_bits), m.astype(np.int64))
    return np.where(values == 0, 0, code).astype(np.uint32)


def _decode_ufloat(code: np.ndarray, mantissa_bits: int) -> np.ndarray:
    code = code.astype(np.int64)
    e = code >> mantissa_bits
    m = code & (2**mantissa_bits - 1)
    normal = np.ldexp(1.0 + m / 2**mantissa_bits, e - 15)
    sub = np.ldexp(m / 2**mantissa_bits, -14)
    return np.where(e == 0, sub, normal)


def _encode_rgb9e5(rgb: np.ndarray) -> np.ndarray:
    """Shared-exponent encoding as in EXT_texture_shared_exponent (N=9, B=15)."""
    maxrgb = rgb.max(axis=-1)
    _, exp = np.frexp(np.maximum(maxrgb, 1e-30))
    exp_p = np.maximum(-16, exp - 1) + 16
    max_s = np.floor(maxrgb / np.ldexp(1.0, exp_p - 24) + 0.5)
    exp_shared = np.where(max_s >= 512, exp_p + 1, exp_p)
    scale = np.ldexp(1.0, exp_shared - 24)[..., None]
    mant = np.floor(rgb / scale + 0.5).astype(np.uint32)
    mant = np.minimum(mant, 511)
    e = exp_shared.astype(np.uint32)
    return mant[..., 0] | (mant[..., 1] << 9) | (mant[..., 2] << 18) | (e << 27)


def encode(values: np.ndarray, fmt: PixelFormat, overflow: str = "clamp"):
    """Convert linear float texels to the storage components of ``fmt``.

    Parameters
    ----------
    values : numpy.ndarray
        ``(..., C)`` float32, finite.
    fmt : PixelFormat
        Target format.
    overflow : {'clamp', 'error'}
        What to do with values beyond the format's range.

    Returns
    -------
    data : numpy.ndarray
        ``(..., channels)`` components (or ``(...)`` uint32 words for packed formats).
    stats : EncodeStats
        Counts of clamped and negative values.

    Raises
    ------
    ConfigError
        If ``overflow='error'`` and a value is out of range.
    """
    stats = EncodeStats()
    if fmt.encoding in ("unorm", "srgb"):
        values = np.asarray(values)
        step = max(1, UNORM_CHUNK_VALUES // max(1, int(np.prod(values.shape[1:], dtype=np.int64))))
        if values.ndim > 1 and values.shape[0] > step:
            # slabs of leading rows: the float64 working copy stays small, the bytes the same
            if values.shape[-1] > fmt.channels:
                fit_channels(values[:1], fmt.channels, fmt.name)  # the error, before any work
            data = np.empty(values.shape[:-1] + (fmt.channels,), fmt.component_dtype)
            for start in range(0, values.shape[0], step):
                data[start:start + step], part_stats = encode(values[start:start + step], fmt, overflow)
                stats.add(part_stats)
            return data, stats
        # float64 so values exactly halfway between codes round the same way everywhere
        x = fit_channels(np.array(values, dtype=np.float64), fmt.channels, fmt.name)
        negative = x < 0.0
        stats.negative = int(np.count_nonzero(negative))
        stats.clamped = stats.negative + int(np.count_nonzero(x > 1.0))
        np.clip(x, 0.0, 1.0, out=x)
        if fmt.encoding == "srgb":
            x[..., :3] = srgb_encode(x[..., :3])
        x *= 255.0 if fmt.type_size == 1 else 65535.0
        data = np.rint(x, out=x).astype(fmt.component_dtype)
        return data, stats
    if fmt.encoding == "sfloat":
        values = np.asarray(values)
        if not np.issubdtype(values.dtype, np.floating):
            values = values.astype(np.float64)
        if fmt.type_size == 2 and values.size and (values.max() > HALF_MAX or values.min() < -HALF_MAX):
            stats.clamped = int(np.count_nonzero(np.abs(values) > HALF_MAX))
            if overflow == "error":
                raise ConfigError(
                    f"{stats.clamped} value(s) exceed the half-float range +-65504 of {fmt.name} "
                    f"(largest {np.abs(values).max():.6g}); set overflow to clamp (--overflow clamp) or use a 32-bit format"
                )
            values = np.clip(values, -HALF_MAX, HALF_MAX)
        if fmt.type_size == 2 and values.dtype == np.float32 and values.ndim and values.shape[-1] <= fmt.channels:
            # numpy's float16 conversion goes through a generic per-value routine; this one rounds
            # the same, about 3x faster
            from ..kernels.halves import to_float16

            return to_float16(values, fmt.channels), stats
        # Pad straight into the output: one allocation, and float32 -> float16 rounds once,
        # exactly as through float64.
        return fit_channels(values, fmt.channels, fmt.name, fmt.component_dtype), stats
    x = fit_channels(np.asarray(values, dtype=np.float64), fmt.channels, fmt.name)
    limit = RGB9E5_MAX if fmt.name == "rgb9e5" else np.array([UF11_MAX, UF11_MAX, UF10_MAX])
    neg = x < 0.0
    over = x > limit
    stats.negative = int(neg.sum())
    stats.clamped = int(over.sum())
    if stats.clamped and overflow == "error":
        raise ConfigError(
            f"{stats.clamped} value(s) exceed the range of {fmt.name} (largest {x.max():.6g}); "
            "set overflow to clamp (--overflow clamp) or use rgba16f/rgba32f"
        )
    x = np.clip(x, 0.0, limit)
    if fmt.name == "rgb9e5":
        data = _encode_rgb9e5(x)
    else:
        r = _encode_ufloat(x[..., 0], 6)
        g = _encode_ufloat(x[..., 1], 6)
        b = _encode_ufloat(x[..., 2], 5)
        data = (r | (g << 11) | (b << 22)).astype(np.uint32)
    return data, stats


def decode(data: np.ndarray, fmt: PixelFormat) -> np.ndarray:
    """Convert stored components back to linear float32 texels.

    Parameters
    ----------
    data : numpy.ndarray
        Components as returned by :func:`encode`.
    fmt : PixelFormat
        Their format.

    Returns
    -------
    numpy.ndarray
        ``(..., channels)`` float32.
    """
    if fmt.encoding in ("unorm", "srgb"):
        top = 255.0 if fmt.type_size == 1 else 65535.0
        x = data.astype(np.float64) / top
        if fmt.encoding == "srgb":
            x[..., :3] = srgb_decode(x[..., :3])
        return x.astype(np.float32)
    if fmt.encoding == "sfloat":
        return data.astype(np.float32)
    words = data.astype(np.uint32)
    if fmt.name == "rgb9e5":
        e = (words >> 27).astype(np.int64)
        scale = np.ldexp(1.0, e - 24)
        chans = [((words >> shift) & 511) * scale for shift in (0, 9, 18)]
    else:
        chans = [
            _decode_ufloat(words & 0x7FF, 6),
            _decode_ufloat((words >> 11) & 0x7FF, 6),
            _decode_ufloat((words >> 22) & 0x3FF, 5),
        ]
    return np.stack(chans, axis=-1).astype(np.float32)
