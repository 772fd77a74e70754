"""Input images through OpenImageIO, and 8/16-bit PNG/TIFF output.

Any format OpenImageIO reads is accepted as input (.exr .hdr .png .tif .jpg ...).
Integer colour images are sRGB-decoded unless their metadata says linear; inputs
read with ``role='data'`` (height maps) are never decoded, only scaled to [0, 1].
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np

from ..errors import ConfigError, InputError, OutputError
from ..texture import SCAN_CHUNK
from .atomic import atomic_path
from .pixels import srgb_decode

IMAGE_ROLES = ("color", "data")
TIFF_DESCRIPTION_PREFIX = "texbake:"


def check_readable(path) -> Path:
    """Raise a one-line InputError unless ``path`` is a readable regular file.

    Parameters
    ----------
    path : str or os.PathLike
        The input file.

    Returns
    -------
    pathlib.Path
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: input file does not exist")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected an image file")
    if not os.access(p, os.R_OK):
        raise InputError(f"{p}: input file is not readable (permission denied)")
    return p


def read_file_bytes(path) -> bytes:
    """Read a whole file, with the same one-line errors as :func:`check_readable`.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    bytes
    """
    p = check_readable(path)
    try:
        return p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc})") from None


def oiio_error(source=None) -> str:
    """OpenImageIO's pending error text, first line, never raising (garbage bytes in a
    damaged header can make the message undecodable)."""
    try:
        text = (source.geterror() if source is not None else _oiio().geterror()) or ""
    except Exception:  # UnicodeDecodeError from a corrupt header, or a dead handle
        return "undecodable error message (corrupt header)"
    lines = text.strip().splitlines()
    return lines[0] if lines else ""


