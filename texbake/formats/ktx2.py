"""KTX2 container: writer and strict reader for uncompressed formats.

Layout (KTX 2.0 spec, "File Structure"): 80-byte header and index, the level
index (24 bytes per level, largest level first), the Data Format Descriptor, the
key/value data (keys sorted), then the mip levels smallest first, each at exactly
``align(end of previous, lcm(texel bytes, 4))`` with zero padding (alignment 1 when
Zstandard-supercompressed).  Inside a level: face -> z slice -> row -> texel.

Written keys: ``KTXorientation`` (``rd`` for 2D and cube, ``rdi`` for 3D) and
``KTXwriter``.  texbake's own metadata (``texbake.*`` keys) is opt-in
(``ktx_metadata=True``) because any custom key is a ``ktx validate`` warning
(7010), which fails ``--warnings-as-errors``.
"""

from __future__ import annotations

import hashlib
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import ConfigError, FormatError
from ..texture import SEMANTICS, StoredLevel, Texture, full_chain_length, mip_extent
from .atomic import write_bytes_atomic
from .blocks import BLOCK_BY_VK_FORMAT, DEFAULT_QUALITY, BlockFormat, decode_blocks, encode_blocks, get_block_format, is_block_format
from .pixels import BY_VK_FORMAT, EncodeStats, PixelFormat, decode, encode, get_format

IDENTIFIER = bytes([0xAB, 0x4B, 0x54, 0x58, 0x20, 0x32, 0x30, 0xBB, 0x0D, 0x0A, 0x1A, 0x0A])
SUPERCOMPRESSION_NONE = 0
SUPERCOMPRESSION_ZSTD = 2
METADATA_PREFIX = "texbake."

# Khronos Data Format qualifier bits, in the top nibble of a sample's channel byte.
_QUAL_LINEAR, _QUAL_EXPONENT, _QUAL_SIGNED, _QUAL_FLOAT = 0x10, 0x20, 0x40, 0x80
_F32_ONE, _F32_MINUS_ONE = 0x3F800000, 0xBF800000

#: Largest level-0 payload the reader accepts before allocating (bytes).
MAX_DECODED_BYTES = 8 << 30


def _dfd_samples(fmt: PixelFormat):
    """(bitOffset, bitLength, channelByte, lower, upper) per sample, as createdfd.c."""
    if fmt.name == "rgb9e5":
        samples = []
        for channel in range(3):
            samples.append((9 * channel, 9, channel, 0, 8448))
            samples.append((27, 5, channel | _QUAL_EXPONENT, 15, 31))
        return samples
    if fmt.name == "b10g11r11":
        return [(0, 11, _QUAL_FLOAT, 0, _F32_ONE), (11, 11, 1 | _QUAL_FLOAT, 0, _F32_ONE),
                (22, 10, 2 | _QUAL_FLOAT, 0, _F32_ONE)]
    bits = 8 * fmt.type_size
    samples = []
    for index in range(fmt.channels):
        channel = 15 if index == 3 else index
        if fmt.encoding == "sfloat":
            samples.append((bits * index, bits, channel | _QUAL_FLOAT | _QUAL_SIGNED, _F32_MINUS_ONE, _F32_ONE))
        else:
            if fmt.encoding == "srgb" and channel == 15:
                channel |= _QUAL_LINEAR
            samples.append((bits * index, bits, channel, 0, (1 << bits) - 1))
    return samples


def _block_dfd_bytes(fmt: BlockFormat, primaries: int) -> bytes:
    """KDF 1.3 basic descriptor of a block format (spec section 5.6 and the BC/ASTC
    colour models): one sample per plane of the block, bounds by suffix."""
    lower, upper = {"unorm": (0, 0xFFFFFFFF), "srgb": (0, 0xFFFFFFFF), "ufloat": (0, _F32_ONE),
                    "sfloat": (_F32_MINUS_ONE, _F32_ONE)}[fmt.suffix]
    block_size = 24 + 16 * len(fmt.samples)
    transfer = 2 if fmt.suffix == "srgb" else 1
    words = [
        4 + block_size,
        0,
        2 | (block_size << 16),
        fmt.model | (primaries << 8) | (transfer << 16),
        (fmt.block[0] - 1) | ((fmt.block[1] - 1) << 8),
        fmt.block_bytes,
        0,
    ]
    for offset, length, channel in fmt.samples:
        words += [offset | ((length - 1) << 16) | (channel << 24), 0, lower, upper]
    return struct.pack(f"<{len(words)}I", *words)


