"""The ``texbake`` command line: a table of commands that turn options into Specs.

No maths lives here.  Option names are the Spec field names (``--allow-aspect`` is
``allow_aspect``); options left out take the Spec's defaults, so a YAML asset and
a CLI call with the same values bake the same bytes.  Heavy modules (numba,
OpenImageIO, OpenEXR, moderngl) are imported inside the commands.

Exit codes: 0 success, 1 bake/check failed, 2 usage, 3 config, 4 input/output.
"""

from __future__ import annotations

import json
import sys
import traceback

import click

from . import __version__
from .errors import EXIT_FAILED, TexbakeError


class _State:
    debug = False


def _fail(exc: BaseException) -> None:
    if isinstance(exc, TexbakeError):
        click.echo(f"texbake: error: {exc.message}", err=True)
        code = exc.exit_code
    else:
        click.echo(f"texbake: internal error: {type(exc).__name__}: {exc} (rerun with --debug for details)", err=True)
        code = EXIT_FAILED
    if _State.debug:
        traceback.print_exception(exc)
    sys.exit(code)


def _guarded(func):
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException, SystemExit):
            raise
        except KeyboardInterrupt:
            click.echo("texbake: interrupted; outputs already written are kept, nothing half-written", err=True)
            sys.exit(130)
        except Exception as exc:  # every failure becomes one line and an exit code
            _fail(exc)

    return wrapper


def _emit(report: dict, as_json: bool) -> None:
    click.echo(f"texbake: {report.get('summary', 'done')} -> {report.get('output', '')} "
               f"({report.get('timings', {}).get('total', 0.0):.2f} s)", err=True)
    if as_json:
        click.echo(json.dumps(report, indent=2, sort_keys=True, default=str))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="texbake")
@click.option("--debug", is_flag=True, help="Show tracebacks for errors.")
def main(debug: bool) -> None:
    """Bake cube maps, tileable 3D noise, normal and displacement maps.

    Exit codes: 0 success (also "up to date"), 1 a bake or check failed,
    2 usage error, 3 configuration error, 4 input/output error.
    """
    _State.debug = debug


def _options_to_spec(spec_name: str, options: dict):
    from .bakers.common import spec_from_mapping
    from .bakers import spec_class

    return spec_from_mapping(spec_class(spec_name), options)


@main.command()
@click.argument("input", type=click.Path(dir_okay=True, readable=False))
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .ktx2 (cube, mips) or .exr (envmap=cube).")
@click.option("--size", type=str, default=None, help="Face size N (default: power of two nearest W/pi).")
@click.option("--filter", "filter_", type=str, default=None, help="nearest | bilinear | area (default area).")
@click.option("--latlong", type=str, default=None, help="Lat-long preset: openexr (default) | gltf | cmft.")
@click.option("--yaw", type=str, default=None, help="Turn the environment about +Y by DEG degrees.")
@click.option("--mips/--no-mips", default=None, help="Full seamless mip chain (KTX2 only; default on).")
@click.option("--format", "format_", type=str, default=None, help="rgba16f (default) | rgba32f | rgb9e5 | b10g11r11.")
@click.option("--overflow", type=str, default=None, help="clamp (default, counted) | error for out-of-range values.")
@click.option("--nonfinite", type=str, default=None, help="error (default) | zero for NaN/Inf input pixels.")
@click.option("--allow-aspect", is_flag=True, default=None, help="Accept a panorama that is not 2:1.")
@click.option("--max-memory", type=str, default=None, help="Memory budget, e.g. 8G (default).")
@click.option("--ktx-metadata", is_flag=True, default=None, help="Write texbake.* keys into KTX2 (a ktx validate warning).")
@click.option("--zstd", type=str, default=None, help="Zstandard supercompression level for KTX2 (1-22; default none).")
@click.option("--specular", type=click.Choice(["none", "ggx"]), default=None,
              help="ggx: level l holds the GGX-prefiltered radiance for roughness l/(levels-1) (default none).")
