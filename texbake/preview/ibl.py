"""Image-based lighting: a grid of spheres shaded with the split sum, in a skybox.

Columns run through the GGX chain's level roughnesses (0 to 1, so every sphere
reads one whole level: ``lod = roughness * (levels - 1)`` is an integer); the top
row is a dielectric (F0 0.04, grey albedo), the bottom row a metal (coloured F0, no
diffuse).  Per fragment::

    specular = textureLod(env, R, roughness * (levels - 1)) * (F0 * A + B)
    diffuse  = albedo * irradiance(n)        # SH9: E(n) / pi, or the irradiance cube
    (A, B)   = texture(lut, vec2(NdotV, roughness)).rg

Check: at sample pixels on the spheres, the render must match the same formula
evaluated from the *source panorama* (:mod:`texbake.preview.lighting`): the GGX
integral at the texel centres GL filters (level 0: the texel footprints), (A, B)
by quadrature, the irradiance by a cosine sum over the panorama (or the SH9
projection of the panorama, for ``diffuse: sh``).  A wrong roughness-to-LOD
mapping, a mirrored SH, a transposed table or a missing cosine moves the spheres'
colours far beyond the tolerance.  As information, the report gives how far the
split sum is from the full BRDF integral at those pixels.
"""

from __future__ import annotations

import math
import time

import numpy as np

from . import geometry, gl
from .common import (
    TONEMAP_GLSL, VERSION, EffectResult, at_pixels, compare, grid_step, mat, sample_grid, tonemap, unchecked)
from .envmap import SKY_FS, SKY_VS, GgxReference

EYE = (0.0, 0.0, 9.0)
TARGET = (0.0, 0.0, 0.0)
RADIUS = 0.45
SPACING = 1.05
DIELECTRIC_F0 = np.array([0.04, 0.04, 0.04])
DIELECTRIC_ALBEDO = np.array([0.8, 0.8, 0.8])
METAL_F0 = np.array([0.95, 0.64, 0.54])
#: How a shader turns roughness into a level (the glTF Sample Viewer convention).
LOD_EXPRESSION = "roughness * float(levels - 1)"
#: Error allowed per sample pixel beyond the reference's own spread (display units):
#: half-float storage, the rg16f table read bilinearly, llvmpipe's filter weights.
TOLERANCE, TOLERANCE_P95 = 0.008, 0.03
#: The rough spheres alone (no spread: their radiance varies slowly across a pixel).
ROUGH_TOLERANCE, ROUGH_TOLERANCE_P95 = 0.003, 0.012
#: Screen offset (pixels) over which the reference's spread is taken (mirror spheres).
SPREAD_PX = 0.35
#: Sample pixels below this n.v are not compared (the table changes fastest there).
MIN_N_DOT_V = 0.2

_VS = VERSION + """
uniform mat4 mvp;
in vec3 in_position; in vec3 in_normal;
out vec3 position; out vec3 normal;
void main() { position = in_position; normal = in_normal; gl_Position = mvp * vec4(in_position, 1.0); }
"""
_FS = VERSION + TONEMAP_GLSL + """
uniform samplerCube environment; uniform samplerCube irradiance_cube; uniform sampler2D lut;
uniform vec3 eye; uniform float roughness; uniform int levels; uniform vec3 f0; uniform vec3 albedo;
uniform int diffuse_from_sh; uniform vec3 sh[9];
in vec3 position; in vec3 normal; out vec4 colour;
vec3 sh_irradiance(vec3 n) {
    return sh[0] * 0.282095 + sh[1] * 0.488603 * n.y + sh[2] * 0.488603 * n.z + sh[3] * 0.488603 * n.x
         + sh[4] * 1.092548 * n.x * n.y + sh[5] * 1.092548 * n.y * n.z + sh[6] * 0.315392 * (3.0 * n.z * n.z - 1.0)
         + sh[7] * 1.092548 * n.x * n.z + sh[8] * 0.546274 * (n.x * n.x - n.y * n.y);
}
void main() {
    vec3 n = normalize(normal);
    vec3 v = normalize(eye - position);
    vec3 r = reflect(-v, n);
    float n_dot_v = clamp(dot(n, v), 0.0, 1.0);
    vec2 ab = texture(lut, vec2(n_dot_v, roughness)).rg;
    vec3 specular = textureLod(environment, r, LOD_EXPRESSION).rgb * (f0 * ab.x + ab.y);
    vec3 diffuse = diffuse_from_sh == 1 ? sh_irradiance(n) / 3.14159265358979 : texture(irradiance_cube, n).rgb;
    colour = vec4(tonemap(specular + albedo * diffuse), 1.0);
}
"""
def column_levels(level_count: int, most: int = 5) -> list:
    """The chain levels the sphere columns read: all of them, or ``most`` spread from 0 to the last."""
    if level_count <= most:
        return list(range(level_count))
    return sorted({int(round(k * (level_count - 1) / (most - 1))) for k in range(most)})


