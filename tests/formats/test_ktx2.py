"""KTX2: golden DFD bytes from the spec, header/index values, round trips, damage."""

import struct

import numpy as np
import pytest

from texbake.errors import FormatError
from texbake.formats import ktx2
from texbake.formats.pixels import FORMATS, decode, encode
from texbake.texture import Texture

# Hex dumps from reference/normal-ktx-exr.md §2.2 (byte-identical to `ktx create --raw`),
# and for the packed formats from KTX-Software's createdfd.c sample rules.
GOLDEN_DFD_WORDS = {
    "rgba8": "0000005c 00000000 00580002 00010101 00000000 00000004 00000000 00070000 00000000 00000000 000000ff "
             "01070008 00000000 00000000 000000ff 02070010 00000000 00000000 000000ff 0f070018 00000000 00000000 000000ff",
    "rgba8-srgb": "0000005c 00000000 00580002 00020101 00000000 00000004 00000000 00070000 00000000 00000000 000000ff "
                  "01070008 00000000 00000000 000000ff 02070010 00000000 00000000 000000ff 1f070018 00000000 00000000 000000ff",
    "r8": "0000002c 00000000 00280002 00010101 00000000 00000001 00000000 00070000 00000000 00000000 000000ff",
    "rg8": "0000003c 00000000 00380002 00010101 00000000 00000002 00000000 00070000 0 0 000000ff 01070008 0 0 000000ff",
    "r16": "0000002c 00000000 00280002 00010101 00000000 00000002 00000000 000f0000 00000000 00000000 0000ffff",
    "r16f": "0000002c 00000000 00280002 00010101 00000000 00000002 00000000 c00f0000 00000000 bf800000 3f800000",
    "rg16f": "0000003c 00000000 00380002 00010101 00000000 00000004 00000000 c00f0000 0 bf800000 3f800000 "
             "c10f0010 0 bf800000 3f800000",
    "rgba16": "0000005c 00000000 00580002 00010101 00000000 00000008 00000000 000f0000 0 0 0000ffff 010f0010 0 0 0000ffff "
              "020f0020 0 0 0000ffff 0f0f0030 0 0 0000ffff",
    "rgba16f": "0000005c 00000000 00580002 00010101 00000000 00000008 00000000 c00f0000 0 bf800000 3f800000 "
               "c10f0010 0 bf800000 3f800000 c20f0020 0 bf800000 3f800000 cf0f0030 0 bf800000 3f800000",
    "r32f": "0000002c 00000000 00280002 00010101 00000000 00000004 00000000 c01f0000 00000000 bf800000 3f800000",
    "rgba32f": "0000005c 00000000 00580002 00010101 00000000 00000010 00000000 c01f0000 0 bf800000 3f800000 "
               "c11f0020 0 bf800000 3f800000 c21f0040 0 bf800000 3f800000 cf1f0060 0 bf800000 3f800000",
    # B10G11R11_UFLOAT: 3 samples, FLOAT unsigned, lower 0.0f, upper 1.0f.
    "b10g11r11": "0000004c 00000000 00480002 00010101 00000000 00000004 00000000 800a0000 0 00000000 3f800000 "
                 "810a000b 0 00000000 3f800000 82090016 0 00000000 3f800000",
    # E5B9G9R9: mantissa (upper 8448) + EXPONENT sample (bits 27..31, lower 15, upper 31) per channel.
    "rgb9e5": "0000007c 00000000 00780002 00010101 00000000 00000004 00000000 "
              "00080000 0 0 00002100 2004001b 0 0000000f 0000001f 01080009 0 0 00002100 2104001b 0 0000000f 0000001f "
              "02080012 0 0 00002100 2204001b 0 0000000f 0000001f",
}


def _words(text):
    return b"".join(struct.pack("<I", int(w, 16)) for w in text.split())


@pytest.mark.parametrize("name", sorted(GOLDEN_DFD_WORDS))
def test_dfd_matches_golden_bytes(name):
    assert ktx2.dfd_bytes(FORMATS[name]) == _words(GOLDEN_DFD_WORDS[name])


def _levels(shape_fn, count, channels, rng):
    return [rng.random(shape_fn(i) + (channels,), dtype=np.float32) for i in range(count)]


