"""texbake normalmap: analytic accuracy, sign conventions, wrap, precision, mips, displacement."""

import json
import subprocess
import sys

import numpy as np
import pytest

from texbake.bakers import normalmap
from texbake.errors import InputError
from texbake.formats import image, read_texture
from texbake.kernels import gradient, mips


def normals(h, kernel="sobel", strength=1.0, convention="opengl", wrap=True):
    return gradient.height_to_normals(h, kernel, strength, convention, wrap).astype(np.float64)


def analytic_field(size=256, k=2, m=3, amplitude=12.0):
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    w = 2 * np.pi / size
    h = amplitude * np.sin(w * k * x) * np.cos(w * m * y)
    dhdx = amplitude * w * k * np.cos(w * k * x) * np.cos(w * m * y)
    dhdrow = -amplitude * w * m * np.sin(w * k * x) * np.sin(w * m * y)
    truth = np.stack([-dhdx, dhdrow, np.ones_like(h)], -1)  # OpenGL: y up = -row
    return h, truth / np.linalg.norm(truth, axis=-1, keepdims=True)


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


@pytest.mark.parametrize("kernel", ["central", "sobel", "scharr"])
def test_matches_analytic_normal_interior_and_seam(kernel, tmp_path):
    h, truth = analytic_field()
    # through a 16-bit PNG so the input path is the real one
    lo, hi = h.min(), h.max()
    encoded = np.rint((h - lo) / (hi - lo) * 65535).astype(np.uint16)
    image.write_image(tmp_path / "h.png", encoded[..., None])
    pixels, info = image.read_image(tmp_path / "h.png", role="data")
    assert info["bits"] == 16
    spec = normalmap.NormalMapSpec(input="h.png", kernel=kernel, strength=hi - lo, format="rgba32f").validate()
    texture, _ = normalmap.bake(spec, normalmap.prepare_height(pixels, spec))
    got = texture.levels[0][..., :3].astype(np.float64)
    error = angle_deg(got, truth)
    assert error.mean() <= 0.25 and error.max() <= 1.0, (error.mean(), error.max())
    seam = np.concatenate([error[:, :2], error[:, -2:], error[:2, :].T, error[-2:, :].T], axis=1)
    assert seam.mean() <= 0.25 and seam.max() <= 1.0


def test_ramp_and_dome_pin_the_convention():
    x = np.tile(np.arange(16.0), (16, 1))
    right = normals(x * 0.1, wrap=False)
    assert (right[2:-2, 2:-2, 0] < 0).all()  # rising to the right: red < 0.5
    up = normals(-x.T * 0.1, wrap=False)    # rising up the image (row 0 highest)
    assert (up[2:-2, 2:-2, 1] < 0).all()    # OpenGL green < 0.5
    assert (normals(-x.T * 0.1, convention="directx", wrap=False)[2:-2, 2:-2, 1] > 0).all()
    yy, xx = np.mgrid[0:33, 0:33] - 16.0
    dome = np.exp(-(xx**2 + yy**2) / 50.0)
    n = normals(dome, strength=5.0)
    assert n[8, 16, 1] > 0 and n[24, 16, 1] < 0   # upper flank faces up the image (OpenGL)
    assert n[16, 24, 0] > 0 and n[16, 8, 0] < 0   # right flank faces right
    dx = normals(dome, strength=5.0, convention="directx")
    np.testing.assert_array_equal(dx[..., 1], -n[..., 1])
    np.testing.assert_array_equal(dx[..., [0, 2]], n[..., [0, 2]])


def test_directx_is_one_minus_green_in_unorm(tmp_path):
    yy, xx = np.mgrid[0:16, 0:16]
    h = np.sin(xx / 3.0) + np.cos(yy / 2.0)
    gl = normalmap.bake(normalmap.NormalMapSpec(input="h", format="rgba16").validate(), h)[0].levels[0]
    dx = normalmap.bake(normalmap.NormalMapSpec(input="h", format="rgba16", convention="directx").validate(), h)[0].levels[0]
    np.testing.assert_allclose(dx[..., 1], 1.0 - gl[..., 1], atol=1e-7)


def test_rotation_and_transpose_consistency(rng):
    h = rng.random((24, 24))
    n = normals(h)
    r = normals(np.rot90(h))
    expected = np.rot90(n)
    np.testing.assert_allclose(r[..., 0], -expected[..., 1], atol=1e-6)
    np.testing.assert_allclose(r[..., 1], expected[..., 0], atol=1e-6)
    t = normals(h.T)
    nt = np.transpose(n, (1, 0, 2))
    np.testing.assert_allclose(t[..., 0], -nt[..., 1], atol=1e-6)
    np.testing.assert_allclose(t[..., 1], -nt[..., 0], atol=1e-6)


