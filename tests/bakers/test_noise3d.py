"""texbake noise3d: exact periodicity, seams, continuity, range, determinism, materials."""

import os
import subprocess
import sys

import numpy as np
import pytest

from texbake.bakers import noise3d
from texbake.errors import ConfigError
from texbake.formats import ktx2
from texbake.kernels import noise as N
from texbake.kernels import ranges

KINDS = ("perlin", "simplex")
FRACTALS = ("none", "fbm", "turbulence", "ridged")


def spec(**kw):
    return noise3d.Noise3DSpec(**kw).validate()


def plan(s):
    return noise3d.plan_for(s)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("fractal", FRACTALS)
@pytest.mark.parametrize("period", [(1, 3, 7), (256, 257, 1000), (4, 4, 4)])
def test_analytic_function_is_exactly_periodic(kind, fractal, period, rng):
    s = spec(noise=kind, fractal=fractal, period=period, octaves=6, seed=-12345)
    # dyadic points so p + k P is exactly representable
    points = np.floor(rng.uniform(-3, 3, (4000, 3)) * np.array(period) * 2**20) / 2**20
    base = N.noise_at(kind, points, plan(s), s.lacunarity, fractal)
    assert np.isfinite(base).all()
    for k in ([1, 0, 0], [0, -2, 0], [0, 0, 3], [-1, 2, -3]):
        shifted = N.noise_at(kind, points + np.array(k) * np.array(period), plan(s), s.lacunarity, fractal)
        assert np.array_equal(shifted, base)


def mean_steps(volume, axis):
    v = np.moveaxis(volume, axis, 0).astype(np.float64)
    interior = np.abs(np.diff(v, axis=0)).reshape(v.shape[0] - 1, -1).mean(axis=1)
    wrap = np.abs(v[0] - v[-1]).mean()
    return interior, wrap


def assert_tiles(volume, slack=0.1):
    for axis in range(3):
        interior, wrap = mean_steps(volume, axis)
        assert interior.min() * (1 - slack) <= wrap <= interior.max() * (1 + slack), (axis, wrap, interior.min(), interior.max())


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("fractal", FRACTALS)
def test_baked_volume_wrap_step_is_like_the_others(kind, fractal):
    s = spec(noise=kind, fractal=fractal, size=(32, 24, 40), period=(2, 3, 5), octaves=3, seed=7)
    volume = noise3d.field_values(s)
    assert_tiles(volume)


@pytest.mark.parametrize("kind", KINDS)
def test_non_tiling_control_falls_far_outside(kind):
    s = spec(noise=kind, size=64, period=4, fractal="fbm", octaves=3)
    half = noise3d.field_values(s, region=((0, 0, 0), (32, 64, 64)))  # half a tile along x
    interior, wrap = mean_steps(half, 2)
    assert wrap > 3 * interior.max()


def test_no_duplicated_border_voxel():
    for period in (1, 3, 4, 7):
        cells0, frac0 = N.axis_lattice(16, 0, 1, period, 0, 0.0)
        cellsn, fracn = N.axis_lattice(16, 16, 1, period, 0, 0.0)  # voxel N is voxel 0 again
        assert cells0[0] == cellsn[0] and frac0[0] == fracn[0]
        cells, fracs = N.axis_lattice(16, 0, 16, period, 0, 0.0)
        positions = cells + fracs
        np.testing.assert_allclose(positions, (np.arange(16) + 0.5) * period / 16)


@pytest.mark.parametrize("bad,message", [({"period": 0}, "period"), ({"period": "2.5,1,1"}, "period"),
                                         ({"period": -3}, "period"), ({"lacunarity": 2.5}, "lacunarity"),
                                         ({"octaves": 0}, "octaves"), ({"size": 0}, "size"),
                                         ({"noise": "worley"}, "noise"), ({"period": 1 << 28, "octaves": 8}, "octaves")])
def test_unsupported_settings_are_refused(bad, message):
    with pytest.raises(ConfigError, match=message):
        noise3d.Noise3DSpec(**bad).validate()