def sphere_layout(level_count: int) -> list:
    """``(centre, level, roughness, f0, albedo)`` per sphere, dielectrics on top."""
    levels = column_levels(level_count)
    spheres = []
    for row, (f0, albedo) in enumerate(((DIELECTRIC_F0, DIELECTRIC_ALBEDO), (METAL_F0, np.zeros(3)))):
        for column, level in enumerate(levels):
            centre = np.array([(column - (len(levels) - 1) / 2) * SPACING, (0.5 - row) * SPACING, 0.0])
            roughness = level / (level_count - 1) if level_count > 1 else 0.0
            spheres.append((centre, level, roughness, f0, albedo))
    return spheres


def _hits(camera, pixels, spheres, offset=(0.0, 0.0)):
    """Per pixel: sphere index (-1 for none), normal, view vector, reflection."""
    origins, directions = camera.rays(pixels + np.asarray(offset))
    best = np.full(len(pixels), np.inf)
    index = np.full(len(pixels), -1)
    for k, (centre, *_rest) in enumerate(spheres):
        t = geometry.hit_sphere(origins, directions, centre, RADIUS)
        closer = t < best
        best = np.where(closer, t, best)
        index = np.where(closer, k, index)
    hit = index >= 0
    centres = np.array([s[0] for s in spheres])[np.maximum(index, 0)]
    points = origins + directions * np.where(hit, best, 0.0)[:, None]
    normals = points - centres
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    view = -directions
    reflected = directions - 2 * (directions * normals).sum(-1, keepdims=True) * normals
    return index, normals, view, reflected


class SplitSumReference:
    """The split-sum shading of a pixel from the source panorama alone."""

    def __init__(self, source, base_size, level_count, diffuse):
        from .lighting import PanoramaSums

        self.level_count = level_count
        self.diffuse = diffuse
        self.chain = GgxReference(source["pano"], source["latlong"], source["yaw"], source.get("filter", "area"),
                                  base_size, level_count)
        self.sums = PanoramaSums(source["pano"], source["latlong"], source["yaw"])
        self.sh = self.sums.sh9() if diffuse == "sh" else None

    def diffuse_radiance(self, normals):
        from .lighting import sh9_irradiance

        if self.diffuse == "sh":
            return sh9_irradiance(self.sh, normals) / math.pi
        return self.sums.irradiance(normals) / math.pi

    def shade(self, spheres, index, normals, view, reflected):
        """Shaded linear colour ``(M, 3)`` and whether each value is comparable."""
        from .lighting import split_sum_terms

        out = np.zeros((len(index), 3))
        inside = np.ones(len(index), bool)
        n_dot_v = np.clip((normals * view).sum(-1), 0.0, 1.0)
        diffuse = self.diffuse_radiance(normals)
        for k, (centre, level, roughness, f0, albedo) in enumerate(spheres):
            rows = index == k
            if not rows.any():
                continue
            prefiltered, ok = self.chain.lookup(reflected[rows], max(1, self.chain.base_size >> level))
            terms = split_sum_terms(n_dot_v[rows], np.full(rows.sum(), roughness))
            out[rows] = prefiltered[:, :3] * (f0 * terms[:, :1] + terms[:, 1:2]) + albedo * diffuse[rows]
            inside[rows] = ok
        return out, inside


