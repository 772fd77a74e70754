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
``<name>_disp.exr``).  Every error names ``file:line: field``.

Planning: only assets an effect references are baked, with only the features
the effects need: cube mips only when an envmap effect has roughness > 0, the
displacement map only when a displacement effect uses it.  ``all_assets`` bakes
everything as written.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import os
from pathlib import Path

from .errors import ConfigError

EFFECT_TYPES = ("envmap", "lattice", "solid", "bump", "displacement")
EFFECT_KEYS = {
    "envmap": {"type", "cube", "roughness"},
    "lattice": {"type", "repeat", "bar"},
    "solid": {"type", "volume", "scale"},
    "bump": {"type", "normal"},
    "displacement": {"type", "map"},
}
EFFECT_ASSET = {"envmap": ("cube", "cube"), "solid": ("volume", "noise3d"), "bump": ("normal", "normalmap"),
                "displacement": ("map", "normalmap")}
SCENE_KEYS = {"output", "assets", "effects", "preview"}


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
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark else 1
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}:{line}: YAML syntax error: {problem}") from None
    if node is None:
        raise ConfigError(f"{path}:1: scene file is empty")
    return _convert(node, path)


def _convert(node, path):
    import yaml

    line = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        value, children = {}, {}
        for key_node, value_node in node.value:
            key = key_node.value
            if key in value:
                raise ConfigError(f"{path}:{key_node.start_mark.line + 1}: {key}: duplicate key")
            child = _convert(value_node, path)
            child.line = key_node.start_mark.line + 1
            value[key] = child.value
            children[key] = child
        return Located(value, line, children)
    if isinstance(node, yaml.SequenceNode):
        items = [_convert(item, path) for item in node.value]
        return Located([i.value for i in items], line, dict(enumerate(items)))
    constructor = yaml.SafeLoader(" ")
    return Located(constructor.construct_object(node, deep=True), line)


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


@dataclass
class EffectEntry:
    """One effect of a scene after validation."""

    type: str
    params: dict
    asset: str | None
    line: int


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


