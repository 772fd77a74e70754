"""YAML scenes: assets and effects -> typed specs -> a plan of what to bake.

Scene file::

    output: build/demo            # paths are relative to the YAML file
    assets:
      sky:    {type: cube, input: ../data/sky.exr, size: 256, mips: true}
      marble: {type: noise3d, material: marble, size: 64}
      rock:   {type: normalmap, input: ../data/rock.png, displacement: true}
    effects:
      - {type: envmap, cube: sky, roughness: 0.5}
      - {type: solid, volume: marble}
      - {type: bump, normal: rock}
      - {type: displacement, map: rock}
      - {type: lattice, repeat: [8, 8], bar: [0.5, 0.5]}
    preview: {size: [256, 256]}

Asset keys are the Spec fields of ``texbake cube|noise3d|normalmap`` (same
defaults) plus ``type``, ``file`` (output name, default ``<output>/<name>.ktx2``)
and, for normal maps, ``displacement`` (true or a file name; default file
``<name>_disp.exr``, ``.ktx2`` for a block-compressed ``disp_format``).  Every error names ``file:line: field``.

Cube assets also take ``sh`` and ``irradiance`` (true or a file name; defaults
``<name>_sh.json``, ``<name>_irradiance.ktx2``); ``brdf_lut`` assets have no input.

Planning: only assets an effect references are baked, with only the features
the effects need: a cube's GGX chain only when an ``envmap`` effect has roughness
> 0 or an ``ibl`` effect reads it, its SH9 or irradiance cube only for the ``ibl``
effect whose ``diffuse`` setting reads it, box mips never (no effect reads them),
the displacement map only when a displacement effect uses it.  ``all_assets``
bakes everything as written.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import os
import re
from pathlib import Path

from .errors import ConfigError

EFFECT_TYPES = ("envmap", "ibl", "lattice", "solid", "bump", "displacement")
EFFECT_KEYS = {
    "envmap": {"type", "cube", "roughness"},
    "ibl": {"type", "cube", "lut", "diffuse"},
    "lattice": {"type", "repeat", "bar"},
    "solid": {"type", "volume", "scale"},
    "bump": {"type", "normal"},
    "displacement": {"type", "map"},
}
EFFECT_ASSET = {"envmap": ("cube", "cube"), "ibl": ("cube", "cube"), "solid": ("volume", "noise3d"),
                "bump": ("normal", "normalmap"), "displacement": ("map", "normalmap")}
#: Further assets an effect reads (key, asset type).
EFFECT_EXTRA_ASSETS = {"ibl": (("lut", "brdf_lut"),)}
IBL_DIFFUSE = ("sh", "cube")
#: A cube asset's IBL outputs (the ``sh:`` and ``irradiance:`` keys) and their extensions.
IBL_SUFFIXES = {"sh": ".json", "irradiance": ".ktx2"}



def _default_displacement_name(name: str, spec) -> str:
    """``<name>_disp.exr``, or ``.ktx2`` for a block-compressed displacement format."""
    from .formats.blocks import is_block_format

    return f"{name}_disp.ktx2" if is_block_format(getattr(spec, "disp_format", "")) else f"{name}_disp.exr"

def ibl_default_file(name: str, key: str, output: Path) -> Path:
    """``<output>/<name>_sh.json`` or ``<output>/<name>_irradiance.ktx2``."""
    return output / f"{name}_{key}{IBL_SUFFIXES[key]}"
SCENE_KEYS = {"output", "assets", "effects", "preview", "allow_outside_output"}
#: Top-level keys texbake leaves alone: a place for anchors (``x-noise: &noise {...}``).
EXTENSION_PREFIX = "x-"


class Located:
    """A loaded YAML value with the line of each mapping key and sequence item."""

    def __init__(self, value, line, children=None):
        self.value = value
        self.line = line
        self.children = children or {}


def _load_yaml(path: Path):
    import yaml

    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: scene file does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected a YAML scene file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read scene file ({exc})") from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except RecursionError:
        raise ConfigError(f"{path}:1: YAML nested too deeply") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark else 1
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}:{line}: YAML syntax error: {problem}") from None
    if node is None:
        raise ConfigError(f"{path}:1: scene file is empty")
    try:
        return _convert(node, path)
    except RecursionError:
        raise ConfigError(f"{path}:1: YAML nested too deeply") from None


#: The tag PyYAML's composer gives a ``<<`` key: YAML 1.1's merge of another mapping's keys.
MERGE_TAG = "tag:yaml.org,2002:merge"
#: Most YAML nodes a scene may expand to once aliases are followed: a few thousand
#: assets fit many times over, an alias bomb ("billion laughs") does not.
MAX_SCENE_NODES = 100_000


def _convert(root, path):
    """YAML node graph -> Located values, each node converted once.

    Aliases make the node graph a DAG whose expansion can be exponential in the
    file's size, or a cycle; the expansion is counted without being walked.
    """
    import yaml

    converted = {}
    sizes = {}
    in_progress = set()
    constructor = yaml.SafeLoader("")

    def visit(node):
        ident = id(node)
        if ident in converted:
            return converted[ident]
        if ident in in_progress:
            _fail(path, node.start_mark.line + 1, "recursive YAML alias (an anchor that contains itself)")
        in_progress.add(ident)
        line = node.start_mark.line + 1
        size = 1
        if isinstance(node, yaml.MappingNode):
            value, children = {}, {}
            explicit = set()
            for key_node, value_node in node.value:
                key_line = key_node.start_mark.line + 1
                if key_node.tag == MERGE_TAG:
                    # ``<<: *defaults`` (YAML's merge key): the keys of the mapping, or of each
                    # mapping of a list, that this one does not set, the first list item first
                    sources = value_node.value if isinstance(value_node, yaml.SequenceNode) else [value_node]
                    for source in sources:
                        if not isinstance(source, yaml.MappingNode):
                            _fail(path, source.start_mark.line + 1,
                                  "<<: merges a mapping (or a list of mappings) into this one")
                        merged = visit(source)
                        size += sizes[id(source)]
                        for key, child in merged.children.items():
                            if key not in explicit and key not in value:
                                value[key] = child.value
                                children[key] = child
                    continue
                if not isinstance(key_node, yaml.ScalarNode):
                    _fail(path, key_line, "mapping keys must be plain names, not lists or mappings")
                key = key_node.value
                if key in explicit:
                    _fail(path, key_line, f"{key}: duplicate key")
                explicit.add(key)
                child = visit(value_node)
                size += sizes[id(value_node)]
                value[key] = child.value
                children[key] = Located(child.value, key_line, child.children)
        elif isinstance(node, yaml.SequenceNode):
            items = [visit(item) for item in node.value]
            size += sum(sizes[id(item)] for item in node.value)
            value, children = [i.value for i in items], dict(enumerate(items))
        else:
            value, children = constructor.construct_object(node, deep=True), None
        if size > MAX_SCENE_NODES:
            _fail(path, line, f"scene expands to more than {MAX_SCENE_NODES} YAML values through aliases")
        in_progress.discard(ident)
        sizes[ident] = size
        converted[ident] = Located(value, line, children)
        return converted[ident]

    return visit(root)


#: Asset names become file names: plain names only, so none can leave the output
#: folder, hide, or look like a temporary.
ASSET_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")


@dataclass
class AssetEntry:
    """One asset of a scene after validation."""

    name: str
    type: str
    spec: object
    file: Path
    displacement_file: Path | None
    inputs: list
    line: int
    sh_file: Path | None = None
    irradiance_file: Path | None = None



@dataclass
class EffectEntry:
    """One effect of a scene after validation."""

    type: str
    params: dict
    asset: str | None
    line: int
    extra_assets: list = field(default_factory=list)

    @property
    def assets(self) -> list:
        """Every asset the effect reads."""
        return ([self.asset] if self.asset else []) + list(self.extra_assets)


@dataclass
class Scene:
    """A validated scene."""

    path: Path
    output: Path
    assets: dict
    effects: list
    preview_size: tuple = (256, 256)


@dataclass
class PlannedAsset:
    """What the plan does with one asset."""

    entry: AssetEntry
    action: str  # 'bake' or 'skip'
    reason: str
    spec: object = None
    outputs: list = field(default_factory=list)
    displacement: bool = False


def _fail(path, line, message):
    raise ConfigError(f"{path}:{line}: {message}")


def load_scene(path, base=None) -> Scene:
    """Load and validate a scene file.

    Parameters
    ----------
    path : str or os.PathLike
        The YAML file.
    base : path-like, optional
        Folder that relative paths resolve against (default: the file's folder).

    Returns
    -------
    Scene

    Raises
    ------
    ConfigError
        ``file:line: field: what is wrong``.
    """
    from .bakers.common import spec_from_mapping
    from .bakers import ASSET_TYPES, spec_class

    path = Path(path)
    root = _load_yaml(path)
    if not isinstance(root.value, dict):
        _fail(path, root.line, "scene must be a mapping with output, assets and effects")
    # keys from x- on are the scene's own (anchors for merge keys, notes), as docker-compose has them
    unknown = sorted(key for key in set(root.value) - SCENE_KEYS if not str(key).startswith(EXTENSION_PREFIX))
    if unknown:
        _fail(path, root.children[unknown[0]].line,
              f"{unknown[0]}: unknown key (expected {', '.join(sorted(SCENE_KEYS))}, or a key from "
              f"{EXTENSION_PREFIX} on)")
    for required in ("output", "assets", "effects"):
        if required not in root.value:
            _fail(path, root.line, f"{required}: missing required key")
    base = Path(base) if base is not None else path.parent

    def resolve(value) -> Path:
        return Path(os.path.normpath(base / value))

    output_node = root.children["output"]
    if not isinstance(output_node.value, str) or not output_node.value:
        _fail(path, output_node.line, "output: expected a directory path")
    output = resolve(output_node.value)
    allow_outside = root.value.get("allow_outside_output", False)
    if not isinstance(allow_outside, bool):
        _fail(path, root.children["allow_outside_output"].line, "allow_outside_output: expected true or false")

    def output_file(value, node, key, name) -> Path:
        if not isinstance(value, str) or not value or "\0" in value:
            _fail(path, node.children[key].line, f"assets.{name}.{key}: expected a file name")
        target = resolve(value)
        if not allow_outside and not _inside(target, output):
            _fail(path, node.children[key].line,
                  f"assets.{name}.{key}: {target} is outside the output folder {output} "
                  "(set allow_outside_output: true in the scene to allow it)")
        return target

    assets_node = root.children["assets"]
    if not isinstance(assets_node.value, dict):
        _fail(path, assets_node.line, "assets: expected a mapping of asset names")
    assets = {}
    for name, node in assets_node.children.items():
        if not ASSET_NAME.fullmatch(name):
            shown = repr(name) if len(name) <= 60 else repr(name[:60]) + "..."
            _fail(path, node.line, f"assets: {shown}: asset names are 1 to 100 of A-Z a-z 0-9 _ . - "
                                   "and do not start with '.' or '-' (they become file names)")
        if not isinstance(node.value, dict):
            _fail(path, node.line, f"assets.{name}: expected a mapping")
        values = dict(node.value)
        asset_type = values.pop("type", None)
        if asset_type not in ASSET_TYPES:
            line = node.children["type"].line if "type" in node.children else node.line
            _fail(path, line, f"assets.{name}.type: expected one of {', '.join(ASSET_TYPES)}, got {asset_type!r}")
        file_value = values.pop("file", None)
        displacement = values.pop("displacement", None) if asset_type == "normalmap" else None
        ibl_files = {key: values.pop(key, None) for key in ("sh", "irradiance")} if asset_type == "cube" else {}
        cls = spec_class(asset_type)
        names = {f.name for f in dataclasses.fields(cls)}
        for key in values:
            if key not in names:
                _fail(path, node.children[key].line,
                      f"assets.{name}.{key}: unknown key for a {asset_type} asset (expected one of "
                      f"{', '.join(sorted(names | {'type', 'file'} | ({'displacement'} if asset_type == 'normalmap' else set())))})")
        if "input" in values:
            if not isinstance(values["input"], str):
                _fail(path, node.children["input"].line, f"assets.{name}.input: expected a file path")
            input_path = resolve(values["input"])
            if not input_path.is_file():
                # a missing input is an input error (exit 4), on the command line and in a scene alike
                from .errors import InputError

                line = node.children["input"].line
                raise InputError(f"{path}:{line}: assets.{name}.input: file {input_path} does not exist"
                                 if not input_path.exists() else f"{path}:{line}: assets.{name}.input: {input_path} "
                                                                  "is not a file")
            values["input"] = str(input_path)
        elif asset_type in ("cube", "normalmap"):
            _fail(path, node.line, f"assets.{name}.input: missing required key")
        try:
            spec = spec_from_mapping(cls, values, where=f"assets.{name}")
        except ConfigError as exc:
            field_name = exc.message.split(":")[0].split(".")[-1]
            line = node.children[field_name].line if field_name in node.children else node.line
            raise ConfigError(f"{path}:{line}: {exc.message}") from None
        out_file = output_file(file_value, node, "file", name) if file_value is not None else output / f"{name}.ktx2"
        disp_file = None
        if displacement is not None:
            if displacement is True:
                disp_file = output / _default_displacement_name(name, spec)
            elif isinstance(displacement, str) and displacement:
                disp_file = output_file(displacement, node, "displacement", name)
            elif displacement is not False:
                _fail(path, node.children["displacement"].line,
                      f"assets.{name}.displacement: expected true, false or a file name")
        extra_files = {}
        for key in IBL_SUFFIXES:
            value = ibl_files.get(key)
            if value is None or value is False:
                extra_files[key] = None
            elif value is True:
                extra_files[key] = ibl_default_file(name, key, output)
            elif isinstance(value, str) and value:
                extra_files[key] = output_file(value, node, key, name)
                suffix = IBL_SUFFIXES[key]
                if extra_files[key].suffix.lower() != suffix:
                    _fail(path, node.children[key].line, f"assets.{name}.{key}: expected a {suffix} file name, got {value!r}")
            else:
                _fail(path, node.children[key].line, f"assets.{name}.{key}: expected true, false or a file name")
        inputs = [Path(spec.input)] if getattr(spec, "input", "") else []
        assets[name] = AssetEntry(name, asset_type, spec, out_file, disp_file, inputs, node.line,
                                  extra_files.get("sh"), extra_files.get("irradiance"))

    effects_node = root.children["effects"]
    if not isinstance(effects_node.value, list):
        _fail(path, effects_node.line, "effects: expected a list")
    effects = []
    for index, node in effects_node.children.items():
        where = f"effects[{index}]"
        if not isinstance(node.value, dict):
            _fail(path, node.line, f"{where}: expected a mapping with a type")
        kind = node.value.get("type")
        if kind not in EFFECT_TYPES:
            _fail(path, node.children.get("type", node).line,
                  f"{where}.type: expected one of {', '.join(EFFECT_TYPES)}, got {kind!r}")
        for key in node.value:
            if key not in EFFECT_KEYS[kind]:
                _fail(path, node.children[key].line,
                      f"{where}.{key}: unknown key for a {kind} effect (expected {', '.join(sorted(EFFECT_KEYS[kind]))})")
        params = {k: v for k, v in node.value.items() if k != "type"}
        asset_name = None
        if kind in EFFECT_ASSET:
            key, wanted = EFFECT_ASSET[kind]
            if key not in params:
                _fail(path, node.line, f"{where}.{key}: missing required key (the {wanted} asset to use)")
            asset_name = params[key]
            line = node.children[key].line
            if asset_name not in assets:
                _fail(path, line, f"{where}.{key}: no asset named {asset_name!r}")
            if assets[asset_name].type != wanted:
                _fail(path, line, f"{where}.{key}: asset {asset_name!r} is a {assets[asset_name].type}, expected a {wanted}")
            if kind == "displacement" and assets[asset_name].displacement_file is None:
                assets[asset_name].displacement_file = assets[asset_name].file.with_name(
                    _default_displacement_name(asset_name, assets[asset_name].spec))
        extra = []
        for key, wanted in EFFECT_EXTRA_ASSETS.get(kind, ()):
            if key not in params:
                _fail(path, node.line, f"{where}.{key}: missing required key (the {wanted} asset to use)")
            other = params[key]
            line = node.children[key].line
            if not isinstance(other, str) or other not in assets:
                _fail(path, line, f"{where}.{key}: no asset named {other!r}")
            if assets[other].type != wanted:
                _fail(path, line, f"{where}.{key}: asset {other!r} is a {assets[other].type}, expected a {wanted}")
            extra.append(other)
        params = _validate_effect(path, node, kind, params, where)
        if kind == "ibl":
            entry = assets[asset_name]
            key = "sh" if params["diffuse"] == "sh" else "irradiance"
            if getattr(entry, f"{key}_file") is None:
                setattr(entry, f"{key}_file", ibl_default_file(asset_name, key, output))
        effects.append(EffectEntry(kind, params, asset_name, node.line, extra))
    _check_distinct_outputs(path, output, assets)

    preview_size = (256, 256)
    if "preview" in root.value:
        node = root.children["preview"]
        if not isinstance(node.value, dict) or set(node.value) - {"size"}:
            _fail(path, node.line, "preview: expected {size: [width, height]}")
        size = node.value.get("size", [256, 256])
        if (not isinstance(size, list) or len(size) != 2 or not all(isinstance(s, int) and 16 <= s <= 4096 for s in size)):
            _fail(path, node.line, f"preview.size: expected [width, height] integers from 16 to 4096, got {size!r}")
        preview_size = tuple(size)
    return Scene(path, output, assets, effects, preview_size)


def _inside(target: Path, folder: Path) -> bool:
    """Whether ``target`` stays inside ``folder`` once symbolic links are followed."""
    target, folder = target.resolve(), folder.resolve()
    return target != folder and folder in target.parents


def _check_distinct_outputs(path, output, assets) -> None:
    """Two assets writing one file would both report success for one set of bytes."""
    reserved = {str((output / n).resolve()).casefold(): n for n in ("manifest.json", ".texbake.lock")}
    owners = {}
    for name, entry in assets.items():
        for target in (entry.file, entry.displacement_file, entry.sh_file, entry.irradiance_file):
            if target is None:
                continue
            key = str(target.resolve()).casefold()
            if key in reserved:
                _fail(path, entry.line, f"assets.{name}: output {target} is texbake's own {reserved[key]}")
            if key in owners and owners[key] != name:
                _fail(path, entry.line, f"assets.{name}: output {target} is also written by asset {owners[key]!r}")
            if key in owners:
                _fail(path, entry.line, f"assets.{name}: two of its outputs are both {target}")
            owners[key] = name


def _number(key, where, value, low, high, integer=False):
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or not (low <= value <= high):
        raise _FieldError(key, f"{where}.{key}: expected {'an integer' if integer else 'a number'} "
                               f"from {low} to {high}, got {value!r}")
    return value


class _FieldError(ConfigError):
    def __init__(self, key, message):
        super().__init__(message)
        self.key = key


def validate_effect(kind: str, params: dict, where: str = "") -> dict:
    """Check an effect's parameters and fill in their defaults.

    The one validation for scene effects and the preview's ad hoc flags.

    Parameters
    ----------
    kind : str
        One of :data:`EFFECT_TYPES`.
    params : dict
        The effect's keys other than ``type``.
    where : str
        Name for messages (``effects[2]``, ``--lattice``).

    Returns
    -------
    dict
        The parameters with defaults.

    Raises
    ------
    ConfigError
        ``where.key: what is wrong``.
    """
    where = where or kind
    out = dict(params)
    if kind == "envmap":
        out["roughness"] = float(_number("roughness", where, params.get("roughness", 0.0), 0.0, 1.0))
    elif kind == "ibl":
        diffuse = params.get("diffuse", "sh")
        if diffuse not in IBL_DIFFUSE:
            raise _FieldError("diffuse", f"{where}.diffuse: expected one of {', '.join(IBL_DIFFUSE)}, got {diffuse!r}")
        out["diffuse"] = diffuse
    elif kind == "solid":
        out["scale"] = float(_number("scale", where, params.get("scale", 1.0), 1e-3, 1e3))
    elif kind == "lattice":
        for key, default, integer, low, high in (("repeat", [8, 8], True, 1, 1000), ("bar", [0.5, 0.5], False, 0.01, 1.0)):
            value = params.get(key, default)
            if not isinstance(value, list) or len(value) != 2:
                raise _FieldError(key, f"{where}.{key}: expected a list of two numbers, got {value!r}")
            out[key] = [_number(key, where, v, low, high, integer) for v in value]
    return out


def _validate_effect(path, node, kind, params, where):
    try:
        return validate_effect(kind, params, where)
    except _FieldError as exc:
        _fail(path, node.children[exc.key].line if exc.key in node.children else node.line, exc.message)


def plan_scene(scene: Scene, all_assets: bool = False) -> list:
    """Decide, for every asset, whether and with which features to bake it.

    Parameters
    ----------
    scene : Scene
        A loaded scene.
    all_assets : bool
        Bake every asset as written, not just what the effects need.

    Returns
    -------
    list of PlannedAsset
        In scene order.
    """
    users = {name: [e for e in scene.effects if name in e.assets] for name in scene.assets}
    planned = []
    for name, entry in scene.assets.items():
        effects = users[name]
        if not effects and not all_assets:
            planned.append(PlannedAsset(entry, "skip", "not used by any effect"))
            continue
        spec = dataclasses.replace(entry.spec)
        notes = []
        displacement = False
        extra_outputs = []
        if entry.type == "cube":
            rough = [e for e in effects if (e.type == "envmap" and e.params["roughness"] > 0) or e.type == "ibl"]
            if rough:
                if spec.specular != "ggx":
                    notes.append("GGX chain added: " + ("an ibl effect reads it" if any(e.type == "ibl" for e in rough)
                                                        else "an envmap effect has roughness > 0"))
                spec.specular = "ggx"
            elif spec.specular == "ggx" and not all_assets:
                spec.specular = "none"
                notes.append("GGX chain skipped: no effect reads roughness > 0")
            if spec.mips and spec.specular == "none" and not all_assets:
                spec.mips = False
                notes.append("mips skipped: no effect reads them")
            for diffuse, attribute in (("sh", "sh_file"), ("cube", "irradiance_file")):
                target = getattr(entry, attribute)
                wanted = any(e.type == "ibl" and e.params["diffuse"] == diffuse for e in effects)
                key = "sh" if diffuse == "sh" else "irradiance"
                if target is not None and (wanted or all_assets):
                    setattr(spec, key, str(target))
                    extra_outputs.append(target)
                elif target is not None:
                    notes.append(f"{key} skipped: no ibl effect reads it")
        if entry.type == "noise3d" and not spec.format:
            from .bakers.noise3d import output_format
            from .formats import container_of

            spec.format = output_format(spec, container_of(entry.file))
        if entry.type == "normalmap":
            displacement = entry.displacement_file is not None and (
                all_assets or any(e.type == "displacement" for e in effects))
            if entry.displacement_file is not None and not displacement:
                notes.append("displacement skipped: no displacement effect uses it")
        reason = "used by " + ", ".join(sorted({e.type for e in effects})) if effects else "--all"
        outputs = [entry.file] + ([entry.displacement_file] if displacement else []) + extra_outputs
        if entry.type == "normalmap" and entry.file.suffix.lower() == ".ktx2":
            from .formats.ktx2 import needs_sidecar, sidecar_path

            if needs_sidecar("normal", spec.ktx_metadata):
                outputs.insert(1, sidecar_path(entry.file))
        if displacement and entry.displacement_file.suffix.lower() == ".ktx2":
            from .formats.ktx2 import needs_sidecar, sidecar_path

            if needs_sidecar("displacement", spec.ktx_metadata):
                outputs.append(sidecar_path(entry.displacement_file))
        planned.append(PlannedAsset(entry, "bake", "; ".join([reason] + notes), spec, outputs, displacement))
    return planned