def full_brdf_gap(reference, spheres, index, normals, view, samples=256):
    """Mean relative difference of the split sum from the full specular integral.

    The full integral, ``integral L(l) D V F (n.l) dl`` with the pixel's own view
    vector, is estimated over the panorama's blocks; information only.
    """
    from .lighting import split_sum_terms

    energy, light, _, _ = reference.sums.blocks(reference.sums.factor_for(0.25))
    gaps = []
    for k, (centre, level, roughness, f0, albedo) in enumerate(spheres):
        rows = np.flatnonzero(index == k)[:8]
        if roughness < 0.25 or rows.size == 0:
            continue
        a2 = roughness ** 4
        for row in rows:
            n, v = normals[row], view[row]
            n_dot_v = max(float(n @ v), 1e-4)
            n_dot_l = light @ n
            h = light + v
            h /= np.linalg.norm(h, axis=-1, keepdims=True)
            n_dot_h, v_dot_h = h @ n, h @ v
            d = a2 / (math.pi * ((a2 - 1) * n_dot_h ** 2 + 1) ** 2)
            nl = np.maximum(n_dot_l, 0.0)
            vis = 0.5 / (nl * math.sqrt(n_dot_v ** 2 * (1 - a2) + a2) + n_dot_v * np.sqrt(nl ** 2 * (1 - a2) + a2)
                         + 1e-30)
            fresnel = f0 + (1 - f0) * ((1 - np.clip(v_dot_h, 0, 1)) ** 5)[:, None]
            full = ((d * vis * nl)[:, None] * fresnel * energy).sum(0)
            terms = split_sum_terms(np.array([n_dot_v]), np.array([roughness]))[0]
            split = reference.sums.prefiltered((2 * (n @ v) * n - v)[None], roughness ** 2)[0] * (f0 * terms[0]
                                                                                                 + terms[1])
            gaps.append(float(np.abs(split - full).mean() / max(np.abs(full).mean(), 1e-30)))
    return float(np.mean(gaps)) if gaps else None