@click.option("--min-face", type=str, default=None, metavar="N", help="Smallest face of the GGX chain (default 16).")
@click.option("--estimator", type=click.Choice(["adaptive", "sampled"]), default=None,
              help="GGX estimator: adaptive convolution (default) or filtered importance sampling.")
@click.option("--samples", type=str, default=None, metavar="N", help="Samples per texel of --estimator sampled (default 1024).")
@click.option("--sh", type=click.Path(), default=None, help="Also write SH9 radiance and irradiance coefficients (.json).")
@click.option("--irradiance", type=click.Path(), default=None, help="Also write the irradiance / pi cube (.ktx2).")
@click.option("--irradiance-size", type=str, default=None, metavar="N", help="Face size of --irradiance (default 32).")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def cube(input, output, size, filter_, latlong, yaw, mips, format_, overflow, nonfinite, allow_aspect, max_memory,
         ktx_metadata, zstd, specular, min_face, estimator, samples, sh, irradiance, irradiance_size, as_json):
    """Equirectangular HDR panorama INPUT -> cube map (and its image-based-lighting set)."""
    from .pipeline import run_asset

    spec = _options_to_spec("cube", dict(input=input, size=size, filter=filter_, latlong=latlong, yaw=yaw, mips=mips,
                                         format=format_, overflow=overflow, nonfinite=nonfinite,
                                         allow_aspect=allow_aspect, max_memory=max_memory, ktx_metadata=ktx_metadata,
                                         zstd=zstd, specular=specular, min_face=min_face, estimator=estimator,
                                         samples=samples, sh=sh, irradiance=irradiance,
                                         irradiance_size=irradiance_size))
    _emit(run_asset("cube", spec, output), as_json)


@main.command()
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .ktx2 (3D texture) or .exr (slice stack).")
@click.option("--noise", type=str, default=None, help="perlin (default) | simplex.")
@click.option("--size", type=str, default=None, help="N or X,Y,Z voxels (default 64).")
@click.option("--period", type=str, default=None, help="Lattice cells per tile, P or PX,PY,PZ (default 4).")
@click.option("--fractal", type=str, default=None, help="none | fbm (default) | turbulence | ridged.")
@click.option("--octaves", type=str, default=None, help="Octave count (default 4).")
@click.option("--lacunarity", type=str, default=None, help="Integer frequency ratio between octaves (default 2).")
@click.option("--gain", type=str, default=None, help="Amplitude ratio between octaves (default 0.5).")
@click.option("--seed", type=str, default=None, help="Any 64-bit integer (default 0).")
@click.option("--offset", type=str, default=None, help="Integer lattice offset X,Y,Z (default 0,0,0).")
@click.option("--material", type=str, default=None, help="raw (default) | wood | marble.")
@click.option("--format", "format_", type=str, default=None, help="r8|r16|r16f|r32f|rgba8|rgba8-srgb|rgba16f.")
@click.option("--mips/--no-mips", default=None, help="Wrap-around 3D mip chain (KTX2 only; default off).")
@click.option("--max-memory", type=str, default=None, help="Memory budget, e.g. 8G (default).")
@click.option("--ktx-metadata", is_flag=True, default=None, help="Write texbake.* keys into KTX2.")
@click.option("--zstd", type=str, default=None, help="Zstandard supercompression level for KTX2 (1-22; default none).")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def noise3d(output, noise, size, period, fractal, octaves, lacunarity, gain, seed, offset, material, format_, mips,
            max_memory, ktx_metadata, zstd, as_json):
    """Tileable 3D Perlin/simplex noise volume, or wood/marble built from it."""
    from .pipeline import run_asset

    spec = _options_to_spec("noise3d", dict(noise=noise, size=size, period=period, fractal=fractal, octaves=octaves,
                                            lacunarity=lacunarity, gain=gain, seed=seed, offset=offset,
                                            material=material, format=format_, mips=mips, max_memory=max_memory,
                                            ktx_metadata=ktx_metadata, zstd=zstd))
    _emit(run_asset("noise3d", spec, output), as_json)


