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
        except BrokenPipeError:
            # the reader of stdout went away (``| head``): not an error of texbake's
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            sys.exit(0)
        except Exception as exc:  # every failure becomes one line and an exit code
            _fail(exc)

    return wrapper


def _emit(report: dict, as_json: bool) -> None:
    click.echo(f"texbake: {report.get('summary', 'done')} -> {report.get('output', '')} "
               f"({report.get('timings', {}).get('total', 0.0):.2f} s)", err=True)
    if as_json:
        click.echo(json.dumps(report, indent=2, sort_keys=True, default=str))


def announce_compile(assets, plan=None) -> str | None:
    """On a terminal, say before a first-run compile of ``assets`` (``(asset type, Spec)``
    pairs) that it is coming and about how long (``plan``: ``warmup.ahead_plan``'s, whose
    second process compiles part of it meanwhile); without one, say so where a large input
    compiles what numpy's way stands in for on small ones (``kernels.set_compile_notice``),
    and return that line for worker processes to say in this one's stead."""
    if not sys.stderr.isatty():
        return None
    from .kernels import LARGE_INPUT_NOTICE, assets_cold_modules, first_use_notice, set_compile_notice
    from .warmup import filters_by_area

    if plan is not None:
        notice = first_use_notice(plan.cold, plan.start, plan.area, plan.cold)
    else:
        cold = assets_cold_modules(assets)[1]
        notice = first_use_notice(cold, area=any(filters_by_area(*asset[:2]) for asset in assets), cold=cold)
    if notice:
        click.echo(notice, err=True)
        return None
    set_compile_notice(lambda: click.echo(LARGE_INPUT_NOTICE, err=True))
    return LARGE_INPUT_NOTICE


def first_run(assets):
    """Announce a first-run compile of ``assets`` (``(asset type, Spec, output)``, in the order
    they are baked) and return the context that compiles their later kernels meanwhile."""
    from .warmup import ahead_plan, compiling_ahead

    plan = ahead_plan(assets)
    announce_compile(assets, plan)
    # on a terminal its user is back at the prompt while that process finishes its kernels
    return compiling_ahead(assets, plan, finish=sys.stderr.isatty())


class _Commands(click.Group):
    """The command table; the baker commands load their Specs (and numpy) only when used.

    Their options are generated from the Spec fields (:mod:`texbake.cli_bakers`), so
    ``texbake --help`` lists them from the short help below without importing them.
    """

    LAZY = {"cube": "HDR panorama -> cube map, GGX chain, SH9, irradiance.",
            "noise3d": "Tileable 3D Perlin/simplex noise, wood or marble.",
            "normalmap": "Height field -> normal map (and displacement map).",
            "brdf-lut": "The split-sum BRDF table (A, B) for F0 A + B."}

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self.LAZY))

    def get_command(self, ctx, name):
        if name in self.LAZY and name not in self.commands:
            from . import cli_bakers

            self.add_command(getattr(cli_bakers, name.replace("-", "_")), name)
        return super().get_command(ctx, name)

    def format_commands(self, ctx, formatter):
        rows = []
        for name in self.list_commands(ctx):
            if name in self.LAZY and name not in self.commands:
                rows.append((name, self.LAZY[name]))
            else:
                command = self.get_command(ctx, name)
                if command is not None and not command.hidden:
                    rows.append((name, command.get_short_help_str(formatter.width - 6 - max(map(len, self.LAZY)))))
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=_Commands, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="texbake")
@click.option("--debug", is_flag=True, help="Show tracebacks for errors.")
def main(debug: bool) -> None:
    """Bake cube maps, tileable 3D noise, normal and displacement maps.

    Exit codes: 0 success (also "up to date"), 1 a bake or check failed,
    2 usage error, 3 configuration error, 4 input/output error.
    """
    _State.debug = debug