@pytest.mark.parametrize("kernel", ["central", "sobel", "scharr", "prewitt"])
@pytest.mark.parametrize("wrap", [True, False])
@pytest.mark.parametrize("shape", [(1, 1), (2, 3), (17, 9)])
def test_flat_is_exactly_up(kernel, wrap, shape, tmp_path):
    h = np.full(shape, 0.37)
    n = gradient.height_to_normals(h, kernel, 50.0, "opengl", wrap)
    assert (n == np.array([0.0, 0.0, 1.0], np.float32)).all()
    spec = normalmap.NormalMapSpec(input="h", kernel=kernel, wrap=wrap).validate()
    texture, _ = normalmap.bake(spec, h)
    from texbake.formats import write_texture

    write_texture(texture, tmp_path / "flat.png", "rgba8")
    pixels, _ = image.read_image(tmp_path / "flat.png", role="data")
    assert (np.rint(pixels * 255).astype(int) == [128, 128, 255, 255]).all()


def test_unit_ramp_gain_is_one_for_every_kernel():
    ramp = np.tile(np.arange(9.0), (9, 1))
    for kernel in gradient.KERNELS:
        n = normals(ramp, kernel, wrap=False)[4, 4]
        # slope 1 -> 45 degrees: n = (-1, 0, 1) / sqrt 2
        np.testing.assert_allclose(n, [-2**-0.5, 0, 2**-0.5], atol=1e-7)


@pytest.mark.parametrize("scale", [1e20, 1e-30, 1e300])
def test_extreme_gradients_stay_unit_and_finite(scale):
    h = np.zeros((8, 8))
    h[:, 4:] = 1.0
    n = normals(h, strength=scale)
    assert np.isfinite(n).all()
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-6)
    if scale >= 1e20:
        np.testing.assert_allclose(n[0, 3], [-1.0, 0.0, 0.0], atol=1e-6)


def test_nan_height_is_a_clear_error():
    pixels = np.zeros((4, 5, 1), np.float32)
    pixels[1, 3, 0] = np.nan
    with pytest.raises(InputError, match=r"h\.exr: height map holds 1 NaN/Inf value\(s\), first at pixel \(x=3, y=1\)"):
        normalmap.prepare_height(pixels, normalmap.NormalMapSpec(input="h.exr").validate(), "h.exr")


def test_wrap_equals_centre_of_tiled_and_clamp_does_not_wrap(rng):
    y, x = np.mgrid[0:32, 0:48].astype(float)
    h = np.sin(2 * np.pi * 3 * x / 48) * np.cos(2 * np.pi * 2 * y / 32) + 0.3 * np.sin(2 * np.pi * (x / 48 + 4 * y / 32))
    wrapped = normals(h, "sobel", 3.0)
    tiled = normals(np.tile(h, (3, 3)), "sobel", 3.0)[32:64, 48:96]
    np.testing.assert_array_equal(wrapped, tiled)
    clamped = normals(h, "sobel", 3.0, wrap=False)
    assert np.abs(clamped[:, 0] - wrapped[:, 0]).max() > 1e-3
    # clamp: the left border sees itself, not the right edge
    edge = np.zeros((4, 6))
    edge[:, -1] = 1.0
    assert (normals(edge, "central", wrap=False)[:, 0] == [0, 0, 1]).all()


def test_16bit_heights_have_no_8bit_banding(tmp_path):
    width = 256
    ramp = np.tile(np.arange(width) * (0.2 / 255.0), (8, 1))  # 0.2 8-bit LSB per texel
    strength = 64.0
    truth = -strength * 0.2 / 255.0 / np.sqrt(1 + (strength * 0.2 / 255.0) ** 2)
    results = {}
    for bits, dtype, top in ((8, np.uint8, 255), (16, np.uint16, 65535)):
        path = tmp_path / f"ramp{bits}.png"
        image.write_image(path, np.rint(ramp * top).astype(dtype)[..., None])
        pixels, _ = image.read_image(path, role="data")
        spec = normalmap.NormalMapSpec(input=str(path), strength=strength, wrap=False, format="rgba32f").validate()
        n = normalmap.bake(spec, normalmap.prepare_height(pixels, spec))[0].levels[0][2:-2, 2:-2, 0]
        results[bits] = np.abs(n - truth).max()
    assert results[16] <= 5e-4
    assert results[8] >= 0.03  # the 8-bit input alternates between flat and steps
    assert results[8] > 50 * results[16]


@pytest.mark.parametrize("shape", [(16, 16), (5, 7), (1, 9)])
def test_mips_unit_length_or_stored_length(shape, rng):
    n = normals(rng.random(shape), strength=3.0)
    chain = mips.normal_mip_chain(n, keep_length=True)
    assert len(chain) == max(shape).bit_length()
    for level, data in enumerate(chain):
        assert data.shape[:2] == (max(1, shape[0] >> level), max(1, shape[1] >> level))
        np.testing.assert_allclose(np.linalg.norm(data[..., :3], axis=-1), 1.0, atol=1e-6)
        assert (data[..., 3] <= 1.0 + 1e-6).all()
    full_mean = np.linalg.norm(n.astype(np.float64).mean(axis=(0, 1)))
    np.testing.assert_allclose(chain[-1][0, 0, 3], full_mean, rtol=1e-5)
    flat = mips.normal_mip_chain(np.broadcast_to(np.array([0, 0, 1.0], np.float32), (6, 10, 3)).copy())
    for data in flat:
        assert (data == np.array([0, 0, 1], np.float32)).all()