def test_worked_example_offsets():
    """reference §2.2: 256x256 RGBA16F with 9 levels."""
    levels = [np.zeros((256 >> i, 256 >> i, 4), np.float32) for i in range(9)]
    payload, _ = ktx2.encode_ktx2(Texture("2d", levels), "rgba16f")
    assert len(payload) == 699488
    dfd_offset, dfd_length, kvd_offset, kvd_length = struct.unpack_from("<4I", payload, 48)
    assert (dfd_offset, dfd_length, kvd_offset, kvd_length) == (296, 92, 388, 52)
    offsets = [struct.unpack_from("<Q", payload, 80 + 24 * i)[0] for i in range(9)]
    assert offsets[::-1] == [440, 448, 480, 608, 1120, 3168, 11360, 44128, 175200]
    assert payload[388:400] == struct.pack("<I", 18) + b"KTXorientation\0"[:8]
    assert payload[388 + 4:388 + 4 + 18] == b"KTXorientation\0rd\0"


@pytest.mark.parametrize(
    "kind,shape_fn,count,fmt,expected",
    [
        ("2d", lambda i: (max(1, 6 >> i), max(1, 10 >> i)), 4, "r16f", (10, 6, 0, 0, 1, 4)),
        ("2d", lambda i: (5, 7), 1, "rgba8", (7, 5, 0, 0, 1, 1)),
        ("cube", lambda i: (6, max(1, 8 >> i), max(1, 8 >> i)), 4, "rgba16f", (8, 8, 0, 0, 6, 4)),
        ("cube", lambda i: (6, 3, 3), 1, "rgb9e5", (3, 3, 0, 0, 6, 1)),
        ("volume", lambda i: (max(1, 4 >> i), max(1, 8 >> i), max(1, 16 >> i)), 5, "r8", (16, 8, 4, 0, 1, 5)),
        ("volume", lambda i: (3, 3, 3), 1, "rgba32f", (3, 3, 3, 0, 1, 1)),
    ],
)
def test_header_and_level_index(kind, shape_fn, count, fmt, expected, rng):
    channels = FORMATS[fmt].channels
    texture = Texture(kind, _levels(shape_fn, count, channels, rng))
    payload, _ = ktx2.encode_ktx2(texture, fmt)
    width, height, depth, layers, faces, n_levels = struct.unpack_from("<6I", payload, 20)
    assert (width, height, depth, layers, faces, n_levels) == expected
    assert struct.unpack_from("<I", payload, 12)[0] == FORMATS[fmt].vk_format
    assert struct.unpack_from("<I", payload, 16)[0] == FORMATS[fmt].type_size
    info = ktx2.parse_ktx2(payload)
    texel = FORMATS[fmt].texel_bytes
    alignment = int(np.lcm(texel, 4))
    previous_end = struct.unpack_from("<I", payload, 56)[0] + struct.unpack_from("<I", payload, 60)[0]
    for level in reversed(range(n_levels)):
        offset, length, raw = info.level_index[level]
        assert offset % alignment == 0
        assert offset == previous_end + (-previous_end % alignment)
        assert length == raw == int(np.prod(shape_fn(level))) * texel
        previous_end = offset + length
    assert previous_end == len(payload)
    orientation = info.keys["KTXorientation"]
    assert orientation == (b"rdi\0" if kind == "volume" else b"rd\0")
    assert info.keys["KTXwriter"].startswith(b"texbake ")


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_round_trip_every_format(fmt, tmp_path, rng):
    spec = FORMATS[fmt]
    data = rng.random((5, 6, spec.channels), dtype=np.float32) * (4.0 if spec.encoding in ("sfloat", "packed") else 1.0)
    levels = [data, data[:2, :3].copy(), data[:1, :1].copy()]
    path = tmp_path / f"t_{fmt}.ktx2"
    ktx2.write_ktx2(Texture("2d", levels), path, fmt)
    back = ktx2.read_ktx2(path)
    assert len(back.levels) == 3
    for original, decoded in zip(levels, back.levels):
        expected = decode(encode(original, spec)[0], spec)
        np.testing.assert_array_equal(decoded, expected)
        if spec.encoding == "unorm":
            top = 255.0 if spec.type_size == 1 else 65535.0
            assert np.abs(decoded - original).max() <= 0.5 / top + 1e-7
        elif fmt in ("r16f", "rg16f", "rgba16f"):
            assert np.abs(decoded - original).max() <= 4.0 * 2.0**-11
        elif fmt in ("r32f", "rgba32f"):
            np.testing.assert_array_equal(decoded, original)
        elif fmt == "rgb9e5":
            assert np.abs(decoded - original).max() <= original.max() * 2.0**-9 * 2
        elif fmt == "b10g11r11":
            assert (np.abs(decoded - original) / np.maximum(original, 1e-6)).max() <= 2.0**-6


