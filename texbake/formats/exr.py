"""OpenEXR output and read-back.

Layouts
-------
``2d``
    One scanline image; channels ``Y`` (1), ``R G`` (2), ``R G B`` (3), ``R G B A`` (4).
    ``metadata['envmap'] = 'latlong'`` sets the standard ``envmap`` attribute.
``cube``
    The standard ``envmap = cube`` strip: N wide, 6N high, faces +X, -X, +Y, -Y,
    +Z, -Z from the top, in OpenEXR's own face orientation and border sampling.
    The texture must already be sampled that way (``metadata['cube_convention']
    = 'openexr'``; the cube baker does this for .exr outputs), because turning a
    texel-centre KTX cube into border sampling would need a resample.
``volume``
    A vertical stack of z slices: W wide, H*D high, slice z in rows
    ``[z*H, (z+1)*H)``, with ``texbake:layout = volume-slices`` and
    ``texbake:depth = D``.

Only level 0 is written: the OpenEXR Python API writes no mip levels (a
MIPMAP_LEVELS header yields unreadable levels), and a tiled N x 6N cube chain ends
in 1x3 and 1x1 levels that are no longer cubes.  Use KTX2 for mip chains.

texbake metadata is stored as ``texbake:<key>`` string attributes.  Compression
defaults to ZIP (lossless), so data maps are stored exactly.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, FormatError, OutputError
from ..texture import Texture
from .atomic import atomic_path
from .image import check_readable, verify_decodes
from .pixels import HALF_MAX, EncodeStats

_CHANNEL_NAMES = {1: ("Y",), 2: ("R", "G"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}
COMPRESSIONS = ("zip", "piz", "none")


#: Largest EXR the reader accepts (pixels per side): damaged headers claiming huge
#: data windows are refused by OpenEXR before it allocates.
MAX_EXR_SIDE = 65536


def _openexr():
    try:
        import OpenEXR
    except ImportError:  # pragma: no cover - declared dependency
        raise OutputError("EXR support needs OpenEXR: pip install OpenEXR") from None
    OpenEXR.setMaxImageSize(MAX_EXR_SIDE, MAX_EXR_SIDE)
    OpenEXR.setMaxTileSize(MAX_EXR_SIDE, MAX_EXR_SIDE)
    return OpenEXR


def _to_image(texture: Texture) -> np.ndarray:
    base = texture.levels[0]
    if texture.kind == "2d":
        return base
    if texture.kind == "cube":
        if texture.metadata.get("cube_convention", "ktx") != "openexr":
            raise ConfigError(
                "cube texture is in KTX orientation; bake it with an .exr output so it is "
                "sampled in OpenEXR's cube orientation"
            )
        return base.reshape(6 * base.shape[1], base.shape[2], base.shape[3])
    depth, height, width, channels = base.shape
    return base.reshape(depth * height, width, channels)


def write_exr(texture: Texture, path, *, pixel_type: str = "half", compression: str = "zip",
              overflow: str = "clamp") -> EncodeStats:
    """Write level 0 of a texture as OpenEXR, atomically.

    Parameters
    ----------
    texture : Texture
        2d, cube (OpenEXR-sampled) or volume.
    path : str or os.PathLike
        Output file.
    pixel_type : {'half', 'float'}
        Channel type.
    compression : {'zip', 'piz', 'none'}
        Lossless compression.
    overflow : {'clamp', 'error'}
        For half: values beyond +-65504.

    Returns
    -------
    EncodeStats
        How many values were clamped to the half range.
    """
    OpenEXR = _openexr()
    if pixel_type not in ("half", "float"):
        raise ConfigError(f"pixel_type: expected half or float, got {pixel_type!r}")
    if compression not in COMPRESSIONS:
        raise ConfigError(f"compression: expected one of {', '.join(COMPRESSIONS)}, got {compression!r}")
    image = _to_image(texture).astype(np.float32)
    stats = EncodeStats()
    if pixel_type == "half":
        over = np.abs(image) > HALF_MAX
        stats.clamped = int(over.sum())
        if stats.clamped and overflow == "error":
            raise ConfigError(
                f"{stats.clamped} value(s) exceed the half-float range +-65504; set overflow to clamp (--overflow clamp) or use a float format"
            )
        from ..kernels.halves import to_float16

        image = to_float16(np.clip(image, -HALF_MAX, HALF_MAX) if stats.clamped else image)
    header = {
        "compression": {"zip": OpenEXR.ZIP_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION,
                        "none": OpenEXR.NO_COMPRESSION}[compression],
        "type": OpenEXR.scanlineimage,
    }
    if texture.kind == "cube":
        header["envmap"] = OpenEXR.ENVMAP_CUBE
    elif texture.metadata.get("envmap") == "latlong":
        header["envmap"] = OpenEXR.ENVMAP_LATLONG
    metadata = dict(texture.metadata)
    metadata["semantic"] = texture.semantic
    metadata["colorspace"] = texture.colorspace
    if texture.kind == "volume":
        metadata["layout"] = "volume-slices"
        metadata["depth"] = str(texture.levels[0].shape[0])
    for key, value in sorted(metadata.items()):
        header[f"texbake:{key}"] = str(value)
    names = _CHANNEL_NAMES[image.shape[-1]]
    channels = {name: np.ascontiguousarray(image[..., i]) for i, name in enumerate(names)}
    def verify(tmp):
        verify_decodes(path, tmp, image.shape[1], image.shape[0])

    with atomic_path(path, verify=verify) as tmp:
        try:
            OpenEXR.File(header, channels).write(str(tmp))
        except Exception as exc:  # OpenEXR raises bare exceptions
            raise OutputError(f"{path}: cannot write EXR ({exc})") from None
    return stats


def read_exr(path) -> Texture:
    """Read an EXR written by texbake (or any scanline EXR) into a Texture.

    Decoding goes through OpenImageIO, which reports damaged pixel data as an error
    (the OpenEXR Python binding only prints a warning and returns what it got).

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    Texture
        ``cube`` (OpenEXR orientation, ``cube_convention = openexr``) when the
        ``envmap`` attribute says cube, ``volume`` when ``texbake:layout`` says so,
        else ``2d``.

    Raises
    ------
    FormatError
        If the file is not a readable EXR or its layout attributes are inconsistent.
    """
    import OpenImageIO as oiio

    from .image import oiio_error

    p = check_readable(path)
    inp = oiio.ImageInput.open(str(p))
    if inp is None:
        raise FormatError(f"{p}: not a readable EXR file ({oiio_error() or 'unknown format'})")
    try:
        spec = inp.spec()
        if inp.format_name() != "openexr":
            raise FormatError(f"{p}: not an EXR file (OpenImageIO sees {inp.format_name()})")
        if not (0 < spec.width <= MAX_EXR_SIDE and 0 < spec.height <= MAX_EXR_SIDE):
            raise FormatError(f"{p}: EXR data window {spec.width}x{spec.height} is out of range")
        names = list(spec.channelnames)
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        error = oiio_error(inp)
        if pixels is None or error:
            raise FormatError(f"{p}: damaged EXR pixel data ({error or 'decode failed'})")
        attributes = {a.name: a.value for a in spec.extra_attribs}
    finally:
        inp.close()
    image = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    for candidate in (_CHANNEL_NAMES[4], _CHANNEL_NAMES[3], _CHANNEL_NAMES[2], _CHANNEL_NAMES[1]):
        if set(candidate) <= set(names):
            image = np.stack([image[..., names.index(n)] for n in candidate], axis=-1)
            break
    else:
        raise FormatError(f"{p}: EXR channels {sorted(names)} are not Y, RG, RGB or RGBA")
    if not np.isfinite(image).all():
        raise FormatError(f"{p}: EXR holds {int((~np.isfinite(image)).sum())} NaN/Inf values")
    metadata = {k[len("texbake:"):]: str(v) for k, v in attributes.items() if str(k).startswith("texbake:")}
    semantic = metadata.pop("semantic", "color")
    colorspace = metadata.pop("colorspace", "linear")
    texture_format = str(attributes.get("textureformat", ""))
    height, width = image.shape[:2]
    if texture_format == "CubeFace Environment":
        if height != 6 * width:
            raise FormatError(f"{p}: envmap=cube image is {width}x{height}, expected N x 6N")
        metadata["cube_convention"] = "openexr"
        levels = [image.reshape(6, width, width, image.shape[-1])]
        kind = "cube"
    elif metadata.get("layout") == "volume-slices":
        try:
            depth = int(metadata["depth"])
        except (KeyError, ValueError):
            raise FormatError(f"{p}: volume EXR lacks a valid texbake:depth attribute") from None
        if depth <= 0 or height % depth:
            raise FormatError(f"{p}: image height {height} is not a multiple of texbake:depth {depth}")
        levels = [image.reshape(depth, height // depth, width, image.shape[-1])]
        kind = "volume"
    else:
        if texture_format == "LatLong Environment":
            metadata["envmap"] = "latlong"
        levels = [image]
        kind = "2d"
    try:
        return Texture(kind, levels, semantic=semantic, colorspace=colorspace, metadata=metadata)
    except Exception as exc:
        raise FormatError(f"{p}: {exc}") from None
