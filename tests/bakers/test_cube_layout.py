"""``--layout threejs``: the GL layout mirrored in x, what three.js samples for a cube texture."""

import json
import subprocess
import sys

import numpy as np
import pytest

from texbake import conventions
from texbake.bakers import cube
from texbake.bakers.ibl import bake_cube_set
from helpers import direction_panorama


def landmark_panorama(direction, height=64, width=128):
    """Black, with a bright disc of 20 degrees around ``direction`` (openexr preset)."""
    d = direction_panorama(height, width)
    pano = np.zeros((height, width, 3), np.float32)
    pano[(d @ np.asarray(direction, float)) > np.cos(np.radians(20.0))] = (5.0, 1.0, 0.5)
    return pano


def test_mirror_is_an_involution_and_mirrors_every_direction():
    faces = np.random.default_rng(0).random((6, 8, 8, 3)).astype(np.float32)
    mirrored = conventions.mirror_cube_x(faces)
    assert np.array_equal(conventions.mirror_cube_x(mirrored), faces)
    # the mirrored cube at d holds the original at (-dx, dy, dz), texel for texel
    directions = conventions.face_directions(8)
    face, a, b = conventions.direction_to_face(directions * np.array([-1.0, 1.0, 1.0]))
    rows, cols = np.floor(b * 8).astype(int), np.floor(a * 8).astype(int)
    assert np.array_equal(mirrored, faces[face, rows, cols])


def test_threejs_layout_is_the_gl_layout_mirrored_for_every_level_and_the_irradiance_cube():
    pano = landmark_panorama((-1.0, 0.2, 0.3))
    sets = {}
    for layout in ("gl", "threejs"):
        spec = cube.CubeSpec(size=16, specular="ggx", min_face=4, layout=layout, sh="sh.json",
                             irradiance="irr.ktx2").validate()
        sets[layout] = bake_cube_set(spec, pano, "test", sh=True, irradiance=True)
    gl, three = sets["gl"], sets["threejs"]
    assert len(gl.cube.levels) == len(three.cube.levels) == 3
    for ours, theirs in zip(gl.cube.levels, three.cube.levels):
        assert np.array_equal(conventions.mirror_cube_x(ours), theirs)
    assert np.array_equal(conventions.mirror_cube_x(gl.irradiance.levels[0]), three.irradiance.levels[0])
    assert gl.sh == three.sh  # coefficients stay in the GL frame
    assert three.cube.metadata["cube_layout"] == "threejs"
    # the landmark at -X: on face -X in the GL layout, on face +X (which three.js reads at -x) in threejs's
    level0 = {k: v.cube.levels[0][..., 0] for k, v in sets.items()}
    assert level0["gl"][1].max() > 1.0 and level0["gl"][0].max() == 0.0
    assert level0["threejs"][0].max() > 1.0 and level0["threejs"][1].max() == 0.0


def test_threejs_layout_is_refused_for_an_exr_cube(tmp_path):
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": landmark_panorama((1.0, 0.0, 0.0), 16, 32)}).write(str(tmp_path / "sky.exr"))
    result = subprocess.run([sys.executable, "-m", "texbake.cli", "cube", str(tmp_path / "sky.exr"), "-o",
                             str(tmp_path / "sky_cube.exr"), "--layout", "threejs"], capture_output=True, text=True)
    assert result.returncode == 3
    assert "layout: threejs is a KTX2 cube layout" in result.stderr
    assert not (tmp_path / "sky_cube.exr").exists()


@pytest.mark.gl
def test_scene_with_threejs_cubes_passes_the_envmap_and_ibl_checks(tmp_path):
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": landmark_panorama((-1.0, 0.2, 0.3)) + 0.2}).write(str(tmp_path / "sky.exr"))
    (tmp_path / "scene.yaml").write_text("""output: out
assets:
  sky: {type: cube, input: sky.exr, size: 32, layout: threejs, min_face: 4}
  lut: {type: brdf_lut, size: 32, samples: 256}
effects:
  - {type: envmap, cube: sky, roughness: 0.4}
  - {type: ibl, cube: sky, lut: lut, diffuse: cube}
preview: {size: [96, 96]}
""")
    for command in ("bake", "preview"):
        result = subprocess.run([sys.executable, "-m", "texbake.cli", command, str(tmp_path / "scene.yaml")],
                                capture_output=True, text=True)
        assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "out" / "preview" / "report.json").read_text())
    assert [e["status"] for e in report["effects"]] == ["pass", "pass"], report
    # a small render samples more densely instead of failing for want of sample pixels
    small = subprocess.run([sys.executable, "-m", "texbake.cli", "preview", str(tmp_path / "scene.yaml"), "--size",
                            "40x40", "-o", str(tmp_path / "small")], capture_output=True, text=True)
    assert small.returncode == 0, small.stderr
    report = json.loads((tmp_path / "small" / "report.json").read_text())
    assert all(e["status"] == "pass" and e["pixels"] >= 64 for e in report["effects"]), report