def load_scene(path) -> Scene:
    """Load and validate a scene file.

    Parameters
    ----------
    path : str or os.PathLike
        The YAML file.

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
    unknown = sorted(set(root.value) - SCENE_KEYS)
    if unknown:
        _fail(path, root.children[unknown[0]].line, f"{unknown[0]}: unknown key (expected {', '.join(sorted(SCENE_KEYS))})")
    for required in ("output", "assets", "effects"):
        if required not in root.value:
            _fail(path, root.line, f"{required}: missing required key")
    base = path.parent

    def resolve(value) -> Path:
        return Path(os.path.normpath(base / value))

    output_node = root.children["output"]
    if not isinstance(output_node.value, str) or not output_node.value:
        _fail(path, output_node.line, "output: expected a directory path")
    output = resolve(output_node.value)
    assets_node = root.children["assets"]
    if not isinstance(assets_node.value, dict):
        _fail(path, assets_node.line, "assets: expected a mapping of asset names")
    assets = {}
    for name, node in assets_node.children.items():
        if not isinstance(node.value, dict):
            _fail(path, node.line, f"assets.{name}: expected a mapping")
        values = dict(node.value)
        asset_type = values.pop("type", None)
        if asset_type not in ASSET_TYPES:
            line = node.children["type"].line if "type" in node.children else node.line
            _fail(path, line, f"assets.{name}.type: expected one of {', '.join(ASSET_TYPES)}, got {asset_type!r}")
        file_value = values.pop("file", None)
        displacement = values.pop("displacement", None) if asset_type == "normalmap" else None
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
                _fail(path, node.children["input"].line,
                      f"assets.{name}.input: file {input_path} does not exist" if not input_path.exists()
                      else f"assets.{name}.input: {input_path} is not a file")
            values["input"] = str(input_path)
        elif asset_type in ("cube", "normalmap"):
            _fail(path, node.line, f"assets.{name}.input: missing required key")
        try:
            spec = spec_from_mapping(cls, values, where=f"assets.{name}")
        except ConfigError as exc:
            field_name = exc.message.split(":")[0].split(".")[-1]
            line = node.children[field_name].line if field_name in node.children else node.line
            raise ConfigError(f"{path}:{line}: {exc.message}") from None
        if file_value is not None and not isinstance(file_value, str):
            _fail(path, node.children["file"].line, f"assets.{name}.file: expected a file name")
        out_file = resolve(file_value) if file_value else output / f"{name}.ktx2"
        disp_file = None
        if displacement is not None:
            if displacement is True:
                disp_file = output / f"{name}_disp.exr"
            elif isinstance(displacement, str) and displacement:
                disp_file = resolve(displacement)
            elif displacement is not False:
                _fail(path, node.children["displacement"].line,
                      f"assets.{name}.displacement: expected true, false or a file name")
        inputs = [Path(spec.input)] if getattr(spec, "input", "") else []
        assets[name] = AssetEntry(name, asset_type, spec, out_file, disp_file, inputs, node.line)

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
                assets[asset_name].displacement_file = assets[asset_name].file.with_name(f"{asset_name}_disp.exr")
        params = _validate_effect(path, node, kind, params, where)
        effects.append(EffectEntry(kind, params, asset_name, node.line))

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


def _number(path, node, key, where, value, low, high, integer=False):
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or not (low <= value <= high):
        line = node.children[key].line if key in node.children else node.line
        _fail(path, line, f"{where}.{key}: expected {'an integer' if integer else 'a number'} from {low} to {high}, got {value!r}")
    return value


def _validate_effect(path, node, kind, params, where):
    out = dict(params)
    if kind == "envmap":
        out["roughness"] = float(_number(path, node, "roughness", where, params.get("roughness", 0.0), 0.0, 1.0))
    elif kind == "solid":
        out["scale"] = float(_number(path, node, "scale", where, params.get("scale", 1.0), 1e-3, 1e3))
    elif kind == "lattice":
        for key, default, integer, low, high in (("repeat", [8, 8], True, 1, 1000), ("bar", [0.5, 0.5], False, 0.01, 1.0)):
            value = params.get(key, default)
            if not isinstance(value, list) or len(value) != 2:
                _fail(path, node.children.get(key, node).line, f"{where}.{key}: expected a list of two numbers, got {value!r}")
            out[key] = [_number(path, node, key, where, v, low, high, integer) for v in value]
    return out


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
    users = {name: [e for e in scene.effects if e.asset == name] for name in scene.assets}
    planned = []
    for name, entry in scene.assets.items():
        effects = users[name]
        if not effects and not all_assets:
            planned.append(PlannedAsset(entry, "skip", "not used by any effect"))
            continue
        spec = dataclasses.replace(entry.spec)
        notes = []
        displacement = False
        if entry.type == "cube":
            needed = any(e.type == "envmap" and e.params["roughness"] > 0 for e in effects)
            if not all_assets and spec.mips and not needed:
                spec.mips = False
                notes.append("mips skipped: no envmap effect has roughness > 0")
            elif not spec.mips and needed:
                spec.mips = True
                notes.append("mips added: an envmap effect has roughness > 0")
        if entry.type == "normalmap":
            displacement = entry.displacement_file is not None and (
                all_assets or any(e.type == "displacement" for e in effects))
            if entry.displacement_file is not None and not displacement:
                notes.append("displacement skipped: no displacement effect uses it")
        reason = "used by " + ", ".join(sorted({e.type for e in effects})) if effects else "--all"
        outputs = [entry.file] + ([entry.displacement_file] if displacement else [])
        planned.append(PlannedAsset(entry, "bake", "; ".join([reason] + notes), spec, outputs, displacement))
    return planned
