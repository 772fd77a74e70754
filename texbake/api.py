"""texbake's Python API: the bakers, the containers, scenes and the preview in-process.

Every function takes the same options as the CLI and the YAML (the Spec fields,
``texbake.cube(pano, filter="bilinear")`` is ``texbake cube --filter bilinear``),
validated by the same code, so a bad option raises the same
:class:`~texbake.errors.ConfigError` naming the field and its choices.  A pipeline
that bakes many assets pays the imports and the kernel loading once.

Inputs are paths, or numpy arrays with their colour space stated
(``colorspace="linear"`` or ``"srgb"``, which is decoded to linear like an 8-bit
PNG).  The bytes :func:`write` produces equal the CLI's for the same options.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from .bakers.ibl import CubeSet as IblSet
from .errors import ConfigError

__all__ = ["cube", "cube_ibl", "noise3d", "normalmap", "displacement", "brdf_lut", "read", "write", "bake",
           "preview", "IblSet", "BakeResult", "PreviewResult", "WriteResult"]


def _spec(asset_type: str, options: dict, **fixed):
    from .bakers import spec_class
    from .bakers.common import spec_from_mapping

    return spec_from_mapping(spec_class(asset_type), dict(options, **fixed))


def _pixels(source, colorspace, role: str, what: str, max_memory: str):
    """(pixels, name) from a path or an array whose colour space is stated."""
    import numpy as np

    from .bakers.common import parse_memory

    if isinstance(source, (str, Path)):
        if colorspace is not None:
            raise ConfigError("colorspace: a file states its own colour space; give colorspace only with arrays")
        from .formats.image import read_image

        pixels, _ = read_image(source, role=role, max_bytes=parse_memory(max_memory))
        return pixels, str(source)
    array = np.asarray(source)
    if colorspace not in ("linear", "srgb"):
        raise ConfigError(f"colorspace: state the colour space of the {what} array: 'linear' or 'srgb', "
                          f"got {colorspace!r}")
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3 or not 1 <= array.shape[2] <= 4:
        raise ConfigError(f"{what}: expected an (H, W) or (H, W, C) array with 1 to 4 channels, got {array.shape}")
    pixels = array.astype(np.float32)
    if colorspace == "srgb" and role == "color":
        from .formats.pixels import srgb_decode

        pixels = srgb_decode(pixels).astype(np.float32)
    return np.ascontiguousarray(pixels), f"<{what} array>"


def cube(panorama, *, colorspace: str | None = None, **options):
    """Bake an equirectangular panorama into a cube map (with its GGX chain if asked).

    Parameters
    ----------
    panorama : str, os.PathLike or numpy.ndarray
        A file, or an ``(H, W, C)`` array.
    colorspace : {'linear', 'srgb'}, optional
        Required with an array.
    **options
        :class:`~texbake.bakers.cube.CubeSpec` fields (``size``, ``filter``,
        ``latlong``, ``yaw``, ``specular``, ...).  ``sh`` and ``irradiance`` belong to
        :func:`cube_ibl`.

    Returns
    -------
    Texture
        KTX-orientation cube: the mip chain, or the GGX chain for ``specular='ggx'``.
    """
    return cube_ibl(panorama, colorspace=colorspace, **options).cube


def cube_ibl(panorama, *, colorspace: str | None = None, sh: bool = False, irradiance: bool = False, **options):
    """A cube map and the image-based-lighting set engines read from it.

    Parameters
    ----------
    panorama : str, os.PathLike or numpy.ndarray
        A file, or an ``(H, W, C)`` array.
    colorspace : {'linear', 'srgb'}, optional
        Required with an array.
    sh : bool
        Compute the SH9 coefficients.
    irradiance : bool
        Compute the irradiance cube (``irradiance_size`` faces).
    **options
        CubeSpec fields.

    Returns
    -------
    IblSet
        :class:`texbake.bakers.ibl.CubeSet`: ``cube``, ``sh``, ``irradiance``, ``report``.
    """
    from . import __version__
    from .bakers import cube as cube_baker
    from .bakers import ibl
    from .pipeline import install_table_store

    for key, value in (("sh", sh), ("irradiance", irradiance)):
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: the Python API returns it; pass {key}=True (cube_ibl) and write it yourself, "
                              f"got {value!r}")
    spec = _spec("cube", options, input=options.get("input", ""))
    pixels, name = _pixels(panorama, colorspace, "color", "panorama", spec.max_memory)
    pano, _ = cube_baker.prepare_panorama(pixels, spec, name)
    install_table_store()
    return ibl.bake_cube_set(spec, pano, __version__, sh=sh, irradiance=irradiance)


def noise3d(**options):
    """A tileable 3D noise volume, or a wood / marble solid texture.

    Parameters
    ----------
    **options
        :class:`~texbake.bakers.noise3d.Noise3DSpec` fields.

    Returns
    -------
    Texture
        ``volume`` texture; ``texture.storage`` is the format the CLI would write.
    """
    from .bakers import noise3d as noise_baker

    spec = _spec("noise3d", options)
    texture, _ = noise_baker.bake(spec)
    texture.storage = noise_baker.output_format(spec)
    return texture


def _from_height(height, colorspace, options, displacement: bool):
    from .bakers import normalmap as normal_baker

    spec = _spec("normalmap", options, input=options.get("input", ""))
    pixels, name = _pixels(height, colorspace, "data", "height", spec.max_memory)
    field = normal_baker.prepare_height(pixels, spec, name)
    if displacement:
        texture, _ = normal_baker.bake_displacement(spec, field)
        texture.storage = spec.disp_format
    else:
        texture, _ = normal_baker.bake(spec, field)
        texture.storage = spec.format
    return texture


def normalmap(height, *, colorspace: str | None = None, **options):
    """A tangent-space normal map from a height field.

    Parameters
    ----------
    height : str, os.PathLike or numpy.ndarray
        A file, or an ``(H, W)`` / ``(H, W, C)`` array of heights.
    colorspace : {'linear', 'srgb'}, optional
        Required with an array (heights are data: ``linear`` is usual).
    **options
        :class:`~texbake.bakers.normalmap.NormalMapSpec` fields.

    Returns
    -------
    Texture
    """
    return _from_height(height, colorspace, options, displacement=False)


def displacement(height, *, colorspace: str | None = None, **options):
    """The displacement map ``(h - midlevel) * scale`` of a height field.

    Parameters
    ----------
    height : str, os.PathLike or numpy.ndarray
        As for :func:`normalmap`.
    colorspace : {'linear', 'srgb'}, optional
        Required with an array.
    **options
        NormalMapSpec fields (``midlevel``, ``scale``, ``disp_format``, ...).

    Returns
    -------
    Texture
    """
    return _from_height(height, colorspace, options, displacement=True)


def brdf_lut(**options):
    """The split-sum BRDF table (see :mod:`texbake.bakers.brdf_lut`).

    Parameters
    ----------
    **options
        ``size``, ``samples``, ``format``.

    Returns
    -------
    Texture
        ``(size, size, 2)``: (A, B), row j = roughness (j + 0.5) / H.
    """
    from .bakers import brdf_lut as lut_baker

    spec = _spec("brdf_lut", options)
    texture = lut_baker.bake(spec, "ktx2")
    texture.storage = spec.format
    return texture


def read(path):
    """Read a KTX2, EXR, PNG or TIFF file texbake wrote (strictly validated).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Texture
    """
    from .formats import read_texture

    return read_texture(path)


@dataclasses.dataclass
class WriteResult:
    """What :func:`write` wrote.

    Attributes
    ----------
    path : pathlib.Path
    format : str
        Storage format.
    sha256 : str
        Digest of the bytes written.
    clamped : int
        Values clamped to the format's range.
    """

    path: Path
    format: str
    sha256: str
    clamped: int


def write(texture, path, format: str | None = None, *, overflow: str = "clamp", zstd: int = 0,
          ktx_metadata: bool = False, quality: str = "normal"):
    """Write a Texture atomically (verified, then renamed); the extension picks the container.

    Parameters
    ----------
    texture : Texture
    path : str or os.PathLike
        ``.ktx2``, ``.exr``, ``.png``, ``.tif``.
    format : str, optional
        Storage format; default the one the baker chose (``texture.storage``).
    overflow : {'clamp', 'error'}
    zstd : int
        KTX2 Zstandard level (0 none).
    ktx_metadata : bool
        texbake keys inside KTX2 (a ``ktx validate`` warning).
    quality : {'fast', 'normal', 'best'}
        Encoder effort for block-compressed formats (``bc7``, ``bc6h``, ``astc-4x4``, ...).

    Returns
    -------
    WriteResult
    """
    from .bakers.common import check_zstd
    from .formats.blocks import check_quality
    from .formats import write_texture
    from .formats.atomic import output_transaction, prepare_output

    format = format or getattr(texture, "storage", None)
    if not format:
        raise ConfigError("format: this texture has no default storage format; pass format=...")
    if overflow not in ("clamp", "error"):
        raise ConfigError(f"overflow: expected one of clamp, error, got {overflow!r}")
    check_zstd(zstd)
    quality = check_quality(quality)
    target = prepare_output(path)
    with output_transaction() as transaction:
        stats = write_texture(texture, target, format, overflow=overflow, zstd_level=zstd, ktx_metadata=ktx_metadata,
                              quality=quality)
    digest = transaction.digests.get(str(target)) or next(iter(transaction.digests.values()), "")
    return WriteResult(Path(target), format, digest, int(stats.clamped))


@dataclasses.dataclass
class BakeResult:
    """What :func:`bake` did.

    Attributes
    ----------
    manifest : dict
        The manifest as written to ``<output>/manifest.json``.
    exit_code : int
        0, or 1 when an asset failed (the CLI's exit code).
    failed : list of str
        Names of the failed assets.
    """

    manifest: dict
    exit_code: int
    failed: list


def _scene(scene):
    from .scene import load_scene

    if isinstance(scene, dict):
        import yaml

        folder = Path(tempfile.mkdtemp(prefix="texbake-scene-"))
        path = folder / "scene.yaml"
        path.write_text(yaml.safe_dump(scene, sort_keys=False))
        try:
            return load_scene(path, base=Path.cwd())
        finally:
            path.unlink()
            folder.rmdir()
    return load_scene(scene)


def bake(scene, *, jobs: int = 1, dry_run: bool = False, force: bool = False, all_assets: bool = False,
         wait: bool = True, scheduler: str | None = None, connect_timeout: float = 10.0):
    """Bake a scene: what its effects need, skipping what is up to date.

    Parameters
    ----------
    scene : str, os.PathLike or dict
        A YAML file, or the same mapping (relative paths then resolve against the
        current directory).
    jobs, dry_run, force, all_assets, wait
        As ``texbake bake -j N --dry-run --force --all --no-wait``.
    scheduler, connect_timeout
        As ``texbake bake --scheduler ADDRESS --connect-timeout S``: bake on a Dask
        cluster (``tcp://HOST:8786``, or ``local[:N]``); needs ``texbake[cluster]``.

    Returns
    -------
    BakeResult
    """
    from .executors import cluster_executor
    from .pipeline import bake_scene

    if scheduler and jobs != 1:
        raise ConfigError("jobs and scheduler exclude each other: jobs runs on this machine, scheduler on a cluster")
    loaded = _scene(scene)
    with cluster_executor(scheduler, connect_timeout, dry_run) as running:
        manifest, code = bake_scene(loaded, jobs=jobs, dry_run=dry_run, force=force, all_assets=all_assets,
                                    wait=wait, executor=running)
    failed = [name for name, record in manifest["assets"].items() if record.get("status") == "failed"]
    return BakeResult(manifest, code, failed)


@dataclasses.dataclass
class PreviewResult:
    """What :func:`preview` rendered and checked.

    Attributes
    ----------
    report : dict
        ``report.json``'s content: per effect files, renderer, errors, status.
    passed : bool
        No check failed (unchecked renders do not fail).
    output_dir : pathlib.Path
    """

    report: dict
    passed: bool
    output_dir: Path


def preview(scene, output_dir, *, size=None):
    """Render and check a scene's effects (needs EGL/GL).

    Parameters
    ----------
    scene : str, os.PathLike or dict
        A baked scene.
    output_dir : str or os.PathLike
        Where the PNGs, ``sheet.png`` and ``report.json`` go.
    size : tuple of int, optional
        Render size; default the scene's.

    Returns
    -------
    PreviewResult
    """
    from .preview.run import jobs_from_scene, run_preview

    loaded = _scene(scene)
    report, _ = run_preview(jobs_from_scene(loaded), output_dir, tuple(size or loaded.preview_size))
    return PreviewResult(report, bool(report["passed"]), Path(output_dir))
