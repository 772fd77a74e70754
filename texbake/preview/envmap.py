"""Environment mapping: a mirror sphere and a torus inside a skybox of the cube map.

The reflection vector is computed in world space, ``R = reflect(normalize(P - eye),
N)``, then ``texture(samplerCube, R)``.  (Textbook shaders often compute it in eye
space and look the cube up with it directly; that is only right while the camera
has no rotation.)  ``roughness`` reads ``textureLod(env, R, roughness * (levels -
1))``: a GGX chain's levels when the cube has one, else its box mips.

Check: at sample pixels on the sphere and the sky, the GL colour (at LOD 0) must
match the *source panorama* sampled at the analytic reflection (or view)
direction under the cube's lat-long preset and yaw.
"""

from __future__ import annotations

import time

import numpy as np

from . import geometry, gl
from .common import (
    TONEMAP_GLSL, VERSION, EffectResult, at_pixels, compare, grid_step, mat, sample_grid, sample_latlong, tonemap,
    unchecked)

SPHERE_CENTRE = np.array([-0.45, 0.0, 0.0])
TORUS_CENTRE = np.array([1.25, -0.1, 0.2])
TORUS = (0.55, 0.2)
EYE = (0.2, 0.35, 5.2)
TARGET = (0.25, 0.0, 0.0)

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
SKY_VS = VERSION + """
in vec2 in_position; out vec2 ndc;
void main() { ndc = in_position; gl_Position = vec4(in_position, 1.0, 1.0); }
"""
SKY_FS = VERSION + TONEMAP_GLSL + """
uniform samplerCube environment; uniform mat4 inverse_vp; uniform vec3 eye; uniform float lod;
in vec2 ndc; out vec4 colour;
void main() {
    vec4 far = inverse_vp * vec4(ndc, 1.0, 1.0);
    vec3 direction = normalize(far.xyz / far.w - eye);
    colour = vec4(tonemap(textureLod(environment, direction, lod).rgb), 1.0);
}
"""


