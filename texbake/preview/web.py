"""``texbake preview SCENE --web DIR``: a static page that shows the baked files in three.js.

The page (``webpage/``) loads the scene's KTX2 files with three.js's own
``KTX2Loader`` and its normal maps with ``TextureLoader``, renders a mirror sphere
per cube map, a lit plane per normal map and a small box with the 3D texture, and
leaves what it read and rendered in ``window.texbakeResult`` (the web test compares
it with texbake's own reader).  three.js comes from npm at build time: ``npm ci``
in a checkout (``package.json`` pins it), ``npm install three@0.187.0``
elsewhere, or ``--three DIR``; nothing is downloaded at run time.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from ..errors import ConfigError, InputError

#: The three.js release the page and the README's notes were written against.
THREE_VERSION = "0.187.0"
#: The three.js modules the page imports, relative to the package; their own relative
#: imports are followed and copied too.
THREE_ENTRIES = ("build/three.module.js", "examples/jsm/loaders/KTX2Loader.js")
_IMPORT = re.compile(r"""(?:from|import)\s*['"](\.{1,2}/[^'"]+)['"]""")


def find_three(three=None) -> Path:
    """The three.js package folder: ``three``, ``$TEXBAKE_THREE``, ``./node_modules/three``,
    or the source checkout's ``node_modules/three``.

    Raises
    ------
    ConfigError
        If none holds ``build/three.module.js``.
    """
    given = three or os.environ.get("TEXBAKE_THREE")
    if given:
        if (Path(given) / "build" / "three.module.js").is_file():
            return Path(given)
        raise ConfigError(f"--three {given}: no build/three.module.js there (expected the three.js package folder, "
                          f"e.g. node_modules/three of 'npm install three@{THREE_VERSION}')")
    checkout = Path(__file__).resolve().parents[2]
    for candidate in (Path.cwd() / "node_modules" / "three", checkout / "node_modules" / "three"):
        if (candidate / "build" / "three.module.js").is_file():
            return candidate
    raise ConfigError(f"--web: three.js not found: run 'npm ci' in the texbake checkout, or 'npm install "
                      f"three@{THREE_VERSION}' here, or give --three DIR (the folder holding build/three.module.js)")


def _copy_modules(three: Path, target: Path) -> None:
    """Copy the entry modules and every module they import relatively (the bare ``three``
    import resolves through the page's import map)."""
    pending, seen = list(THREE_ENTRIES), set()
    while pending:
        relative = os.path.normpath(pending.pop())
        if relative in seen:
            continue
        seen.add(relative)
        source = three / relative
        if not source.is_file():
            raise ConfigError(f"--web: {source} is missing; is {three} three.js {THREE_VERSION}?")
        destination = target / relative
        destination.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, destination)
        for imported in _IMPORT.findall(source.read_text(encoding="utf-8")):
            pending.append(os.path.join(os.path.dirname(relative), imported))


def write_web(scene, folder, three=None, notify=None) -> dict:
    """Write the page, three.js's modules and copies of the scene's baked files into ``folder``.

    Parameters
    ----------
    scene : Scene
        A loaded scene whose assets are baked.
    folder : path-like
        Output folder (created); serve it over HTTP (browsers refuse modules from file://).
    three : path-like, optional
        The three.js package folder (see :func:`find_three`).
    notify : callable, optional
        Called with one line per three.js limitation the page works around.

    Returns
    -------
    dict
        ``scene.json``'s content: the files and what the page does with each.

    Raises
    ------
    ConfigError
        If three.js is not found.
    InputError
        If a baked file is missing.
    """
    from ..formats import read_texture

    notify = notify or (lambda line: None)
    three = find_three(three)
    folder = Path(folder)
    (folder / "files").mkdir(parents=True, exist_ok=True)
    page = {"three": THREE_VERSION, "ktx2": [], "cubes": [], "normal": None, "volume": None}

    def publish(path) -> str:
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: baked file is missing; run 'texbake bake' on the scene first")
        name = f"files/{path.name}"
        shutil.copyfile(path, folder / name)
        if path.suffix.lower() == ".ktx2" and name not in page["ktx2"]:
            page["ktx2"].append(name)
        return name

    for effect in scene.effects:
        if not effect.asset:
            continue
        entry = scene.assets[effect.asset]
        if effect.type in ("envmap", "ibl") and entry.file.suffix.lower() == ".ktx2":
            name = publish(entry.file)
            if all(c["file"] != name for c in page["cubes"]):
                page["cubes"].append({"file": name, "layout": getattr(entry.spec, "layout", "gl")})
        elif effect.type == "bump" and page["normal"] is None and entry.file.suffix.lower() == ".png":
            page["normal"] = publish(entry.file)
        elif effect.type == "solid" and page["volume"] is None and entry.file.suffix.lower() == ".ktx2":
            page["volume"] = publish(entry.file)
            if len(read_texture(entry.file).levels) > 1:
                notify(f"texbake: note: three.js uploads only level 0 of a 3D texture ({entry.file.name} has mips, "
                       "which read back as zeros): the page samples it with LinearFilter")
    for cube in page["cubes"]:
        if cube["layout"] == "gl":
            notify(f"texbake: note: three.js samples cube maps mirrored in x; the page mirrors {cube['file']} back "
                   "(bake with --layout threejs to skip that)")
    source = Path(__file__).with_name("webpage")
    for name in ("index.html", "main.js"):
        shutil.copyfile(source / name, folder / name)
    _copy_modules(three, folder / "three")
    (folder / "scene.json").write_text(json.dumps(page, indent=2) + "\n")
    return page