@contextlib.contextmanager
def _libpng_quiet():
    """Drop libpng's own ``libpng error: ...`` lines, which it prints to stderr beside
    the error OpenImageIO reports (texbake's error says it in one line)."""
    import sys
    import tempfile

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    with tempfile.TemporaryFile() as capture:
        os.dup2(capture.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            capture.seek(0)
            kept = [line for line in capture.read().splitlines(keepends=True) if not line.startswith(b"libpng ")]
            if kept:
                os.write(2, b"".join(kept))


def _open_input(path):
    oiio = _oiio()
    # the file's values as stored: OpenImageIO would otherwise multiply colour by
    # an unassociated alpha (PNG, TIFF) on read, changing heights and normals
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    with _libpng_quiet():
        return oiio.ImageInput.open(str(path), config)


def _read_pixels(inp, nchannels, type_name):
    with _libpng_quiet():
        return inp.read_image(0, 0, 0, nchannels, type_name)


def _oiio():
    try:
        import OpenImageIO as oiio
    except ImportError:  # pragma: no cover - declared dependency
        raise InputError("reading images needs OpenImageIO: pip install OpenImageIO") from None
    return oiio


def read_image(path, role: str = "color", max_bytes: int | None = None):
    """Read an image as float32 ``(H, W, C)`` plus facts about it.

    Parameters
    ----------
    path : str or os.PathLike
        Any image OpenImageIO can read.
    role : {'color', 'data'}
        ``color`` sRGB-decodes integer images (unless tagged linear); ``data``
        never does.
    max_bytes : int, optional
        Memory budget: an image whose decoded size (float32, plus the decoder's
        own buffer) exceeds it is refused from its header, before decoding.

    Returns
    -------
    pixels : numpy.ndarray
        ``(H, W, C)`` float32, row 0 at the top.
    info : dict
        ``bits`` (8, 16, 32 or 'half'), ``colorspace`` of the returned values
        (always ``linear``), ``source_colorspace``, ``channels``, ``format`` and
        ``channel_names``.

    Raises
    ------
    InputError
        If the file is missing, unreadable, not an image or truncated.
    """
    if role not in IMAGE_ROLES:
        raise ConfigError(f"role: expected one of {IMAGE_ROLES}, got {role!r}")
    p = check_readable(path)
    inp = _open_input(p)
    if inp is None:
        raise InputError(f"{p}: cannot read image ({oiio_error() or 'unknown format'})")
    try:
        spec = inp.spec()
        if spec.width <= 0 or spec.height <= 0 or spec.nchannels <= 0:
            raise InputError(f"{p}: image has no pixels ({spec.width}x{spec.height}x{spec.nchannels})")
        decoded = 2 * 4 * spec.width * spec.height * spec.nchannels
        if max_bytes is not None and decoded > max_bytes:
            raise ConfigError(f"max_memory: decoding {p} ({spec.width}x{spec.height}x{spec.nchannels}) needs about "
                              f"{decoded / 2**30:.2f} GiB, above the memory budget of {max_bytes / 2**30:.2f} GiB; "
                              "raise max_memory (--max-memory) to allow it")
        # half files decode as half, widened by texbake's kernel (OpenImageIO's own conversion is
        # slower than numpy's, and numpy's than that)
        stored_half = str(spec.format) == "half" and all(str(f) == "half" for f in spec.channelformats)
        pixels = _read_pixels(inp, spec.nchannels, "half" if stored_half else "float")
        error = oiio_error(inp)
        if pixels is None or error:
            raise InputError(f"{p}: cannot decode image ({error or oiio_error() or 'truncated or corrupt'})")
        fmt = str(spec.format)
        source_space = str(spec.getattribute("oiio:ColorSpace") or "")
        names = list(spec.channelnames)
    finally:
        inp.close()
    if getattr(pixels, "dtype", None) == np.float16:
        from ..kernels.halves import from_float16

        pixels = from_float16(pixels)
    pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    bits = {"uint8": 8, "uint16": 16, "half": "half", "float": 32}.get(fmt, fmt)
    integer = fmt.startswith("uint") or fmt.startswith("int")
    linear_tag = source_space.lower() in ("linear", "lin_rec709", "scene_linear", "lin_srgb", "raw")
    if role == "color" and integer and not linear_tag:
        colour = min(3, pixels.shape[-1])
        pixels = pixels.copy()
        pixels[..., :colour] = srgb_decode(pixels[..., :colour]).astype(np.float32)
    info = {
        "bits": bits,
        "format": fmt,
        "channels": int(spec.nchannels),
        "channel_names": names,
        "source_colorspace": source_space or ("sRGB" if integer else "linear"),
        "colorspace": "linear",
        "width": int(spec.width),
        "height": int(spec.height),
    }
    return np.ascontiguousarray(pixels), info


def read_image_metadata(path) -> dict:
    """String metadata of an image (PNG text chunks, TIFF tags) under ``texbake:``.

    Parameters
    ----------
    path : str or os.PathLike
        The image.

    Returns
    -------
    dict of str to str
        Keys without the ``texbake:`` prefix.
    """
    p = check_readable(path)
    inp = _open_input(p)
    if inp is None:
        raise InputError(f"{p}: cannot read image ({oiio_error()})")
    try:
        spec = inp.spec()
        out = {}
        for attribute in spec.extra_attribs:
            if attribute.name.startswith("texbake:"):
                out[attribute.name[len("texbake:"):]] = str(attribute.value)
        description = str(spec.getattribute("ImageDescription") or "")
        if description.startswith(TIFF_DESCRIPTION_PREFIX):
            try:
                stored = json.loads(description[len(TIFF_DESCRIPTION_PREFIX):])
            except ValueError:
                raise InputError(f"{p}: damaged texbake metadata in the TIFF ImageDescription") from None
            if isinstance(stored, dict):
                out.update({str(k): str(v) for k, v in stored.items()})
        return out
    finally:
        inp.close()


#: libpng's PNG_FILTER_PAETH: on normal maps (8- and 16-bit, four kinds of height field) files
#: within 1% of libpng's adaptive choice of all five filters, written 15-40% faster.
PNG_FILTER_PAETH = 128


def write_image(path, data: np.ndarray, metadata: dict | None = None, png_filter: int | None = None) -> None:
    """Write an 8- or 16-bit image (PNG, TIFF) atomically through OpenImageIO.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; the extension picks the format.
    data : numpy.ndarray
        ``(H, W, C)`` uint8 or uint16 (a 2-D array would be written transposed by
        OpenImageIO, so the channel axis is required).
    metadata : dict, optional
        Written as ``texbake:<key>`` string attributes (PNG text chunks).
    png_filter : int, optional
        libpng row filter mask (e.g. ``PNG_FILTER_PAETH``); default libpng's adaptive choice.

    Raises
    ------
    OutputError
        If the image cannot be written.
    """
    if data.ndim != 3:
        raise OutputError(f"{path}: image data must be (H, W, C), got shape {data.shape}")
    oiio = _oiio()
    type_name = {np.dtype(np.uint8): "uint8", np.dtype(np.uint16): "uint16"}.get(data.dtype)
    if type_name is None:
        raise OutputError(f"{path}: images are written as uint8 or uint16, got {data.dtype}")
    height, width, channels = data.shape
    spec = oiio.ImageSpec(width, height, channels, type_name)
    # store the given values, not colour divided by alpha (OpenImageIO's default)
    spec.attribute("oiio:UnassociatedAlpha", 1)
    metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
    if Path(path).suffix.lower() in (".tif", ".tiff"):
        # TIFF has no free-form text keys: texbake's go into ImageDescription as JSON.
        # No Exif block (OpenImageIO fails to write it) and no DateTime, so the same
        # pixels give the same bytes on every run.
        spec.attribute("ImageDescription", TIFF_DESCRIPTION_PREFIX + json.dumps(metadata, sort_keys=True))
        spec.attribute("tiff:write_exif", 0)
        spec.attribute("DateTime", "")
    else:
        for key, value in metadata.items():
            spec.attribute(f"texbake:{key}", value)
        if png_filter is not None:
            spec.attribute("png:filter", int(png_filter))
    def verify(tmp):
        _verify_image(path, tmp, data)

    with atomic_path(path, verify=verify) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise OutputError(f"{path}: no image writer for this extension ({oiio_error()})")
        try:
            if not out.open(str(tmp), spec):
                raise OutputError(f"{path}: cannot open for writing ({oiio_error(out)})")
            # OpenImageIO's PNG writer returns True on a full disk and keeps the failure in
            # its error state, so the state is read after every call
            if not out.write_image(np.ascontiguousarray(data)) or out.has_error:
                raise OutputError(f"{path}: cannot write pixels ({oiio_error(out)})")
        finally:
            closed = out.close()
        if not closed or out.has_error:
            raise OutputError(f"{path}: cannot write ({oiio_error(out) or 'close failed'})")


def verify_decodes(path, tmp, width: int, height: int) -> None:
    """Raise OutputError unless the written file ``tmp`` decodes whole at ``width x height``.

    Parameters
    ----------
    path : str or os.PathLike
        The target (for the message).
    tmp : str or os.PathLike
        The written temporary.
    width, height : int
        What was written.
    """
    inp = _open_input(tmp)
    if inp is None:
        raise OutputError(f"{path}: written file does not read back ({oiio_error()}); is the disk full?")
    try:
        spec = inp.spec()
        back = _read_pixels(inp, spec.nchannels, "float") if (spec.width, spec.height) == (width, height) else None
        error = oiio_error(inp)
    finally:
        inp.close()
    if back is None or error:
        raise OutputError(f"{path}: written file does not read back ({error or 'wrong size'}); is the disk full?")


def _same_values(back, expected: np.ndarray) -> bool:
    """Whether the decoded ``back`` holds exactly ``expected``, compared in slabs (no copies)."""
    back = np.asarray(back)
    if back.size != expected.size or back.dtype != expected.dtype:
        return False
    back, expected = back.reshape(-1), np.ascontiguousarray(expected).reshape(-1)
    return all(np.array_equal(back[k:k + SCAN_CHUNK], expected[k:k + SCAN_CHUNK])
               for k in range(0, back.size, SCAN_CHUNK))


def _verify_image(path, tmp, expected: np.ndarray) -> None:
    """Decode the written file and compare it with what was meant to be written."""
    inp = _open_input(tmp)
    if inp is None:
        raise OutputError(f"{path}: written file does not read back ({oiio_error()}); is the disk full?")
    height, width, channels = expected.shape
    rows = max(1, SCAN_CHUNK // (width * channels))
    same = True
    try:
        # strips of rows: the check holds no second copy of the image
        spec = inp.spec()
        same = (spec.width, spec.height, spec.nchannels) == (width, height, channels)
        for top in range(0, height, rows) if same else ():
            with _libpng_quiet():
                back = inp.read_scanlines(0, 0, top, min(height, top + rows), 0, 0, channels, str(expected.dtype))
            if back is None or not _same_values(back, expected[top:top + rows]):
                same = False
                break
        error = oiio_error(inp)
    finally:
        inp.close()
    if not same or error:
        raise OutputError(f"{path}: written file does not read back ({error or 'pixels differ'}); is the disk full?")