@main.command()
@click.argument("height", type=click.Path(dir_okay=True, readable=False))
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .png (8/16-bit), .exr or .ktx2.")
@click.option("--kernel", type=str, default=None, help="central | sobel (default) | scharr | prewitt.")
@click.option("--strength", type=str, default=None, help="Height units per texel (default 1).")
@click.option("--height-range", type=str, default=None, help="World units of height value 1.0 (with --world-size).")
@click.option("--world-size", type=str, default=None, help="World units the texture spans (with --height-range).")
@click.option("--convention", type=str, default=None, help="opengl (default, +Y up) | directx (+Y down).")
@click.option("--wrap/--clamp", default=None, help="Tileable borders (default) or clamped.")
@click.option("--invert", is_flag=True, default=None, help="The input is depth, not height.")
@click.option("--format", "format_", type=str, default=None, help="rgba8 (default) | rgba16 | rgba16f | rgba32f | rg8 | rg16f.")
@click.option("--mips/--no-mips", default=None, help="Renormalised mip chain (KTX2 only; default off).")
@click.option("--mip-length-alpha", is_flag=True, default=None, help="Keep |average normal| in alpha (Toksvig).")
@click.option("--displacement", "displacement_out", type=click.Path(), default=None, help="Also write the displacement map here.")
@click.option("--midlevel", type=str, default=None, help="Height that does not move (default 0.5).")
@click.option("--scale", type=str, default=None, help="Displacement scale (default 1).")
@click.option("--disp-format", type=str, default=None, help="r16f (default) | r32f | r16.")
@click.option("--overflow", type=str, default=None, help="clamp (default) | error for displacement beyond the format's range.")
@click.option("--max-memory", type=str, default=None, help="Memory budget, e.g. 8G (default).")
@click.option("--ktx-metadata", is_flag=True, default=None, help="Write texbake.* keys into KTX2.")
@click.option("--zstd", type=str, default=None, help="Zstandard supercompression level for KTX2 (1-22; default none).")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def normalmap(height, output, kernel, strength, height_range, world_size, convention, wrap, invert, format_, mips,
              mip_length_alpha, displacement_out, midlevel, scale, disp_format, overflow, max_memory, ktx_metadata, zstd,
              as_json):
    """Height field HEIGHT -> tangent-space normal map (and displacement map)."""
    from .pipeline import run_asset

    spec = _options_to_spec("normalmap", dict(input=height, kernel=kernel, strength=strength,
                                              height_range=height_range, world_size=world_size,
                                              convention=convention, wrap=wrap, invert=invert, format=format_,
                                              mips=mips, mip_length_alpha=mip_length_alpha, midlevel=midlevel,
                                              scale=scale, disp_format=disp_format, overflow=overflow,
                                              max_memory=max_memory, ktx_metadata=ktx_metadata, zstd=zstd))
    _emit(run_asset("normalmap", spec, output, displacement_output=displacement_out), as_json)


@main.command("brdf-lut")
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .ktx2 (rg16f) or .exr (rgba16f).")
@click.option("--size", type=str, default=None, metavar="N", help="Width and height (default 128).")
@click.option("--samples", type=str, default=None, metavar="N", help="GGX samples per texel (default 4096).")
@click.option("--format", "format_", type=click.Choice(["rg16f", "rgba16f", "rgba32f"]), default=None,
              help="Storage format (default rg16f; EXR files get rgba16f).")
@click.option("--ktx-metadata", is_flag=True, default=None, help="Write texbake.* keys into KTX2 (a ktx validate warning).")
@click.option("--zstd", type=str, default=None, help="Zstandard supercompression level for KTX2 (1-22; default none).")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def brdf_lut(output, size, samples, format_, ktx_metadata, zstd, as_json):
    """The split-sum BRDF table: (A, B) at (NdotV, roughness), for F0 A + B."""
    from .pipeline import run_asset

    spec = _options_to_spec("brdf_lut", dict(size=size, samples=samples, format=format_, ktx_metadata=ktx_metadata,
                                             zstd=zstd))
    _emit(run_asset("brdf_lut", spec, output), as_json)


