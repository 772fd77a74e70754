"""The split-sum BRDF table: ``texbake brdf-lut`` and ``type: brdf_lut`` assets.

Texel (i, j), i the column and j the row in storage order (row 0 first in the file),
holds (A, B) for n.v = (i + 0.5) / W and perceptual roughness (j + 0.5) / H, so in
GL ``texture(lut, vec2(NdotV, roughness)).rg`` reads it (KTX2 row 0 is t = 0).
See :mod:`texbake.kernels.brdf` for the integral.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..texture import Texture
from .common import check_zstd, option

LUT_FORMATS = ("rg16f", "rgba16f", "rgba32f")
MAX_LUT_SIZE = 4096
MAX_LUT_SAMPLES = 1 << 20


@dataclass
class BrdfLutSpec:
    """Options of ``texbake brdf-lut`` (also the YAML keys of a ``type: brdf_lut`` asset).

    Attributes
    ----------
    size : int
        Width and height (default 128).
    samples : int
        GGX importance samples per texel (default 4096: max error 0.013 against 64k samples; see the bench).
    format : str
        ``rg16f`` (default; EXR files get ``rgba16f`` with B = 0, A = 1), ``rgba16f``
        or ``rgba32f``.
    ktx_metadata : bool
        Write texbake metadata as KTX2 keys.
    zstd : int
        Zstandard supercompression level for KTX2 (1-22), 0 for none.
    """

    size: int = option(128, help="Width and height.", metavar="N")
    samples: int = option(4096, help="GGX samples per texel.", metavar="N")
    format: str = option("rg16f", help="Storage format (EXR files get rgba16f for rg16f).", choices=LUT_FORMATS)
    ktx_metadata: bool = option(False, help="Write texbake.* keys into KTX2 (a ktx validate warning).")
    zstd: int = option(0, help="Zstandard supercompression level for KTX2 (1-22), 0 for none.", metavar="LEVEL")

    def validate(self) -> "BrdfLutSpec":
        """Check every field; raise ConfigError ``field: ...`` on the first bad one."""
        for name, high in (("size", MAX_LUT_SIZE), ("samples", MAX_LUT_SAMPLES)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= high:
                raise ConfigError(f"{name}: expected an integer from 1 to {high}, got {value!r}")
        if self.format not in LUT_FORMATS:
            raise ConfigError(f"format: expected one of {', '.join(LUT_FORMATS)}, got {self.format!r}")
        check_zstd(self.zstd)
        return self


def storage_format(spec: BrdfLutSpec, container: str) -> str:
    """The format written: EXR gets four channels, as viewers and loaders expect."""
    if container == "exr" and spec.format == "rg16f":
        return "rgba16f"
    return spec.format


def bake(spec: BrdfLutSpec, container: str = "ktx2") -> Texture:
    """The (A, B) table as a 2d Texture (``(H, W, 2)`` or ``(H, W, 4)`` float32).

    Parameters
    ----------
    spec : BrdfLutSpec
        Validated options.
    container : {'ktx2', 'exr'}
        Where it goes (picks two or four channels).

    Returns
    -------
    Texture
    """
    from ..kernels.brdf import brdf_lut

    table = brdf_lut(spec.size, spec.samples)
    if storage_format(spec, container).startswith("rgba"):
        extra = np.zeros(table.shape[:2] + (2,))
        extra[..., 1] = 1.0
        table = np.concatenate([table, extra], axis=-1)
    metadata = {"brdf": "split-sum GGX, height-correlated Smith, Schlick", "axes": "u = NdotV, v = roughness",
                "samples": str(spec.samples)}
    return Texture("2d", [np.ascontiguousarray(table, np.float32)], semantic="data", colorspace="linear",
                   metadata=metadata)
