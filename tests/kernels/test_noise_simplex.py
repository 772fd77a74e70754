"""The simplex grid kernel: gradient tables, hashed fallback and the bytes they must keep."""

import hashlib

import numpy as np
import pytest

from texbake.kernels import noise as N

# sha256 of the float64 volumes the per-voxel kernel produced before gradient tables (each
# corner wrapped and hashed per voxel, corners beyond the falloff skipped by a branch).
GOLDEN = [
    (((24, 20, 16), (4, 3, 2), 4, 2, 0.5, 11, (5, -9, 10**12), "fbm"),
     "1b1a053a73306ca751f1b5164f7576bc0dac75a5bcc24931c52ab5496dddde93"),
    (((16, 16, 16), (1, 1, 1), 3, 3, 0.7, 2**63 - 1, (0, 0, 0), "ridged"),
     "021ce88d04ff9926c08d3d6ded71e1cbef8b1d249bed5c57351e4960fbee0959"),
]


def _bake(size, period, octaves, lacunarity, gain, seed, offset, fractal, region=None):
    plan = N.OctavePlan(period, octaves, lacunarity, gain, seed, offset)
    return N.noise_grid("simplex", size, plan, fractal, region)


@pytest.mark.parametrize("args, digest", GOLDEN)
@pytest.mark.parametrize("table_entries", [N.SIMPLEX_TABLE_ENTRIES, 400, 0])
def test_bytes_match_the_per_voxel_kernel(args, digest, table_entries, monkeypatch):
    # 400 entries: the coarse octaves get tables and the fine ones hash, in one bake
    monkeypatch.setattr(N, "SIMPLEX_TABLE_ENTRIES", table_entries)
    assert hashlib.sha256(_bake(*args).tobytes()).hexdigest() == digest


def test_tables_only_where_they_pay_off(monkeypatch):
    plan = N.OctavePlan((4, 4, 4), 6, 2, 0.5, 1, (0, 0, 0))
    tables, layout = N._simplex_tables(plan.periods, plan.seeds, 32**3)
    # octave o has period 4 * 2^o: (8 * 2^o + 1)^3 entries against 4 hashes per voxel
    assert layout.tolist() == [[0, 9, 9, 9], [9**3, 17, 17, 17], [9**3 + 17**3, 33, 33, 33]] + [[0, 0, 0, 0]] * 3
    assert tables.shape == (9**3 + 17**3 + 33**3,)
    octave_1 = np.empty((17, 17, 17), np.int8)
    N._simplex_gradient_table(8.0, 8.0, 8.0, plan.seeds[1], N.GX, N.GY, N.GZ, octave_1)
    assert tables[9**3:9**3 + 17**3].tobytes() == octave_1.tobytes()
    monkeypatch.setattr(N, "SIMPLEX_TABLE_ENTRIES", 17**3)
    _, layout = N._simplex_tables(plan.periods, plan.seeds, 10**9)
    assert layout[:, 1].tolist() == [9, 17, 0, 0, 0, 0]


def test_table_entries_are_the_hashed_gradients():
    period, seed = (3, 5, 2), np.uint64(12345)
    table = np.empty((5 + 2 + 1, 3 + 2 + 1, 3 + 5 + 1), np.int8)
    N._simplex_gradient_table(3.0, 5.0, 2.0, seed, N.GX, N.GY, N.GZ, table)
    for (iu, iv, iw), packed in np.ndenumerate(table):
        corner = 0.5 * np.array([-iu + iv + iw, iu - iv + iw, iu + iv - iw])
        wrapped = corner % np.array(period)
        hashed = N._fmix64_int(int(seed) ^ (int(wrapped[1] + wrapped[2]) * int(N.K1))
                               ^ (int(wrapped[0] + wrapped[2]) * int(N.K2)) ^ (int(wrapped[0] + wrapped[1]) * int(N.K3)))
        gradient = N._GRADIENTS[hashed >> 60]
        assert [(packed >> s & 3) - 1 for s in (0, 2, 4)] == gradient.tolist()


@pytest.mark.parametrize("table_entries", [N.SIMPLEX_TABLE_ENTRIES, 0])
def test_regions_and_anisotropic_periods_agree_with_point_evaluation(table_entries, monkeypatch):
    monkeypatch.setattr(N, "SIMPLEX_TABLE_ENTRIES", table_entries)
    size, period = (20, 12, 9), (3, 7, 1)
    args = (size, period, 3, 3, 0.6, 77, (2, 10**15, -4), "turbulence")
    full = _bake(*args)
    block = _bake(*args, region=((5, 2, 1), (11, 7, 6)))
    assert block.tobytes() == np.ascontiguousarray(full[1:7, 2:9, 5:16]).tobytes()
    plan = N.OctavePlan(period, 3, 3, 0.6, 77, (2, 10**15, -4))
    axes = [(2 * np.arange(n) + 1) * p / (2 * n) for n, p in zip(size, period)]
    zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    points = np.stack([xx, yy, zz], -1).reshape(-1, 3)
    expected = N.noise_at("simplex", points, plan, 3, "turbulence").reshape(full.shape)
    np.testing.assert_allclose(full, expected, rtol=0, atol=1e-12)