@main.command()
@click.argument("file", type=click.Path(dir_okay=True, readable=False))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@_guarded
def inspect(file, as_json):
    """Summarise a KTX2/EXR/PNG file texbake wrote; exit 4 if it fails validation."""
    from .formats import describe_file

    summary = describe_file(file)
    if as_json:
        click.echo(json.dumps(summary, indent=2, sort_keys=True))
    else:
        for key, value in summary.items():
            click.echo(f"{key:>14}: {value}")


@main.command()
@click.argument("scene", type=click.Path(dir_okay=True, readable=False))
@click.option("-j", "--jobs", type=click.IntRange(1, 64), default=1, help="Bake assets in N parallel processes.")
@click.option("--dry-run", is_flag=True, help="Print the plan; write nothing.")
@click.option("--force", is_flag=True, help="Re-bake even up-to-date assets.")
@click.option("--all", "all_assets", is_flag=True, help="Bake every asset, not only those effects use.")
@click.option("-q", "--quiet", is_flag=True, help="No progress output.")
@click.option("-v", "--verbose", is_flag=True, help="Say why each asset is baked or skipped.")
@click.option("--no-wait", is_flag=True, help="Fail instead of waiting when another bake holds the output folder.")
@click.option("--json", "as_json", is_flag=True, help="Print the manifest (or plan) as JSON on stdout.")
@_guarded
def bake(scene, jobs, dry_run, force, all_assets, quiet, verbose, no_wait, as_json):
    """Bake what the effects of SCENE.yaml need; skip what is up to date."""
    from .pipeline import bake_scene
    from .scene import load_scene

    loaded = load_scene(scene)
    tty = sys.stderr.isatty()
    counter = {"done": 0}
    total = len(loaded.assets)

    def progress(name, status, detail):
        counter["done"] += 1
        if quiet or dry_run:
            return
        line = f"[{counter['done']}/{total}] {status:<10} {name}"
        if verbose or status in ("failed", "baked"):
            line += f": {detail}"
        if tty:
            click.echo("\r\033[K" + line, err=True, nl=status == "failed" or counter["done"] == total or verbose)
        else:
            click.echo(line, err=True)

    manifest, code = bake_scene(loaded, jobs=jobs, dry_run=dry_run, force=force, all_assets=all_assets,
                                progress=progress, wait=not no_wait, notify=lambda line: click.echo(line, err=True))
    if dry_run:
        if as_json:
            click.echo(json.dumps(manifest, indent=2, sort_keys=True))
        else:
            for name, record in manifest["assets"].items():
                where = f" -> {', '.join(record['files'])}" if record["files"] else ""
                click.echo(f"{record['status']:<11} {name} ({record['type']}){where}: {record['reason']}")
    elif as_json:
        click.echo(json.dumps(manifest, indent=2, sort_keys=True))
    if code:
        failed = [n for n, r in manifest["assets"].items() if r["status"] == "failed"]
        for name in failed:
            click.echo(f"texbake: error: asset {name}: {manifest['assets'][name]['error']}", err=True)
    sys.exit(code)


def _pair(text: str, kind, option: str):
    try:
        first, second = text.lower().split("x")
        return kind(first), kind(second)
    except ValueError:
        raise click.BadParameter(f"expected AxB, got {text!r}", param_hint=option) from None


@main.command()
@click.argument("scene", required=False, type=click.Path(dir_okay=True, readable=False))
@click.option("-o", "--output", "output_dir", type=click.Path(), default=None,
              help="Result folder (default <scene output>/preview).")
