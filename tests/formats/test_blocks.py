"""Block-compressed formats, checked against the spec and against decoders that share
no code with the encoders (texture2ddecoder, OpenImageIO's bcdec, astcenc)."""

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from texbake.formats.blocks import BLOCK_FORMATS, decode_blocks, encode_blocks, get_block_format
from texbake.formats.ktx2 import decode_ktx2, dfd_bytes, encode_ktx2
from texbake.texture import Texture, full_chain_length, mip_extent

REPO = Path(__file__).resolve().parents[2]

#: DFDs as ``ktx create --raw --format <VkFormat>`` (KTX-Software v5.0.0-rc2) writes them;
#: each is the KDF 1.3 basic block with the BC/ASTC colour model, the texel block
#: dimensions minus one, bytesPlane0 = block bytes, and one 64/128-bit sample per plane.
GOLDEN_DFD = {
    "bc1": "2c00000000000000020028008001010003030000080000000000000000003f000000000000000000ffffffff",
    "bc1-srgb": "2c00000000000000020028008001020003030000080000000000000000003f000000000000000000ffffffff",
    "bc4": "2c00000000000000020028008301010003030000080000000000000000003f000000000000000000ffffffff",
    "bc5": "3c00000000000000020038008401010003030000100000000000000000003f000000000000000000ffffffff"
           "40003f010000000000000000ffffffff",
    "bc6h": "2c00000000000000020028008501010003030000100000000000000000007f8000000000000000000000803f",
    "bc7": "2c00000000000000020028008601010003030000100000000000000000007f000000000000000000ffffffff",
    "bc7-srgb": "2c00000000000000020028008601020003030000100000000000000000007f000000000000000000ffffffff",
    "astc-4x4": "2c0000000000000002002800a201010003030000100000000000000000007f000000000000000000ffffffff",
    "astc-4x4-srgb": "2c0000000000000002002800a201020003030000100000000000000000007f000000000000000000ffffffff",
    "astc-6x6": "2c0000000000000002002800a201010005050000100000000000000000007f000000000000000000ffffffff",
    "astc-6x6-srgb": "2c0000000000000002002800a201020005050000100000000000000000007f000000000000000000ffffffff",
    "astc-4x4-hdr": "2c0000000000000002002800a201010003030000100000000000000000007fc000000000000080bf0000803f",
    "astc-6x6-hdr": "2c0000000000000002002800a201010005050000100000000000000000007fc000000000000080bf0000803f",
}
#: Formats whose blocks can hold any single colour of their twin exactly.
EXACT_SOLIDS = ("bc4", "bc5", "bc6h", "bc7", "bc7-srgb", "astc-4x4", "astc-6x6", "astc-4x4-hdr")


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "texbake.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd)


def test_every_block_format_has_the_reference_dfd():
    assert set(GOLDEN_DFD) == set(BLOCK_FORMATS)
    for name, golden in GOLDEN_DFD.items():
        assert dfd_bytes(get_block_format(name), 1).hex() == golden, name


# --- BC6H against the D3D11 spec, decoded by two independent decoders --------------

SPEC_WEIGHTS = [0, 4, 9, 13, 17, 21, 26, 30, 34, 38, 43, 47, 51, 55, 60, 64]
#: mode header, endpoint bits, delta bits (0: direct), per the spec's table
SPEC_MODES = {11: (0x03, 10, 0), 12: (0x07, 11, 9), 13: (0x0B, 12, 8), 14: (0x0F, 16, 4)}


def _spec_unquantize(q, bits):
    if bits >= 15:
        return q
    if q == 0:
        return 0
    if q == (1 << bits) - 1:
        return 0xFFFF
    return ((q << 16) + 0x8000) >> bits


def _spec_decode(e0, e1, indices, bits):
    """The unsigned BC6H decode of one region: unquantize, interpolate, scale by 31/64."""
    out = np.empty((16, 3), np.int64)
    for c in range(3):
        u0, u1 = _spec_unquantize(e0[c], bits), _spec_unquantize(e1[c], bits)
        for t, i in enumerate(indices):
            w = SPEC_WEIGHTS[i]
            out[t, c] = ((((64 - w) * u0 + w * u1 + 32) >> 6) * 31) >> 6
    return out