@pytest.mark.parametrize("kind", KINDS)
def test_value_and_gradient_continuous_across_cells_and_tile(kind, rng):
    s = spec(noise=kind, fractal="none", period=(3, 4, 5))
    p = plan(s)
    base = rng.uniform(0, 3, (200, 3))
    eps, h = 1e-6, 1e-4
    for axis, boundary in ((0, 3.0), (1, 2.0), (2, 5.0), (0, 1.0)):  # tile boundaries and a cell face
        at = base.copy()
        at[:, axis] = boundary
        e = np.zeros(3)
        e[axis] = eps
        lo = N.noise_at(kind, at - e, p, 2, "none")
        hi = N.noise_at(kind, at + e, p, 2, "none")
        assert np.abs(hi - lo).max() < 50 * eps
        step = np.zeros(3)
        step[axis] = h
        g_lo = (N.noise_at(kind, at - e, p, 2, "none") - N.noise_at(kind, at - e - step, p, 2, "none")) / h
        g_hi = (N.noise_at(kind, at + e + step, p, 2, "none") - N.noise_at(kind, at + e, p, 2, "none")) / h
        assert np.abs(g_hi - g_lo).max() < 0.05


def test_perlin_is_zero_on_the_lattice():
    s = spec(fractal="none", period=5)
    points = np.array([[0, 0, 0], [1, 2, 3], [4, 4, 4], [-7, 11, 2]], float)
    assert (N.noise_at("perlin", points, plan(s), 2, "none") == 0).all()


@pytest.mark.parametrize("kind,bound", [("perlin", ranges.PERLIN_BOUND), ("simplex", ranges.SIMPLEX_BOUND)])
def test_range_over_ten_million_points_and_huge_offsets(kind, bound, rng):
    for offset in (0, (1 << 31) - 1, (1 << 62) + 3):
        s = spec(noise=kind, fractal="none", period=7, offset=offset, seed=offset)
        points = rng.uniform(-100, 100, (10_000_000 if offset == 0 else 1_000_000, 3))
        values = N.noise_at(kind, points, plan(s), 2, "none")
        assert np.isfinite(values).all()
        assert np.abs(values).max() <= bound
        assert np.abs(values).max() > 0.6 * bound  # not degenerate
    # the envelope behind SIMPLEX_SCALE is a supremum: random search never exceeds it
    assert 0.9 * N.SIMPLEX_ENVELOPE_MAX <= N.simplex_bound(20000) <= N.SIMPLEX_ENVELOPE_MAX


def test_perlin_bound_is_attained_by_the_worst_gradients():
    """reference §4.1.8: the best gradient per corner at f = (0.3553, 0.4815, 0.5) gives 1.03635."""
    f = np.array([0.3553, 0.4815, 0.5])
    total = 0.0
    for corner in np.ndindex(2, 2, 2):
        c = np.array(corner)
        weights = np.prod(np.where(c == 1, N.fade(f), 1 - N.fade(f)))
        total += weights * max(g @ (f - c) for g in np.stack([N.GX, N.GY, N.GZ], -1))
    assert total == pytest.approx(1.03635, abs=1e-4)


def test_huge_offsets_keep_bytes_and_statistics():
    a = noise3d.field_values(spec(size=16, period=4, offset=(3, 1, 2)))
    b = noise3d.field_values(spec(size=16, period=4, offset=(3 + 4 * 250_000_000, 1 + (1 << 62), 2 - 4 * 10**9)))
    assert np.array_equal(a, b)


def test_seeds_differ_and_region_equals_full_bake():
    s = spec(size=128, period=8, octaves=4, seed=99)
    full = noise3d.field_values(s)
    block = noise3d.field_values(s, region=((32, 64, 0), (64, 64, 64)))
    assert np.array_equal(block, full[0:64, 64:128, 32:96])
    other = noise3d.field_values(spec(size=128, period=8, octaves=4, seed=100))
    assert np.abs(other - full).mean() > 0.05
    simplex = spec(noise="simplex", size=48, period=3, octaves=2)
    assert np.array_equal(noise3d.field_values(simplex, region=((8, 0, 16), (16, 48, 32))),
                          noise3d.field_values(simplex)[16:48, :, 8:24])


def test_grid_equals_point_evaluation():
    for kind in KINDS:
        s = spec(noise=kind, size=(8, 6, 5), period=(2, 3, 5), octaves=3)
        grid = noise3d.field_values(s)
        axes = [(np.arange(n) + 0.5) * p / n for n, p in zip(s.size, s.period)]
        zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        points = np.stack([xx, yy, zz], -1).reshape(-1, 3)
        np.testing.assert_allclose(N.noise_at(kind, points, plan(s), 2, "fbm").reshape(grid.shape), grid, atol=1e-12)


