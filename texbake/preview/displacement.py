"""Displacement: a finely tessellated plane moved along its normal, shaded by the normal map.

The vertex shader reads the displacement map: a map storing displacement is used
as is; one storing height (``stored = height``, e.g. r16) is turned into
``(h - midlevel) * scale`` with the midlevel and scale from its metadata.

Check: the plane is also rendered edge-on (orthographic, looking along -z); in
that view the silhouette's top row in each column must match the displaced
height computed from the *source* height file, ``max over z of (h - midlevel) *
scale`` along that column.  A wrong midlevel or scale moves the silhouette.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import FormatError

from . import geometry, gl
from .bump import _FS, LIGHT
from .common import VERSION, EffectResult, mat, sample_2d_wrap

PLANE_SIZE = 2.0
CELLS = 256
EYE, TARGET = (0.0, 1.55, 2.7), (0.0, -0.05, 0.0)
SIDE_HALF_HEIGHT = 0.25
TOLERANCE_PX, TOLERANCE_P95_PX = 0.75, 2.0

_VS = VERSION + """
uniform mat4 mvp; uniform sampler2D displacement_map; uniform int stored_height;
uniform float midlevel; uniform float scale;
in vec3 in_position; in vec3 in_normal; in vec3 in_tangent; in vec3 in_bitangent; in vec2 in_uv;
out vec3 position; out vec3 normal; out vec3 tangent; out vec3 bitangent; out vec2 uv;
void main() {
    float d = textureLod(displacement_map, in_uv, 0.0).r;
    if (stored_height == 1) d = (d - midlevel) * scale;
    position = in_position + in_normal * d;
    normal = in_normal; tangent = in_tangent; bitangent = in_bitangent; uv = in_uv;
    gl_Position = mvp * vec4(position, 1.0);
}
"""


def _metadata_number(meta, key, default) -> float:
    text = meta.get(key, default)
    try:
        value = float(text)
    except (TypeError, ValueError):
        value = float("nan")
    if not np.isfinite(value):
        raise FormatError(f"displacement map metadata texbake:{key} = {text!r} is not a finite number")
    return value


def render(size, displacement_texture, normal_levels, normal_settings: dict, source_height=None,
           midlevel=None, scale=None) -> EffectResult:
    """Render and check the displacement effect.

    Parameters
    ----------
    size : tuple
        (width, height).
    displacement_texture : Texture
        The baked displacement map as read back (metadata: stored, midlevel, scale).
    normal_levels : list of numpy.ndarray
        The matching normal map's levels.
    normal_settings : dict
        From :func:`texbake.preview.bump.decode_settings`.
    source_height : numpy.ndarray, optional
        ``(H, W)`` source heights; the reference silhouette is computed from them
        with the spec's ``midlevel`` and ``scale``.  Without it the baked map is used.
    midlevel, scale : float, optional
        The spec's values (default: the map's metadata).

    Returns
    -------
    EffectResult
    """
    start = time.perf_counter()
    ctx = gl.context()
    meta = displacement_texture.metadata
    stored_height = meta.get("stored", "displacement") == "height"
    meta_mid, meta_scale = _metadata_number(meta, "midlevel", 0.5), _metadata_number(meta, "scale", 1.0)
    disp = gl.texture_2d([displacement_texture.levels[0]])
    normal = gl.texture_2d(normal_levels)
    program = gl.program(_VS, _FS)
    program["displacement_map"] = 0
    program["normal_map"] = 1
    program["stored_height"] = 1 if stored_height else 0
    program["midlevel"] = meta_mid
    program["scale"] = meta_scale
    program["light"] = tuple(float(v) for v in LIGHT)
    for key in ("biased", "channels", "green_sign"):
        program[key] = normal_settings[key]
    vao = gl.mesh_vao(program, *geometry.plane_mesh(PLANE_SIZE, CELLS, horizontal=True))
    disp.use(0)
    normal.use(1)
    ctx.disable(ctx.CULL_FACE)

    def draw(camera, clear):
        target = gl.target(size)
        target.begin(clear)
        program["mvp"].write(mat(camera.matrix))
        program["eye"] = tuple(float(v) for v in camera.eye)
        vao.render()
        out = target.read()
        return out

    shaded = draw(geometry.Camera(size, EYE, TARGET, fov=40.0), (0.02, 0.02, 0.03, 0.0))
    side_camera = geometry.Camera(size, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), ortho=SIDE_HALF_HEIGHT)
    side = draw(side_camera, (0.0, 0.0, 0.0, 0.0))
    disp.release()
    normal.release()

    width, height = size
    covered = side[..., 3] > 0.5
    columns = np.arange(width)
    has = covered.any(axis=0)
    top_row = np.where(has, covered.argmax(axis=0), height)
    # world x of each column centre (orthographic): x = (2 (c + 0.5) / W - 1) * half_width
    half_width = SIDE_HALF_HEIGHT * width / height
    x = (2 * (columns + 0.5) / width - 1) * half_width
    s = x / PLANE_SIZE + 0.5
    t = (np.arange(CELLS + 1) / CELLS)  # mesh rows
    ss, tt = np.meshgrid(s, t, indexing="ij")
    if source_height is not None:
        mid = meta_mid if midlevel is None else midlevel
        sc = meta_scale if scale is None else scale
        heights = sample_2d_wrap(source_height[..., None], ss.ravel(), tt.ravel())[:, 0].reshape(ss.shape)
        offsets = (heights - mid) * sc
        label = "displaced silhouette from the source height (spec midlevel and scale)"
    else:
        values = sample_2d_wrap(displacement_texture.levels[0][..., :1].astype(np.float64), ss.ravel(), tt.ravel())
        values = values[:, 0].reshape(ss.shape)
        offsets = (values - meta_mid) * meta_scale if stored_height else values
        label = "displaced silhouette from the baked map (no height source given)"
    expected_y = offsets.max(axis=1)
    expected_row = (1 - expected_y / SIDE_HALF_HEIGHT) * height / 2 - 0.5
    inside = (np.abs(x) < 0.97 * PLANE_SIZE / 2) & has
    error = np.abs(top_row[inside] - expected_row[inside])
    flat_row = height / 2 - 0.5
    check = {"pixels": int(inside.sum()), "mean_error": float(error.mean()) if error.size else float("inf"),
             "p95_error": float(np.quantile(error, 0.95)) if error.size else float("inf"),
             "max_error": float(error.max()) if error.size else float("inf"), "units": "pixels",
             "tolerance": TOLERANCE_PX, "tolerance_p95": TOLERANCE_P95_PX,
             "silhouette_change_px": float(np.abs(top_row[inside] - flat_row).max()) if error.size else 0.0,
             "reference": label}
    check["passed"] = bool(check["pixels"] >= 64 and check["mean_error"] <= TOLERANCE_PX
                           and check["p95_error"] <= TOLERANCE_P95_PX and check["silhouette_change_px"] >= 2.0)
    return EffectResult("displacement", np.clip(shaded[..., :3], 0, 1), check,
                        {"midlevel": meta_mid, "scale": meta_scale, "stored": meta.get("stored", "displacement")},
                        seconds=time.perf_counter() - start)
