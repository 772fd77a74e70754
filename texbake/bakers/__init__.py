"""Bakers: one module per asset kind, each a Spec dataclass and a pure ``bake``.

Spec modules import only numpy at module level, so loading a Spec (to validate a
CLI call or a scene) does not load numba.
"""

from __future__ import annotations

from ..errors import ConfigError

ASSET_TYPES = ("cube", "noise3d", "normalmap", "brdf_lut")


def spec_class(asset_type: str):
    """The Spec dataclass of an asset type.

    Parameters
    ----------
    asset_type : {'cube', 'noise3d', 'normalmap', 'brdf_lut'}
        Asset type.

    Returns
    -------
    type

    Raises
    ------
    ConfigError
        For an unknown type.
    """
    if asset_type == "cube":
        from .cube import CubeSpec

        return CubeSpec
    if asset_type == "noise3d":
        from .noise3d import Noise3DSpec

        return Noise3DSpec
    if asset_type == "normalmap":
        from .normalmap import NormalMapSpec

        return NormalMapSpec
    if asset_type == "brdf_lut":
        from .brdf_lut import BrdfLutSpec

        return BrdfLutSpec
    raise ConfigError(f"type: expected one of {', '.join(ASSET_TYPES)}, got {asset_type!r}")
