"""Height field -> normal map (bump mapping) and displacement map.

Height channel: a 1-channel image is used as is; 2 channels (grey + alpha) use the
first; 3 or 4 channels use the Rec. 709 luma of RGB (alpha ignored).  Heights are
data: integer images are scaled to [0, 1], never sRGB-decoded, and 16-bit inputs
keep their full precision (the kernel runs in float64).

Strength
--------
``strength`` is height units per texel.  With ``height_range`` H (world units of
height 1.0) and ``world_size`` L (world units the texture spans),
``s = H * width / L``, so the same surface gives the same normals at any
resolution.

Storage
-------
UNORM formats store ``n * 0.5 + 0.5`` (flat = (128, 128, 255) in 8 bit, rounded to
nearest); float formats store n itself (``normal_encoding`` metadata says which).
``rg8`` / ``rg16f`` keep x and y; consumers rebuild ``z = sqrt(max(0, 1 - x^2 - y^2))``.
Alpha is 1, or ``|mean normal|`` per mip with ``mip_length_alpha`` (Toksvig).

Displacement: float formats store ``(h - midlevel) * scale``; ``r16`` stores h
itself (``stored = height``) so consumers compute ``(h - midlevel) * scale``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import conventions
from ..errors import ConfigError, InputError
from ..texture import Texture
from ..formats.blocks import DEFAULT_QUALITY, QUALITIES, check_quality
from .common import QUALITY_HELP, check_zstd, check_memory, first_nonfinite, option, parse_memory, value_format

FLOAT32_MAX = float(np.finfo(np.float32).max)

NORMAL_KERNELS = ("central", "sobel", "scharr", "prewitt")
NORMAL_FORMATS = ("rgba8", "rgba16", "rgba16f", "rgba32f", "rg8", "rg16f", "bc5", "bc7", "bc1", "astc-4x4", "astc-6x6")
DISP_FORMATS = ("r16f", "r32f", "r16", "bc4")
LUMA = np.array([0.2126, 0.7152, 0.0722])


@dataclass
class NormalMapSpec:
    """Options of ``texbake normalmap`` (also the YAML keys of a ``type: normalmap`` asset).

    Attributes
    ----------
    input : str
        Height image.
    kernel : str
        ``central``, ``sobel`` (default), ``scharr``, ``prewitt``.
    strength : float
        Height units per texel (default 1; ignored when the world units are given).
    height_range, world_size : float
        World units of height 1.0 and of the texture's width; both or neither.
    convention : str
        ``opengl`` (default, +Y up the image) or ``directx``.
    wrap : bool
        Tileable borders (default) or clamped.
    invert : bool
        The input is depth: height = 1 - value.
    format : str
        Normal map storage format (default ``rgba8``).
    mips : bool
        Renormalised mip chain (KTX2 only).
    mip_length_alpha : bool
        Keep ``|mean normal|`` in alpha.
    midlevel, scale : float
        Displacement = (h - midlevel) * scale.
    disp_format : str
        ``r16f`` (default), ``r32f`` or ``r16``.
    overflow : str
        ``clamp`` or ``error`` for displacement values beyond half range.
    max_memory : str
        Memory budget.
    ktx_metadata : bool
        Write texbake.* keys into KTX2.
    zstd : int
        Zstandard supercompression level for KTX2 (1-22), 0 for none.
    quality : str
        Block-compression effort (``fast``, ``normal`` default, ``best``); block formats only.
    """

    input: str = option("", help="Height image.", cli=False)
    kernel: str = option("sobel", help="Gradient kernel.", choices=NORMAL_KERNELS)
    strength: float = option(1.0, help="Height units per texel (ignored when world units are given).", metavar="X")
    height_range: float = option(0.0, help="World units of height value 1.0 (with --world-size).", metavar="X",
                                 default_text="unset")
    world_size: float = option(0.0, help="World units the texture spans (with --height-range).", metavar="X",
                               default_text="unset")
    convention: str = option("opengl", help="Normal-map frame: opengl (+Y up the image) or directx (+Y down).",
                             choices=tuple(conventions.NORMAL_CONVENTIONS))
    wrap: bool = option(True, help="Tileable borders (off: clamped).")
    invert: bool = option(False, help="The input is depth, not height.")
    format: str = option("rgba8", help="Normal map storage format.", choices=NORMAL_FORMATS)
    mips: bool = option(False, help="Renormalised mip chain (KTX2 only).")
    mip_length_alpha: bool = option(False, help="Keep |average normal| in alpha (Toksvig).")
    midlevel: float = option(0.5, help="Height that does not move.", metavar="X")
    scale: float = option(1.0, help="Displacement scale.", metavar="X")
    disp_format: str = option("r16f", help="Displacement storage format.", choices=DISP_FORMATS)
    overflow: str = option("clamp", help="Displacement beyond the format's range: clamp (counted) or error.",
                           choices=("clamp", "error"))
    max_memory: str = option("8G", help="Memory budget, e.g. 8G or 512M.", metavar="BYTES")
    ktx_metadata: bool = option(False, help="Write texbake.* keys into KTX2 (a ktx validate warning).")
    zstd: int = option(0, help="Zstandard supercompression level for KTX2 (1-22), 0 for none.", metavar="LEVEL")
    quality: str = option(DEFAULT_QUALITY, help=QUALITY_HELP, choices=QUALITIES)

    def validate(self) -> "NormalMapSpec":
        """Check every field; raise ConfigError ``field: ...`` on the first bad one."""
        for name, choices in (("kernel", NORMAL_KERNELS), ("convention", tuple(conventions.NORMAL_CONVENTIONS)),
                              ("format", NORMAL_FORMATS), ("disp_format", DISP_FORMATS),
                              ("overflow", ("clamp", "error"))):
            try:
                setattr(self, name, conventions.validate_choice(getattr(self, name), choices, name))
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        for name in ("strength", "height_range", "world_size", "midlevel", "scale"):
            if not np.isfinite(float(getattr(self, name))):
                raise ConfigError(f"{name}: expected a finite number, got {getattr(self, name)!r}")
        if (self.height_range > 0) != (self.world_size > 0):
            raise ConfigError("height_range: give both height_range and world_size (positive), or neither")
        if self.height_range < 0 or self.world_size < 0:
            raise ConfigError("world_size: height_range and world_size must be positive")
        parse_memory(self.max_memory)
        check_zstd(self.zstd)
        self.quality = check_quality(self.quality)
        return self

    def texel_strength(self, width: int) -> float:
        """``s`` in height units per texel for a ``width``-texel-wide map."""
        if self.world_size > 0:
            return self.height_range * width / self.world_size
        return float(self.strength)


def prepare_height(pixels: np.ndarray, spec: NormalMapSpec, source: str = "input") -> np.ndarray:
    """Pick the height channel, check it, apply ``invert``: ``(H, W)``, the decoded float32 values
    themselves for a one-channel file (no copy; every kernel widens them to float64 exactly),
    float64 where luma or ``invert`` computes new ones.

    Raises
    ------
    InputError
        NaN/Inf values, naming the first pixel.
    """
    channels = pixels.shape[2]
    if channels >= 3:
        height = pixels[..., :3].astype(np.float64) @ LUMA
    elif spec.invert:
        height = pixels[..., 0].astype(np.float64)
    else:
        height = np.ascontiguousarray(pixels[..., 0])
    count, first = first_nonfinite(height)
    if count:
        raise InputError(f"{source}: height map holds {count} NaN/Inf value(s), first at pixel (x={first[0]}, y={first[1]})")
    if spec.invert:
        height = 1.0 - height
    return height


def bake(spec: NormalMapSpec, height: np.ndarray):
    """Normal map of a height field.

    Parameters
    ----------
    spec : NormalMapSpec
        Validated options.
    height : numpy.ndarray
        ``(H, W)`` heights from :func:`prepare_height`.

    Returns
    -------
    texture : Texture
        ``2d`` normal texture in its storage representation.
    facts : dict
        Strength used, max slope angle, encoding.
    """
    from ..kernels import gradient, mips

    rows, cols = height.shape
    stored_format = value_format(spec.format)
    channels = 2 if stored_format in ("rg8", "rg16f") else 4
    levels_estimate = 4 / 3 if spec.mips else 1.0
    check_memory(int(rows * cols * (8 + 12 + 8 * 3 * levels_estimate + 4 * channels * levels_estimate)),
                 parse_memory(spec.max_memory), f"a {cols}x{rows} normal map")
    strength = spec.texel_strength(cols)
    biased = stored_format in ("rgba8", "rgba16", "rg8")
    if spec.mips:
        normals, lowest_z = gradient.stored_normals(height, spec.kernel, strength, spec.convention, spec.wrap)
        stored = []
        for level in mips.normal_mip_chain(normals, keep_length=spec.mip_length_alpha):
            xyz = level[..., :3]
            value = xyz * np.float32(0.5) + np.float32(0.5) if biased else xyz
            if channels == 2:
                stored.append(np.ascontiguousarray(value[..., :2]))
            else:
                alpha = level[..., 3:4] if level.shape[-1] == 4 else np.ones(level.shape[:2] + (1,), np.float32)
                stored.append(np.concatenate([value, alpha], axis=-1))
    else:
        # one level: the kernel writes the stored values (bias, alpha, steepest slope) itself
        level, lowest_z = gradient.stored_normals(height, spec.kernel, strength, spec.convention, spec.wrap,
                                                  channels, biased)
        stored = [level]
    metadata = {
        "convention": spec.convention,
        "kernel": spec.kernel,
        "strength": repr(strength),
        "wrap": "repeat" if spec.wrap else "clamp",
        "normal_encoding": "biased" if biased else "signed",
        "alpha": "mip-length" if spec.mip_length_alpha else ("none" if channels == 2 else "one"),
    }
    if channels == 2:
        metadata["z"] = "sqrt(max(0, 1 - x^2 - y^2))"
    facts = {"strength": strength, "kernel": spec.kernel, "convention": spec.convention,
             "max_slope_degrees": float(np.degrees(np.arccos(np.clip(lowest_z, -1.0, 1.0))))}
    return Texture("2d", stored, semantic="normal", colorspace="linear", metadata=metadata), facts


def bake_displacement(spec: NormalMapSpec, height: np.ndarray) -> tuple[Texture, int]:
    """Displacement map of a height field (see the module docstring for storage).

    Parameters
    ----------
    spec : NormalMapSpec
        Validated options (midlevel, scale, disp_format, overflow).
    height : numpy.ndarray
        ``(H, W)`` float64 heights.

    Returns
    -------
    texture : Texture
        ``2d`` one-channel displacement texture.
    clamped : int
        Values beyond float32's range, clamped to it (the format's own range is
        applied when it is written).

    Raises
    ------
    ConfigError
        If ``spec.overflow == 'error'`` and a value is beyond float32's range.
    """
    from ..kernels import gradient

    if value_format(spec.disp_format) in ("r16", "r8"):
        stored, kind = height, "height"
    else:
        stored, kind = gradient.displacement(height, spec.midlevel, spec.scale), "displacement"
    # float64 here; the float32 texture would hold Inf past 3.4e38
    beyond = np.abs(stored) > FLOAT32_MAX
    clamped = int(np.count_nonzero(beyond))
    if clamped:
        if spec.overflow == "error":
            raise ConfigError(f"scale: {clamped} displacement value(s) beyond float32's range +-{FLOAT32_MAX:.6g} "
                              f"(largest {np.abs(stored).max():.6g}); lower scale (--scale) or set overflow to clamp (--overflow clamp)")
        stored = np.clip(stored, -FLOAT32_MAX, FLOAT32_MAX)
    metadata = {
        "midlevel": repr(float(spec.midlevel)),
        "scale": repr(float(spec.scale)),
        "stored": kind,
        "units": "world" if spec.world_size > 0 else "height",
        "formula": "(h - midlevel) * scale",
        "wrap": "repeat" if spec.wrap else "clamp",
    }
    return Texture("2d", [stored[..., None].astype(np.float32)], semantic="displacement", metadata=metadata), clamped
