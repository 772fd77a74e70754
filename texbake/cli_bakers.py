"""The baker commands: ``cube``, ``noise3d``, ``normalmap``, ``brdf-lut``.

Their options are generated from the Spec fields (:func:`spec_options`): the flag,
help, choices, metavar and shown default come from one declaration, the same one
that gives the YAML key and the Python API keyword.  Loaded by ``texbake.cli`` only
when one of these commands runs.
"""

from __future__ import annotations

import click

from .cli import _emit, _guarded, first_run


def spec_options(asset_type: str):
    """Click options generated from a Spec's fields: one source for the flag, its
    help, choices, metavar and shown default, the YAML key and the Python keyword.

    Defaults are read from the Spec (the only place a default lives) and shown by
    ``--help``; a default with ``default_text`` (an "auto" that depends on other
    fields, or "none") is passed as None, meaning "the Spec's default".
    """
    import dataclasses

    from .bakers import spec_class

    cls = spec_class(asset_type)

    def decorate(function):
        for spec_field in reversed(dataclasses.fields(cls)):
            meta = spec_field.metadata
            if not meta or not meta.get("cli", True):
                continue
            flag = "--" + spec_field.name.replace("_", "-")
            if spec_field.default is not dataclasses.MISSING:
                default = spec_field.default
            else:
                default = spec_field.default_factory()
            shown = meta.get("default_text")
            if spec_field.type in (bool, "bool"):
                if default:
                    negative = "--clamp" if spec_field.name == "wrap" else "--no-" + spec_field.name.replace("_", "-")
                    decorator = click.option(f"{flag}/{negative}", spec_field.name, default=None,
                                             show_default=shown or "on", help=meta["help"])
                else:
                    decorator = click.option(flag, spec_field.name, is_flag=True, default=None,
                                             show_default=shown or "off", help=meta["help"])
            else:
                if meta.get("choices"):
                    kind = click.Choice(list(meta["choices"]), case_sensitive=False)
                elif meta.get("path"):
                    kind = click.Path()
                else:
                    kind = str
                # the Spec's own default goes through the same validation as a typed value
                decorator = click.option(flag, spec_field.name, type=kind, default=None if shown else default,
                                         metavar=meta.get("metavar"), show_default=shown or True, help=meta["help"])
            function = decorator(function)
        return function

    return decorate


def _bake_one(asset_type: str, options: dict, output, as_json: bool, **extra) -> None:
    """Options -> Spec, the first-run notice, the bake, the summary: every baker command."""
    from .bakers import spec_class
    from .bakers.common import spec_from_mapping
    from .pipeline import run_asset

    spec = spec_from_mapping(spec_class(asset_type), options)
    with first_run([(asset_type, spec, output)]):
        report = run_asset(asset_type, spec, output, **extra)
    _emit(report, as_json)


#: The placeholder for an input's stem in output paths when a command bakes several inputs.
STEM = "{stem}"


def _per_input(inputs, template: str, option: str, default_suffix: str) -> dict:
    """Input -> output path for several inputs: ``template`` holds ``{stem}``, or is a
    folder (then ``<folder>/<stem><default_suffix>``)."""
    from pathlib import Path

    from .errors import ConfigError

    if STEM not in template:
        if Path(template).suffix and not Path(template).is_dir():
            raise ConfigError(f"{option} {template}: with {len(inputs)} inputs, give a folder or a name with {STEM} "
                              f"(e.g. out/{STEM}{default_suffix})")
        template = str(Path(template) / (STEM + default_suffix))
    paths = {}
    for source in inputs:
        stem = Path(source).stem
        target = template.replace(STEM, stem)
        clash = next((other for other, path in paths.items() if Path(path) == Path(target)), None)
        if clash is not None:
            raise ConfigError(f"{option}: {clash} and {source} would both write {target} (same stem)")
        paths[source] = target
    return paths