def format_by_name(name: str):
    """A PixelFormat or a BlockFormat by texbake name."""
    return get_block_format(name) if is_block_format(name) else get_format(name)


def dfd_bytes(fmt, primaries: int = 1) -> bytes:
    """The Data Format Descriptor of ``fmt``, byte-identical to ``ktx create``'s.

    Parameters
    ----------
    fmt : PixelFormat or BlockFormat
        The format.
    primaries : int
        ``colorPrimaries``: 1 (BT.709, what ``ktx create`` writes) or 0 (unspecified).

    Returns
    -------
    bytes
        ``dfdTotalSize`` followed by one basic descriptor block.
    """
    if isinstance(fmt, BlockFormat):
        return _block_dfd_bytes(fmt, primaries)
    samples = _dfd_samples(fmt)
    block_size = 24 + 16 * len(samples)
    transfer = 2 if fmt.encoding == "srgb" else 1
    words = [
        4 + block_size,
        0,  # vendorId 0 (Khronos), descriptorType 0 (basic)
        2 | (block_size << 16),  # versionNumber 2 (KDF 1.3)
        1 | (primaries << 8) | (transfer << 16),  # colorModel RGBSDA, flags straight alpha
        0,  # texelBlockDimension 1x1x1x1
        fmt.texel_bytes,
        0,
    ]
    for offset, length, channel, lower, upper in samples:
        words += [offset | ((length - 1) << 16) | (channel << 24), 0, lower & 0xFFFFFFFF, upper & 0xFFFFFFFF]
    return struct.pack(f"<{len(words)}I", *words)


def _kvd_bytes(entries: dict) -> bytes:
    out = bytearray()
    for key in sorted(entries, key=lambda k: k.encode("utf-8")):
        value = entries[key]
        payload = key.encode("utf-8") + b"\0" + value
        out += struct.pack("<I", len(payload)) + payload
        out += b"\0" * (-len(payload) % 4)
    return bytes(out)


def _align(value: int, alignment: int) -> int:
    return value + (-value % alignment)


def _lcm4(texel_bytes: int) -> int:
    return int(np.lcm(texel_bytes, 4))


@dataclass
class KtxInfo:
    """Header facts of a KTX2 file, as the reader saw them."""

    vk_format: int
    format_name: str
    width: int
    height: int
    depth: int
    layers: int
    faces: int
    levels: int
    supercompression: int
    level_index: list = field(default_factory=list)
    keys: dict = field(default_factory=dict)
    file_size: int = 0


def texture_kind_dims(texture: Texture):
    """KTX2 (width, height, depth, faces) of a texture."""
    width, height, depth = texture.extent
    if texture.kind == "cube":
        return width, height, 0, 6
    if texture.kind == "volume":
        return width, height, depth, 1
    return width, height, 0, 1


def _level_payload(level: np.ndarray, fmt, overflow: str, quality: str):
    """Bytes of one level (face -> z slice -> data) and what the conversion clamped."""
    if isinstance(level, StoredLevel):
        if level.format != fmt.name:
            raise ConfigError(f"format: this level was stored as {level.format}, not {fmt.name}")
        if overflow == "error" and level.clamped:
            raise ConfigError(f"{level.clamped} value(s) beyond the range of {fmt.name}; set overflow to clamp "
                              "(--overflow clamp)")
        return memoryview(np.ascontiguousarray(level.data)).cast("B"), EncodeStats(level.clamped, level.negative)
    if not isinstance(fmt, BlockFormat):
        data, stats = encode(level, fmt, overflow)
        # a view, not a copy: the file is assembled in one join
        return memoryview(np.ascontiguousarray(data)).cast("B"), stats
    stats = EncodeStats()
    images = level.reshape((-1,) + level.shape[-3:]) if level.ndim == 4 else level[None]
    parts = []
    for image in images:
        payload, image_stats = encode_blocks(image, fmt, quality)
        stats.add(image_stats)
        parts.append(payload)
    return b"".join(parts), stats


def encode_ktx2(texture: Texture, format_name: str, **options):
    """Encode a texture as KTX2 bytes.

    Parameters
    ----------
    texture, format_name, **options
        As :func:`ktx2_parts`.

    Returns
    -------
    payload : bytes
        The whole file.
    stats : EncodeStats
        What the conversion clamped.
    """
    parts, stats = ktx2_parts(texture, format_name, **options)
    return b"".join(parts), stats


