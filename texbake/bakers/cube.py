"""Equirectangular HDR panorama -> cube map (environment mapping).

``bake(spec, pano)`` is pure: it validates, resamples and builds mips.  The face
size defaults to the *matched size*: the power of two nearest (in log scale) to
``W / pi``, where the face centre's angular density (N/2 texels per radian)
equals the panorama's equatorial density (W / 2 pi).  4096 x 2048 -> 1024.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import conventions
from ..errors import ConfigError, InputError
from ..texture import SCAN_CHUNK, Texture
from ..formats.blocks import DEFAULT_QUALITY, QUALITIES, check_quality
from .common import QUALITY_HELP, check_zstd, check_memory, first_nonfinite, option, parse_memory

CUBE_FILTERS = ("nearest", "bilinear", "area")
CUBE_FORMATS = ("rgba16f", "rgba32f", "rgb9e5", "b10g11r11", "bc6h", "astc-4x4", "astc-6x6", "astc-4x4-hdr", "astc-6x6-hdr")
#: HDR cube maps in ASTC use the HDR profile: the LDR names stand for it.
CUBE_FORMAT_ALIASES = {"astc-4x4": "astc-4x4-hdr", "astc-6x6": "astc-6x6-hdr"}
OVERFLOW_POLICIES = ("clamp", "error")
NONFINITE_POLICIES = ("error", "zero")
CUBE_STORAGES = ("ktx", "openexr")
#: Face layouts of a KTX2 cube: ``gl`` (GL/Vulkan/KTX, face +X holds +X) or ``threejs``
#: (the GL layout mirrored in x, which three.js samples for a cube that is not a render target).
CUBE_LAYOUTS = ("gl", "threejs")
SPECULAR_MODELS = ("none", "ggx")
SPECULAR_ESTIMATORS = ("adaptive", "sampled")
MAX_SAMPLES = 1 << 20
MAX_FACE_SIZE = 16384


@dataclass
class CubeSpec:
    """Options of ``texbake cube`` (also the YAML keys of a ``type: cube`` asset).

    Attributes
    ----------
    input : str
        Panorama file (any format OpenImageIO reads).
    size : int or 'auto'
        Face size N; ``auto`` (default) picks the matched size for the input.
    filter : str
        ``nearest``, ``bilinear`` or ``area`` (default).
    latlong : str
        Lat-long preset: ``openexr`` (default), ``gltf``, ``cmft``.
    yaw : float
        Environment yaw about +Y in degrees.
    mips : bool
        Full, seamless mip chain (KTX2 only).
    format : str
        ``rgba16f`` (default), ``rgba32f``, ``rgb9e5``, ``b10g11r11``.
    overflow : str
        ``clamp`` (default, counted) or ``error`` for values beyond the format.
    nonfinite : str
        ``error`` (default) or ``zero`` for NaN/Inf input pixels.
    allow_aspect : bool
        Accept a panorama that is not 2:1.
    max_memory : str
        Memory budget, e.g. ``8G``.
    ktx_metadata : bool
        Write texbake metadata as KTX2 keys (a ``ktx validate`` warning).
    zstd : int
        Zstandard supercompression level for KTX2 (1-22), 0 for none.
    quality : str
        Block-compression effort (``fast``, ``normal`` default, ``best``); block formats only.
    specular : str
        ``none`` (default) or ``ggx``: level l of L holds the GGX-prefiltered
        radiance for perceptual roughness ``l / (L - 1)`` (KTX2 only).
    min_face : int
        Smallest face of the GGX chain (default 16).
    estimator : str
        GGX estimator: ``adaptive`` (default; deterministic convolution over a
        moment pyramid) or ``sampled`` (filtered importance sampling).
    samples : int
        Samples per texel of the ``sampled`` estimator (default 1024).
    sh : str
        Write the SH9 radiance and irradiance coefficients to this JSON file.
    irradiance : str
        Write the irradiance / pi cube (the diffuse radiance for albedo 1) here (.ktx2).
    irradiance_size : int
        Face size of the irradiance cube (default 32).
    layout : {'gl', 'threejs'}
        Face layout of a KTX2 cube (and its irradiance cube): ``gl`` (default; face +X
        holds direction +X), or ``threejs``, the GL layout mirrored in x
        (:func:`texbake.conventions.mirror_cube_x`), which three.js reads back
        unmirrored.  The SH9 coefficients stay in the GL frame.
    """

    input: str = option("", help="Panorama file (any format OpenImageIO reads).", cli=False)
    size: object = option("auto", help="Face size N, or auto: the power of two nearest W/pi.", metavar="N|auto")
    filter: str = option("area", help="Resampling filter.", choices=CUBE_FILTERS)
    latlong: str = option("openexr", help="Lat-long preset of the panorama.", choices=conventions.LATLONG_PRESETS)
    yaw: float = option(0.0, help="Turn the environment about +Y by DEG degrees.", metavar="DEG")
    mips: bool = option(True, help="Full seamless mip chain (KTX2 only).")
    format: str = option("rgba16f", help="Storage format.", choices=CUBE_FORMATS)
    overflow: str = option("clamp", help="Values beyond the format: clamp (counted) or error.", choices=OVERFLOW_POLICIES)
    nonfinite: str = option("error", help="NaN/Inf input pixels: error, or zero to replace them.",
                            choices=NONFINITE_POLICIES)
    allow_aspect: bool = option(False, help="Accept a panorama that is not 2:1.")
    max_memory: str = option("8G", help="Memory budget, e.g. 8G or 512M.", metavar="BYTES")
    ktx_metadata: bool = option(False, help="Write texbake.* keys into KTX2 (a ktx validate warning).")
    zstd: int = option(0, help="Zstandard supercompression level for KTX2 (1-22), 0 for none.", metavar="LEVEL")
    quality: str = option(DEFAULT_QUALITY, help=QUALITY_HELP, choices=QUALITIES)
    specular: str = option("none", help="ggx: level l holds the GGX-prefiltered radiance for roughness l/(levels-1).",
                           choices=SPECULAR_MODELS)
    min_face: int = option(16, help="Smallest face of the GGX chain.", metavar="N")
    estimator: str = option("adaptive", help="GGX estimator: adaptive convolution, or filtered importance sampling.",
                            choices=SPECULAR_ESTIMATORS)
    samples: int = option(1024, help="Samples per texel of --estimator sampled.", metavar="N")
    sh: str = option("", help="Also write SH9 radiance and irradiance coefficients to this .json file.", path=True,
                     default_text="none")
    irradiance: str = option("", help="Also write the irradiance / pi cube to this .ktx2 file.", path=True,
                             default_text="none")
    irradiance_size: int = option(32, help="Face size of the irradiance cube.", metavar="N")
    layout: str = option("gl", help="KTX2 face layout: gl, or threejs (mirrored in x, as three.js samples cubes).",
                         choices=CUBE_LAYOUTS)

    def validate(self) -> "CubeSpec":
        """Check every field; raise ConfigError ``field: ...`` on the first bad one."""
        if isinstance(self.format, str):
            self.format = CUBE_FORMAT_ALIASES.get(self.format.lower(), self.format)
        self.quality = check_quality(self.quality)
        for name, choices in (("filter", CUBE_FILTERS), ("latlong", conventions.LATLONG_PRESETS),
                              ("format", CUBE_FORMATS), ("overflow", OVERFLOW_POLICIES),
                              ("nonfinite", NONFINITE_POLICIES), ("specular", SPECULAR_MODELS),
                              ("estimator", SPECULAR_ESTIMATORS), ("layout", CUBE_LAYOUTS)):
            try:
                setattr(self, name, conventions.validate_choice(getattr(self, name), choices, name))
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        if self.size != "auto":
            if isinstance(self.size, bool) or not isinstance(self.size, (int, float, str)):
                raise ConfigError(f"size: expected a positive integer face size or auto, got {self.size!r}")
            try:
                number = float(self.size)
            except ValueError:
                raise ConfigError(f"size: expected a positive integer face size or auto, got {self.size!r}") from None
            if not number.is_integer() or number < 1:
                raise ConfigError(f"size: expected a positive integer face size or auto, got {self.size!r}")
            self.size = int(number)
            if self.size > MAX_FACE_SIZE:
                raise ConfigError(f"size: face size {self.size} exceeds the GL limit {MAX_FACE_SIZE}")
        if not math.isfinite(float(self.yaw)):
            raise ConfigError(f"yaw: expected a finite angle in degrees, got {self.yaw!r}")
        parse_memory(self.max_memory)
        check_zstd(self.zstd)
        for name, low, high in (("min_face", 1, MAX_FACE_SIZE), ("samples", 1, MAX_SAMPLES),
                                ("irradiance_size", 1, 1024)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ConfigError(f"{name}: expected an integer from {low} to {high}, got {value!r}")
        for name, suffix in (("sh", ".json"), ("irradiance", ".ktx2")):
            value = getattr(self, name)
            if not isinstance(value, str):
                raise ConfigError(f"{name}: expected a file name, got {value!r}")
            if value and not value.lower().endswith(suffix):
                raise ConfigError(f"{name}: expected a {suffix} file, got {value!r}")
        return self


def matched_size(width: int) -> int:
    """Face size whose centre density matches a W-wide panorama's equator.

    Parameters
    ----------
    width : int
        Panorama width.

    Returns
    -------
    int
        The power of two nearest ``W / pi`` in log scale (at least 1).
    """
    target = max(width / math.pi, 1.0)
    return 1 << max(0, int(round(math.log2(target))))


def prepare_panorama(pixels: np.ndarray, spec: CubeSpec, source: str = "input"):
    """Validate and normalise a panorama: RGB float32, finite, 2:1 unless allowed.

    Parameters
    ----------
    pixels : numpy.ndarray
        ``(H, W, C)`` float32 as read.
    spec : CubeSpec
        Provides the aspect and non-finite policies.
    source : str
        File name for messages.

    Returns
    -------
    pano : numpy.ndarray
        ``(H, W, 3)`` float32.
    counts : dict
        ``nonfinite`` and ``negative`` input counts.

    Raises
    ------
    InputError
        Bad aspect ratio, degenerate size, or NaN/Inf under policy ``error``.
    """
    height, width = pixels.shape[:2]
    if height < 2 or width < 2:
        raise InputError(f"{source}: panorama is {width}x{height}; need at least 4x2 pixels")
    if width != 2 * height and not spec.allow_aspect:
        raise InputError(
            f"{source}: panorama is {width}x{height}, expected a 2:1 lat-long image (set allow_aspect, --allow-aspect, to accept it)"
        )
    channels = pixels.shape[2]
    if channels >= 3:
        pano = pixels[..., :3]
    else:
        pano = np.repeat(pixels[..., :1], 3, axis=2)
    pano = np.ascontiguousarray(pano, dtype=np.float32)
    # counted in the channels the file has, not in the three a grey panorama is spread to
    count, first = first_nonfinite(np.ascontiguousarray(pixels[..., :min(channels, 3)]))
    if count:
        if spec.nonfinite == "error":
            raise InputError(
                f"{source}: {count} NaN/Inf value(s), first at pixel (x={first[0]}, y={first[1]}); "
                "set nonfinite to zero (--nonfinite zero) to replace them with 0"
            )
        pano = np.where(np.isfinite(pano), pano, 0.0).astype(np.float32)
    # counted in slabs: a panorama-sized boolean temporary and its sum cost 20-50 ms
    flat = pano.reshape(-1)
    negative = sum(int(np.count_nonzero(flat[k:k + SCAN_CHUNK] < 0)) for k in range(0, flat.size, SCAN_CHUNK))
    return pano, {"nonfinite": count, "negative": negative}


def estimate_memory(width: int, height: int, size: int, mips: bool, filter_name: str, specular: str = "none",
                    min_face: int = 16) -> int:
    """Bytes a cube bake allocates: the panorama, the faces (+1/3 for mips, and level 2 in
    float64 while filtering) and the per-texel tables: an 8-byte tap record for nearest and
    bilinear; for area a 16-byte box and a 16-byte plan entry, for one band of rows at a time
    above 256 faces; for ``ggx`` the chain and the moment pyramid (see
    :func:`texbake.bakers.ibl.estimate_memory`)."""
    from ..kernels import resample

    faces = 6 * size * size * 3
    total = faces * 4 * (4 / 3 if mips else 1) + (faces * 8 / 16 + size * size * 8 if mips else 0)
    if filter_name == "area":
        rows = 6 * size if resample.keeps_area_tables(size) else resample.band_rows(size)
        total += rows * size * resample.TABLE_BYTES_PER_TEXEL + size * size * 8
    else:
        total += 6 * size * size * 8
    if specular == "ggx":
        from .ibl import estimate_memory as ibl_memory

        total += ibl_memory(size, min_face)
    return int(total + width * height * 3 * 4)


def bake(spec: CubeSpec, pano, storage: str = "ktx"):
    """Resample a validated panorama into a cube-map Texture.

    Parameters
    ----------
    spec : CubeSpec
        Validated options.
    pano : numpy.ndarray or list
        ``(H, W, 3)`` float32 from :func:`prepare_panorama`, or a list holding it alone: the
        list is emptied once the faces are resampled, so that if it held the only reference
        the panorama's memory is free before the mips are made.
    storage : {'ktx', 'openexr'}
        ``ktx``: GL/KTX faces (mirrored in x for ``spec.layout == 'threejs'``),
        texel-centre sampling, optional mips.
        ``openexr``: OpenEXR strip orientation and border sampling, level 0 only.

    Returns
    -------
    Texture
        ``cube`` texture with conventions in its metadata.
    """
    from ..kernels import mips as mip_kernels
    from ..kernels import resample, sphere

    if storage not in CUBE_STORAGES:
        raise ConfigError(f"storage: expected one of {CUBE_STORAGES}, got {storage!r}")
    handed_over = isinstance(pano, list)
    panorama = pano[0] if handed_over else pano
    height, width = panorama.shape[:2]
    size = matched_size(width) if spec.size == "auto" else spec.size
    # a GGX chain replaces the box mips (the specular stage builds its own source data)
    want_mips = spec.mips and storage == "ktx" and spec.specular == "none"
    check_memory(estimate_memory(width, height, size, want_mips, spec.filter, spec.specular, spec.min_face),
                 parse_memory(spec.max_memory),
                 f"a {size}x{size} cube from a {width}x{height} panorama")
    rotation = conventions.yaw_matrix(spec.yaw)
    if storage == "ktx":
        axis_u, axis_v = conventions.FACE_U, conventions.FACE_V
        scale, offset, half = 2.0 / size, 1.0 / size - 1.0, 1.0 / size
    else:
        axis_u, axis_v = conventions.EXR_FACE_U, conventions.EXR_FACE_V
        scale, offset, half = conventions.exr_face_coordinates(size)
    faces = resample.resample_faces(panorama, size, sphere.PRESET_IDS[spec.latlong], rotation,
                                    conventions.FACE_MAJOR, axis_u, axis_v, scale, offset, half, spec.filter)
    del panorama
    if handed_over:
        pano.clear()
    levels = mip_kernels.cube_mip_chain(faces) if want_mips else [faces]
    metadata = {
        "latlong": spec.latlong,
        "yaw": repr(float(spec.yaw)),
        "filter": spec.filter,
        "cube_convention": storage,
        "source_size": f"{width}x{height}",
    }
    return Texture("cube", levels, semantic="color", colorspace="linear", metadata=metadata)