@pytest.mark.parametrize("mode", sorted(SPEC_MODES))
def test_bc6h_blocks_decode_as_the_spec_says_in_every_mode(mode):
    import texture2ddecoder

    from texbake.formats.blocks.bc6h import decode_bc6h
    from texbake.kernels import bc6h

    header, bits, delta_bits = SPEC_MODES[mode]
    mode_index = [m[0] for m in bc6h.MODES].index(header)
    rng = np.random.default_rng(mode)
    for _ in range(40):
        e0 = rng.integers(0, 1 << bits, 3)
        if delta_bits:
            limit = (1 << (delta_bits - 1)) - 1
            e1 = np.clip(e0 + rng.integers(-limit, limit + 1, 3), 0, (1 << bits) - 1)
        else:
            e1 = rng.integers(0, 1 << bits, 3)
        indices = rng.integers(0, 16, 16)
        indices[0] = rng.integers(0, 8)  # the anchor's top bit is implicit
        block = np.empty(16, np.uint8)
        bc6h._pack(mode_index, e0.astype(np.int64), e1.astype(np.int64), indices.astype(np.int64), block)
        expected = _spec_decode(e0, e1, indices, bits)
        decoded = decode_bc6h(block.tobytes(), 4, 4).reshape(16, 3)
        assert np.array_equal(decoded.astype(np.float16).view(np.uint16), expected.astype(np.uint16))
        # texture2ddecoder clamps to [0, 1] and 8 bits: a second, coarser opinion
        bgra = np.frombuffer(texture2ddecoder.decode_bc6(block.tobytes(), 4, 4), np.uint8).reshape(16, 4)
        as_float = expected.astype(np.uint16).view(np.float16).astype(np.float64)
        assert np.abs(bgra[:, [2, 1, 0]] - np.clip(as_float, 0, 1) * 255).max() <= 1.0


SPEC_WEIGHTS3 = [0, 9, 18, 27, 37, 46, 55, 64]
#: two-region modes: mode header, endpoint bits, delta bits (0: direct)
SPEC_MODES2 = {1: (0x00, 10, 5), 2: (0x01, 7, 6), 10: (0x1E, 6, 0)}


@pytest.mark.parametrize("mode", sorted(SPEC_MODES2))
def test_bc6h_two_region_blocks_decode_as_the_spec_says(mode):
    # OIIO's bcdec uses its own partition and anchor tables: a wrong entry in ours would show
    from texbake.formats.blocks.bc6h import decode_bc6h
    from texbake.kernels import bc6h

    header, bits, delta_bits = SPEC_MODES2[mode]
    mode_index = [m[0] for m in bc6h.MODES2].index(header)
    rng = np.random.default_rng(100 + mode)
    for trial in range(64):
        shape = trial % 32
        q = np.empty((4, 3), np.int64)
        q[0] = rng.integers(0, 1 << bits, 3)
        for k in range(1, 4):
            if delta_bits:
                limit = (1 << (delta_bits - 1)) - 1
                q[k] = np.clip(q[0] + rng.integers(-limit, limit + 1, 3), 0, (1 << bits) - 1)
            else:
                q[k] = rng.integers(0, 1 << bits, 3)
        regions = [(int(bc6h.PARTITIONS[shape]) >> t) & 1 for t in range(16)]
        indices = rng.integers(0, 8, 16)
        indices[0] = rng.integers(0, 4)
        indices[int(bc6h.ANCHORS[shape])] = rng.integers(0, 4)
        block = np.empty(16, np.uint8)
        bc6h._pack_two_regions(mode_index, shape, q, indices.astype(np.int64), block)
        expected = np.empty((16, 3), np.int64)
        for t in range(16):
            w = SPEC_WEIGHTS3[indices[t]]
            for c in range(3):
                u0 = _spec_unquantize(int(q[2 * regions[t], c]), bits)
                u1 = _spec_unquantize(int(q[2 * regions[t] + 1, c]), bits)
                expected[t, c] = ((((64 - w) * u0 + w * u1 + 32) >> 6) * 31) >> 6
        decoded = decode_bc6h(block.tobytes(), 4, 4).reshape(16, 3)
        assert np.array_equal(decoded.astype(np.float16).view(np.uint16), expected.astype(np.uint16)), (mode, shape)


