"""Containers: KTX2 and OpenEXR writers/readers, image input, PNG/TIFF output.

:func:`write_texture` and :func:`read_texture` pick the container from the file
extension.  Heavy libraries (OpenImageIO, OpenEXR) load only when used.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .pixels import EncodeStats, encode, get_format

KTX2_EXTENSIONS = (".ktx2",)
EXR_EXTENSIONS = (".exr",)
IMAGE_EXTENSIONS = (".png", ".tif", ".tiff")
OUTPUT_EXTENSIONS = KTX2_EXTENSIONS + EXR_EXTENSIONS + IMAGE_EXTENSIONS


_EXTENSIONS_OF = {"ktx2": KTX2_EXTENSIONS, "exr": EXR_EXTENSIONS, "image": IMAGE_EXTENSIONS}


def container_of(path, allowed=("ktx2", "exr", "image")) -> str:
    """Container name (``ktx2``, ``exr`` or ``image``) for an output path.

    Parameters
    ----------
    path : str or os.PathLike
        Output file name.
    allowed : tuple of str
        The containers this output may be (the message lists only their extensions).

    Returns
    -------
    str

    Raises
    ------
    ConfigError
        If the extension is not one of the allowed containers'.
    """
    suffix = Path(path).suffix.lower()
    for name in allowed:
        if suffix in _EXTENSIONS_OF[name]:
            return name
    extensions = [e for name in allowed for e in _EXTENSIONS_OF[name]]
    raise ConfigError(f"{path}: output extension must be one of {', '.join(extensions)}")


def check_block_container(path, format_name: str) -> None:
    """Refuse a block-compressed format for a file that is not KTX2 (before any baking).

    Raises
    ------
    ConfigError
        Naming the file and the format.
    """
    from .blocks import is_block_format

    if is_block_format(format_name) and container_of(path) != "ktx2":
        raise ConfigError(f"{path}: format {format_name} is block-compressed; write it as .ktx2")


def write_texture(texture, path, format_name: str, *, overflow: str = "clamp", zstd_level: int = 0,
                  ktx_metadata: bool = False, quality: str = "normal") -> EncodeStats:
    """Write a texture to ``path``; the extension picks the container.

    Parameters
    ----------
    texture : Texture
        What to write.
    path : str or os.PathLike
        ``.ktx2`` (all levels), ``.exr`` (level 0; half for 16-bit formats, float
        for 32-bit ones) or ``.png``/``.tif`` (level 0 of a 2d texture, 8 or 16 bit).
    format_name : str
        Storage format (``pixels.FORMATS``).
    overflow : {'clamp', 'error'}
        Out-of-range policy.
    zstd_level : int
        KTX2 Zstandard level, 0 for none.
    ktx_metadata : bool
        Write ``texbake.*`` keys into KTX2.
    quality : {'fast', 'normal', 'best'}
        Encoder effort for block-compressed formats (KTX2 only).

    Returns
    -------
    EncodeStats
    """
    from .blocks import is_block_format

    container = container_of(path)
    if is_block_format(format_name):
        check_block_container(path, format_name)
        from .ktx2 import write_ktx2

        return write_ktx2(texture, path, str(format_name).lower(), overflow=overflow, zstd_level=zstd_level,
                          ktx_metadata=ktx_metadata, quality=quality)
    fmt = get_format(format_name)
    if container == "ktx2":
        from .ktx2 import write_ktx2

        return write_ktx2(texture, path, fmt.name, overflow=overflow, zstd_level=zstd_level,
                          ktx_metadata=ktx_metadata)
    if container == "exr":
        from .exr import write_exr

        if fmt.encoding != "sfloat":
            where = ".ktx2 or .png" if texture.kind == "2d" else ".ktx2"
            raise ConfigError(f"{path}: EXR stores half or float; format {fmt.name} needs {where}")
        return write_exr(texture, path, pixel_type="half" if fmt.type_size == 2 else "float", overflow=overflow)
    from .image import PNG_FILTER_PAETH, write_image

    if texture.kind != "2d":
        raise ConfigError(f"{path}: PNG/TIFF hold 2d textures only; use .ktx2 or .exr for {texture.kind}")
    if fmt.encoding not in ("unorm", "srgb"):
        raise ConfigError(f"{path}: PNG/TIFF store 8/16-bit UNORM; format {fmt.name} needs .ktx2 or .exr")
    data, stats = encode(texture.levels[0], fmt, overflow)
    if data.ndim == 2:
        data = data[..., None]
    metadata = dict(texture.metadata, semantic=texture.semantic, format=fmt.name)
    write_image(path, np.ascontiguousarray(data), metadata,
                png_filter=PNG_FILTER_PAETH if texture.semantic == "normal" else None)
    return stats


def read_texture(path):
    """Read a texbake output back into a Texture (KTX2, EXR, PNG/TIFF).

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    Texture
    """
    container = container_of(path)
    if container == "ktx2":
        from .ktx2 import read_ktx2

        return read_ktx2(path)
    if container == "exr":
        from .exr import read_exr

        return read_exr(path)
    from ..texture import Texture
    from .image import read_image, read_image_metadata

    metadata = read_image_metadata(path)
    role = "color" if metadata.get("semantic", "color") == "color" else "data"
    pixels, _ = read_image(path, role=role)
    semantic = metadata.pop("semantic", "color")
    return Texture("2d", [pixels], semantic=semantic, metadata=metadata)


def describe_file(path) -> dict:
    """Validate a texbake output and summarise it for ``texbake inspect``.

    Parameters
    ----------
    path : str or os.PathLike
        A .ktx2, .exr, .png or .tif file.

    Returns
    -------
    dict
        kind, size, format, levels, faces/depth, value range and metadata.

    Raises
    ------
    FormatError
        If the file fails validation (the CLI exits 4 with the message).
    """
    from .image import check_readable

    check_readable(path)
    container = container_of(path)
    texture = read_texture(path)
    width, height, depth = texture.extent
    summary = {
        "file": str(path),
        "container": container,
        "kind": texture.kind,
        "size": f"{width}x{height}" + (f"x{depth}" if texture.kind == "volume" else ""),
        "channels": texture.channels,
        "levels": len(texture.levels),
        "semantic": texture.semantic,
        "colorspace": texture.colorspace,
        "min": float(min(level.min() for level in texture.levels)),
        "max": float(max(level.max() for level in texture.levels)),
    }
    if texture.kind == "cube":
        summary["faces"] = 6
    if container == "image":
        from .image import read_image

        # min/max as stored (0..1 of the integer range), in the colour space they are stored in;
        # the linear values a colour read gives are listed beside them
        stored, info = read_image(path, role="data")
        source = str(info.get("source_colorspace") or "linear")
        summary["colorspace"] = "srgb" if "srgb" in source.lower() else source
        summary["bits"] = info.get("bits")
        summary["min"], summary["max"] = float(stored.min()), float(stored.max())
        if texture.semantic == "color" and summary["colorspace"] != "linear":
            summary["decoded"] = {"colorspace": "linear", "min": float(texture.levels[0].min()),
                                  "max": float(texture.levels[0].max())}
    if container == "ktx2":
        from .image import read_file_bytes
        from .ktx2 import parse_ktx2

        info = parse_ktx2(read_file_bytes(path), path)
        summary["format"] = info.format_name
        summary["vk_format"] = info.vk_format
        from .blocks import BLOCK_FORMATS

        block = BLOCK_FORMATS.get(info.format_name)
        if block is not None:
            summary["blocks"] = f"{block.block[0]}x{block.block[1]} texels, {block.block_bytes} bytes"
            summary["decoder"] = block.decoder
        summary["supercompression"] = {0: "none", 2: "zstd"}.get(info.supercompression, info.supercompression)
        summary["keys"] = sorted(info.keys)
    summary["metadata"] = dict(sorted(texture.metadata.items()))
    return summary
