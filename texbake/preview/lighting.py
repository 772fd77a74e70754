"""CPU references for image-based lighting, computed from the source panorama.

Written from the definitions, separately from the bakers' kernels (a bug shared by
a kernel and its check would hide itself):

- the GGX-prefiltered radiance as a direct sum over panorama pixels,
- the exact irradiance (cosine sum over pixels) and the SH9 projection of the
  panorama (sum of L Y over pixels),
- the split-sum (A, B) by quadrature over the hemisphere of half vectors (not by
  importance sampling, as the baker does).

Pixels are summed in blocks of ``f x f`` (f chosen per lobe so a block is at most a
quarter of the lobe's width); each block sits at its energy-weighted mean
direction, which keeps a small sun where it is.
"""

from __future__ import annotations

import math

import numpy as np

from .. import conventions


def ggx_lobe(cos_l: np.ndarray, alpha: float) -> np.ndarray:
    """``D(R.h) max(R.l, 0)`` as a function of ``cos_l = R.l`` (R.h = cos of half the angle).

    Evaluated in place on ``cos_l``'s own dtype (large blocks of texels x pixels).
    """
    alpha2 = alpha * alpha
    # (alpha^2 - 1) cos_h^2 + 1 with cos_h^2 = (1 + cos_l) / 2
    denominator = cos_l * (0.5 * (alpha2 - 1.0))
    denominator += 0.5 * (alpha2 + 1.0)
    np.square(denominator, out=denominator)
    np.divide(alpha2 / math.pi, denominator, out=denominator)
    denominator *= np.maximum(cos_l, 0.0)
    return denominator


