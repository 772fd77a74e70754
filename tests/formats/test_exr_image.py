"""OpenEXR writer/reader and OpenImageIO input/PNG output."""

import numpy as np
import pytest

from texbake.errors import ConfigError, FormatError, InputError
from texbake.formats import exr, image, read_texture, write_texture
from texbake.texture import Texture


def test_exr_2d_round_trip_float_and_metadata(tmp_path, rng):
    data = rng.random((5, 7, 3), dtype=np.float32) * 100
    texture = Texture("2d", [data], semantic="displacement", metadata={"midlevel": "0.5", "units": "m"})
    path = tmp_path / "d.exr"
    exr.write_exr(texture, path, pixel_type="float")
    back = exr.read_exr(path)
    np.testing.assert_array_equal(back.levels[0], data)
    assert back.semantic == "displacement" and back.metadata["midlevel"] == "0.5" and back.metadata["units"] == "m"


def test_exr_half_clamps_and_counts(tmp_path):
    data = np.array([[[1e6], [-1e6], [1.0]]], np.float32)
    stats = exr.write_exr(Texture("2d", [data], semantic="data"), tmp_path / "h.exr")
    assert stats.clamped == 2
    assert exr.read_exr(tmp_path / "h.exr").levels[0].ravel().tolist() == [65504.0, -65504.0, 1.0]
    with pytest.raises(ConfigError, match="half-float range"):
        exr.write_exr(Texture("2d", [data]), tmp_path / "h2.exr", overflow="error")
    assert not (tmp_path / "h2.exr").exists()


def test_exr_volume_slice_stack_layout(tmp_path, rng):
    vol = rng.random((3, 4, 5, 1), dtype=np.float32)
    exr.write_exr(Texture("volume", [vol], semantic="data"), tmp_path / "v.exr", pixel_type="float")
    import OpenEXR

    handle = OpenEXR.File(str(tmp_path / "v.exr"))
    header = handle.header()
    assert header["texbake:layout"] == "volume-slices" and header["texbake:depth"] == "3"
    stacked = handle.channels()["Y"].pixels
    assert stacked.shape == (12, 5)
    np.testing.assert_array_equal(stacked[4:8], vol[1, :, :, 0])  # slice z=1 in rows [H, 2H)
    np.testing.assert_array_equal(exr.read_exr(tmp_path / "v.exr").levels[0], vol)


def test_exr_refuses_ktx_oriented_cube(tmp_path):
    with pytest.raises(ConfigError, match="KTX orientation"):
        exr.write_exr(Texture("cube", [np.zeros((6, 2, 2, 3))]), tmp_path / "c.exr")


@pytest.mark.parametrize("cut", [0, 20, 300])
def test_exr_truncated_raises_format_error(cut, tmp_path, rng):
    path = tmp_path / "t.exr"
    exr.write_exr(Texture("2d", [rng.random((16, 16, 3), dtype=np.float32)]), path)
    payload = path.read_bytes()
    path.write_bytes(payload[:cut])
    with pytest.raises(FormatError, match=r"t\.exr"):
        exr.read_exr(path)


def test_png_16bit_non_square_round_trip(tmp_path):
    ramp = (np.arange(64 * 48, dtype=np.uint32).reshape(48, 64) * 21 % 65536).astype(np.uint16)
    path = tmp_path / "h.png"
    image.write_image(path, ramp[..., None], {"convention": "opengl"})
    pixels, info = image.read_image(path, role="data")
    assert pixels.shape == (48, 64, 1) and info["bits"] == 16
    np.testing.assert_array_equal(np.rint(pixels[..., 0] * 65535).astype(np.uint16), ramp)
    assert image.read_image_metadata(path)["convention"] == "opengl"


def test_8bit_colour_is_srgb_decoded_data_is_not(tmp_path):
    value = np.full((2, 2, 3), 128, np.uint8)
    path = tmp_path / "c.png"
    image.write_image(path, value)
    colour, _ = image.read_image(path, role="color")
    data, _ = image.read_image(path, role="data")
    np.testing.assert_allclose(data, 128 / 255, atol=1e-7)
    np.testing.assert_allclose(colour, ((128 / 255 + 0.055) / 1.055) ** 2.4, atol=1e-6)


@pytest.mark.parametrize("make,message", [
    (lambda p: None, "does not exist"),
    (lambda p: p.mkdir(), "is a directory"),
    (lambda p: p.write_bytes(b"not an image at all"), "cannot read image"),
])
def test_input_errors_name_the_file(make, message, tmp_path):
    path = tmp_path / "in.png"
    make(path)
    with pytest.raises(InputError, match=rf"in\.png: .*{message}|in\.png: {message}"):
        image.read_image(path)