@main.command()
@_guarded
def warmup():
    """Compile every kernel into numba's cache now (e.g. RUN texbake warmup in a Dockerfile)."""
    import os
    import time

    from .kernels import ASSET_KERNELS, cold_modules
    from .warmup import warm_up

    cold = cold_modules(sorted({m for modules in ASSET_KERNELS.values() for m in modules} | {"ggx", "halves"}))
    click.echo(f"texbake: warmup: compiling {', '.join(cold)} (a one-time cost; cached in "
               f"{os.environ.get('NUMBA_CACHE_DIR')})" if cold else "texbake: warmup: every kernel module is cached; "
               "checking each specialisation", err=True)
    start = time.perf_counter()
    warm_up(lambda line: click.echo(line, err=True))
    click.echo(f"texbake: warmup done in {time.perf_counter() - start:.1f} s", err=True)


@main.command()
@click.argument("file", type=click.Path(dir_okay=True, readable=False))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("--against", metavar="REFERENCE", type=click.Path(dir_okay=True, readable=False),
              help="Also print FILE's error against REFERENCE (e.g. the uncompressed bake of the same asset).")
@_guarded
def inspect(file, as_json, against):
    """Summarise a KTX2/EXR/PNG file texbake wrote; exit 4 if it fails validation.

    Block-compressed files are decoded with an independent decoder (see the
    summary's ``decoder``), so the figures describe what a GPU will sample.
    """
    from .formats import describe_file

    summary = describe_file(file)
    if against:
        from .formats import read_texture
        from .formats.compare import compare_textures

        describe_file(against)
        summary["against"] = dict(compare_textures(read_texture(file), read_texture(against)), file=str(against))
    if as_json:
        click.echo(json.dumps(summary, indent=2, sort_keys=True))
        return
    comparison = summary.pop("against", None)
    for key, value in summary.items():
        click.echo(f"{key:>14}: {value}")
    if comparison:
        click.echo(f"{'against':>14}: {comparison['file']} ({comparison['metric']})")
        for index, level in enumerate(comparison["levels"]):
            figures = ", ".join(f"{name.replace('_', ' ')} {value:.4g}" for name, value in level.items())
            click.echo(f"{'level ' + str(index):>14}: {figures}")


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
@click.option("--scheduler", metavar="ADDRESS",
              help="Bake on a Dask cluster: tcp://HOST:8786, or local[:N] for N local worker processes "
                   "(needs texbake[cluster]).")
@click.option("--connect-timeout", type=click.FloatRange(0.1, 3600), default=10.0, show_default=True,
              help="Seconds to reach the --scheduler and see a worker.")
@_guarded
def bake(scene, jobs, dry_run, force, all_assets, quiet, verbose, no_wait, as_json, scheduler, connect_timeout):
    """Bake what the effects of SCENE.yaml need; skip what is up to date."""
    from .executors import cluster_executor
    from .pipeline import bake_scene
    from .scene import load_scene

    if scheduler and jobs != 1:
        raise click.UsageError("-j and --scheduler exclude each other: -j runs on this machine, --scheduler on the "
                               "cluster's workers")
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

    import contextlib

    ahead = contextlib.nullcontext()
    later_notice = None
    if not dry_run and not scheduler:
        if jobs == 1:
            from .scene import plan_scene

            # the specs as the plan bakes them (a GGX chain added for an ibl effect, mips dropped, ...)
            ahead = first_run([(planned.entry.type, planned.spec, planned.entry.file)
                               for planned in plan_scene(loaded, all_assets) if planned.action == "bake"])
        else:
            # -j's workers compile; they say it for a large input (the parent's notice never fires)
            later_notice = announce_compile([(entry.type, entry.spec) for entry in loaded.assets.values()])

    def notify(line):
        click.echo(line, err=True)

    explain = notify if verbose else None
    with ahead, cluster_executor(scheduler, connect_timeout, dry_run, notify, explain) as running:
        manifest, code = bake_scene(loaded, jobs=jobs, dry_run=dry_run, force=force, all_assets=all_assets,
                                    progress=progress, wait=not no_wait, notify=notify, explain=explain,
                                    executor=running, compile_notice=later_notice)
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
@click.option("--web", "web_dir", type=click.Path(file_okay=False),
              help="Instead: write a static three.js page of the scene's baked files into DIR (serve it over HTTP).")
