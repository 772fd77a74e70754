"""The baked files as three.js sees them: ``texbake preview --web`` in headless Chromium.

Runs where Debian's ``chromium`` and the npm packages (``npm ci``: three.js,
puppeteer-core) are installed; ``.ci/run`` installs both and sets
``TEXBAKE_REQUIRE_WEB=1``, so the test never skips there.
"""

import functools
import http.server
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from texbake.formats import read_texture
from texbake.formats.image import write_image

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
NODE = shutil.which("node")
READY = bool(CHROMIUM and NODE and (REPO / "node_modules" / "puppeteer-core").is_dir()
             and (REPO / "node_modules" / "three").is_dir())

pytestmark = pytest.mark.web

SCENE = """output: out
assets:
  sky:       {type: cube, input: sky.exr, size: 32, mips: true}
  sky_three: {type: cube, input: sky.exr, size: 32, mips: true, layout: threejs}
  bumps:     {type: normalmap, input: bump.png, strength: 8.0, format: rgba8, file: out/bumps.png}
  volume:    {type: noise3d, size: 16, mips: true, format: r8}
effects:
  - {type: envmap, cube: sky}
  - {type: envmap, cube: sky_three}
  - {type: bump, normal: bumps}
  - {type: solid, volume: volume}
"""


def _require_browser():
    if not READY:
        if os.environ.get("TEXBAKE_REQUIRE_WEB"):
            pytest.fail("TEXBAKE_REQUIRE_WEB is set but chromium, node or node_modules (npm ci) is missing")
        pytest.skip("needs chromium, node and 'npm ci' (three.js, puppeteer-core)")


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """Bake the scene, write the page, open it in Chromium: the page's read-backs."""
    _require_browser()
    import OpenEXR

    from helpers import direction_panorama

    folder = tmp_path_factory.mktemp("web")
    # a dim sky with one red landmark around -X
    d = direction_panorama(64, 128)
    pano = np.full((64, 128, 3), 0.05, np.float32)
    pano[(d @ np.array([-1.0, 0.0, 0.0])) > np.cos(np.radians(25.0))] = (1.0, 0.05, 0.05)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": pano}).write(str(folder / "sky.exr"))
    # one raised bump in the middle of the height field
    y, x = np.mgrid[-1:1:128j, -1:1:128j]
    write_image(folder / "bump.png", (np.exp(-(x * x + y * y) / 0.12) * 65535).astype(np.uint16)[..., None])
    (folder / "scene.yaml").write_text(SCENE)
    run = functools.partial(subprocess.run, capture_output=True, text=True, timeout=300)
    # --all: the mips as written (no effect here reads them, so the planner would drop them)
    baked = run([sys.executable, "-m", "texbake.cli", "bake", str(folder / "scene.yaml"), "--all"])
    assert baked.returncode == 0, baked.stderr
    web = folder / "web"
    written = run([sys.executable, "-m", "texbake.cli", "preview", str(folder / "scene.yaml"), "--web", str(web),
                   "--three", str(REPO / "node_modules" / "three")])
    assert written.returncode == 0, written.stderr
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_QuietHandler, directory=str(web)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        driven = run(["node", str(REPO / "tests" / "web" / "drive.mjs"),
                      f"http://127.0.0.1:{server.server_address[1]}/index.html", CHROMIUM], cwd=REPO)
    finally:
        server.shutdown()
        server.server_close()
    assert driven.returncode == 0, driven.stderr
    out = json.loads(driven.stdout)
    assert out["error"] is None, (out["error"], out["console"])
    return {"result": out["result"], "folder": folder, "notes": written.stderr}


def _as_stored(level: dict) -> np.ndarray:
    data = np.asarray(level["data"])
    if level["type"] == "Uint16Array":  # half floats, as three.js keeps them
        return data.astype(np.uint16).view(np.float16).astype(np.float32)
    if level["type"] == "Uint8Array":  # unorm8
        return data.astype(np.float32) / 255.0
    return data.astype(np.float32)


def test_three_decodes_every_level_and_face_as_texbakes_reader(page):
    files = page["result"]["files"]
    assert sorted(files) == ["files/sky.ktx2", "files/sky_three.ktx2", "files/volume.ktx2"]
    for name, decoded in files.items():
        ours = read_texture(page["folder"] / "out" / Path(name).name)
        assert len(decoded["levels"]) == len(ours.levels) > 1, name
        for level, (theirs, mine) in enumerate(zip(decoded["levels"], ours.levels)):
            values = _as_stored(theirs)
            channels = values.size // mine[..., 0].size
            values = values.reshape(mine.shape[:-1] + (channels,))
            assert np.array_equal(values[..., :mine.shape[-1]], mine), (name, level)
    # what the README says three.js makes of them
    assert files["files/sky.ktx2"]["class"] == "DataTexture"
    assert files["files/volume.ktx2"]["class"] == "Data3DTexture"


def test_envmap_reflection_is_not_mirrored(page):
    envmap = page["result"]["envmap"]
    # the landmark is at -X: on a mirror sphere seen from +Z it belongs on the left
    for name in ("files/sky.ktx2", "files/sky_three.ktx2"):
        assert envmap[name]["unmirrored"]["red_pixels"] > 50, envmap
        assert envmap[name]["unmirrored"]["red_mean_x"] < 0.4, envmap
    # three.js's own use of a GL-layout cube mirrors it; the threejs layout needs no fix
    assert envmap["files/sky.ktx2"]["as_loaded"]["red_mean_x"] > 0.6, envmap
    assert envmap["files/sky_three.ktx2"]["as_loaded"]["red_mean_x"] < 0.4, envmap
    assert "mirrors files/sky.ktx2 back" in page["notes"]


def test_normal_map_bump_reads_raised(page):
    bump = page["result"]["bump"]
    # lit from the upper right: a raised bump's upper-right flank faces the light
    assert bump["upper_right"] > bump["lower_left"] + 20, bump


def test_minified_volume_with_mips_renders_and_the_limit_is_stated(page):
    volume = page["result"]["volume"]
    assert volume["levels"] > 1
    assert 2000 < volume["level_0_only"]["covered"] < 128 * 128 and volume["level_0_only"]["mean"] > 40, volume
    # what the note is about: three.js leaves the mips of a 3D texture empty, so a mip filter reads black
    assert volume["with_mip_filter"]["mean"] < volume["level_0_only"]["mean"] / 3, volume
    assert "three.js uploads only level 0 of a 3D texture" in page["notes"]


def test_web_without_three_says_where_to_get_it(tmp_path):
    (tmp_path / "scene.yaml").write_text("output: out\nassets:\n  v: {type: noise3d, size: 8}\n"
                                         "effects:\n  - {type: solid, volume: v}\n")
    result = subprocess.run([sys.executable, "-m", "texbake.cli", "preview", str(tmp_path / "scene.yaml"), "--web",
                             str(tmp_path / "web"), "--three", str(tmp_path / "nowhere")], capture_output=True,
                            text=True, cwd=tmp_path, env=dict(os.environ, TEXBAKE_THREE=""))
    assert result.returncode == 3
    assert f"--three {tmp_path / 'nowhere'}: no build/three.module.js there" in result.stderr
    assert not (tmp_path / "web").exists()