def test_write_texture_dispatch_and_png_flat_normal(tmp_path):
    flat = np.zeros((4, 4, 3), np.float32)
    flat[..., 2] = 1.0
    texture = Texture("2d", [flat * 0.5 + 0.5], semantic="normal")
    write_texture(texture, tmp_path / "n.png", "rgba8")
    pixels, _ = image.read_image(tmp_path / "n.png", role="data")
    assert (np.rint(pixels * 255).astype(int)[0, 0] == [128, 128, 255, 255]).all()
    back = read_texture(tmp_path / "n.png")
    assert back.semantic == "normal"
    with pytest.raises(ConfigError, match="output extension"):
        write_texture(texture, tmp_path / "n.bmp", "rgba8")


def test_latlong_exr_attribute_round_trip(tmp_path, rng):
    import OpenEXR

    pano = rng.random((8, 16, 3), dtype=np.float32)
    exr.write_exr(Texture("2d", [pano], metadata={"envmap": "latlong"}), tmp_path / "ll.exr", pixel_type="float")
    assert int(OpenEXR.File(str(tmp_path / "ll.exr")).header()["envmap"]) == int(OpenEXR.ENVMAP_LATLONG)
    back = exr.read_exr(tmp_path / "ll.exr")
    assert back.metadata["envmap"] == "latlong"
    np.testing.assert_array_equal(back.levels[0], pano)


def _write_with_oiio(path, array, type_name):
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(array.shape[1], array.shape[0], array.shape[2], type_name)
    assert out.open(str(path), spec)
    assert out.write_image(np.ascontiguousarray(array))
    out.close()


def test_reads_tiff_16bit_hdr_and_jpeg(tmp_path):
    ramp = np.tile(np.arange(0, 65536, 1024, dtype=np.uint16), (3, 1))[..., None]
    _write_with_oiio(tmp_path / "h.tif", ramp, "uint16")
    pixels, info = image.read_image(tmp_path / "h.tif", role="data")
    assert info["bits"] == 16
    np.testing.assert_array_equal(np.rint(pixels[..., 0] * 65535).astype(np.uint16), ramp[..., 0])
    hdr = np.array([[[0.5, 1.0, 2.0]] * 4] * 2, np.float32)  # RGBE: one shared exponent per pixel
    _write_with_oiio(tmp_path / "s.hdr", hdr, "float")
    pixels, _ = image.read_image(tmp_path / "s.hdr")
    np.testing.assert_allclose(pixels, hdr, rtol=1e-2)  # RGBE keeps ~8 mantissa bits
    grey = np.full((8, 8, 3), 188, np.uint8)
    _write_with_oiio(tmp_path / "c.jpg", grey, "uint8")
    pixels, _ = image.read_image(tmp_path / "c.jpg", role="color")
    np.testing.assert_allclose(pixels, ((188 / 255 + 0.055) / 1.055) ** 2.4, atol=0.01)  # sRGB-decoded


def png_row_filters(path):
    """The filter type byte of every row (PNG spec 9.2), from the decompressed IDAT stream."""
    import struct
    import zlib

    data = path.read_bytes()
    offset, idat, width, height, bytes_per_pixel = 8, b"", 0, 0, 0
    while offset < len(data):
        length, kind = struct.unpack(">I4s", data[offset:offset + 8])
        body = data[offset + 8:offset + 8 + length]
        if kind == b"IHDR":
            width, height, depth, colour = struct.unpack(">IIBB", body[:10])
            bytes_per_pixel = {6: 4, 2: 3, 4: 2, 0: 1}[colour] * depth // 8
        elif kind == b"IDAT":
            idat += body
        offset += 12 + length
    raw = zlib.decompress(idat)
    stride = 1 + width * bytes_per_pixel
    assert len(raw) == stride * height
    return {raw[row * stride] for row in range(height)}


def test_normal_map_pngs_use_the_paeth_filter(tmp_path):
    from texbake.formats import write_texture
    from texbake.texture import Texture

    rng = np.random.default_rng(8)
    normals = Texture("2d", [rng.random((64, 48, 4)).astype(np.float32)], semantic="normal")
    write_texture(normals, tmp_path / "n.png", "rgba8")
    assert png_row_filters(tmp_path / "n.png") == {4}
    colour = Texture("2d", [rng.random((64, 48, 4)).astype(np.float32)], semantic="color")
    write_texture(colour, tmp_path / "c.png", "rgba8")
    assert png_row_filters(tmp_path / "c.png") != {4}  # others keep libpng's adaptive choice


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_image_read_back_check_finds_a_difference_in_any_strip(tmp_path, dtype):
    """The check after writing decodes strips of rows; a change in the first, a middle or the
    last row is found, and a file of another shape is refused."""
    rng = np.random.default_rng(9)
    data = rng.integers(0, np.iinfo(dtype).max, (700, 3000, 4), dtype=dtype)  # several strips
    path = tmp_path / "a.png"
    image.write_image(path, data)
    image._verify_image(path, path, data)
    for row in (0, 350, 699):
        changed = data.copy()
        changed[row, 2999, 3] ^= 1
        with pytest.raises(image.OutputError, match="does not read back"):
            image._verify_image(path, path, changed)
    with pytest.raises(image.OutputError, match="does not read back"):
        image._verify_image(path, path, data[:699])
