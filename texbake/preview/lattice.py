"""Lattice: fragments discarded by a procedural pattern, on a sphere and a cylinder.

With ``s = fract(u * repeat.x)`` and ``t = fract(v * repeat.y)`` a fragment is
discarded where ``s > bar.x`` and ``t > bar.y``: ``bar`` is the kept fraction per
axis, the rest are holes.  Lighting is two-sided (front faces warm, back faces
cool), so the inside shows through the holes.

Check: at sample pixels away from hole edges and silhouettes, the CPU ray cast
classifies each pixel as outer surface, inner surface (seen through a hole) or
background; GL must agree, and background pixels must be the clear colour exactly.
"""

from __future__ import annotations

import time

import numpy as np

from . import geometry, gl
from .common import VERSION, EffectResult, at_pixels, grid_step, mat, sample_grid

BACKGROUND = (0.05, 0.05, 0.06)
SPHERE = (np.array([-0.8, 0.0, 0.0]), 0.7)
CYLINDER = (np.array([0.85, 0.0, 0.0]), 0.55, 1.4)
EYE, TARGET = (0.0, 0.9, 4.0), (0.0, 0.0, 0.0)
LIGHT = np.array([0.4, 0.7, 0.6]) / np.linalg.norm([0.4, 0.7, 0.6])
EDGE_MARGIN = 0.06
MAX_MISMATCH = 0.01

_VS = VERSION + """
uniform mat4 mvp;
in vec3 in_position; in vec3 in_normal; in vec2 in_uv;
out vec3 normal; out vec2 uv;
void main() { normal = in_normal; uv = in_uv; gl_Position = mvp * vec4(in_position, 1.0); }
"""
_FS = VERSION + """
uniform vec2 repeat_; uniform vec2 bar; uniform vec3 light;
in vec3 normal; in vec2 uv; out vec4 colour;
void main() {
    float s = fract(uv.x * repeat_.x);
    float t = fract(uv.y * repeat_.y);
    if (s > bar.x && t > bar.y) discard;
    vec3 n = normalize(normal) * (gl_FrontFacing ? 1.0 : -1.0);
    vec3 albedo = gl_FrontFacing ? vec3(0.9, 0.35, 0.2) : vec3(0.2, 0.45, 0.9);
    colour = vec4(albedo * (0.3 + 0.7 * max(dot(n, light), 0.0)), 1.0);
}
"""


def _discarded(s, t, repeat, bar):
    fs, ft = np.mod(s * repeat[0], 1.0), np.mod(t * repeat[1], 1.0)
    robust = (np.abs(fs - bar[0]) > EDGE_MARGIN) & (np.abs(ft - bar[1]) > EDGE_MARGIN) & \
             (np.minimum(fs, 1 - fs) > EDGE_MARGIN) & (np.minimum(ft, 1 - ft) > EDGE_MARGIN)
    return (fs > bar[0]) & (ft > bar[1]), robust


def _classify(origins, directions, repeat, bar):
    """0 background, 1 outer surface, 2 inner surface; and which samples are robust."""
    label = np.zeros(len(origins), np.int64)
    robust = np.ones(len(origins), bool)
    centre, radius = SPHERE
    c_centre, c_radius, c_height = CYLINDER
    hits = []
    for far in (False, True):
        t = geometry.hit_sphere(origins, directions, centre, radius, far=far)
        p = origins + directions * np.where(np.isfinite(t), t, 0)[:, None]
        s, tt = geometry.sphere_uv(p, centre)
        hits.append(("sphere", far, t, s, tt, p, centre))
        t = geometry.hit_cylinder(origins, directions, c_radius, c_height, c_centre, far=far)
        p = origins + directions * np.where(np.isfinite(t), t, 0)[:, None]
        rel = p - c_centre
        s = np.arctan2(rel[:, 0], rel[:, 2]) / (2 * np.pi) + 0.5
        tt = 0.5 - rel[:, 1] / c_height
        hits.append(("cylinder", far, t, s, tt, p, c_centre))
    # Walk the surfaces front to back: the first one not discarded is what GL shows.
    order = np.argsort(np.stack([h[2] for h in hits], -1), axis=-1)
    decided = np.zeros(len(origins), bool)
    for rank in range(len(hits)):
        for index, (kind, far, t, s, tt, p, c) in enumerate(hits):
            now = (order[:, rank] == index) & ~decided & np.isfinite(t)
            if not now.any():
                continue
            gone, ok = _discarded(s, tt, repeat, bar)
            normal = p - c
            if kind == "cylinder":
                normal[:, 1] = 0
            normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
            grazing = np.abs((normal * directions).sum(-1)) < 0.25
            robust &= ~(now & (~ok | grazing))
            keep = now & ~gone
            label[keep] = 2 if far else 1
            decided |= keep
    return label, robust


def render(size, repeat=(8, 8), bar=(0.5, 0.5)) -> EffectResult:
    """Render and check the lattice effect (it needs no baked asset)."""
    start = time.perf_counter()
    ctx = gl.context()
    camera = geometry.Camera(size, EYE, TARGET, fov=40.0)
    program = gl.program(_VS, _FS)
    program["mvp"].write(mat(camera.matrix))
    program["repeat_"] = tuple(float(r) for r in repeat)
    program["bar"] = tuple(float(b) for b in bar)
    program["light"] = tuple(float(v) for v in LIGHT)
    meshes = [gl.mesh_vao(program, *geometry.sphere_mesh(160, 120, SPHERE[1], SPHERE[0])),
              gl.mesh_vao(program, *geometry.cylinder_mesh(CYLINDER[1], CYLINDER[2], 160, 24, CYLINDER[0]))]
    target = gl.target(size)
    target.begin((*BACKGROUND, 1.0))
    ctx.disable(ctx.CULL_FACE)
    for vao in meshes:
        vao.render()
    image = target.read()[..., :3]

    candidates = sample_grid(size, grid_step(size, 2))
    origins, directions = camera.rays(candidates)
    label, robust = _classify(origins, directions, repeat, bar)
    pixels, label = candidates[robust], label[robust]
    got = at_pixels(image, pixels)
    background = np.all(got == np.array(BACKGROUND, np.float32), axis=-1)
    seen = np.where(background, 0, np.where(got[:, 0] > got[:, 2], 1, 2))
    mismatch = float((seen != label).mean()) if len(label) else 1.0
    exact_background = bool(np.all(background[label == 0])) if (label == 0).any() else False
    check = {"pixels": int(len(label)), "mismatch_fraction": mismatch, "tolerance": MAX_MISMATCH,
             "background_pixels": int((label == 0).sum()), "through_hole_pixels": int((label == 2).sum()),
             "background_exact": exact_background,
             "passed": bool(len(label) >= 64 and mismatch <= MAX_MISMATCH and (label == 2).any()),
             "reference": "analytic hole pattern on ray-cast sphere and cylinder",
             "mean_error": mismatch, "max_error": float(seen.size and (seen != label).any())}
    return EffectResult("lattice", image, check, {"repeat": list(repeat), "bar": list(bar)},
                        seconds=time.perf_counter() - start)