def ktx2_parts(texture: Texture, format_name: str, *, overflow: str = "clamp",
               zstd_level: int = 0, ktx_metadata: bool = False, primaries: int | None = None,
               quality: str = DEFAULT_QUALITY):
    """A texture's KTX2 file as the consecutive buffers it is made of (written one after
    another, the level data is never copied into one more buffer).

    Parameters
    ----------
    texture : Texture
        What to store; its levels are written largest first in the index.
    format_name : str
        A storage format name (see ``pixels.FORMATS``).
    overflow : {'clamp', 'error'}
        Policy for values beyond the format's range.
    zstd_level : int
        0 for no supercompression, else the Zstandard level (1-22).
    ktx_metadata : bool
        Also write ``texture.metadata`` as ``texbake.*`` keys (a ``ktx validate``
        warning; off by default).
    primaries : int, optional
        DFD colour primaries; default 1 (BT.709) for colour, 0 for data.
    quality : {'fast', 'normal', 'best'}
        Encoder effort for block-compressed formats.

    Returns
    -------
    parts : list
        bytes-like buffers; concatenated, the whole file.
    stats : EncodeStats
        What the conversion clamped.
    """
    fmt = format_by_name(format_name)
    width, height, depth, faces = texture_kind_dims(texture)
    if primaries is None:
        primaries = 1 if texture.semantic == "color" else 0
    stats = EncodeStats()
    raw_levels = []
    for level in texture.levels:
        payload, level_stats = _level_payload(level, fmt, overflow, quality)
        stats.add(level_stats)
        raw_levels.append(payload)
    scheme = SUPERCOMPRESSION_NONE
    stored = raw_levels
    if zstd_level:
        try:
            import zstandard
        except ImportError:  # pragma: no cover - zstandard is a declared dependency
            raise ConfigError("zstd supercompression needs the 'zstandard' package: pip install zstandard") from None
        compressor = zstandard.ZstdCompressor(level=int(zstd_level), write_checksum=False, threads=0)
        stored = [compressor.compress(raw) for raw in raw_levels]
        scheme = SUPERCOMPRESSION_ZSTD

    keys = {
        "KTXorientation": (b"rdi" if texture.kind == "volume" else b"rd") + b"\0",
        "KTXwriter": f"texbake {__version__}".encode("utf-8") + b"\0",
    }
    if ktx_metadata:
        for key, value in texture.metadata.items():
            keys[METADATA_PREFIX + key] = value.encode("utf-8") + b"\0"
    dfd = dfd_bytes(fmt, primaries)
    kvd = _kvd_bytes(keys)
    n_levels = len(texture.levels)
    dfd_offset = 80 + 24 * n_levels
    kvd_offset = dfd_offset + len(dfd)
    end = kvd_offset + len(kvd)
    alignment = 1 if scheme else _lcm4(fmt.texel_bytes)

    offsets = [0] * n_levels
    body = []
    cursor = end
    for index in reversed(range(n_levels)):
        start = _align(cursor, alignment)
        body.append(b"\0" * (start - cursor))
        offsets[index] = start
        body.append(stored[index])
        cursor = start + len(stored[index])

    header = IDENTIFIER + struct.pack(
        "<IIIIIIIII", fmt.vk_format, fmt.type_size, width, height, depth, 0, faces, n_levels, scheme
    )
    header += struct.pack("<IIIIQQ", dfd_offset, len(dfd), kvd_offset, len(kvd), 0, 0)
    index_bytes = b"".join(
        struct.pack("<QQQ", offsets[i], len(stored[i]), len(raw_levels[i])) for i in range(n_levels)
    )
    return [header, index_bytes, dfd, kvd, *body], stats


def write_ktx2(texture: Texture, path, format_name: str, **options) -> EncodeStats:
    """Encode ``texture`` and write it to ``path`` atomically.

    Parameters
    ----------
    texture : Texture
        What to write.
    path : str or os.PathLike
        Output file.
    format_name : str
        Storage format.
    **options
        Passed to :func:`ktx2_parts`.

    Returns
    -------
    EncodeStats
        What the conversion clamped.
    """
    parts, stats = ktx2_parts(texture, format_name, **options)
    digest = write_bytes_atomic(path, parts)
    if needs_sidecar(texture.semantic, options.get("ktx_metadata", False)):
        record = {"texbake_sidecar": 1, "file": Path(path).name, "sha256": digest, "semantic": texture.semantic,
                  "metadata": {str(k): str(v) for k, v in sorted(texture.metadata.items())}}
        write_bytes_atomic(sidecar_path(path), (json.dumps(record, indent=2, sort_keys=True) + "\n").encode())
    return stats


