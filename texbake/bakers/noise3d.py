"""Tileable 3D noise volumes and the wood / marble solid textures built from them.

The volume tiles under GL_REPEAT on S, T and R: voxel n of N samples the lattice at
``(n + 0.5) P / N``, so voxel N would be voxel 0 again (no duplicated border).

Storage (raw material)
----------------------
Float formats (``r16f``, ``r32f``, ``rgba16f``) store the fractal sum itself.
UNORM formats store an exactly normalised value using the analytic bound
``B * sum(gain^o)`` (B = 1.03635 for Perlin, 1 for simplex):
``none``/``fbm``: ``0.5 + 0.5 v / bound``; ``turbulence``: ``v / bound``;
``ridged``: ``v / sum(gain^o)``.  This bound is conservative (a 4-octave fBm
spans about +-0.6 of it), but it never clips and never depends on the data.

Materials (wood, marble) store linear RGB through a colour ramp (default
``rgba8-srgb``); see :mod:`texbake.kernels.materials`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import conventions
from ..errors import ConfigError
from ..texture import Texture
from ..formats.blocks import DEFAULT_QUALITY, QUALITIES, check_quality
from .common import QUALITY_HELP, check_zstd, check_memory, option, parse_memory, parse_triple, value_format

NOISE_KINDS = ("perlin", "simplex")
NOISE_FRACTALS = ("none", "fbm", "turbulence", "ridged")
MATERIALS = ("raw", "wood", "marble")
NOISE_FORMATS = ("r8", "r16", "r16f", "r32f", "rgba8", "rgba8-srgb", "rgba16f", "bc4", "bc1", "bc1-srgb", "bc7", "bc7-srgb",
                 "astc-4x4", "astc-4x4-srgb", "astc-6x6", "astc-6x6-srgb")
MAX_PERIOD = 1 << 30
MAX_SIZE = 4096


@dataclass
class Noise3DSpec:
    """Options of ``texbake noise3d`` (also the YAML keys of a ``type: noise3d`` asset).

    Attributes
    ----------
    noise : str
        ``perlin`` (default) or ``simplex``.
    size : int or str or list
        Voxels per tile, ``N`` or ``X,Y,Z`` (default 64).
    period : int or str or list
        Lattice cells per tile per axis (default 4).
    fractal : str
        ``none``, ``fbm`` (default), ``turbulence``, ``ridged``.
    octaves : int
        Octaves (default 4).
    lacunarity : int
        Integer frequency ratio (default 2), so every octave tiles.
    gain : float
        Amplitude ratio (default 0.5).
    seed : int
        Any 64-bit integer.
    offset : int or str or list
        Integer lattice offset X,Y,Z.
    material : str
        ``raw`` (default), ``wood``, ``marble``.
    format : str
        Storage format; empty picks ``r8`` (raw) or ``rgba8-srgb`` (materials).
    mips : bool
        Wrap-around 3D mip chain (KTX2 only).
    ramp : list
        Colour ramp ``[[position, [r, g, b]], ...]`` in linear RGB (YAML).
    rings : float
        Wood: rings from the axis to the tile edge (default 6).
    stripes : int or str or list
        Marble: integer wave vector, cycles per tile (default 2,1,0).
    distortion : float
        Noise amplitude inside the material's phase (0 = material default).
    max_memory : str
        Memory budget.
    ktx_metadata : bool
        Write texbake.* keys into KTX2.
    zstd : int
        Zstandard supercompression level for KTX2 (1-22), 0 for none.
    quality : str
        Block-compression effort (``fast``, ``normal`` default, ``best``); block formats only.
    """

    noise: str = option("perlin", help="Noise basis.", choices=NOISE_KINDS)
    size: object = option(64, help="Voxels: N or X,Y,Z.", metavar="N|X,Y,Z")
    period: object = option(4, help="Lattice cells per tile: P or PX,PY,PZ.", metavar="P|X,Y,Z")
    fractal: str = option("fbm", help="Octave sum.", choices=NOISE_FRACTALS)
    octaves: int = option(4, help="Octave count.", metavar="N")
    lacunarity: int = option(2, help="Integer frequency ratio between octaves.", metavar="N")
    gain: float = option(0.5, help="Amplitude ratio between octaves.", metavar="X")
    seed: int = option(0, help="Any 64-bit integer.", metavar="N")
    offset: object = option(0, help="Integer lattice offset X,Y,Z.", metavar="X,Y,Z")
    material: str = option("raw", help="raw noise, or a solid texture built from it.", choices=MATERIALS)
    format: str = option("", help="Storage format.", choices=NOISE_FORMATS,
                         default_text="KTX2: r8 raw, rgba8-srgb materials; EXR: r16f, rgba16f")
    mips: bool = option(False, help="Wrap-around 3D mip chain (KTX2 only).")
    ramp: object = option(None, help="Colour ramp [[position, [r, g, b]], ...] in linear RGB.", cli=False)
    rings: float = option(6.0, help="Wood: rings from the axis to the tile edge.", metavar="X")
    stripes: object = option(help="Marble: integer wave vector, cycles per tile.", cli=False,
                             default_factory=lambda: [2, 1, 0])
    distortion: float = option(0.0, help="Noise amplitude inside the material's phase (0 = material default).",
                               metavar="X")
    max_memory: str = option("8G", help="Memory budget, e.g. 8G or 512M.", metavar="BYTES")
    ktx_metadata: bool = option(False, help="Write texbake.* keys into KTX2 (a ktx validate warning).")
    zstd: int = option(0, help="Zstandard supercompression level for KTX2 (1-22), 0 for none.", metavar="LEVEL")
    quality: str = option(DEFAULT_QUALITY, help=QUALITY_HELP, choices=QUALITIES)

    def validate(self) -> "Noise3DSpec":
        """Check and normalise every field; ConfigError ``field: ...`` on the first bad one."""
        for name, choices in (("noise", NOISE_KINDS), ("fractal", NOISE_FRACTALS), ("material", MATERIALS)):
            try:
                setattr(self, name, conventions.validate_choice(getattr(self, name), choices, name))
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        if self.format:
            try:
                self.format = conventions.validate_choice(self.format, NOISE_FORMATS, "format")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        self.size = parse_triple(self.size, "size")
        if any(s < 1 for s in self.size):
            raise ConfigError(f"size: voxel counts must be at least 1, got {self.size}")
        if any(s > MAX_SIZE for s in self.size):
            raise ConfigError(f"size: at most {MAX_SIZE} voxels per axis, got {self.size}")
        self.period = parse_triple(self.period, "period")
        if any(p < 1 for p in self.period):
            raise ConfigError(f"period: lattice periods must be positive integers, got {self.period}")
        self.offset = parse_triple(self.offset, "offset")
        self.stripes = parse_triple(self.stripes, "stripes")
        if not isinstance(self.octaves, int) or not 1 <= self.octaves <= 16:
            raise ConfigError(f"octaves: expected an integer from 1 to 16, got {self.octaves!r}")
        if not isinstance(self.lacunarity, int) or self.lacunarity < 1:
            raise ConfigError(f"lacunarity: expected a positive integer (so octaves tile), got {self.lacunarity!r}")
        octaves = self.octaves if self.fractal != "none" else 1
        top = max(self.period) * self.lacunarity ** (octaves - 1)
        if top > MAX_PERIOD:
            raise ConfigError(f"octaves: the finest octave's period {top} exceeds {MAX_PERIOD}; use fewer octaves")
        if not np.isfinite(self.gain) or self.gain <= 0:
            raise ConfigError(f"gain: expected a positive number, got {self.gain!r}")
        bound = noise_bound(self)
        if not bound <= FLOAT32_MAX:
            raise ConfigError(f"gain: {self.gain!r} over {octaves} octaves sums to amplitudes of about {bound:.3g}, "
                              f"past float32's range {FLOAT32_MAX:.3g}; use a smaller gain or fewer octaves")
        if not -(1 << 63) <= int(self.seed) < (1 << 64):
            raise ConfigError(f"seed: expected a 64-bit integer, got {self.seed!r}")
        if not np.isfinite(self.rings) or not np.isfinite(self.distortion):
            raise ConfigError("rings: rings and distortion must be finite numbers")
        if self.ramp is not None:
            self.ramp = _validate_ramp(self.ramp)
        parse_memory(self.max_memory)
        check_zstd(self.zstd)
        self.quality = check_quality(self.quality)
        return self


def _validate_ramp(ramp):
    if not isinstance(ramp, (list, tuple)) or len(ramp) < 2:
        raise ConfigError("ramp: expected a list of at least two [position, [r, g, b]] stops")
    stops = []
    for index, stop in enumerate(ramp):
        try:
            position, colour = stop
            position = float(position)
            colour = [float(c) for c in colour]
        except (TypeError, ValueError):
            raise ConfigError(f"ramp[{index}]: expected [position, [r, g, b]], got {stop!r}") from None
        if len(colour) != 3 or not 0.0 <= position <= 1.0 or not all(np.isfinite(colour)):
            raise ConfigError(f"ramp[{index}]: position must be in [0, 1] and the colour three finite numbers")
        stops.append([position, colour])
    positions = [s[0] for s in stops]
    if positions != sorted(positions):
        raise ConfigError("ramp: stop positions must be in increasing order")
    return stops


FLOAT32_MAX = float(np.finfo(np.float32).max)


def output_format(spec: Noise3DSpec, container: str = "ktx2") -> str:
    """The storage format: the spec's, else one the container holds: ``r8`` (raw) or
    ``rgba8-srgb`` (materials) in KTX2, ``r16f`` / ``rgba16f`` in EXR."""
    if spec.format:
        return spec.format
    if container == "exr":
        return "r16f" if spec.material == "raw" else "rgba16f"
    return "r8" if spec.material == "raw" else "rgba8-srgb"


def plan_for(spec: Noise3DSpec):
    """The exact per-octave lattice plan of a spec."""
    from ..kernels.noise import OctavePlan

    octaves = spec.octaves if spec.fractal != "none" else 1
    return OctavePlan(spec.period, octaves, spec.lacunarity, spec.gain, spec.seed, spec.offset)


def noise_bound(spec: Noise3DSpec) -> float:
    """Analytic bound of |value| of the fractal (see the module docstring)."""
    from ..kernels.ranges import PERLIN_BOUND, SIMPLEX_BOUND

    basis = PERLIN_BOUND if spec.noise == "perlin" else SIMPLEX_BOUND
    octaves = spec.octaves if spec.fractal != "none" else 1
    try:
        amplitude = sum(spec.gain**o for o in range(octaves))
    except OverflowError:
        return float("inf")
    if spec.fractal == "ridged":
        return amplitude
    return basis * amplitude


def field_values(spec: Noise3DSpec, region=None) -> np.ndarray:
    """The raw fractal noise block ``(D, H, W)`` float64 of a validated spec."""
    from ..kernels.noise import noise_grid

    return noise_grid(spec.noise, spec.size, plan_for(spec), spec.fractal, region)


def material_profile(spec: Noise3DSpec, raw: np.ndarray, coords) -> np.ndarray:
    """Wood or marble profile (before stretching) from raw noise at tile coordinates."""
    from ..kernels import materials

    normalised = raw / noise_bound(spec)
    distortion = spec.distortion or materials.DEFAULT_DISTORTION[spec.material]
    if spec.material == "wood":
        return materials.wood_field(normalised, coords, spec.rings, distortion)
    return materials.marble_field(normalised, coords, spec.stripes, distortion)


def _colour(spec, profile, channels):
    from ..kernels import materials

    if channels == 1:
        return profile[..., None]
    rgb = materials.apply_ramp(profile, spec.ramp or materials.DEFAULT_RAMPS[spec.material])
    return np.concatenate([rgb, np.ones(rgb.shape[:-1] + (1,))], axis=-1)


def evaluate(spec: Noise3DSpec, coords: np.ndarray) -> np.ndarray:
    """The baked texel values as an analytic function of tile coordinates.

    The preview's CPU reference: the noise is evaluated exactly at each point (not
    read from a volume); materials use the stretch range of the full tile bake.

    Parameters
    ----------
    spec : Noise3DSpec
        Validated spec.
    coords : numpy.ndarray
        ``(M, 3)`` tile fractions (x, y, z); any real value (the tile repeats).

    Returns
    -------
    numpy.ndarray
        ``(M, C)`` values in the baked texture's representation.
    """
    from ..kernels.noise import noise_at

    coords = np.mod(np.asarray(coords, float), 1.0)
    raw = noise_at(spec.noise, coords * np.array(spec.period, float), plan_for(spec), spec.lacunarity, spec.fractal)
    channels = 1 if value_format(output_format(spec)) in ("r8", "r16", "r16f", "r32f") else 4
    if spec.material == "raw":
        if value_format(output_format(spec)) in ("r8", "r16", "rgba8", "rgba8-srgb"):
            bound = noise_bound(spec)
            value = 0.5 + 0.5 * raw / bound if spec.fractal in ("none", "fbm") else raw / bound
        else:
            value = raw
        value = value[:, None]
        return np.concatenate([np.repeat(value, 3, 1), np.ones_like(value)], 1) if channels == 4 else value
    from ..kernels import materials

    tile = field_values(spec)
    full = material_profile(spec, tile, materials.grid_coordinates(materials.tile_coordinates(spec.size)))
    profile = material_profile(spec, raw, (coords[:, 0], coords[:, 1], coords[:, 2]))
    return _colour(spec, materials.stretch(profile, float(full.min()), float(full.max())), channels)


#: Values (voxels times channels) a slab of the volume holds while it is baked (4 MiB of
#: float64 noise for one channel).
SLAB_VALUES = 1 << 19


class _Moments:
    """Count, mean and sum of squared deviations, merged slab by slab (Chan et al.)."""

    def __init__(self):
        self.count, self.mean, self.m2 = 0, 0.0, 0.0
        self.low, self.high = np.inf, -np.inf

    def add(self, values: np.ndarray) -> None:
        count = values.size
        mean = float(values.mean())
        m2 = float(np.square(values - mean).sum())
        delta = mean - self.mean
        total = self.count + count
        self.m2 += m2 + delta * delta * self.count * count / total
        self.mean += delta * count / total
        self.count = total
        self.low = min(self.low, float(values.min()))
        self.high = max(self.high, float(values.max()))

    def std(self) -> float:
        return float(np.sqrt(self.m2 / self.count))


def bake(spec: Noise3DSpec, region=None, store=None):
    """Bake a validated spec into a volume Texture.

    The volume is made a slab of z slices at a time, so nothing of its size is held in
    float64; with ``store`` its level is kept in the storage format alone.

    Parameters
    ----------
    spec : Noise3DSpec
        Validated options.
    region : tuple, optional
        ``((x0, y0, z0), (w, h, d))`` block of the tile (raw material: equal to the
        same block of the full bake).
    store : tuple, optional
        ``(format_name, encode)``: ``encode(values)`` turns a float32 slab into that format's
        components and an object with ``clamped`` and ``negative`` counts.  The level is then a
        :class:`~texbake.texture.StoredLevel` (the writer's encoder, a slab at a time; mips below
        it stay float32).

    Returns
    -------
    texture : Texture
        ``volume`` texture in storage representation.
    facts : dict
        min/max/mean/std of the raw field, bound, normalisation.
    """
    from ..errors import BakeError
    from ..kernels import materials, mips
    from ..texture import StoredLevel, all_finite, full_chain_length

    fmt = output_format(spec)
    start = region[0] if region else (0, 0, 0)
    count = region[1] if region else spec.size
    voxels = int(np.prod(count))
    channels = 1 if value_format(fmt) in ("r8", "r16", "r16f", "r32f") else 4
    slab_voxels = max(1, SLAB_VALUES // channels)
    slab_bytes = min(voxels, slab_voxels) * 8 * (3 + channels)
    shape = (int(count[2]), int(count[1]), int(count[0]), channels)
    streamed = spec.mips and mips.streams_in_slabs(shape)
    if not spec.mips:
        level_bytes = voxels * 4 * channels
    elif streamed:
        # level 0, then level 1 in float64 and the float32 levels below it
        level_bytes = voxels * 4 * channels * (1 + 2 / 8 + 1 / 7)
    else:
        # float64 level 0, its float32 copy and the float64 chain
        level_bytes = voxels * 4 * channels * (2 + 1 + 2 * 8 / 7)
    profile_bytes = voxels * 8 if spec.material != "raw" else 0
    check_memory(int(slab_bytes + level_bytes + profile_bytes), parse_memory(spec.max_memory),
                 f"a {count[0]}x{count[1]}x{count[2]} volume")
    bound = noise_bound(spec)
    depth = int(count[2])
    # slabs of at most a sixteenth of the volume too, so small volumes stay within their bound
    step = max(1, min(slab_voxels, voxels // 16) // (int(count[0]) * int(count[1])))
    if streamed:
        step = max(2, step // 2 * 2)  # whole pairs of slices: each parent's children in one slab
    slabs = [(z, min(depth, z + step)) for z in range(0, depth, step)]
    moments = _Moments()

    def raw_slab(z0, z1, counted=True):
        raw = field_values(spec, ((start[0], start[1], start[2] + z0), (count[0], count[1], z1 - z0)))
        if counted:
            moments.add(raw)
        return raw

    if spec.material == "raw":
        unorm = value_format(fmt) in ("r8", "r16", "rgba8", "rgba8-srgb")
        if not unorm:
            normalisation = "none (raw)"
        elif spec.fractal in ("none", "fbm"):
            normalisation = "0.5 + 0.5 * v / bound"
        else:
            normalisation = "v / bound"

        def slab_values(z0, z1, counted=True):
            raw = raw_slab(z0, z1, counted)
            if not unorm:
                values = raw
            elif spec.fractal in ("none", "fbm"):
                values = 0.5 + 0.5 * raw / bound
            else:
                values = raw / bound
            block = values[..., None]
            if channels == 4:
                block = np.concatenate([np.repeat(block, 3, axis=-1), np.ones_like(block)], axis=-1)
            return block

        colorspace, semantic = "linear", "data"
    else:
        # the ramp spans the whole tile's profile range: every slab's profile first, then colours;
        # each slab's profile goes once it is coloured
        profiles = {}
        for z0, z1 in slabs:
            coords = materials.grid_coordinates(materials.tile_coordinates(
                spec.size, (start[0], start[1], start[2] + z0), (count[0], count[1], z1 - z0)))
            profiles[z0] = material_profile(spec, raw_slab(z0, z1), coords)
        low = min(float(profile.min()) for profile in profiles.values())
        high = max(float(profile.max()) for profile in profiles.values())
        last_slab = slabs[-1][0]

        def slab_values(z0, z1, counted=True):
            if z0 == depth - 1 and z1 == depth and z0 != last_slab:
                profile = profiles[last_slab][-1:]  # the wrap-around neighbour of the first slab
            else:
                profile = profiles.pop(z0)
            return _colour(spec, materials.stretch(profile, low, high), channels)

        normalisation = "material field stretched to the ramp"
        colorspace, semantic = "srgb", "color"
    if spec.mips and not streamed:
        # the mip chain filters the float64 values, not their float32 roundings
        block = np.empty(shape)
        for z0, z1 in slabs:
            block[z0:z1] = slab_values(z0, z1)
        levels = mips.volume_mip_chain(block, wrap=True)
    else:
        # level 0 a slab at a time, float32 or stored, and (with mips) level 1 from the same slabs
        halver = mips.WrapHalver(shape, np.asarray(slab_values(depth - 1, depth, False), np.float64)) \
            if streamed else None
        if store is None:
            level = np.empty(shape, np.float32)
        else:
            store_format, encode = store
            data = None
            clamped = negative = 0
        for z0, z1 in slabs:
            values = slab_values(z0, z1)
            if halver is not None:
                halver.add(np.asarray(values, np.float64))
            if store is None:
                level[z0:z1] = values
                continue
            values = np.ascontiguousarray(values, dtype=np.float32)
            if not all_finite(values):
                raise BakeError(f"mip level 0 holds {int((~np.isfinite(values)).sum())} NaN/Inf values")
            part, stats = encode(values)
            if data is None:
                data = np.empty((depth,) + part.shape[1:], part.dtype)
            data[z0:z1] = part
            clamped += stats.clamped
            negative += stats.negative
        levels = [level if store is None else StoredLevel(data, store_format, shape, clamped, negative)]
        if halver is not None:
            levels += mips.wrap_chain_below(halver.finish(), full_chain_length(*shape[:3]))
    facts = {"noise": spec.noise, "fractal": spec.fractal, "octaves": spec.octaves, "material": spec.material,
             "min": moments.low, "max": moments.high, "mean": moments.mean, "std": moments.std(), "bound": bound,
             "normalisation": normalisation}
    metadata = {
        "noise": spec.noise, "fractal": spec.fractal, "octaves": str(spec.octaves),
        "lacunarity": str(spec.lacunarity), "gain": repr(float(spec.gain)), "seed": str(spec.seed),
        "period": ",".join(map(str, spec.period)), "offset": ",".join(map(str, spec.offset)),
        "material": spec.material, "bound": repr(bound), "normalisation": normalisation,
        "sampling": "voxel centres (n + 0.5) P / N, wrap S T R",
    }
    return Texture("volume", levels, semantic=semantic, colorspace=colorspace, metadata=metadata), facts