class PanoramaSums:
    """A panorama as blocks: energy, energy-weighted direction, solid angle, centre."""

    def __init__(self, pano: np.ndarray, preset: str, yaw: float):
        self.pano = np.asarray(pano, np.float64)[..., :3]
        self.preset, self.yaw = preset, float(yaw)
        self.cache = {}

    def blocks(self, factor: int):
        """``(energy (P, 3), direction (P, 3), omega (P,), centre (P, 3))`` for ``factor x factor`` blocks."""
        if factor in self.cache:
            return self.cache[factor]
        height, width = self.pano.shape[:2]
        factor = max(1, min(factor, height))
        rows, cols = height // factor, width // factor
        if rows * factor != height or cols * factor != width:
            factor, rows, cols = 1, height, width
        v = (np.arange(height) + 0.5) / height
        u = (np.arange(width) + 0.5) / width
        uu, vv = np.meshgrid(u, v)
        x, y, z = conventions.LATLONG_UV_TO_DIR[self.preset](uu, vv)
        world = np.stack([x, y, z], -1) @ conventions.yaw_matrix(self.yaw)  # M^T d, row vectors
        theta = np.linspace(0.0, math.pi, height + 1)
        omega = (2.0 * math.pi / width) * (np.cos(theta[:-1]) - np.cos(theta[1:]))
        omega = np.broadcast_to(omega[:, None], (height, width))
        energy = self.pano * omega[..., None]
        weight = energy.sum(-1)

        def pool(a):
            return a.reshape(rows, factor, cols, factor, *a.shape[2:]).sum((1, 3))

        block_energy = pool(energy)
        block_omega = pool(np.ascontiguousarray(omega))
        centre = pool(world * omega[..., None])
        weighted = pool(world * np.maximum(weight, 0.0)[..., None])
        total = pool(np.maximum(weight, 0.0))
        direction = np.where(total[..., None] > 0, weighted / np.where(total > 0, total, 1.0)[..., None], centre)
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        centre /= np.linalg.norm(centre, axis=-1, keepdims=True)
        result = (block_energy.reshape(-1, 3), direction.reshape(-1, 3), block_omega.reshape(-1),
                  centre.reshape(-1, 3))
        self.cache[factor] = result
        return result

    def factor_for(self, alpha: float) -> int:
        """Largest power-of-two block at most a quarter of the lobe's width (alpha radians)."""
        pixel = 2.0 * math.pi / self.pano.shape[1]
        factor = 1
        while factor * 2 * pixel <= alpha / 4.0 and factor * 2 <= 16:
            factor *= 2
        return factor

    def prefiltered(self, directions: np.ndarray, alpha: float) -> np.ndarray:
        """Normalised GGX integral of the panorama at unit ``directions`` ``(M, 3)``."""
        energy, light, omega, centre = self.blocks(self.factor_for(alpha))
        out = np.empty((len(directions), 3))
        step = max(1, 20_000_000 // max(len(omega), 1))
        for start in range(0, len(directions), step):
            d = directions[start:start + step].astype(np.float32)
            # float32 for the big products; the sums accumulate in float64
            numerator = ggx_lobe(d @ light.T.astype(np.float32), alpha).astype(np.float64) @ energy
            denominator = ggx_lobe(d @ centre.T.astype(np.float32), alpha).astype(np.float64) @ omega
            out[start:start + step] = numerator / denominator[:, None]
        return out

    def irradiance(self, normals: np.ndarray) -> np.ndarray:
        """Exact irradiance ``integral L max(n.l, 0) dl`` at unit ``normals`` ``(M, 3)``."""
        energy, light, _, _ = self.blocks(self.factor_for(1.0))
        out = np.empty((len(normals), 3))
        step = max(1, 20_000_000 // max(len(energy), 1))
        for start in range(0, len(normals), step):
            out[start:start + step] = np.maximum(normals[start:start + step] @ light.T, 0.0) @ energy
        return out

    def sh9(self) -> np.ndarray:
        """Radiance SH9 coefficients ``(9, 3)`` of the full-resolution panorama."""
        energy, light, _, _ = self.blocks(1)
        x, y, z = light[:, 0], light[:, 1], light[:, 2]
        basis = np.stack([np.full_like(x, 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x, 1.092548 * x * y,
                          1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z, 0.546274 * (x * x - y * y)])
        return basis @ energy


def sh9_irradiance(coefficients: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Irradiance ``sum A_l L_lm Y_lm(n)`` from radiance coefficients (Ramamoorthi-Hanrahan)."""
    x, y, z = normals[:, 0], normals[:, 1], normals[:, 2]
    band = np.array([math.pi] + [2 * math.pi / 3] * 3 + [math.pi / 4] * 5)
    basis = np.stack([np.full_like(x, 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x, 1.092548 * x * y,
                      1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z, 0.546274 * (x * x - y * y)], -1)
    return basis @ (coefficients * band[:, None])


_TERMS_CACHE = {}


def split_sum_terms(n_dot_v: np.ndarray, roughness: np.ndarray, steps: int = 192) -> np.ndarray:
    """(A, B) for many pixels: :func:`split_sum_quadrature` on a 513-point n.v grid per
    distinct roughness, interpolated linearly (smooth in n.v away from 0)."""
    n_dot_v = np.asarray(n_dot_v, float)
    roughness = np.asarray(roughness, float)
    out = np.zeros((len(n_dot_v), 2))
    grid = np.linspace(0.0, 1.0, 513)
    grid[0] = 1e-3
    for value in np.unique(roughness):
        key = (float(value), steps)
        if key not in _TERMS_CACHE:
            _TERMS_CACHE[key] = split_sum_quadrature(grid, np.full(len(grid), value), steps)
        table = _TERMS_CACHE[key]
        rows = roughness == value
        for c in range(2):
            out[rows, c] = np.interp(n_dot_v[rows], grid, table[:, c])
    return out


def split_sum_quadrature(n_dot_v: np.ndarray, roughness: np.ndarray, steps: int = 256) -> np.ndarray:
    """(A, B) by midpoint quadrature over half vectors, ``(M, 2)``.

    ``integral f_spec cos dl`` with GGX D, height-correlated Smith V and Schlick F
    split as F0 A + B; integrated over the half vector's hemisphere in
    (theta_h, phi_h) with the change of variables dl = 4 (v.h) dh.
    """
    n_dot_v = np.asarray(n_dot_v, float)
    alpha = np.asarray(roughness, float) ** 2
    # theta_h stratified in tan^2 (GGX's own variable) so a sharp lobe gets steps too
    t = (np.arange(steps) + 0.5) / steps
    out = np.zeros((len(n_dot_v), 2))
    phi = (np.arange(steps) + 0.5) / steps * math.pi  # symmetric in phi: integrate half, double
    for index, (nv, a) in enumerate(zip(n_dot_v, alpha)):
        a2 = max(a * a, 1e-12)
        # cos^2 theta_h = (1 - t) / (1 + (a2 - 1) t): the inverse CDF of D cos
        cos_h = np.sqrt((1 - t) / (1 + (a2 - 1) * t))
        sin_h = np.sqrt(np.maximum(0.0, 1 - cos_h * cos_h))
        # with that substitution, D cos_h sin_h dtheta_h = dt / (2 pi) exactly
        ch, sh = cos_h[:, None], sin_h[:, None]
        cp = np.cos(phi)[None, :]
        sv = math.sqrt(max(0.0, 1 - nv * nv))
        v_dot_h = sv * sh * cp + nv * ch
        n_dot_l = 2 * v_dot_h * ch - nv
        valid = (n_dot_l > 0) & (v_dot_h > 0)
        nl = np.where(valid, n_dot_l, 0.0)
        vis = 0.5 / (nl * np.sqrt(nv * nv * (1 - a2) + a2) + nv * np.sqrt(nl * nl * (1 - a2) + a2))
        # integrand over (t, phi): D cos_h dh = dt dphi / (2 pi); f cos dl = D V F nl 4 vh dh
        term = np.where(valid, 4.0 * vis * nl * v_dot_h / ch, 0.0) / (2 * math.pi)
        fresnel = (1 - np.clip(v_dot_h, 0, 1)) ** 5
        scale = 2 * (term * (1 - fresnel)).sum() * (1.0 / steps) * (math.pi / steps)
        bias = 2 * (term * fresnel).sum() * (1.0 / steps) * (math.pi / steps)
        out[index] = scale, bias
    return out