#: GL's cube face table (OpenGL 4.6 core, table 8.19), written here rather than taken
#: from texbake's conventions, so a wrong convention cannot hide itself: per face,
#: texel direction = MAJOR + a * ALONG_S + b * ALONG_T for face coordinates a, b.
_GL_MAJOR = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
_GL_ALONG_S = np.array([[0, 0, -1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [1, 0, 0], [-1, 0, 0]], float)
_GL_ALONG_T = np.array([[0, -1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0], [0, -1, 0]], float)

#: Error allowed per sample pixel beyond the reference's own spread (display units):
#: half-float storage (2^-11 relative), llvmpipe's 8-bit filter weights and the
#: tessellated sphere (its reflections stray by about 0.05 degrees).
TOLERANCE, TOLERANCE_P95 = 0.008, 0.03
#: Screen offsets (pixels) over which the reference's spread is taken, per surface:
#: sky directions are exact per fragment; mirror reflections carry the mesh's error.
SPREAD_PX = {"sky": 0.15, "sphere": 0.35}
#: Sample pixels whose lookup lies within half a texel of a face edge are not
#: compared: only there do GL's bilinear taps leave the face (seamless filtering
#: then blends in the neighbour face, in an implementation-defined way at corners).
EDGE_MARGIN = 0.5
#: Most panorama samples one level's reference may take (bounds time and memory for
#: large panoramas at coarse levels).
MAX_LEVEL_SAMPLES = 3_000_000


def _gl_face_coords(d):
    """GL's face selection and (s, t) in [0, 1] for world directions ``(M, 3)``."""
    ax = np.abs(d)
    face = np.where((ax[:, 0] >= ax[:, 1]) & (ax[:, 0] >= ax[:, 2]), np.where(d[:, 0] >= 0, 0, 1),
                    np.where(ax[:, 1] >= ax[:, 2], np.where(d[:, 1] >= 0, 2, 3), np.where(d[:, 2] >= 0, 4, 5)))
    major = np.abs((d * _GL_MAJOR[face]).sum(-1))
    a = (d * _GL_ALONG_S[face]).sum(-1) / major
    b = (d * _GL_ALONG_T[face]).sum(-1) / major
    return face, (a + 1) / 2, (b + 1) / 2


class FootprintReference:
    """What a correct cube stores, computed from the source panorama alone.

    A texel of an ``n x n`` level holds, for the ``area`` filter and for every mip
    level, the solid-angle-weighted mean of the panorama over the texel: here a
    ``k x k`` supersampled mean (sub-samples at most half a panorama pixel apart,
    each weighted by ``(1 + a^2 + b^2)^(-3/2)``) of the panorama read bilinearly.
    ``nearest`` and ``bilinear`` level 0 hold the panorama at the texel centre; their
    mips the solid-angle mean of those point values.  Texel values are computed only
    for the texels that GL's bilinear filter touches at the sample pixels.
    """

    def __init__(self, pano, preset, yaw, filter_name, base_size):
        self.pano, self.preset, self.yaw = pano, preset, float(yaw)
        self.filter, self.base_size = filter_name, int(base_size)
        self.cache = {}

    def _point(self, directions):
        if self.filter == "nearest":
            from .. import conventions

            height, width = self.pano.shape[:2]
            u, v = conventions.direction_to_latlong(directions, self.preset, self.yaw)
            col = np.clip(np.floor(u * width), 0, width - 1).astype(np.int64)
            row = np.clip(np.floor(v * height), 0, height - 1).astype(np.int64)
            return self.pano[row, col].astype(np.float64)
        return sample_latlong(self.pano, directions, self.preset, self.yaw)

    def _subsamples(self, n):
        if self.filter == "area":
            width = self.pano.shape[1]
            most = max(2, int(np.sqrt(MAX_LEVEL_SAMPLES / (6.0 * n * n))))
            return int(np.clip(np.ceil(width / (2.0 * n)), 2, most)), False
        return max(1, self.base_size // n), True

    def texels(self, n, face, col, row):
        """Values ``(M, C)`` of texels ``(face, col, row)`` of the ``n x n`` level."""
        key = (face * n + row) * n + col
        store = self.cache.setdefault(n, {})
        wanted = np.unique(key)
        missing = np.array([k for k in wanted.tolist() if k not in store], np.int64)
        if missing.size:
            k, at_centres = self._subsamples(n)
            f, rest = np.divmod(missing, n * n)
            r, c = np.divmod(rest, n)
            offsets = (np.arange(k) + 0.5) / k
            sub_a = (c[:, None] + offsets[None, :]) * 2.0 / n - 1.0  # (T, k) columns
            sub_b = (r[:, None] + offsets[None, :]) * 2.0 / n - 1.0
            for start in range(0, len(missing), max(1, 200_000 // (k * k))):
                part = slice(start, start + max(1, 200_000 // (k * k)))
                aa = np.repeat(sub_a[part], k, axis=1)            # (T, k*k): a varies slowest
                bb = np.tile(sub_b[part], (1, k))
                ff = f[part][:, None]
                d = _GL_MAJOR[ff] + aa[..., None] * _GL_ALONG_S[ff] + bb[..., None] * _GL_ALONG_T[ff]
                weight = (1.0 + aa * aa + bb * bb) ** -1.5
                values = self._point(d.reshape(-1, 3)).reshape(aa.shape + (-1,))
                means = (values * weight[..., None]).sum(1) / weight.sum(1)[:, None]
                for index, value in zip(missing[part].tolist(), means):
                    store[index] = value
        return np.stack([store[k] for k in key.tolist()])

    def lookup(self, directions, n):
        """GL's bilinear lookup ``(M, C)`` of the ``n x n`` level in ``directions``, and
        whether each stays at least :data:`EDGE_MARGIN` texels inside its face."""
        face, s, t = _gl_face_coords(directions)
        x, y = s * n - 0.5, t * n - 0.5
        inside = (np.minimum(s, 1 - s) * n >= EDGE_MARGIN) & (np.minimum(t, 1 - t) * n >= EDGE_MARGIN)
        x0 = np.clip(np.floor(x), 0, max(n - 2, 0)).astype(np.int64)
        y0 = np.clip(np.floor(y), 0, max(n - 2, 0)).astype(np.int64)
        fx, fy = np.clip(x - x0, 0, 1)[:, None], np.clip(y - y0, 0, 1)[:, None]
        x1, y1 = np.minimum(x0 + 1, n - 1), np.minimum(y0 + 1, n - 1)
        out = ((1 - fy) * ((1 - fx) * self.texels(n, face, x0, y0) + fx * self.texels(n, face, x1, y0))
               + fy * ((1 - fx) * self.texels(n, face, x0, y1) + fx * self.texels(n, face, x1, y1)))
        return out, inside

    def at_lod(self, directions, lod, level_count):
        """Trilinear lookup at ``lod``, as GL blends the two nearest levels."""
        lower = int(np.floor(lod))
        upper = min(lower + 1, level_count - 1)
        fraction = lod - lower
        value, inside = self.lookup(directions, max(1, self.base_size >> lower))
        if fraction > 0 and upper != lower:
            upper_value, upper_inside = self.lookup(directions, max(1, self.base_size >> upper))
            value = (1 - fraction) * value + fraction * upper_value
            inside &= upper_inside
        return value, inside


class GgxReference(FootprintReference):
    """What a correct GGX chain stores: level 0 as :class:`FootprintReference`, level l
    of L the GGX integral of the source panorama for roughness ``l / (L - 1)`` at each
    texel-centre direction (:class:`texbake.preview.lighting.PanoramaSums`)."""

    def __init__(self, pano, preset, yaw, filter_name, base_size, level_count):
        super().__init__(pano, preset, yaw, filter_name, base_size)
        from .lighting import PanoramaSums

        self.level_count = int(level_count)
        self.sums = PanoramaSums(pano, preset, yaw)

    def texels(self, n, face, col, row):
        level = int(round(np.log2(self.base_size / n))) if n < self.base_size else 0
        if level == 0 or self.level_count < 2:
            return super().texels(n, face, col, row)
        key = (face * n + row) * n + col
        store = self.cache.setdefault(n, {})
        wanted = np.unique(key)
        missing = np.array([k for k in wanted.tolist() if k not in store], np.int64)
        if missing.size:
            f, rest = np.divmod(missing, n * n)
            r, c = np.divmod(rest, n)
            a, b = (2 * c + 1.0) / n - 1.0, (2 * r + 1.0) / n - 1.0
            d = _GL_MAJOR[f] + a[:, None] * _GL_ALONG_S[f] + b[:, None] * _GL_ALONG_T[f]
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            alpha = (level / (self.level_count - 1)) ** 2
            for index, value in zip(missing.tolist(), self.sums.prefiltered(d, alpha)):
                store[index] = value
        return np.stack([store[k] for k in key.tolist()])


def _lookups(camera, pixels, offset=(0.0, 0.0)):
    """Analytic lookup directions at ``pixels`` (+ a sub-pixel offset): the sphere's
    reflections and the sky's view directions, and which pixels are which."""
    origins, directions = camera.rays(pixels + np.asarray(offset))
    t_sphere = geometry.hit_sphere(origins, directions, SPHERE_CENTRE, 1.0)
    near_torus = np.isfinite(geometry.hit_sphere(origins, directions, TORUS_CENTRE, TORUS[0] + TORUS[1] + 0.05))
    on_sphere = np.isfinite(t_sphere) & ~near_torus
    points = origins + directions * np.where(on_sphere, t_sphere, 0.0)[:, None]
    normals = points - SPHERE_CENTRE
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    facing = -(normals * directions).sum(-1)
    reflected = directions - 2 * (directions * normals).sum(-1, keepdims=True) * normals
    use_sphere = on_sphere & (facing > 0.35)
    use_sky = ~np.isfinite(t_sphere) & ~near_torus
    return np.where(use_sphere[:, None], reflected, directions), use_sphere, use_sky


def check_lod(rendered, camera, pixels, reference: FootprintReference, lod, level_count) -> dict:
    """Compare a render made at ``lod`` with the footprint reference at the same lod.

    Per sample pixel the error is the largest channel difference (tonemapped) less
    the reference's own spread over the pixel (its range over the lookups of points
    :data:`SPREAD_PX` pixels around the centre): what a sub-pixel difference in the
    rasterised geometry can change.  The check passes when the mean of that excess
    is at most :data:`TOLERANCE` and its 95th percentile at most :data:`TOLERANCE_P95`.
    """
    centre, use_sphere, use_sky = _lookups(camera, pixels)
    keep = use_sphere | use_sky
    expected, inside = reference.at_lod(centre, lod, level_count)
    expected = tonemap(expected[:, :3])
    low, high = expected.copy(), expected.copy()
    for surface, offset_px in SPREAD_PX.items():
        rows = use_sphere if surface == "sphere" else use_sky
        for offset in ((offset_px, 0), (-offset_px, 0), (0, offset_px), (0, -offset_px)):
            shifted, sphere_again, sky_again = _lookups(camera, pixels[rows], offset)
            value, shifted_inside = reference.at_lod(shifted, lod, level_count)
            value = tonemap(value[:, :3])
            low[rows] = np.minimum(low[rows], value)
            high[rows] = np.maximum(high[rows], value)
            keep[rows] &= (sphere_again if surface == "sphere" else sky_again) & shifted_inside
    keep &= inside
    spread = (high - low)[keep].max(axis=-1)
    error = np.abs(at_pixels(rendered, pixels[keep]) - expected[keep]).max(axis=-1)
    excess = np.maximum(error - spread, 0.0)
    result = compare(excess[:, None], np.zeros((len(excess), 1)), TOLERANCE, TOLERANCE_P95,
                     "source panorama filtered over the texel footprints of the checked level")
    result["lod"] = float(lod)
    result["face_size"] = int(max(1, reference.base_size >> int(np.floor(lod))))
    if error.size:
        result["mean_raw_error"] = float(error.mean())
        result["mean_spread"] = float(spread.mean())
    return result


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
        ``{"pano": array, "latlong": preset, "yaw": degrees, "filter": name,
        "specular": "none" | "ggx"}``.  Without it there is nothing independent to
        compare with: the render is made and the report says ``unchecked``.

    Returns
    -------
    EffectResult
    """
    start = time.perf_counter()
    ctx = gl.context()
    camera = geometry.Camera(size, EYE, TARGET, fov=42.0)
    texture = gl.texture_cube(cube_levels)
    objects = gl.program(_OBJECT_VS, _OBJECT_FS)
    sky = gl.program(SKY_VS, SKY_FS)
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
        sky["lod"] = float(lod)
        for vao in meshes:
            vao.render()
        ctx.depth_func = "<="
        sky_vao.render()
        ctx.depth_func = "<"
        return target.read()[..., :3]

    lod = roughness * (len(cube_levels) - 1)
    display = draw(lod)
    if source is None:
        check = unchecked("no source panorama: nothing independent of the baked file to compare with")
    else:
        ggx = source.get("specular", "none") == "ggx"
        if ggx:
            reference = GgxReference(source["pano"], source["latlong"], source["yaw"], source.get("filter", "area"),
                                     cube_levels[0].shape[1], len(cube_levels))
        else:
            reference = FootprintReference(source["pano"], source["latlong"], source["yaw"],
                                           source.get("filter", "area"), cube_levels[0].shape[1])
        pixels = sample_grid(size, grid_step(size, 3))
        # a GGX texel is a sum over the whole panorama: fewer, still well over MIN_SAMPLES
        rough_pixels = sample_grid(size, grid_step(size, 7)) if ggx else pixels
        checks = [check_lod(draw(0.0), camera, pixels, reference, 0.0, len(cube_levels))]
        # a 1x1 level is all face edge: GL blends it across faces, so the coarsest
        # level compared is the 2x2 one
        coarsest = max([0] + [level for level, faces in enumerate(cube_levels) if faces.shape[1] >= 2])
        checkable = min(lod, float(coarsest))
        if checkable > 0:
            rendered = display if checkable == lod else draw(checkable)
            checks.append(check_lod(rendered, camera, rough_pixels, reference, checkable, len(cube_levels)))
            if checkable != lod:
                checks[-1]["note"] = f"display LOD {lod:g} reads the 1x1 level; checked at LOD {checkable:g}"
        check = dict(checks[-1])
        check["passed"] = all(c["passed"] for c in checks)
        check["checked_lods"] = [c["lod"] for c in checks]
        check["levels"] = checks
        worst = max(checks, key=lambda c: c.get("mean_error", np.inf))
        for key in ("mean_error", "p95_error", "max_error", "pixels"):
            if key in worst:
                check[key] = worst[key]
        what = ("GGX-prefiltered at each level's roughness (level 0: over the texel footprints)" if ggx
                else "over the texel footprints")
        check["reference"] = (f"source panorama ({source['latlong']} preset, yaw {source['yaw']}, "
                              f"{source.get('filter', 'area')} filter) {what} of LOD "
                              + ", ".join(f"{c['lod']:g}" for c in checks))
        check["tolerance_covers"] = ("error beyond the reference's spread within a fraction of a pixel: half-float "
                                     "storage, llvmpipe's filter weights, the tessellated sphere")
    texture.release()
    return EffectResult("envmap", display, check, {"roughness": roughness, "lod": lod},
                        seconds=time.perf_counter() - start)
