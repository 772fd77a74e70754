"""Contact sheet: every render side by side, labelled with effect, asset and verdict."""

from __future__ import annotations

from pathlib import Path

import numpy as np

LABEL_HEIGHT = 34


def _label(width: int, lines) -> np.ndarray:
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(oiio.ImageSpec(width, LABEL_HEIGHT, 3, "float"))
    for index, (text, colour) in enumerate(lines):
        oiio.ImageBufAlgo.render_text(buf, 4, 13 + 15 * index, text, 12, "", colour)
    return np.clip(buf.get_pixels(oiio.FLOAT).reshape(LABEL_HEIGHT, width, 3), 0, 1)


def contact_sheet(results) -> np.ndarray:
    """``(H, W, 3)`` uint8 sheet from ``[(EffectResult, image uint8), ...]``."""
    tiles = []
    for result, image in results:
        height, width = image.shape[:2]
        asset = Path(result.assets[0]).name if result.assets else "procedural"
        settings = ", ".join(f"{k}={v}" for k, v in result.settings.items())
        verdict = {True: "PASS", False: "FAIL", None: "UNCHECKED"}[result.check.get("passed")]
        error = result.check.get("mean_error", float("nan"))
        colour = {"PASS": [0.4, 1.0, 0.4], "UNCHECKED": [0.9, 0.85, 0.4]}.get(verdict, [1.0, 0.35, 0.3])
        label = _label(width, [(f"{result.name}: {asset}", [1, 1, 1]),
                               (f"{verdict} mean {error:.3g}  {settings}"[:60], colour)])
        tiles.append(np.concatenate([(label * 255).astype(np.uint8), image], axis=0))
    if not tiles:
        return np.zeros((LABEL_HEIGHT, 64, 3), np.uint8)
    height = max(t.shape[0] for t in tiles)
    padded = [np.pad(t, ((0, height - t.shape[0]), (0, 4), (0, 0))) for t in tiles]
    return np.concatenate(padded, axis=1)