def needs_sidecar(semantic: str, ktx_metadata: bool) -> bool:
    """Whether a KTX2 file gets a ``.json`` sidecar with its conventions.

    Normal and displacement maps do, unless their conventions are in the file
    (``--ktx-metadata``): a consumer cannot tell OpenGL from DirectX green, or stored
    height from displacement and its midlevel and scale, from the pixels, and any
    custom KTX2 key is a ``ktx validate`` warning.
    """
    return semantic in ("normal", "displacement") and not ktx_metadata


def sidecar_path(path) -> Path:
    """``<file>.ktx2.json``: where a KTX2 file's conventions are recorded."""
    path = Path(path)
    return path.with_name(path.name + ".json")


def _sidecar_metadata(path, payload: bytes) -> dict:
    """The sidecar's record if it describes exactly these bytes, else nothing."""
    side = sidecar_path(path)
    try:
        record = json.loads(side.read_bytes())
    except (OSError, ValueError):
        return {}
    if not isinstance(record, dict) or record.get("sha256") != hashlib.sha256(payload).hexdigest():
        return {}
    metadata = record.get("metadata")
    out = {str(k): str(v) for k, v in metadata.items()} if isinstance(metadata, dict) else {}
    if isinstance(record.get("semantic"), str):
        out["semantic"] = record["semantic"]
    return out


def _fail(path, what: str):
    raise FormatError(f"{path}: not a valid KTX2 file: {what}")