def test_unorm_rounds_to_nearest():
    data, _ = encode(np.array([[0.5, 0.0, 1.0, 0.5 / 255]], np.float32), FORMATS["rgba8"])
    assert data.tolist() == [[128, 0, 255, 1]]
    flat, _ = encode(np.array([[0.5, 0.5, 1.0]], np.float32), FORMATS["rgba8"])
    assert flat.tolist() == [[128, 128, 255, 255]]


def test_half_overflow_policy():
    from texbake.errors import ConfigError

    values = np.array([[1e5, -70000.0, 65520.0, 1.0]], np.float32)
    data, stats = encode(values, FORMATS["rgba16f"], "clamp")
    assert stats.clamped == 3
    assert np.isfinite(data.astype(np.float32)).all()
    assert data.astype(np.float32).tolist() == [[65504.0, -65504.0, 65504.0, 1.0]]
    with pytest.raises(ConfigError, match="exceed the half-float range"):
        encode(values, FORMATS["rgba16f"], "error")


def test_unsigned_formats_clamp_negatives():
    data, stats = encode(np.array([[-1.0, 2.0, 3.0]], np.float32), FORMATS["b10g11r11"])
    assert stats.negative == 1
    assert decode(data, FORMATS["b10g11r11"]).tolist() == [[0.0, 2.0, 3.0]]


def test_zstd_round_trip(tmp_path, rng):
    data = rng.random((16, 16, 4), dtype=np.float32)
    path = tmp_path / "z.ktx2"
    ktx2.write_ktx2(Texture("2d", [data, data[:8, :8].copy()]), path, "rgba16f", zstd_level=3)
    payload = path.read_bytes()
    assert struct.unpack_from("<I", payload, 44)[0] == 2
    assert struct.unpack_from("<I", payload, 16)[0] == 2  # typeSize keeps the component size
    back = ktx2.read_ktx2(path)
    np.testing.assert_array_equal(back.levels[0], data.astype(np.float16).astype(np.float32))


def _valid_file(rng):
    levels = [rng.random((8 >> i, 8 >> i, 4), dtype=np.float32) for i in range(4)]
    return ktx2.encode_ktx2(Texture("2d", levels), "rgba16f")[0]


@pytest.mark.parametrize("cut", [0, 11, 12, 79, 80, 150, -1, -9])
def test_truncated_files_raise_format_error(cut, tmp_path, rng):
    payload = _valid_file(rng)
    path = tmp_path / "cut.ktx2"
    path.write_bytes(payload[:cut])
    with pytest.raises(FormatError, match=r"cut\.ktx2: not a valid KTX2 file"):
        ktx2.read_ktx2(path)


@pytest.mark.parametrize(
    "offset,value,message",
    [
        (0, b"\x00", "identifier"),
        (12, struct.pack("<I", 5), "vkFormat 5"),
        (16, struct.pack("<I", 1), "typeSize 1"),
        (20, struct.pack("<I", 0), "pixelWidth is 0"),
        (36, struct.pack("<I", 2), "faceCount 2"),
        (40, struct.pack("<I", 9), "levelCount 9"),
        (44, struct.pack("<I", 7), "supercompressionScheme 7"),
        (48, struct.pack("<I", 200), "dfdByteOffset"),
        (80, struct.pack("<Q", 3), "byteOffset"),
    ],
)
def test_corrupted_fields_are_named(offset, value, message, tmp_path, rng):
    payload = bytearray(_valid_file(rng))
    payload[offset:offset + len(value)] = value
    path = tmp_path / "bad.ktx2"
    path.write_bytes(bytes(payload))
    with pytest.raises(FormatError, match=message):
        ktx2.read_ktx2(path)


def test_huge_declared_size_rejected_before_allocation(tmp_path, rng):
    payload = bytearray(_valid_file(rng))
    struct.pack_into("<II", payload, 20, 1 << 20, 1 << 20)
    path = tmp_path / "huge.ktx2"
    path.write_bytes(bytes(payload))
    with pytest.raises(FormatError):
        ktx2.read_ktx2(path)


def test_custom_metadata_is_opt_in(tmp_path):
    texture = Texture("2d", [np.zeros((2, 2, 1), np.float32)], semantic="normal", metadata={"convention": "opengl"})
    plain, _ = ktx2.encode_ktx2(texture, "r8")
    assert b"texbake." not in plain
    tagged, _ = ktx2.encode_ktx2(texture, "r8", ktx_metadata=True)
    path = tmp_path / "m.ktx2"
    path.write_bytes(tagged)
    back = ktx2.read_ktx2(path)
    assert back.metadata["convention"] == "opengl"
    keys = list(ktx2.parse_ktx2(tagged).keys)
    assert keys == sorted(keys, key=lambda k: k.encode())