@click.option("--three", type=click.Path(file_okay=False),
              help="With --web: the three.js package folder (default ./node_modules/three or $TEXBAKE_THREE).")
@_guarded
def preview(scene, output_dir, size, check, cube, volume, normal, displacement, lattice, as_json, web_dir, three):
    """Render the effects of SCENE.yaml (or ad hoc files) with OpenGL and check each render."""
    from .errors import ConfigError
    from .preview.run import EffectJob, jobs_from_scene, run_preview

    adhoc = any((cube, volume, normal, displacement, lattice))
    if web_dir:
        if not scene or adhoc:
            raise ConfigError("preview --web: give a scene file (ad hoc flags are for the OpenGL preview)")
        from .preview.web import write_web
        from .scene import load_scene

        write_web(load_scene(scene), web_dir, three, notify=lambda line: click.echo(line, err=True))
        click.echo(f"texbake: web page -> {web_dir}/index.html (serve the folder, e.g. python -m http.server -d "
                   f"{web_dir})", err=True)
        return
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
        if "mean_error" not in entry:
            click.echo(f"texbake: {label:<20} {verdict}  {entry.get('reason', 'no error measured')}, "
                       f"{entry['render_seconds']:.2f} s", err=True)
            continue
        click.echo(f"texbake: {label:<20} {verdict}  mean error {entry.get('mean_error', float('nan')):.4g} "
                   f"(tolerance {entry.get('tolerance', float('nan')):.3g}) over {entry.get('pixels', 0)} pixels, "
                   f"{entry['render_seconds']:.2f} s", err=True)
    click.echo(f"texbake: preview -> {output_dir} ({report['renderer']})", err=True)
    if as_json:
        click.echo(json.dumps(report, indent=2, sort_keys=True))
    sys.exit(code)


@main.command()
@click.option("--quick", is_flag=True, help="Small sizes: a smoke run (its times do not rank the methods).")
@click.option("-o", "--output-dir", type=click.Path(file_okay=False), default=None,
              help="Where the report goes [default: ./texbake-bench, or ~/.cache/texbake/bench when the working "
                   "folder is in the source checkout].")
@click.option("--update-docs", is_flag=True, help="Write docs/ and the README summary in the source checkout "
                                                  "(maintainers) instead of --output-dir.")
@click.option("--section", "sections", multiple=True,
              type=click.Choice(["cube", "ibl", "noise", "normalmap", "blocks", "preview", "cluster"]),
              help="Only this section (repeatable); the previous full report in the output keeps the others.")
@_guarded
def bench(quick, output_dir, update_docs, sections):
    """Measure error and time of every quality setting, peers side by side."""
    from . import bench as bench_module

    if output_dir is None:
        output_dir = bench_module.default_output_dir()
    bench_module.run(quick, output_dir, update_docs, list(sections) or None)
    where = bench_module.source_checkout() / "docs" if update_docs else output_dir
    click.echo(f"texbake: bench -> {where}", err=True)


def run() -> None:
    """The ``texbake`` console script: ``main``, then an exit without Python's teardown of the
    process's objects, which for numba's compiled code (its LLVM modules and engines, freed
    one by one) took 0.08 s of a warm cube's 0.46 s and 0.15-0.25 s of a first run.  By then
    every output is written, verified and renamed, and the second process compiling ahead has
    been stopped; the streams are flushed and the exit handlers run first.  A process that
    started Dask's machinery (``distributed``: its own threads and processes), or that a
    profiler or tracer watches (``python -m cProfile``, which writes its report after this
    returns), exits as usual."""
    import atexit
    import os

    try:
        main()
        code = 0
    except SystemExit as exit:
        code = exit.code
    if code is None:
        code = 0
    if not isinstance(code, int) or "distributed" in sys.modules or sys.getprofile() or sys.gettrace():
        sys.exit(code)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # the reader went away, or the stream was closed
            pass
    atexit._run_exitfuncs()
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    run()