def parse_ktx2(payload: bytes, path="<bytes>") -> KtxInfo:
    """Check the structural rules of a KTX2 file and return its header facts.

    Checks the identifier, the texture type table, typeSize, levelCount, the
    index offsets and lengths, that the DFD is exactly the one for vkFormat, the
    key/value data (lengths, sorting, padding) and that every level sits at its
    recomputed, aligned offset with zero padding.

    Parameters
    ----------
    payload : bytes
        The whole file.
    path : str
        For messages.

    Returns
    -------
    KtxInfo

    Raises
    ------
    FormatError
        Naming the first rule the file breaks.
    """
    size = len(payload)
    if size < 80:
        _fail(path, f"file is {size} bytes, shorter than the 80-byte header")
    if payload[:12] != IDENTIFIER:
        _fail(path, "identifier bytes do not match «KTX 20»")
    (vk, type_size, width, height, depth, layers, faces, n_levels, scheme) = struct.unpack_from("<9I", payload, 12)
    dfd_offset, dfd_length, kvd_offset, kvd_length, sgd_offset, sgd_length = struct.unpack_from("<IIIIQQ", payload, 48)
    fmt = BY_VK_FORMAT.get(vk) or BLOCK_BY_VK_FORMAT.get(vk)
    if fmt is None:
        _fail(path, f"vkFormat {vk} is not one texbake reads")
    if type_size != fmt.type_size:
        _fail(path, f"typeSize {type_size} does not match {fmt.name} (expected {fmt.type_size})")
    if width == 0:
        _fail(path, "pixelWidth is 0")
    if faces not in (1, 6):
        _fail(path, f"faceCount {faces} is not 1 or 6")
    if faces == 6 and (width != height or depth != 0):
        _fail(path, f"cube map must be square with depth 0, got {width}x{height}x{depth}")
    if layers != 0:
        _fail(path, f"array textures (layerCount {layers}) are not supported")
    if height == 0:
        _fail(path, "1D textures (pixelHeight 0) are not supported")
    if n_levels == 0:
        _fail(path, "levelCount 0 (generate mips at load) is not supported")
    if n_levels > full_chain_length(width, height, max(depth, 1)):
        _fail(path, f"levelCount {n_levels} exceeds a full chain for {width}x{height}x{max(depth, 1)}")
    if scheme not in (SUPERCOMPRESSION_NONE, SUPERCOMPRESSION_ZSTD):
        _fail(path, f"supercompressionScheme {scheme} is not supported (0 or 2)")
    if sgd_offset or sgd_length:
        _fail(path, "supercompression global data present without BasisLZ")
    if dfd_offset != 80 + 24 * n_levels:
        _fail(path, f"dfdByteOffset {dfd_offset} should be {80 + 24 * n_levels}")
    if dfd_offset + dfd_length > size:
        _fail(path, "DFD extends past the end of the file")
    expected_dfd = dfd_bytes(fmt, 1)
    dfd = payload[dfd_offset:dfd_offset + dfd_length]
    if len(dfd) != len(expected_dfd):
        _fail(path, f"DFD is {len(dfd)} bytes, {fmt.name} needs {len(expected_dfd)}")
    # Primaries (byte 1 of word 3) may legitimately differ; everything else must match.
    masked = bytearray(dfd)
    masked[13] = 1
    if bytes(masked) != expected_dfd:
        _fail(path, f"DFD does not describe {fmt.name}")
    if (kvd_offset == 0) != (kvd_length == 0):
        _fail(path, "kvdByteOffset and kvdByteLength disagree about key/value data")
    keys = {}
    end_of_meta = dfd_offset + dfd_length
    if kvd_length:
        if kvd_offset != end_of_meta:
            _fail(path, f"kvdByteOffset {kvd_offset} should follow the DFD at {end_of_meta}")
        if kvd_offset + kvd_length > size:
            _fail(path, "key/value data extends past the end of the file")
        keys = _parse_kvd(payload[kvd_offset:kvd_offset + kvd_length], path)
        end_of_meta = kvd_offset + kvd_length

    kind_faces = 6 if faces == 6 else 1
    index = []
    for level in range(n_levels):
        offset, length, uncompressed = struct.unpack_from("<QQQ", payload, 80 + 24 * level)
        w, h, d = (mip_extent(width, level), mip_extent(height, level), mip_extent(max(depth, 1), level))
        if isinstance(fmt, BlockFormat):
            expected = fmt.level_bytes(w, h) * d * kind_faces
        else:
            expected = w * h * d * kind_faces * fmt.texel_bytes
        if uncompressed != expected:
            _fail(path, f"level {level} uncompressedByteLength {uncompressed}, expected {expected}")
        if scheme == SUPERCOMPRESSION_NONE and length != expected:
            _fail(path, f"level {level} byteLength {length}, expected {expected}")
        if offset + length > size:
            _fail(path, f"level {level} data ({offset}+{length}) extends past the end of the file ({size} bytes)")
        index.append((offset, length, uncompressed))
    if sum(u for _, _, u in index) > MAX_DECODED_BYTES:
        _fail(path, f"declared size {sum(u for _, _, u in index)} bytes exceeds the reader's limit")
    alignment = 1 if scheme else _lcm4(fmt.texel_bytes)
    cursor = end_of_meta
    for level in reversed(range(n_levels)):
        offset, length, _ = index[level]
        expected_offset = _align(cursor, alignment)
        if offset != expected_offset:
            _fail(path, f"level {level} byteOffset {offset}, expected {expected_offset}")
        if any(payload[cursor:offset]):
            _fail(path, f"non-zero padding before level {level}")
        cursor = offset + length
    if cursor != size:
        _fail(path, f"{size - cursor} trailing bytes after the last level")
    orientation = keys.get("KTXorientation")
    if orientation is not None:
        text = orientation.rstrip(b"\0").decode("ascii", "replace")
        wanted = 3 if depth else 2
        if len(text) != wanted:
            _fail(path, f"KTXorientation {text!r} should have {wanted} letters")
        if text[:2] != "rd" or (depth and text[2] not in "io"):
            _fail(path, f"KTXorientation {text!r} is not supported (texbake reads rd / rdi / rdo)")
    return KtxInfo(vk, fmt.name, width, height, depth, layers, faces, n_levels, scheme, index, keys, size)


def _parse_kvd(block: bytes, path) -> dict:
    keys = {}
    position = 0
    previous = None
    while position < len(block):
        if position + 4 > len(block):
            _fail(path, "truncated key/value entry length")
        (length,) = struct.unpack_from("<I", block, position)
        start = position + 4
        if length < 2 or start + length > len(block):
            _fail(path, f"key/value entry length {length} out of bounds")
        entry = block[start:start + length]
        nul = entry.find(b"\0")
        if nul <= 0:
            _fail(path, "key/value entry has no NUL-terminated key")
        try:
            key = entry[:nul].decode("utf-8")
        except UnicodeDecodeError:
            _fail(path, "key/value key is not UTF-8")
        if previous is not None and key.encode("utf-8") <= previous.encode("utf-8"):
            _fail(path, f"key/value keys not sorted or duplicated at {key!r}")
        previous = key
        keys[key] = entry[nul + 1:]
        position = start + length
        padding = -length % 4
        if any(block[position:position + padding]):
            _fail(path, "non-zero key/value padding")
        position += padding
    return keys