def _bake_many(asset_type: str, inputs, options: dict, outputs: dict, as_json: bool, extras: dict) -> None:
    """Several inputs in one process (start-up paid once): each baked like a single call;
    a failing input does not stop the others, and the exit code is the worst one.

    An input's files are fsynced and renamed on a second thread while the next input bakes
    (the disk's wait overlaps that work); reports still come out in input order."""
    from concurrent.futures import ThreadPoolExecutor

    from .bakers import spec_class
    from .bakers.common import spec_from_mapping
    from .pipeline import stage_asset

    specs = {}
    for source in inputs:
        fields = dict(options, input=source, **{k: v[source] for k, v in extras.get("spec", {}).items()})
        specs[source] = spec_from_mapping(spec_class(asset_type), fields)
    code, reports = 0, []
    ahead = first_run([(asset_type, spec, outputs[source]) for source, spec in specs.items()])

    def record(outcome) -> None:
        nonlocal code
        if outcome[0] == "ok":
            _emit(outcome[1], False)
            reports.append(outcome[1])
        else:
            _, line, entry, exit_code = outcome
            click.echo(line, err=True)
            code = max(code, exit_code)
            reports.append(entry)

    pending = None
    with ahead, ThreadPoolExecutor(1, thread_name_prefix="texbake-commit") as committer:
        for source, spec in specs.items():
            run_extra = {k: v[source] for k, v in extras.get("run", {}).items()}
            staged = _attempt(source, lambda: stage_asset(asset_type, spec, outputs[source], **run_extra)[1])
            if pending is not None:
                record(_attempt(pending[0], pending[1].result))
                pending = None
            if staged[0] == "ok":
                pending = (source, committer.submit(staged[1]))
            else:
                record(staged)
        if pending is not None:
            record(_attempt(pending[0], pending[1].result))
    if as_json:
        import json

        click.echo(json.dumps(reports, indent=2, sort_keys=True, default=str))
    if code:
        raise SystemExit(code)


def _attempt(source, step) -> tuple:
    """``("ok", step())``, or for input ``source`` what its failure prints and reports:
    ``("error", line, report entry, exit code)``."""
    from .cli import _State
    from .errors import EXIT_FAILED, TexbakeError

    try:
        return ("ok", step())
    except TexbakeError as exc:
        return ("error", f"texbake: error: {exc.message}",
                {"input": {"file": source}, "error": exc.message, "exit_code": exc.exit_code}, exc.exit_code)
    except Exception as exc:
        if _State.debug:
            raise
        return ("error", f"texbake: internal error: {type(exc).__name__}: {exc} ({source}; rerun with --debug for "
                "details)", {"input": {"file": source}, "error": f"{type(exc).__name__}: {exc}"}, EXIT_FAILED)


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=True, readable=False),
                metavar="INPUT...")
@click.option("-o", "--output", required=True, type=click.Path(),
              help="Output .ktx2 (cube, mips) or .exr (envmap=cube); with several inputs a folder or a name with "
                   "{stem}.")
@spec_options("cube")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout (a list for several inputs).")
@_guarded
def cube(inputs, output, as_json, **options):
    """Equirectangular HDR panorama INPUT -> cube map (and its image-based-lighting set).

    Several inputs bake in one process, so start-up is paid once: ``texbake cube a.exr
    b.exr -o out/`` writes out/a.ktx2 and out/b.ktx2 (``--sh`` and ``--irradiance`` then
    need ``{stem}`` in their names).
    """
    if len(inputs) == 1:
        _bake_one("cube", dict(options, input=inputs[0]), output, as_json)
        return
    spec = {key: _per_input(inputs, options[key], f"--{key}", suffix)
            for key, suffix in (("sh", "_sh.json"), ("irradiance", "_irradiance.ktx2")) if options.get(key)}
    _bake_many("cube", inputs, {k: v for k, v in options.items() if k not in spec},
               _per_input(inputs, output, "-o", ".ktx2"), as_json, {"spec": spec})


@click.command()
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .ktx2 (3D texture) or .exr (slice stack).")
@spec_options("noise3d")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def noise3d(output, as_json, **options):
    """Tileable 3D Perlin/simplex noise volume, or wood/marble built from it."""
    _bake_one("noise3d", options, output, as_json)


@click.command()
@click.argument("heights", nargs=-1, required=True, type=click.Path(dir_okay=True, readable=False),
                metavar="HEIGHT...")
@click.option("-o", "--output", required=True, type=click.Path(),
              help="Output .png (8/16-bit), .exr or .ktx2; with several inputs a folder or a name with {stem}.")
@click.option("--displacement", "displacement_out", type=click.Path(), default=None,
              help="Also write the displacement map here ({stem} with several inputs).")
@spec_options("normalmap")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout (a list for several inputs).")
@_guarded
def normalmap(heights, output, displacement_out, as_json, **options):
    """Height field HEIGHT -> tangent-space normal map (and displacement map).

    Several inputs bake in one process: ``texbake normalmap a.png b.png -o out/{stem}_n.png``.
    """
    if len(heights) == 1:
        _bake_one("normalmap", dict(options, input=heights[0]), output, as_json,
                  displacement_output=displacement_out)
        return
    run = {"displacement_output": _per_input(heights, displacement_out, "--displacement", "_disp.exr")} \
        if displacement_out else {}
    _bake_many("normalmap", heights, options, _per_input(heights, output, "-o", ".png"), as_json, {"run": run})


@click.command("brdf-lut")
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .ktx2 (rg16f) or .exr (rgba16f).")
@spec_options("brdf_lut")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def brdf_lut(output, as_json, **options):
    """The split-sum BRDF table: (A, B) at (NdotV, roughness), for F0 A + B."""
    _bake_one("brdf_lut", options, output, as_json)
