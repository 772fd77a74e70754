"""The baker commands: ``cube``, ``noise3d``, ``normalmap``, ``brdf-lut``.

Their options are generated from the Spec fields (:func:`spec_options`): the flag,
help, choices, metavar and shown default come from one declaration, the same one
that gives the YAML key and the Python API keyword.  Loaded by ``texbake.cli`` only
when one of these commands runs.
"""

from __future__ import annotations

import click

from .cli import _emit, _guarded, announce_compile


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
    from .kernels import asset_kernels
    from .pipeline import run_asset

    spec = spec_from_mapping(spec_class(asset_type), options)
    announce_compile(asset_kernels(asset_type, spec))
    _emit(run_asset(asset_type, spec, output, **extra), as_json)


@click.command()
@click.argument("input", type=click.Path(dir_okay=True, readable=False))
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .ktx2 (cube, mips) or .exr (envmap=cube).")
@spec_options("cube")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def cube(input, output, as_json, **options):
    """Equirectangular HDR panorama INPUT -> cube map (and its image-based-lighting set)."""
    _bake_one("cube", dict(options, input=input), output, as_json)


@click.command()
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .ktx2 (3D texture) or .exr (slice stack).")
@spec_options("noise3d")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def noise3d(output, as_json, **options):
    """Tileable 3D Perlin/simplex noise volume, or wood/marble built from it."""
    _bake_one("noise3d", options, output, as_json)


@click.command()
@click.argument("height", type=click.Path(dir_okay=True, readable=False))
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .png (8/16-bit), .exr or .ktx2.")
@click.option("--displacement", "displacement_out", type=click.Path(), default=None,
              help="Also write the displacement map here.")
@spec_options("normalmap")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def normalmap(height, output, displacement_out, as_json, **options):
    """Height field HEIGHT -> tangent-space normal map (and displacement map)."""
    _bake_one("normalmap", dict(options, input=height), output, as_json, displacement_output=displacement_out)


@click.command("brdf-lut")
@click.option("-o", "--output", required=True, type=click.Path(), help="Output .ktx2 (rg16f) or .exr (rgba16f).")
@spec_options("brdf_lut")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report on stdout.")
@_guarded
def brdf_lut(output, as_json, **options):
    """The split-sum BRDF table: (A, B) at (NdotV, roughness), for F0 A + B."""
    _bake_one("brdf_lut", options, output, as_json)