def render(size, cube_levels, lut, diffuse: str = "sh", sh_irradiance=None, irradiance_levels=None,
           source=None) -> EffectResult:
    """Render and check the ibl effect.

    Parameters
    ----------
    size : tuple
        (width, height).
    cube_levels : list of numpy.ndarray
        The GGX chain as read back (KTX-ordered cube levels).
    lut : numpy.ndarray
        ``(H, W, >= 2)`` BRDF table as read back (row j = roughness).
    diffuse : {'sh', 'cube'}
        Which irradiance the shader reads.
    sh_irradiance : numpy.ndarray, optional
        ``(9, 3)`` irradiance coefficients from the SH file (``diffuse='sh'``).
    irradiance_levels : list of numpy.ndarray, optional
        The irradiance cube (``diffuse='cube'``).
    source : dict, optional
        ``{"pano", "latlong", "yaw", "filter"}``; without it the render is unchecked.

    Returns
    -------
    EffectResult
    """
    start = time.perf_counter()
    ctx = gl.context()
    camera = geometry.Camera(size, EYE, TARGET, fov=32.0)
    level_count = len(cube_levels)
    spheres = sphere_layout(level_count)
    environment = gl.texture_cube(cube_levels)
    irradiance = gl.texture_cube(irradiance_levels if irradiance_levels is not None
                                 else [np.zeros((6, 1, 1, 3), np.float32)])
    table = gl.texture_2d([np.ascontiguousarray(lut[..., :2], np.float32)], repeat=False)
    program = gl.program(_VS, _FS.replace("LOD_EXPRESSION", LOD_EXPRESSION))
    sky = gl.program(SKY_VS, SKY_FS)
    target = gl.target(size)
    environment.use(0)
    irradiance.use(1)
    table.use(2)
    program["environment"], program["irradiance_cube"], program["lut"] = 0, 1, 2
    program["eye"] = tuple(float(v) for v in camera.eye)
    program["levels"] = level_count
    program["diffuse_from_sh"] = 1 if diffuse == "sh" else 0
    coefficients = np.zeros((9, 3)) if sh_irradiance is None else np.asarray(sh_irradiance, float)
    program["sh"].write(np.ascontiguousarray(coefficients, np.float32).tobytes())
    program["mvp"].write(mat(camera.matrix))
    sky["environment"] = 0
    sky["lod"] = 0.0
    sky["eye"] = tuple(float(v) for v in camera.eye)
    sky["inverse_vp"].write(mat(np.linalg.inv(camera.matrix)))
    quad = ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], np.float32).tobytes())
    sky_vao = ctx.vertex_array(sky, [(quad, "2f", "in_position")])
    target.begin()
    for centre, level, roughness, f0, albedo in spheres:
        program["roughness"] = float(roughness)
        program["f0"] = tuple(float(v) for v in f0)
        program["albedo"] = tuple(float(v) for v in albedo)
        vao = gl.mesh_vao(program, *geometry.sphere_mesh(segments=64, rings=48, radius=RADIUS, centre=centre))
        vao.render()
        vao.release()
    ctx.depth_func = "<="
    sky_vao.render()
    ctx.depth_func = "<"
    image = target.read()[..., :3]
    settings = {"diffuse": diffuse, "levels": level_count, "lod": LOD_EXPRESSION,
                "roughness_columns": [s[2] for s in spheres[:len(spheres) // 2]]}
    if source is None:
        check = unchecked("no source panorama: nothing independent of the baked files to compare with")
    else:
        check = _check(image, camera, spheres, source, cube_levels[0].shape[1], level_count, diffuse, size)
    for texture in (environment, irradiance, table):
        texture.release()
    return EffectResult("ibl", image, check, settings, seconds=time.perf_counter() - start)


def _check(image, camera, spheres, source, base_size, level_count, diffuse, size) -> dict:
    reference = SplitSumReference(source, base_size, level_count, diffuse)
    pixels = sample_grid(size, grid_step(size, 4))
    index, normals, view, reflected = _hits(camera, pixels, spheres)
    keep = (index >= 0) & ((normals * view).sum(-1) >= MIN_N_DOT_V)
    pixels, index, normals, view, reflected = (a[keep] for a in (pixels, index, normals, view, reflected))
    expected, inside = reference.shade(spheres, index, normals, view, reflected)
    expected = tonemap(expected)
    low, high = expected.copy(), expected.copy()
    for offset in ((SPREAD_PX, 0), (-SPREAD_PX, 0), (0, SPREAD_PX), (0, -SPREAD_PX)):
        shifted = _hits(camera, pixels, spheres, offset)
        same = shifted[0] == index
        value, shifted_inside = reference.shade(spheres, *shifted)
        value = tonemap(value)
        low = np.where(same[:, None], np.minimum(low, value), low)
        high = np.where(same[:, None], np.maximum(high, value), high)
        inside &= same & shifted_inside
    spread = (high - low).max(axis=-1)
    error = np.abs(at_pixels(image, pixels) - expected).max(axis=-1)
    mirror = np.array([spheres[k][1] == 0 for k in index])
    # mirror spheres show the sky's detail: only what exceeds the reference's own spread
    # over a fraction of a pixel counts; rough spheres are smooth, so the raw error does
    excess = np.where(mirror, np.maximum(error - spread, 0.0), error)[inside]
    rough = ~mirror[inside]
    reference_text = ("split sum from the source panorama: GGX integral per level, (A, B) by quadrature, "
                      + ("SH9 projection of the panorama" if diffuse == "sh" else "cosine sum over the panorama"))
    result = compare(excess[:, None], np.zeros((len(excess), 1)), TOLERANCE, TOLERANCE_P95, reference_text)
    rough_result = compare(excess[rough][:, None], np.zeros((int(rough.sum()), 1)), ROUGH_TOLERANCE,
                           ROUGH_TOLERANCE_P95, reference_text)
    result["rough_spheres"] = {k: rough_result.get(k) for k in ("pixels", "mean_error", "p95_error", "tolerance",
                                                                 "tolerance_p95", "passed")}
    if not rough_result["passed"]:
        result.update(passed=False, status="fail")
    if error.size:
        result["mean_raw_error"] = float(error[inside].mean())
        result["mean_spread"] = float(spread[inside][~rough].mean()) if (~rough).any() else 0.0
    result["split_sum_vs_full_brdf"] = full_brdf_gap(reference, spheres, index, normals, view)
    result["tolerance_covers"] = ("error beyond the reference's spread within a fraction of a pixel: half-float "
                                  "storage, the table's bilinear filter, llvmpipe's filter weights")
    return result
