"""Real spherical harmonics, bands 0-2: projection of a cube map and irradiance.

Basis (no Condon-Shortley phase; directions in the cube's frame, x, y, z as the
KTX faces define them), in the order Y00, Y1-1, Y10, Y11, Y2-2, Y2-1, Y20, Y21, Y22::

    0.282095, 0.488603 y, 0.488603 z, 0.488603 x,
    1.092548 xy, 1.092548 yz, 0.315392 (3 z^2 - 1), 1.092548 xz, 0.546274 (x^2 - y^2)

Irradiance coefficients are ``E_lm = A_l L_lm`` with ``A = (pi, 2 pi / 3, pi / 4)``
(Ramamoorthi and Hanrahan 2001), so ``E(n) = sum E_lm Y_lm(n)``.
"""

from __future__ import annotations

import math

import numpy as np


SH_ORDER = ("Y00", "Y1-1", "Y10", "Y11", "Y2-2", "Y2-1", "Y20", "Y21", "Y22")
#: The constants exactly as computed from their definitions (sqrt(1/(4 pi)) etc.).
SH_CONSTANTS = {
    "Y00": 0.5 * math.sqrt(1.0 / math.pi),
    "Y1": math.sqrt(3.0 / (4.0 * math.pi)),
    "Y2-2,Y2-1,Y21": 0.5 * math.sqrt(15.0 / math.pi),
    "Y20": 0.25 * math.sqrt(5.0 / math.pi),
    "Y22": 0.25 * math.sqrt(15.0 / math.pi),
}
SH_FORMULAS = ("{Y00}", "{Y1} y", "{Y1} z", "{Y1} x", "{Y2-2,Y2-1,Y21} x y", "{Y2-2,Y2-1,Y21} y z",
               "{Y20} (3 z^2 - 1)", "{Y2-2,Y2-1,Y21} x z", "{Y22} (x^2 - y^2)")
#: Cosine-lobe convolution factor per coefficient (A_0, A_1 x3, A_2 x5).
BAND_FACTORS = np.array([math.pi] + [2.0 * math.pi / 3.0] * 3 + [math.pi / 4.0] * 5)


def sh9_basis(directions: np.ndarray) -> np.ndarray:
    """The nine basis functions at unit ``directions`` ``(..., 3)`` -> ``(..., 9)``."""
    x, y, z = directions[..., 0], directions[..., 1], directions[..., 2]
    k = SH_CONSTANTS
    return np.stack([np.full_like(x, k["Y00"]), k["Y1"] * y, k["Y1"] * z, k["Y1"] * x,
                     k["Y2-2,Y2-1,Y21"] * x * y, k["Y2-2,Y2-1,Y21"] * y * z, k["Y20"] * (3.0 * z * z - 1.0),
                     k["Y2-2,Y2-1,Y21"] * x * z, k["Y22"] * (x * x - y * y)], axis=-1)


def project_moments(energy: np.ndarray, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Radiance coefficients from whole-sphere moments (exact: the basis has degree <= 2).

    Parameters
    ----------
    energy : numpy.ndarray
        ``(C,)`` sums of L Omega.
    first : numpy.ndarray
        ``(C, 3)`` sums of L Omega d.
    second : numpy.ndarray
        ``(C, 6)`` sums of L Omega (xx, yy, zz, xy, xz, yz).

    Returns
    -------
    numpy.ndarray
        ``(9, C)`` float64.
    """
    k = SH_CONSTANTS
    x, y, z = first[:, 0], first[:, 1], first[:, 2]
    xx, yy, zz, xy, xz, yz = (second[:, a] for a in range(6))
    return np.stack([k["Y00"] * energy, k["Y1"] * y, k["Y1"] * z, k["Y1"] * x, k["Y2-2,Y2-1,Y21"] * xy,
                     k["Y2-2,Y2-1,Y21"] * yz, k["Y20"] * (3.0 * zz - energy), k["Y2-2,Y2-1,Y21"] * xz,
                     k["Y22"] * (xx - yy)])


def irradiance_coefficients(radiance: np.ndarray) -> np.ndarray:
    """``E_lm = A_l L_lm`` for ``(9, C)`` radiance coefficients."""
    return radiance * BAND_FACTORS[:, None]


def evaluate(coefficients: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """``sum_lm c_lm Y_lm(d)`` at unit ``directions`` ``(..., 3)`` -> ``(..., C)``."""
    return sh9_basis(directions) @ coefficients
