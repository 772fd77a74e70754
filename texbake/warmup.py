"""``texbake warmup``: compile every kernel into numba's cache ahead of the first real run.

A first run in a fresh environment spends most of its time compiling (numba caches the
machine code afterwards, in ``NUMBA_CACHE_DIR``).  Container images and farm workers can
pay that once at build time: ``RUN texbake warmup`` in a Dockerfile.  Warming up bakes
tiny versions of every asset kind with the settings that select separate kernels (each
cube filter and lat-long preset, the GGX chain with both estimators, SH9 and irradiance,
each noise basis and material, each normal-map kernel, the BRDF table) through the same
code path as the CLI, in a temporary folder that is removed afterwards.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np


def _cases(folder: Path) -> list:
    """``(asset type, spec fields, output)`` covering every kernel specialisation users reach."""
    cases = []
    for latlong in ("openexr", "gltf", "cmft"):
        for filter_name in ("area", "bilinear", "nearest"):
            cases.append(("cube", {"input": str(folder / "sky.exr"), "size": 8, "filter": filter_name,
                                   "latlong": latlong}, folder / f"cube-{latlong}-{filter_name}.ktx2"))
    cases.append(("cube", {"input": str(folder / "sky.exr"), "size": 8}, folder / "cube.exr"))
    cases.append(("cube", {"input": str(folder / "sky.exr"), "size": 8, "format": "bc6h"}, folder / "cube-bc6h.ktx2"))
    for estimator in ("adaptive", "sampled"):
        cases.append(("cube", {"input": str(folder / "sky.exr"), "size": 16, "specular": "ggx", "min_face": 4,
                               "estimator": estimator, "samples": 16, "sh": str(folder / f"{estimator}.json"),
                               "irradiance": str(folder / f"{estimator}-irr.ktx2"), "irradiance_size": 4},
                      folder / f"ggx-{estimator}.ktx2"))
    for noise in ("perlin", "simplex"):
        for fractal in ("fbm", "turbulence", "ridged"):
            cases.append(("noise3d", {"noise": noise, "size": 8, "fractal": fractal, "mips": True},
                          folder / f"{noise}-{fractal}.ktx2"))
    for material in ("wood", "marble"):
        cases.append(("noise3d", {"material": material, "size": 8}, folder / f"{material}.ktx2"))
    for kernel in ("central", "sobel", "scharr", "prewitt"):
        cases.append(("normalmap", {"input": str(folder / "height.png"), "kernel": kernel},
                      folder / f"normal-{kernel}.png"))
    cases.append(("normalmap", {"input": str(folder / "height.png"), "format": "rg8", "mips": True},
                  folder / "normal.ktx2"))
    cases.append(("brdf_lut", {"size": 8, "samples": 16}, folder / "lut.ktx2"))
    return cases


def warm_up(progress=None) -> dict:
    """Bake every case once (compiling what numba has not cached); return seconds per asset type.

    Parameters
    ----------
    progress : callable, optional
        Called with one line per asset type as it finishes.

    Returns
    -------
    dict
        Asset type -> seconds spent (compilation dominates on a cold cache).
    """
    import OpenEXR

    from .bakers import spec_class
    from .bakers.common import spec_from_mapping
    from .demo import rock, sky
    from .formats.image import write_image
    from .pipeline import run_asset

    seconds = {}
    with tempfile.TemporaryDirectory(prefix="texbake-warmup-") as name:
        folder = Path(name)
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     {"RGB": sky(32, 64)}).write(str(folder / "sky.exr"))
        write_image(folder / "height.png", np.rint(rock(32) * 65535).astype(np.uint16)[..., None])
        for asset_type, fields, output in _cases(folder):
            start = time.perf_counter()
            run_asset(asset_type, spec_from_mapping(spec_class(asset_type), fields), output)
            seconds[asset_type] = seconds.get(asset_type, 0.0) + time.perf_counter() - start
        for asset_type, spent in seconds.items():
            if progress:
                progress(f"texbake: warmup: {asset_type} kernels ready ({spent:.1f} s)")
    return seconds
