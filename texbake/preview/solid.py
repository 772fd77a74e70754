"""Solid 3D texture: a sphere cut by the plane x = CUT, coloured by the volume.

Colour = ``texture(sampler3D, objectPosition * scale)`` with GL_REPEAT on S, T and
R (unlit, so the check compares texel values).  The cut face shows the inside
and the tile repeats across the object, so a seam would be visible.

Check: at sample pixels, the GL colour must match the material function evaluated
analytically at the ray-cast surface point (from the noise spec, not the file).
"""

from __future__ import annotations

import time

import numpy as np

from . import geometry, gl
from .common import VERSION, EffectResult, at_pixels, compare, grid_step, mat, sample_grid, unchecked

CUT = 0.3
EYE, TARGET = (2.9, 1.3, 2.6), (0.0, 0.0, 0.0)
TOLERANCE, TOLERANCE_P95 = 0.03, 0.1

_VS = VERSION + """
uniform mat4 mvp;
in vec3 in_position;
out vec3 object_position;
void main() { object_position = in_position; gl_Position = mvp * vec4(in_position, 1.0); }
"""
_FS = VERSION + """
uniform sampler3D volume; uniform float scale; uniform float cut; uniform int cap; uniform int grey;
uniform float lod;
in vec3 object_position; out vec4 colour;
void main() {
    if (cap == 0 && object_position.x > cut) discard;
    if (cap == 1 && dot(object_position.yz, object_position.yz) > 1.0 - cut * cut) discard;
    vec4 texel = lod < 0.0 ? texture(volume, object_position * scale) : textureLod(volume, object_position * scale, lod);
    colour = vec4(grey == 1 ? texel.rrr : texel.rgb, 1.0);
}
"""


def render(size, volume_levels, scale: float = 1.0, reference=None) -> EffectResult:
    """Render and check the solid-texture effect.

    Parameters
    ----------
    size : tuple
        (width, height).
    volume_levels : list of numpy.ndarray
        ``(D, H, W, C)`` levels read back from the baked file.
    scale : float
        Object position -> texture coordinate scale (tiles per unit).
    reference : callable, optional
        ``f(tile_coords (M, 3)) -> (M, C)`` analytic values (from the spec); without
        it the baked volume is sampled trilinearly on the CPU (a weaker check).

    Returns
    -------
    EffectResult
    """
    start = time.perf_counter()
    ctx = gl.context()
    camera = geometry.Camera(size, EYE, TARGET, fov=40.0)
    texture = gl.texture_3d(volume_levels)
    program = gl.program(_VS, _FS)
    program["mvp"].write(mat(camera.matrix))
    program["volume"] = 0
    program["scale"] = float(scale)
    program["cut"] = float(CUT)
    channels = volume_levels[0].shape[-1]
    program["grey"] = 1 if channels == 1 else 0
    sphere = gl.mesh_vao(program, *geometry.sphere_mesh(160, 120))
    radius = np.sqrt(1 - CUT * CUT)
    arrays, triangles = geometry.plane_mesh(2 * radius, 1)
    position = arrays["in_position"]
    arrays["in_position"] = np.stack([np.full(len(position), CUT), position[:, 1], -position[:, 0]], -1)
    cap = gl.mesh_vao(program, arrays, triangles)
    target = gl.target(size)
    ctx.disable(ctx.CULL_FACE)
    texture.use(0)

    def draw(lod):
        target.begin((0.0, 0.0, 0.0, 1.0))
        program["lod"] = float(lod)
        program["cap"] = 0
        sphere.render()
        program["cap"] = 1
        cap.render()
        return target.read()[..., :3]

    display = draw(-1.0)
    if reference is None:
        texture.release()
        return EffectResult("solid", display, unchecked("no noise spec: nothing independent of the baked volume to "
                                                        "compare with"), {"scale": scale, "cut": CUT},
                            seconds=time.perf_counter() - start)
    # level 0 is what the reference models; the volume's mips are checked by its own tests
    image = draw(0.0) if len(volume_levels) > 1 else display
    texture.release()

    candidates = sample_grid(size, grid_step(size, 2))
    origins, directions = camera.rays(candidates)
    near = geometry.hit_sphere(origins, directions)
    far = geometry.hit_sphere(origins, directions, far=True)
    hit = np.isfinite(near)
    t = np.where(hit, near, 0.0)
    points = origins + directions * t[:, None]
    beyond = hit & (points[:, 0] > CUT)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_plane = (CUT - origins[:, 0]) / directions[:, 0]
    plane_points = origins + directions * np.where(np.isfinite(t_plane), t_plane, 0)[:, None]
    on_cap = beyond & (t_plane > near) & (t_plane < far)
    points = np.where(on_cap[:, None], plane_points, points)
    visible = hit & (~beyond | on_cap)
    # keep away from the rim of the cap and the silhouette, where rasterisation differs by a pixel
    normal_dot = np.abs((points * directions).sum(-1))
    rim = np.abs(points[:, 0] - CUT) < 0.03
    keep = visible & (normal_dot > 0.25) & (~rim | on_cap)
    keep &= ~(on_cap & ((points[:, 1] ** 2 + points[:, 2] ** 2) > (radius - 0.03) ** 2))
    pixels, points = candidates[keep], points[keep]
    coords = points * scale
    # What a correct N^3 bake returns under GL: the material function (from the
    # spec) at the 8 voxel centres around the point, blended trilinearly; a
    # material finer than a voxel is therefore modelled as stored, not as drawn.
    expected = _trilinear(None, coords, volume_levels[0].shape[:3], reference)
    continuous = reference(coords)
    label = "material function at the voxel centres around the analytic surface point (noise spec), level 0"
    expected = expected[:, :3] if expected.shape[1] >= 3 else np.repeat(expected[:, :1], 3, 1)
    rendered = at_pixels(image, pixels)
    check = compare(rendered, expected, TOLERANCE, TOLERANCE_P95, label)
    check["checked_lods"] = [0.0]
    check["tolerance_covers"] = "8-bit (or half-float) storage of the volume, llvmpipe's filter weights, sRGB decoding"
    continuous = continuous[:, :3] if continuous.shape[1] >= 3 else np.repeat(continuous[:, :1], 3, 1)
    check["mean_error_vs_continuous_function"] = float(np.abs(rendered - continuous).max(axis=-1).mean())
    return EffectResult("solid", display, check, {"scale": scale, "cut": CUT}, seconds=time.perf_counter() - start)


def _trilinear(volume, coords, shape=None, function=None):
    """Trilinear GL_REPEAT lookup of a volume, or of ``function`` at the voxel centres."""
    depth, height, width = shape if shape is not None else volume.shape[:3]
    x = coords[:, 0] * width - 0.5
    y = coords[:, 1] * height - 0.5
    z = coords[:, 2] * depth - 0.5
    x0, y0, z0 = (np.floor(v).astype(np.int64) for v in (x, y, z))
    fx, fy, fz = ((v - np.floor(v))[:, None] for v in (x, y, z))
    out = 0.0
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = (fx if dx else 1 - fx) * (fy if dy else 1 - fy) * (fz if dz else 1 - fz)
                ix, iy, iz = (x0 + dx) % width, (y0 + dy) % height, (z0 + dz) % depth
                if function is None:
                    value = volume[iz, iy, ix]
                else:
                    value = function(np.stack([(ix + 0.5) / width, (iy + 0.5) / height, (iz + 0.5) / depth], -1))
                out = out + w * value
    return out
