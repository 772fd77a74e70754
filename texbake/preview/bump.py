"""Bump mapping: a plane and a sphere with analytic tangents, Blinn-Phong lit.

The tangent-space normal (decoded from the map: biased UNORM or signed float,
z rebuilt for two-channel maps) is taken to OpenGL convention (green up the
image; a DirectX map has its green negated) and turned into world space with
``T * n.x + B * n.y + N * n.z``, B pointing up the image (-dP/dt).

Check: at sample pixels, the GL colour must match the CPU shading with the normal
of the *source* height field (computed on the CPU from the height file and the
normal-map spec) at the ray-cast surface point.
"""

from __future__ import annotations

import time

import numpy as np

from . import geometry, gl
from .common import VERSION, EffectResult, at_pixels, compare, grid_step, mat, sample_2d_wrap, sample_grid, unchecked

PLANE_CENTRE, PLANE_SIZE = np.array([-1.05, 0.0, 0.0]), 1.8
SPHERE_CENTRE, SPHERE_RADIUS = np.array([1.0, 0.0, 0.0]), 0.85
EYE, TARGET = (0.0, 0.0, 4.3), (0.0, 0.0, 0.0)
LIGHT = np.array([-0.45, 0.55, 0.7]) / np.linalg.norm([-0.45, 0.55, 0.7])
TOLERANCE, TOLERANCE_P95 = 0.02, 0.06

SHADE_GLSL = """
vec3 shade(vec3 n, vec3 view) {
    vec3 h = normalize(light + view);
    float diffuse = max(dot(n, light), 0.0);
    float specular = diffuse > 0.0 ? pow(max(dot(n, h), 0.0), 32.0) : 0.0;
    return vec3(0.08) + vec3(0.62, 0.6, 0.58) * diffuse + vec3(0.3) * specular;
}
vec3 decode(vec4 texel) {
    vec3 n;
    if (channels == 2) {
        vec2 xy = biased == 1 ? texel.rg * 2.0 - 1.0 : texel.rg;
        n = vec3(xy, sqrt(max(0.0, 1.0 - dot(xy, xy))));
    } else {
        n = biased == 1 ? texel.rgb * 2.0 - 1.0 : texel.rgb;
    }
    n.y *= green_sign;
    return normalize(n);
}
"""
_VS = VERSION + """
uniform mat4 mvp;
in vec3 in_position; in vec3 in_normal; in vec3 in_tangent; in vec3 in_bitangent; in vec2 in_uv;
out vec3 position; out vec3 normal; out vec3 tangent; out vec3 bitangent; out vec2 uv;
void main() {
    position = in_position; normal = in_normal; tangent = in_tangent; bitangent = in_bitangent; uv = in_uv;
    gl_Position = mvp * vec4(in_position, 1.0);
}
"""
_FS = VERSION + """
uniform sampler2D normal_map; uniform vec3 light; uniform vec3 eye;
uniform int biased; uniform int channels; uniform float green_sign; uniform float lod;
in vec3 position; in vec3 normal; in vec3 tangent; in vec3 bitangent; in vec2 uv; out vec4 colour;
""" + SHADE_GLSL + """
void main() {
    vec3 n = decode(lod < 0.0 ? texture(normal_map, uv) : textureLod(normal_map, uv, lod));
    vec3 world = normalize(normalize(tangent) * n.x + normalize(bitangent) * n.y + normalize(normal) * n.z);
    colour = vec4(shade(world, normalize(eye - position)), 1.0);
}
"""


def decode_settings(texture_metadata: dict, channels: int, convention: str | None = None) -> dict:
    """Uniforms describing how the map is stored: encoding, channels, green sign."""
    biased = texture_metadata.get("normal_encoding", "biased") == "biased"
    convention = texture_metadata.get("convention") or convention or "opengl"
    return {"biased": 1 if biased else 0, "channels": 2 if channels == 2 else 3,
            "green_sign": -1.0 if convention == "directx" else 1.0, "convention": convention}


def shade_cpu(normals: np.ndarray, view: np.ndarray) -> np.ndarray:
    """The shaders' ``shade`` on the CPU."""
    h = LIGHT + view
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    diffuse = np.maximum((normals * LIGHT).sum(-1), 0.0)
    specular = np.where(diffuse > 0, np.maximum((normals * h).sum(-1), 0.0) ** 32, 0.0)
    return 0.08 + np.array([0.62, 0.6, 0.58]) * diffuse[:, None] + 0.3 * specular[:, None]


