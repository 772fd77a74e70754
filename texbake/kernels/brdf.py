"""The split-sum environment BRDF table (Karis 2013), with Filament's visibility.

For n.v and perceptual roughness r (alpha = r^2), with Schlick's Fresnel the
specular integral splits as ``integral f cos = F0 A + B``:

    A = integral D V (n.l) 4 (v.h) (1 - Fc) ... , B = ... Fc,  Fc = (1 - v.h)^5

estimated by importance sampling h from D (pdf of l: D (n.h) / (4 v.h)), so each
sample contributes ``4 V (n.l) (v.h) / (n.h)`` times ``1 - Fc`` or ``Fc``.  V is the
height-correlated Smith-GGX visibility, ``0.5 / (n.l sqrt(n.v^2 (1 - a2) + a2) +
n.v sqrt(n.l^2 (1 - a2) + a2))``, a2 = alpha^2.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import max_of, numba
from ._tasks import run_tasks
from .ggx import hammersley


@numba.njit(cache=True, inline="always")
def smith_ggx_correlated(n_dot_v, n_dot_l, alpha2):
    """Height-correlated Smith visibility V = G / (4 n.l n.v) (Heitz 2014; Filament)."""
    view = n_dot_l * math.sqrt(n_dot_v * n_dot_v * (1.0 - alpha2) + alpha2)
    light = n_dot_v * math.sqrt(n_dot_l * n_dot_l * (1.0 - alpha2) + alpha2)
    return 0.5 / (view + light)


# reassociation lets LLVM sum a texel's samples in SIMD lanes (each texel is one task's, so
# its sum does not depend on the thread count); without, 0.11 s for the default table
@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "contract", "nsz", "arcp"})
def _lut(start, stop, u, v, out, half_x, half_z):
    height, width = out.shape[0], out.shape[1]
    count = u.shape[0]
    # a row's half vectors (into ``half_x`` and ``half_z``, a thread's own) do not depend on n.v:
    # computed once a row, not once a texel (the trigonometry was most of the table's time)
    for j in range(start, stop):
        roughness = (j + 0.5) / height
        alpha = roughness * roughness
        alpha2 = alpha * alpha
        for k in range(count):
            cos_h = math.sqrt((1.0 - u[k]) / (1.0 + (alpha2 - 1.0) * u[k]))
            sin_h = math.sqrt(max_of(0.0, 1.0 - cos_h * cos_h))
            half_x[k] = sin_h * math.cos(2.0 * math.pi * v[k])
            half_z[k] = cos_h
        for i in range(width):
            n_dot_v = (i + 0.5) / width
            vx = math.sqrt(1.0 - n_dot_v * n_dot_v)
            vz = n_dot_v
            scale = 0.0
            bias = 0.0
            for k in range(count):
                hx = half_x[k]
                hz = half_z[k]
                v_dot_h = vx * hx + vz * hz
                n_dot_l = 2.0 * v_dot_h * hz - vz
                # below the horizon or facing away: no contribution (a select, not a branch,
                # so that the loop vectorises; the clamps keep the discarded lanes finite)
                below = n_dot_l <= 0.0 or v_dot_h <= 0.0
                n_dot_l = max_of(n_dot_l, 0.0)
                visibility = smith_ggx_correlated(n_dot_v, n_dot_l, alpha2)
                term = 0.0 if below else 4.0 * visibility * n_dot_l * v_dot_h / hz
                fresnel = (1.0 - v_dot_h) ** 5
                scale += term * (1.0 - fresnel)
                bias += term * fresnel
            out[j, i, 0] = scale / count
            out[j, i, 1] = bias / count


def brdf_lut(size: int, samples: int) -> np.ndarray:
    """The (A, B) table: texel (i, j) at n.v = (i + 0.5) / W, roughness = (j + 0.5) / H.

    Parameters
    ----------
    size : int
        Width and height.
    samples : int
        Hammersley points per texel.

    Returns
    -------
    numpy.ndarray
        ``(size, size, 2)`` float64, row j = roughness.
    """
    u, v = hammersley(int(samples))
    out = np.empty((int(size), int(size), 2), np.float64)
    # the rows' working arrays from here: allocating them, the kernel compiled an allocator
    # (0.17 s of a first run's second process)
    run_tasks(_lut, out.shape[0], u, v, out, scratch=lambda: (np.empty(u.shape[0]), np.empty(u.shape[0])))
    return out