def test_bc6h_two_regions_follow_an_edge_one_region_cannot():
    # four colours, no three on a line through RGB; columns 0-1 and 2-3 (partition 0) are each a
    # pair, all within mode 1's reach (a 10-bit endpoint, deltas of +-15 steps)
    fmt = get_block_format("bc6h")
    block = np.empty((4, 4, 3), np.float32)
    for column, colour in enumerate(([1.0, 1.1, 0.95], [1.05, 1.0, 0.97], [1.2, 0.95, 1.15], [1.15, 1.02, 1.25])):
        block[:, column] = colour
    payload, _ = encode_blocks(block, fmt, "normal")
    assert payload[0] & 0x3 == 0  # mode 1
    assert np.abs(np.log(decode_blocks(payload, fmt, 4, 4)[..., :3] / block)).max() < 0.011
    fast, _ = encode_blocks(block, fmt, "fast")  # one region only
    assert np.abs(np.log(decode_blocks(fast, fmt, 4, 4)[..., :3] / block)).max() > 0.04


def test_bc6h_on_a_real_panorama_is_within_3_percent_of_rgba16f(tmp_path):
    sky = REPO / "data" / "real" / "bellparkpier_arboretum.exr"
    for fmt in ("rgba16f", "bc6h"):
        baked = run("cube", sky, "-o", tmp_path / f"{fmt}.ktx2", "--size", "256", "--no-mips", "--format", fmt)
        assert baked.returncode == 0, baked.stderr
    shown = run("inspect", tmp_path / "bc6h.ktx2", "--against", tmp_path / "rgba16f.ktx2", "--json")
    assert shown.returncode == 0, shown.stderr
    summary = json.loads(shown.stdout)
    assert summary["format"] == "bc6h" and summary["decoder"].startswith("OpenImageIO")
    assert summary["against"]["metric"] == "log_rms"
    assert 0 < summary["against"]["level0"]["log_rms"] < 0.03


def test_bc6h_bright_texel_in_a_black_block_stays_finite_and_close():
    block = np.zeros((4, 4, 3), np.float32)
    block[1, 2] = 6.0e4
    for quality in ("fast", "normal", "best"):
        payload, stats = encode_blocks(block, get_block_format("bc6h"), quality)
        decoded = decode_blocks(payload, get_block_format("bc6h"), 4, 4)
        assert np.isfinite(decoded).all() and stats.clamped == 0
        assert decoded[1, 2, :3] == pytest.approx(6.0e4, rel=0.01)
        others = np.delete(decoded[..., :3].reshape(16, 3), 6, axis=0)
        assert np.abs(others).max() == 0.0


def test_bc6h_clamps_and_counts_what_unsigned_half_cannot_hold():
    block = np.full((4, 4, 3), 2.0, np.float32)
    block[0, 0] = [-1.0, 2.0, 2.0]
    block[3, 3] = [1.0e6, 2.0, 2.0]
    payload, stats = encode_blocks(block, get_block_format("bc6h"), "normal")
    decoded = decode_blocks(payload, get_block_format("bc6h"), 4, 4)
    assert stats.negative == 1 and stats.clamped == 2
    assert np.isfinite(decoded).all() and decoded.min() >= 0 and decoded.max() <= 65504.0


# --- every format: solids, alpha edges, partial blocks, padding --------------------