@pytest.mark.parametrize("material", ["wood", "marble"])
def test_materials_tile_and_hit_both_ramp_ends(material):
    texture, _ = noise3d.bake(spec(material=material, size=48, period=3))
    rgb = texture.levels[0][..., :3].astype(np.float64)
    for channel in range(3):
        assert_tiles(rgb[..., channel], slack=0.25)
    from texbake.kernels.materials import DEFAULT_RAMPS

    ramp = DEFAULT_RAMPS[material]
    flat = rgb.reshape(-1, 3)
    for end in (ramp[0][1], ramp[-1][1]):
        assert np.abs(flat - np.array(end)).sum(axis=1).min() < 1e-6


def test_unorm_normalisation_is_exact_and_in_range():
    texture, facts = noise3d.bake(spec(size=32, period=4, format="r16"))
    raw = noise3d.field_values(spec(size=32, period=4))
    np.testing.assert_allclose(texture.levels[0][..., 0], 0.5 + 0.5 * raw / facts["bound"], atol=1e-7)
    assert facts["bound"] == pytest.approx(1.03635 * (1 + 0.5 + 0.25 + 0.125))
    assert 0.0 <= texture.levels[0].min() and texture.levels[0].max() <= 1.0


def test_volume_mips_wrap_around():
    texture, _ = noise3d.bake(spec(size=16, period=2, format="r32f", mips=True))
    assert [lv.shape[0] for lv in texture.levels] == [16, 8, 4, 2, 1]
    base = texture.levels[0][..., 0].astype(np.float64)
    expected = 0.125 * (np.roll(base, 1, 2)[:, :, 0::2] + 3 * base[:, :, 0::2] + 3 * base[:, :, 1::2]
                        + np.roll(base, -1, 2)[:, :, 1::2])
    expected = 0.125 * (np.roll(expected, 1, 1)[:, 0::2] + 3 * expected[:, 0::2] + 3 * expected[:, 1::2]
                        + np.roll(expected, -1, 1)[:, 1::2])
    expected = 0.125 * (np.roll(expected, 1, 0)[0::2] + 3 * expected[0::2] + 3 * expected[1::2]
                        + np.roll(expected, -1, 0)[1::2])
    np.testing.assert_allclose(texture.levels[1][..., 0], expected, atol=1e-6)


def test_cli_deterministic_across_threads_and_round_trip(tmp_path):
    outputs = []
    for threads in ("1", "2"):
        out = tmp_path / f"n{threads}.ktx2"
        result = subprocess.run([sys.executable, "-m", "texbake.cli", "noise3d", "-o", str(out), "--size", "32",
                                 "--noise", "simplex", "--period", "3", "--format", "r32f", "--mips"],
                                capture_output=True, text=True, env=dict(os.environ, NUMBA_NUM_THREADS=threads))
        assert result.returncode == 0, result.stderr
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1]
    info = ktx2.parse_ktx2(outputs[0])
    assert (info.width, info.height, info.depth, info.levels) == (32, 32, 32, 6)
    back = ktx2.read_ktx2(tmp_path / "n1.ktx2")
    expected = noise3d.field_values(spec(noise="simplex", size=32, period=3))
    np.testing.assert_array_equal(back.levels[0][..., 0], expected.astype(np.float32))


def _encoder(name):
    from texbake.formats.pixels import encode, get_format

    fmt = get_format(name)
    return fmt.name, lambda values: encode(values, fmt, "clamp")


SLAB_CASES = [dict(format="r8"), dict(format="r16", noise="simplex", fractal="ridged"), dict(format="r16f"),
              dict(format="r32f", fractal="turbulence"), dict(format="rgba8"), dict(material="wood"),
              dict(material="marble", noise="simplex", format="rgba16f"), dict(material="wood", format="r8")]


@pytest.mark.parametrize("case", SLAB_CASES)
def test_slabs_and_stored_levels_give_the_bytes_of_one_whole_bake(monkeypatch, case):
    """Baked a slice at a time, a slab of many or all at once: the same float32 level; and the
    level stored a slab at a time is what encoding the whole float32 level gives."""
    from texbake.formats.pixels import encode, get_format
    from texbake.texture import StoredLevel

    s = spec(size=(24, 20, 36), period=(3, 2, 4), octaves=3, **case)
    monkeypatch.setattr(noise3d, "SLAB_VALUES", 1 << 40)
    whole, whole_facts = noise3d.bake(s)
    monkeypatch.setattr(noise3d, "SLAB_VALUES", 1)  # one z slice a slab
    sliced, facts = noise3d.bake(s)
    assert np.array_equal(whole.levels[0], sliced.levels[0])
    for key in ("min", "max"):
        assert facts[key] == whole_facts[key]
    raw = noise3d.field_values(s)
    assert facts["mean"] == pytest.approx(raw.mean(), rel=1e-12, abs=1e-15)
    assert facts["std"] == pytest.approx(raw.std(), rel=1e-12)
    stored, stored_facts = noise3d.bake(s, store=_encoder(s.format or noise3d.output_format(s)))
    level = stored.levels[0]
    assert isinstance(level, StoredLevel) and level.shape == whole.levels[0].shape
    expected, stats = encode(whole.levels[0], get_format(level.format), "clamp")
    assert np.array_equal(level.data, expected) and (level.clamped, level.negative) == (stats.clamped, stats.negative)
    assert stored_facts == facts