def read_ktx2(path) -> Texture:
    """Read and strictly validate a KTX2 file into a Texture.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    Texture
        Levels decoded to linear float32; ``texbake.*`` keys become metadata.

    Raises
    ------
    FormatError
        If the file breaks a structural rule or cannot be decoded.
    InputError
        If the file cannot be read.
    """
    from .image import read_file_bytes

    payload = read_file_bytes(path)
    texture = decode_ktx2(payload, path)
    # no texbake.* key decoded (the reader only adds the format's name): look for a sidecar
    if set(texture.metadata) <= {"format"}:
        recorded = _sidecar_metadata(path, payload)
        if recorded:
            semantic = recorded.pop("semantic", texture.semantic)
            texture = Texture(texture.kind, texture.levels, semantic=semantic if semantic in SEMANTICS else "data",
                              colorspace=texture.colorspace, metadata=dict(texture.metadata, **recorded))
    return texture


def _decode_block_level(raw: bytes, fmt: BlockFormat, shape: tuple) -> np.ndarray:
    """Decode a level's images (faces or z slices) in one call: padded to whole blocks,
    images stacked one above the other are one taller image, block for block."""
    height, width = shape[-2:]
    padded = height + (-height % fmt.block[1])
    count = len(raw) // fmt.level_bytes(width, height)
    stacked = decode_blocks(raw, fmt, width, count * padded)
    images = stacked.reshape((count, padded) + stacked.shape[1:])[:, :height]
    return images[0] if len(shape) == 2 else np.ascontiguousarray(images)


def decode_ktx2(payload: bytes, path="<bytes>") -> Texture:
    """Validate and decode KTX2 bytes into a Texture (see :func:`read_ktx2`).

    Raises
    ------
    FormatError
        If the bytes break a structural rule or cannot be decoded.
    """
    info = parse_ktx2(payload, path)
    fmt = format_by_name(info.format_name)
    decompressor = None
    if info.supercompression == SUPERCOMPRESSION_ZSTD:
        import zstandard

        decompressor = zstandard.ZstdDecompressor()
    levels = []
    for level, (offset, length, uncompressed) in enumerate(info.level_index):
        raw = payload[offset:offset + length]
        if decompressor is not None:
            try:
                raw = decompressor.decompress(raw, max_output_size=uncompressed)
            except Exception as exc:  # zstandard raises its own ZstdError
                _fail(path, f"level {level} does not decompress ({exc})")
            if len(raw) != uncompressed:
                _fail(path, f"level {level} decompresses to {len(raw)} bytes, expected {uncompressed}")
        w, h = mip_extent(info.width, level), mip_extent(info.height, level)
        if info.faces == 6:
            shape = (6, h, w)
        elif info.depth:
            shape = (mip_extent(info.depth, level), h, w)
        else:
            shape = (h, w)
        if isinstance(fmt, BlockFormat):
            values = _decode_block_level(raw, fmt, shape)
        elif fmt.encoding == "packed":
            values = decode(np.frombuffer(raw, dtype="<u4").reshape(shape), fmt)
        else:
            values = decode(np.frombuffer(raw, dtype=fmt.component_dtype).reshape(shape + (fmt.channels,)), fmt)
        if not np.isfinite(values).all():
            _fail(path, f"level {level} holds NaN/Inf values")
        levels.append(values)
    kind = "cube" if info.faces == 6 else ("volume" if info.depth else "2d")
    metadata = {
        key[len(METADATA_PREFIX):]: value.rstrip(b"\0").decode("utf-8", "replace")
        for key, value in info.keys.items()
        if key.startswith(METADATA_PREFIX)
    }
    semantic = metadata.get("semantic", "color")
    if semantic not in SEMANTICS:
        semantic = "data"
    metadata.setdefault("format", fmt.name)
    colorspace = "srgb" if getattr(fmt, "suffix", fmt.encoding) == "srgb" else "linear"
    return Texture(kind, levels, semantic=semantic, colorspace=colorspace, metadata=metadata)