@pytest.mark.parametrize("name", EXACT_SOLIDS + ("bc1",))
def test_constant_blocks(name):
    fmt = get_block_format(name)
    rng = np.random.default_rng(7)
    for _ in range(25):
        colour = rng.integers(0, 256, 4) / 255.0
        if fmt.suffix in ("sfloat", "ufloat"):
            colour = colour * rng.uniform(0.01, 500.0)
            colour[3] = 1.0
        image = np.broadcast_to(colour[:fmt.channels], (8, 12, fmt.channels)).astype(np.float32)
        payload, _ = encode_blocks(image, fmt, "normal")
        decoded = decode_blocks(payload, fmt, 12, 8)
        if fmt.suffix in ("sfloat", "ufloat"):
            expected = image.astype(np.float16).astype(np.float32)
            assert np.array_equal(decoded[..., :3], expected[..., :3]), name
        elif name == "bc1":
            # 5:6:5 endpoints and etcpak's fast fit: within 8 codes of 255 (no exact-solid path)
            assert np.abs(np.rint(decoded[..., :3] * 255) - np.rint(image[..., :3] * 255)).max() <= 8
        elif fmt.suffix == "srgb":
            from texbake.formats.pixels import srgb_encode

            # compared as stored: sRGB-encoded codes
            got = np.rint(srgb_encode(decoded[..., :3]) * 255)
            want = np.rint(srgb_encode(image[..., :3]) * 255)
            assert np.array_equal(got, want)
            assert np.array_equal(np.rint(decoded[..., 3] * 255), np.rint(image[..., 3] * 255))
        else:
            assert np.array_equal(np.rint(decoded * 255), np.rint(image * 255)), name


def test_bc7_alpha_edges_keep_every_alpha_test_and_stay_within_4_codes():
    # cut-out edges through every block, under uncorrelated colour (the hard case for a
    # joint RGBA fit): bc7enc does not promise exact 0/255, so the bound is 4 codes
    rng = np.random.default_rng(3)
    image = rng.random((32, 32, 4)).astype(np.float32)
    yy, xx = np.mgrid[0:32, 0:32]
    image[..., 3] = ((xx + 2 * yy) % 7 < 3).astype(np.float32)
    for quality in ("fast", "normal", "best"):
        payload, _ = encode_blocks(image, get_block_format("bc7"), quality)
        alpha = np.rint(decode_blocks(payload, get_block_format("bc7"), 32, 32)[..., 3] * 255)
        assert np.abs(alpha - image[..., 3] * 255).max() <= 4, quality
        assert np.array_equal(alpha >= 128, image[..., 3] >= 0.5), quality


@pytest.mark.parametrize("name", sorted(BLOCK_FORMATS))
def test_partial_blocks_odd_sizes_and_tiny_mips_round_trip_through_ktx2(name):
    fmt = get_block_format(name)
    width, height = 9, 10  # levels 9x10, 4x5, 2x2, 1x1
    rng = np.random.default_rng(11)
    scale = 40.0 if fmt.suffix in ("sfloat", "ufloat") else 1.0
    levels = []
    for level in range(full_chain_length(width, height, 1)):
        w, h = mip_extent(width, level), mip_extent(height, level)
        values = rng.random((h, w, fmt.channels)) * scale
        if level >= 1:  # 4x5, 2x2, 1x1: constant, so exact formats must return them exactly
            values[:] = values[0, 0]
        if fmt.channels == 4:
            values[..., 3] = 1.0
        levels.append(values.astype(np.float32))
    payload, _ = encode_ktx2(Texture("2d", levels, semantic="data"), name)
    lengths = [struct.unpack_from("<QQQ", payload, 80 + 24 * i)[1] for i in range(len(levels))]
    assert lengths == [fmt.level_bytes(mip_extent(width, i), mip_extent(height, i)) for i in range(len(levels))]
    assert lengths[-1] == fmt.block_bytes  # a 1x1 level is one whole block
    back = decode_ktx2(payload)
    assert [lv.shape for lv in back.levels] == [lv.shape for lv in levels]  # padding is cropped
    if name in EXACT_SOLIDS and fmt.suffix not in ("srgb",):
        for got, want in zip(back.levels[1:], levels[1:]):
            if fmt.suffix in ("sfloat", "ufloat"):
                assert np.array_equal(got[..., :3], want[..., :3].astype(np.float16).astype(np.float32))
            else:
                assert np.array_equal(np.rint(got * 255), np.rint(want * 255))


def test_padding_repeats_the_edge_and_is_never_read_back():
    # a 5x3 constant image pads to 8x4 with its own colour: every block is solid and exact
    fmt = get_block_format("bc4")
    image = np.full((3, 5, 1), 0.25, np.float32)
    payload, _ = encode_blocks(image, fmt, "normal")
    assert len(payload) == 2 * 1 * 8
    decoded = decode_blocks(payload, fmt, 5, 3)
    assert decoded.shape == (3, 5, 1) and np.all(np.rint(decoded * 255) == 64)