def test_a_stored_level_writes_the_file_the_float_level_writes(tmp_path):
    from texbake.errors import BakeError

    s = spec(size=(16, 16, 40), period=2, material="marble")
    floats, _ = noise3d.bake(s)
    stored, _ = noise3d.bake(s, store=_encoder("rgba8-srgb"))
    ktx2.write_ktx2(floats, tmp_path / "a.ktx2", "rgba8-srgb", zstd_level=3)
    ktx2.write_ktx2(stored, tmp_path / "b.ktx2", "rgba8-srgb", zstd_level=3)
    assert (tmp_path / "a.ktx2").read_bytes() == (tmp_path / "b.ktx2").read_bytes()
    with pytest.raises(ConfigError, match="stored as rgba8-srgb, not rgba8"):
        ktx2.write_ktx2(stored, tmp_path / "c.ktx2", "rgba8")
    with pytest.raises(BakeError, match="stored as rgba8-srgb"):
        stored.to_numpy()


@pytest.mark.parametrize("size", [(16, 16, 16), (24, 20, 36), (64, 2, 8), (6, 5, 8), (8, 8, 6)])
@pytest.mark.parametrize("material", ["raw", "marble"])
def test_mips_made_a_slab_at_a_time_are_the_whole_volume_chain(monkeypatch, size, material):
    """Levels 1 and below from slabs (two z slices each, wrapping at the tile's ends) against
    volume_mip_chain over the whole float64 volume, bit for bit; (24, 20, 36) goes to (9, 5, 6)
    after two levels and (8, 8, 6) to depth 3 after one, where the whole-volume chain takes over;
    (6, 5, 8) never streams (an odd side)."""
    from texbake.kernels import mips

    s = spec(size=size, period=2, octaves=3, material=material, mips=True)
    fmt = noise3d.output_format(s)
    streamable = mips.streams_in_slabs((size[2], size[1], size[0]))
    assert streamable == (size != (6, 5, 8))
    monkeypatch.setattr(noise3d, "SLAB_VALUES", 1)
    streamed, _ = noise3d.bake(s)
    stored, _ = noise3d.bake(s, store=_encoder(fmt))
    monkeypatch.setattr(mips, "streams_in_slabs", lambda shape: False)
    whole, _ = noise3d.bake(s)
    assert len(streamed.levels) == len(whole.levels) == max(size).bit_length()
    for a, b in zip(streamed.levels, whole.levels):
        assert np.array_equal(a, b)
    assert all(np.array_equal(a, b) for a, b in zip(stored.levels[1:], whole.levels[1:]))
    from texbake.formats.pixels import encode, get_format

    from texbake.texture import StoredLevel

    assert isinstance(stored.levels[0], StoredLevel) == streamable
    if streamable:
        assert np.array_equal(stored.levels[0].data, encode(whole.levels[0], get_format(fmt), "clamp")[0])
    else:  # a chain that does not stream keeps its float level 0
        assert np.array_equal(stored.levels[0], whole.levels[0])


@pytest.mark.parametrize("args, bound", [(("--size", "256"), 4.0), (("--size", "256", "--material", "marble"), 4.0),
                                         (("--size", "256", "--mips"), 4.0)])
def test_noise3d_process_peak_is_within_four_times_the_output(tmp_path, args, bound):
    """256^3 r8 (16 MiB), marble rgba8-srgb (64 MiB) and r8 with mips, above the same command at
    8^3: measured 2.0x, 3.1x and 3.3x (they were 20x, 20x and 39x while whole float64 volumes
    were made)."""
    from helpers import peak_above_baseline

    _, above_kib = peak_above_baseline(("noise3d", *args[2:], "--size", "8", "-o", tmp_path / "t.ktx2"),
                                       ("noise3d", *args, "-o", tmp_path / "n.ktx2"))
    output_kib = (tmp_path / "n.ktx2").stat().st_size / 1024
    assert above_kib <= bound * output_kib, above_kib / output_kib