def test_world_units_strength():
    spec = normalmap.NormalMapSpec(input="h", height_range=0.1, world_size=2.0).validate()
    assert spec.texel_strength(1024) == pytest.approx(0.1 * 1024 / 2.0)
    from texbake.errors import ConfigError

    with pytest.raises(ConfigError, match="height_range: give both"):
        normalmap.NormalMapSpec(input="h", height_range=0.1).validate()


def test_cli_normal_and_displacement_round_trip(tmp_path):
    h = np.linspace(0, 1, 64 * 32).reshape(32, 64)
    src = tmp_path / "h.png"
    image.write_image(src, np.rint(h * 65535).astype(np.uint16)[..., None])
    out, disp = tmp_path / "n.ktx2", tmp_path / "d.exr"
    result = subprocess.run([sys.executable, "-m", "texbake.cli", "normalmap", str(src), "-o", str(out),
                             "--displacement", str(disp), "--midlevel", "0.25", "--scale", "3", "--mips",
                             "--format", "rgba16f", "--json"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["levels"] == 7 and report["displacement"]["midlevel"] == 0.25
    normal = read_texture(out)
    assert normal.kind == "2d" and len(normal.levels) == 7
    back = read_texture(disp)
    assert back.semantic == "displacement"
    assert back.metadata["midlevel"] == "0.25" and back.metadata["scale"] == "3.0"
    assert back.metadata["stored"] == "displacement"
    expected = (np.rint(h * 65535) / 65535 - 0.25) * 3
    np.testing.assert_allclose(back.levels[0][..., 0], expected, atol=3 * 2**-11)


def _normalmap_cli(*args):
    return subprocess.run([sys.executable, "-m", "texbake.cli", "normalmap", *map(str, args), "--json"],
                          capture_output=True, text=True)


def test_displacement_beyond_float32_is_clamped_and_counted_or_refused(tmp_path):
    """(h - midlevel) * scale past 3.4e38 would be Inf in float32: clamp (counted) or error."""
    big = float(np.finfo(np.float32).max)
    h = np.full((16, 16), big, np.float32)
    h[:, ::2] = -big
    import OpenEXR

    src = tmp_path / "h.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, {"Y": h}).write(str(src))
    out, disp = tmp_path / "n.png", tmp_path / "d.exr"
    for disp_format, stored_limit in (("r16f", 65504.0), ("r32f", big)):
        result = _normalmap_cli(src, "-o", out, "--displacement", disp, "--scale", "1e30", "--disp-format", disp_format)
        assert result.returncode == 0, result.stderr
        assert json.loads(result.stdout)["displacement"]["counts"]["clamped"] == h.size
        values = read_texture(disp).levels[0][..., 0].astype(np.float64)
        np.testing.assert_array_equal(np.abs(values), stored_limit)
        np.testing.assert_array_equal(np.sign(values), np.sign(h))
    before = disp.read_bytes()
    out.unlink()
    refused = _normalmap_cli(src, "-o", out, "--displacement", disp, "--scale", "1e30", "--disp-format", "r32f",
                             "--overflow", "error")
    assert refused.returncode != 0
    assert refused.stderr.strip().splitlines()[-1].startswith(
        "texbake: error: scale: 256 displacement value(s) beyond float32's range")
    assert disp.read_bytes() == before and not out.exists()


def test_normalmap_process_peak_is_within_three_times_height_plus_output(tmp_path):
    """4096^2 16-bit PNG -> rgba8 PNG (the default bake): the peak above the same command on a
    16^2 height, against the decoded height (float32) plus the normal map's bytes.  Measured
    2.6x; it was 3.6x while the PNG's read-back check decoded the whole image at once."""
    from helpers import peak_above_baseline

    rng = np.random.default_rng(4)
    tile = (rng.random((256, 256)) * 65535).astype(np.uint16)
    image.write_image(tmp_path / "tiny.png", tile[:16, :16, None])
    image.write_image(tmp_path / "big.png", np.tile(tile, (16, 16))[..., None])
    _, above_kib = peak_above_baseline(("normalmap", tmp_path / "tiny.png", "-o", tmp_path / "t.png"),
                                       ("normalmap", tmp_path / "big.png", "-o", tmp_path / "n.png"))
    budget_kib = 4096 * 4096 * (4 + 4) / 1024
    assert above_kib <= 3.0 * budget_kib, above_kib / budget_kib