def render(size, normal_levels, settings: dict, reference_normals=None) -> EffectResult:
    """Render and check the bump-mapping effect.

    Parameters
    ----------
    size : tuple
        (width, height).
    normal_levels : list of numpy.ndarray
        2d levels read back from the baked normal map.
    settings : dict
        From :func:`decode_settings`.
    reference_normals : numpy.ndarray, optional
        ``(H, W, 3)`` unit OpenGL-frame normals computed on the CPU from the source
        height; without it the baked map itself is decoded on the CPU (weaker).

    Returns
    -------
    EffectResult
    """
    start = time.perf_counter()
    camera = geometry.Camera(size, EYE, TARGET, fov=40.0)
    texture = gl.texture_2d(normal_levels)
    program = gl.program(_VS, _FS)
    program["mvp"].write(mat(camera.matrix))
    program["normal_map"] = 0
    program["light"] = tuple(float(v) for v in LIGHT)
    program["eye"] = tuple(float(v) for v in camera.eye)
    for key in ("biased", "channels", "green_sign"):
        program[key] = settings[key]
    meshes = [gl.mesh_vao(program, *geometry.plane_mesh(PLANE_SIZE, 1, PLANE_CENTRE)),
              gl.mesh_vao(program, *geometry.sphere_mesh(160, 120, SPHERE_RADIUS, SPHERE_CENTRE))]
    target = gl.target(size)
    texture.use(0)

    def draw(lod):
        target.begin((0.0, 0.0, 0.0, 1.0))
        program["lod"] = float(lod)
        for vao in meshes:
            vao.render()
        return target.read()[..., :3]

    display = draw(-1.0)
    settings_out = {"convention": settings["convention"]}
    if reference_normals is None:
        texture.release()
        check = unchecked("no source height field: nothing independent of the baked map to compare with")
        return EffectResult("bump", np.clip(display, 0, 1), check, settings_out, seconds=time.perf_counter() - start)
    # level 0 is what the reference models; minified mip levels are the mip chain's own tests
    image = draw(0.0) if len(normal_levels) > 1 else display
    texture.release()
    label = "normals of the source height field (CPU kernel), level 0"
    candidates = sample_grid(size, grid_step(size, 2))
    origins, directions = camera.rays(candidates)
    pixels_all, expected_all = [], []
    # plane: z = 0 facing +Z
    t_plane = -origins[:, 2] / directions[:, 2]
    p = origins + directions * t_plane[:, None]
    s = (p[:, 0] - PLANE_CENTRE[0]) / PLANE_SIZE + 0.5
    t = 0.5 - (p[:, 1] - PLANE_CENTRE[1]) / PLANE_SIZE
    on_plane = (t_plane > 0) & (s > 0.01) & (s < 0.99) & (t > 0.01) & (t < 0.99)
    frame = (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
    n = sample_2d_wrap(reference_normals, s[on_plane], t[on_plane])
    world = n[:, :1] * frame[0] + n[:, 1:2] * frame[1] + n[:, 2:3] * frame[2]
    world /= np.linalg.norm(world, axis=-1, keepdims=True)
    pixels_all.append(candidates[on_plane])
    expected_all.append(shade_cpu(world, -directions[on_plane]))
    # sphere
    t_sphere = geometry.hit_sphere(origins, directions, SPHERE_CENTRE, SPHERE_RADIUS)
    hit = np.isfinite(t_sphere)
    p = origins[hit] + directions[hit] * t_sphere[hit][:, None]
    normal = (p - SPHERE_CENTRE) / SPHERE_RADIUS
    keep = (-(normal * directions[hit]).sum(-1) > 0.3) & (np.abs(normal[:, 1]) < 0.9)
    p, normal = p[keep], normal[keep]
    s, t = geometry.sphere_uv(p, SPHERE_CENTRE)
    phi, theta = 2 * np.pi * (s - 0.5), np.pi * t
    tangent = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], -1)
    bitangent = np.stack([-np.cos(theta) * np.sin(phi), np.sin(theta), -np.cos(theta) * np.cos(phi)], -1)
    away_from_seam = np.minimum(s, 1 - s) > 0.01
    n = sample_2d_wrap(reference_normals, s, t)
    world = n[:, :1] * tangent + n[:, 1:2] * bitangent + n[:, 2:3] * normal
    world /= np.linalg.norm(world, axis=-1, keepdims=True)
    pixels_all.append(candidates[hit][keep][away_from_seam])
    expected_all.append(shade_cpu(world, -directions[hit][keep])[away_from_seam])
    pixels = np.concatenate(pixels_all)
    expected = np.clip(np.concatenate(expected_all), 0, None)
    check = compare(at_pixels(image, pixels), expected, TOLERANCE, TOLERANCE_P95, label)
    check["checked_lods"] = [0.0]
    check["tolerance_covers"] = "8/16-bit or half-float storage of the normals, llvmpipe's filter weights"
    return EffectResult("bump", np.clip(display, 0, 1), check, settings_out, seconds=time.perf_counter() - start)
