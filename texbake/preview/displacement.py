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
from .common import VERSION, EffectResult, mat, sample_2d_wrap, unchecked

PLANE_SIZE = 2.0
CELLS = 256
EYE, TARGET = (0.0, 1.55, 2.7), (0.0, -0.05, 0.0)
SIDE_HALF_HEIGHT = 0.25
#: World units (the plane is 2 wide): half-float storage of a displacement of about
#: 0.1 is 5e-5; ties at the silhouette make GPU rounding pick the next row now and then.
TOLERANCE_WORLD, TOLERANCE_P95_WORLD = 5e-4, 2e-3
#: The displacement must move the silhouette visibly for the check to mean anything.
MIN_CHANGE_WORLD = 0.005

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

    settings_out = {"midlevel": meta_mid, "scale": meta_scale, "stored": meta.get("stored", "displacement")}
    if source_height is None:
        check = unchecked("no source height field: nothing independent of the baked map to compare with")
        return EffectResult("displacement", np.clip(shaded[..., :3], 0, 1), check, settings_out,
                            seconds=time.perf_counter() - start)
    width, height = size
    covered = side[..., 3] > 0.5
    has = covered.any(axis=0)
    top_row = np.where(has, covered.argmax(axis=0), height)
    half_width = SIDE_HALF_HEIGHT * width / height
    pixel_world = 2 * SIDE_HALF_HEIGHT / height
    x = (2 * (np.arange(width) + 0.5) / width - 1) * half_width
    mid = meta_mid if midlevel is None else midlevel
    sc = meta_scale if scale is None else scale
    expected_top = mesh_silhouette(source_height, x, mid, sc)
    # a pixel is covered when its centre is under the silhouette: the first covered row
    # r is the one with r - 1 < boundary <= r, so only distance beyond that is error
    boundary = (1 - expected_top / SIDE_HALF_HEIGHT) * height / 2 - 0.5
    inside = (np.abs(x) < 0.97 * PLANE_SIZE / 2) & has
    miss = np.maximum(np.maximum(top_row - 1 - boundary, boundary - top_row), 0.0)[inside] * pixel_world
    flat_top = np.zeros_like(expected_top)
    change = float(np.abs(expected_top - flat_top)[inside].max()) if inside.any() else 0.0
    check = {"pixels": int(inside.sum()), "units": "world units (the plane is 2 wide)",
             "mean_error": float(miss.mean()) if miss.size else float("inf"),
             "p95_error": float(np.quantile(miss, 0.95)) if miss.size else float("inf"),
             "max_error": float(miss.max()) if miss.size else float("inf"),
             "tolerance": TOLERANCE_WORLD, "tolerance_p95": TOLERANCE_P95_WORLD,
             "silhouette_change": change, "checked_lods": [0.0],
             "reference": "silhouette of the 256 x 256 vertex grid displaced by the source height "
                          "(spec midlevel and scale), edge-on, with the rasteriser's pixel-centre rule",
             "tolerance_covers": "half-float storage of the displacement and GPU rounding at silhouette ties"}
    check["passed"] = bool(check["pixels"] >= 64 and check["mean_error"] <= TOLERANCE_WORLD
                           and check["p95_error"] <= TOLERANCE_P95_WORLD and change >= MIN_CHANGE_WORLD)
    check["status"] = "pass" if check["passed"] else "fail"
    return EffectResult("displacement", np.clip(shaded[..., :3], 0, 1), check, settings_out,
                        seconds=time.perf_counter() - start)


def mesh_silhouette(source_height, x, midlevel, scale) -> np.ndarray:
    """Top of the displaced grid seen edge-on at world ``x``: exact for the mesh drawn.

    Vertex heights are the source height read bilinearly at the vertices' uv, as the
    vertex shader reads the map; between vertices the mesh is planar, so the top at
    ``x`` is the highest of the grid's edges crossing it: the rows' edges and the
    cells' diagonals (from vertex (row j, col i + 1) to (row j + 1, col i)).
    """
    grid = np.arange(CELLS + 1) / CELLS
    ss, tt = np.meshgrid(grid, grid)  # rows t, columns s
    heights = sample_2d_wrap(np.asarray(source_height, np.float64)[..., None], ss.ravel(), tt.ravel())[:, 0]
    offsets = (heights.reshape(ss.shape) - midlevel) * scale
    column = np.clip((x / PLANE_SIZE + 0.5) * CELLS, 0, CELLS - 1e-9)
    cell = np.floor(column).astype(np.int64)
    f = column - cell
    rows = (1 - f) * offsets[:, cell] + f * offsets[:, cell + 1]
    diagonals = (1 - f) * offsets[1:, cell] + f * offsets[:-1, cell + 1]
    return np.maximum(rows.max(axis=0), diagonals.max(axis=0))