@click.option("--size", default=None, help="Render size WxH (default from the scene, else 256x256).")
@click.option("--check/--no-check", default=True, help="Exit 1 when a check fails (default on).")
@click.option("--cube", type=click.Path(), help="Ad hoc: envmap effect on this cube map.")
@click.option("--volume", type=click.Path(), help="Ad hoc: solid effect on this 3D texture.")
@click.option("--normal", type=click.Path(), help="Ad hoc: bump effect on this normal map.")
@click.option("--displacement", type=click.Path(), help="Ad hoc: displacement effect (needs --normal).")
@click.option("--lattice", help="Ad hoc: lattice effect, REPEATxREPEAT:BARxBAR (e.g. 8x8:0.5x0.5).")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@_guarded
def preview(scene, output_dir, size, check, cube, volume, normal, displacement, lattice, as_json):
    """Render the effects of SCENE.yaml (or ad hoc files) with OpenGL and check each render."""
    from .errors import ConfigError
    from .preview.run import EffectJob, jobs_from_scene, run_preview

    adhoc = any((cube, volume, normal, displacement, lattice))
    render_size = (256, 256)
    if scene and adhoc:
        raise ConfigError("preview: give a scene file or ad hoc asset flags, not both")
    if scene:
        from .scene import load_scene

        loaded = load_scene(scene)
        jobs = jobs_from_scene(loaded)
        render_size = loaded.preview_size
        output_dir = output_dir or str(loaded.output / "preview")
    elif adhoc:
        if not output_dir:
            raise ConfigError("preview: -o DIR is required with ad hoc asset flags")
        jobs = []
        if cube:
            jobs.append(EffectJob("envmap", {"roughness": 0.0}, {"asset": cube}))
        if lattice:
            from .scene import validate_effect

            repeat_text, _, bar_text = lattice.partition(":")
            params = {"repeat": list(_pair(repeat_text, int, "--lattice")),
                      "bar": list(_pair(bar_text or "0.5x0.5", float, "--lattice"))}
            jobs.append(EffectJob("lattice", validate_effect("lattice", params, "--lattice")))
        if volume:
            jobs.append(EffectJob("solid", {"scale": 1.0}, {"asset": volume}))
        if normal:
            jobs.append(EffectJob("bump", {}, {"asset": normal}))
        if displacement:
            if not normal:
                raise ConfigError("preview: --displacement needs --normal (the map that shades it)")
            jobs.append(EffectJob("displacement", {}, {"asset": normal, "displacement": displacement}))
    else:
        raise ConfigError("preview: give a scene file or at least one of --cube, --volume, --normal, --displacement, --lattice")
    if size:
        render_size = _pair(size, int, "--size")
        if not all(16 <= v <= 4096 for v in render_size):
            raise ConfigError(f"size: expected WxH from 16 to 4096, got {size!r}")
    report, code = run_preview(jobs, output_dir, render_size, check)
    for entry in report["effects"]:
        label = entry["image"][:-4]
        if entry["status"] == "unchecked":
            click.echo(f"texbake: {label:<20} unchecked  ({entry['reason']}), {entry['render_seconds']:.2f} s", err=True)
            continue
        verdict = "pass" if entry["status"] == "pass" else "FAIL"
        click.echo(f"texbake: {label:<20} {verdict}  mean error {entry.get('mean_error', float('nan')):.4g} "
                   f"(tolerance {entry.get('tolerance', float('nan')):.3g}) over {entry.get('pixels', 0)} pixels, "
                   f"{entry['render_seconds']:.2f} s", err=True)
    click.echo(f"texbake: preview -> {output_dir} ({report['renderer']})", err=True)
    if as_json:
        click.echo(json.dumps(report, indent=2, sort_keys=True))
    sys.exit(code)


@main.command()
@click.option("--quick", is_flag=True, help="Small sizes, no whole-process peer runs (about a minute).")
@click.option("-o", "--output", "output_dir", type=click.Path(), default=None, help="Output folder (default docs/).")
@_guarded
def bench(quick, output_dir):
    """Measure error and time of every quality setting, peers side by side."""
    import importlib.util
    from pathlib import Path

    from .errors import ConfigError

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "accuracy_vs_time.py"
    if not script.is_file():
        raise ConfigError(f"{script}: texbake bench runs from a source checkout (benchmarks/ not found)")
    spec = importlib.util.spec_from_file_location("texbake_accuracy_vs_time", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.run(quick, output_dir)
    click.echo(f"texbake: bench -> {output_dir or script.parents[1] / 'docs'}", err=True)


if __name__ == "__main__":  # pragma: no cover
    main()
