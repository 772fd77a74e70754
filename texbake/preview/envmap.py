"""Environment mapping: a mirror sphere and a torus inside a skybox of the cube map.

The reflection vector is computed in world space, ``R = reflect(normalize(P - eye),
N)``, then ``texture(samplerCube, R)``.  (Textbook shaders often compute it in eye
space and look the cube up with it directly; that is only right while the camera
has no rotation.)  ``roughness`` samples the cube's mips with ``textureLod``.

Check: at sample pixels on the sphere and the sky, the GL colour (at LOD 0) must
match the *source panorama* sampled at the analytic reflection (or view)
direction under the cube's lat-long preset and yaw.
"""

from __future__ import annotations

import time

import numpy as np

from . import geometry, gl
from .common import (TONEMAP_GLSL, VERSION, EffectResult, at_pixels, compare, mat, sample_cube, sample_grid,
                     sample_latlong, tonemap)

SPHERE_CENTRE = np.array([-0.45, 0.0, 0.0])
TORUS_CENTRE = np.array([1.25, -0.1, 0.2])
TORUS = (0.55, 0.2)
EYE = (0.2, 0.35, 5.2)
TARGET = (0.25, 0.0, 0.0)
TOLERANCE, TOLERANCE_P95 = 0.03, 0.1

_OBJECT_VS = VERSION + """
uniform mat4 mvp;
in vec3 in_position; in vec3 in_normal;
out vec3 position; out vec3 normal;
void main() { position = in_position; normal = in_normal; gl_Position = mvp * vec4(in_position, 1.0); }
"""
_OBJECT_FS = VERSION + TONEMAP_GLSL + """
uniform samplerCube environment; uniform vec3 eye; uniform float lod;
in vec3 position; in vec3 normal; out vec4 colour;
void main() {
    vec3 r = reflect(normalize(position - eye), normalize(normal));
    colour = vec4(tonemap(textureLod(environment, r, lod).rgb), 1.0);
}
"""
_SKY_VS = VERSION + """
in vec2 in_position; out vec2 ndc;
void main() { ndc = in_position; gl_Position = vec4(in_position, 1.0, 1.0); }
"""
_SKY_FS = VERSION + TONEMAP_GLSL + """
uniform samplerCube environment; uniform mat4 inverse_vp; uniform vec3 eye;
in vec2 ndc; out vec4 colour;
void main() {
    vec4 far = inverse_vp * vec4(ndc, 1.0, 1.0);
    vec3 direction = normalize(far.xyz / far.w - eye);
    colour = vec4(tonemap(textureLod(environment, direction, 0.0).rgb), 1.0);
}
"""


def render(size, cube_levels, roughness: float = 0.0, source=None) -> EffectResult:
    """Render and check the envmap effect.

    Parameters
    ----------
    size : tuple
        (width, height).
    cube_levels : list of numpy.ndarray
        KTX-ordered cube levels as read back from the baked file.
    roughness : float
        0..1, mapped to ``lod = roughness * (levels - 1)`` for the display render.
    source : dict, optional
        ``{"pano": array, "latlong": preset, "yaw": degrees}``; without it the
        reference is the baked cube itself (a weaker check, reported as such).

    Returns
    -------
    EffectResult
    """
    start = time.perf_counter()
    ctx = gl.context()
    camera = geometry.Camera(size, EYE, TARGET, fov=42.0)
    texture = gl.texture_cube(cube_levels)
    objects = gl.program(_OBJECT_VS, _OBJECT_FS)
    sky = gl.program(_SKY_VS, _SKY_FS)
    meshes = [gl.mesh_vao(objects, *geometry.sphere_mesh(centre=SPHERE_CENTRE)),
              gl.mesh_vao(objects, *geometry.torus_mesh(*TORUS, centre=TORUS_CENTRE, axis="x"))]
    quad = ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], np.float32).tobytes())
    sky_vao = ctx.vertex_array(sky, [(quad, "2f", "in_position")])
    target = gl.target(size)
    texture.use(0)
    for program in (objects, sky):
        program["environment"] = 0
        program["eye"] = tuple(float(v) for v in camera.eye)
    objects["mvp"].write(mat(camera.matrix))
    sky["inverse_vp"].write(mat(np.linalg.inv(camera.matrix)))

    def draw(lod):
        target.begin()
        objects["lod"] = float(lod)
        for vao in meshes:
            vao.render()
        ctx.depth_func = "<="
        sky_vao.render()
        ctx.depth_func = "<"
        return target.read()[..., :3]

    lod = roughness * (len(cube_levels) - 1)
    display = draw(lod)
    checked = display if lod == 0 else draw(0.0)

    candidates = sample_grid(size, 3)
    origins, directions = camera.rays(candidates)
    t_sphere = geometry.hit_sphere(origins, directions, SPHERE_CENTRE, 1.0)
    near_torus = np.isfinite(geometry.hit_sphere(origins, directions, TORUS_CENTRE, TORUS[0] + TORUS[1] + 0.05))
    on_sphere = np.isfinite(t_sphere) & ~near_torus
    points = origins + directions * np.where(on_sphere, t_sphere, 0.0)[:, None]
    normals = (points - SPHERE_CENTRE)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    facing = -(normals * directions).sum(-1)
    reflected = directions - 2 * (directions * normals).sum(-1, keepdims=True) * normals
    use_sphere = on_sphere & (facing > 0.35)
    use_sky = ~np.isfinite(t_sphere) & ~near_torus
    pixels = np.concatenate([candidates[use_sphere], candidates[use_sky]])
    lookups = np.concatenate([reflected[use_sphere], directions[use_sky]])
    if source is not None:
        expected = sample_latlong(source["pano"], lookups, source["latlong"], source["yaw"])
        reference = f"source panorama ({source['latlong']} preset, yaw {source['yaw']})"
    else:
        expected = sample_cube(cube_levels[0], lookups)
        reference = "baked cube (no source panorama given)"
    check = compare(at_pixels(checked, pixels), tonemap(expected[:, :3]), TOLERANCE, TOLERANCE_P95, reference)
    check["checked_lod"] = 0.0
    texture.release()
    return EffectResult("envmap", display, check, {"roughness": roughness, "lod": lod},
                        seconds=time.perf_counter() - start)