def test_bc7_bytes_do_not_depend_on_the_worker_count():
    # 1024^2 is above the size where BC7 goes to worker processes
    from texbake.formats.blocks import bc

    rng = np.random.default_rng(2)
    yy, xx = np.mgrid[0:1024, 0:1024] / 1024
    image = np.clip(np.stack([xx, yy, 0.5 + 0.4 * np.sin(30 * xx * yy), (xx > 0.5) * 1.0], -1)
                    + rng.normal(0, 0.03, (1024, 1024, 4)), 0, 1).astype(np.float32)
    assert image.shape[0] * image.shape[1] >= bc.PARALLEL_TEXELS
    one, _ = encode_blocks(image, get_block_format("bc7"), "fast", threads=1)
    two, _ = encode_blocks(image, get_block_format("bc7"), "fast", threads=2)
    three, _ = encode_blocks(image, get_block_format("bc7"), "fast", threads=3)
    assert one == two == three and len(one) == 1024 * 1024


def test_block_bytes_do_not_depend_on_the_thread_count(tmp_path):
    code = (
        "import sys, numpy as np\n"
        "from texbake.formats.blocks import encode_blocks, get_block_format\n"
        "rng = np.random.default_rng(1)\n"
        "img = (np.exp(rng.normal(0, 2, (64, 96, 4)))).astype(np.float32)\n"
        "out = b''.join(encode_blocks(img, get_block_format(n), 'normal', threads=int(sys.argv[1]))[0]\n"
        "              for n in ('bc6h', 'astc-4x4-hdr'))\n"
        "sys.stdout.write(out.hex())\n"
    )
    outputs = []
    for threads in (1, 2):
        env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
        result = subprocess.run([sys.executable, "-c", code, str(threads)], capture_output=True, text=True, env=env)
        assert result.returncode == 0, result.stderr
        outputs.append(result.stdout)
    assert outputs[0] == outputs[1] and len(outputs[0]) > 1000


# --- through the CLI ---------------------------------------------------------------

def test_bc5_normal_map_is_within_a_degree_of_rg8(tmp_path):
    rock = REPO / "data" / "rock_height.png"
    for fmt in ("rg8", "bc5"):
        baked = run("normalmap", rock, "-o", tmp_path / f"{fmt}.ktx2", "--format", fmt, "--mips", "--strength", "6")
        assert baked.returncode == 0, baked.stderr
    shown = run("inspect", tmp_path / "bc5.ktx2", "--against", tmp_path / "rg8.ktx2", "--json")
    assert shown.returncode == 0, shown.stderr
    against = json.loads(shown.stdout)["against"]
    assert against["metric"] == "angle" and len(against["levels"]) == 9
    assert 0 < against["level0"]["mean_degrees"] < 1.0
    text = run("inspect", tmp_path / "bc5.ktx2", "--against", tmp_path / "rg8.ktx2")
    assert "against" in text.stdout and "mean degrees" in text.stdout and "texture2ddecoder" in text.stdout


def test_block_formats_need_ktx2_and_nothing_is_written(tmp_path):
    rock = REPO / "data" / "rock_height.png"
    result = run("normalmap", rock, "-o", tmp_path / "n.png", "--format", "bc5")
    assert result.returncode == 3
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "n.png" in lines[0] and "bc5" in lines[0] and ".ktx2" in lines[0]
    assert list(tmp_path.iterdir()) == []
    result = run("cube", REPO / "data" / "demo_sky.exr", "-o", tmp_path / "c.exr", "--format", "bc6h")
    assert result.returncode == 3 and "c.exr" in result.stderr and list(tmp_path.iterdir()) == []


def test_reader_rejects_a_truncated_block_level(tmp_path):
    from texbake.errors import FormatError

    levels = [np.full((8, 8, 2), 0.5, np.float32)]
    payload, _ = encode_ktx2(Texture("2d", levels, semantic="data"), "bc5")
    broken = bytearray(payload)
    struct.pack_into("<Q", broken, 80 + 16, 64 * 16)  # uncompressedByteLength of one 8x8 bc5 level is 4 blocks
    with pytest.raises(FormatError, match="uncompressedByteLength"):
        decode_ktx2(bytes(broken))
