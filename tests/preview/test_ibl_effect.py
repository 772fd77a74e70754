"""The ibl effect and envmap on a GGX chain: correct files pass on hard skies, broken ones fail.

Each broken case feeds one defect a user can make: the wrong roughness-to-LOD
mapping, a mirrored SH, a transposed BRDF table, irradiance without the cosine,
box mips where the GGX chain belongs.
"""

import math

import numpy as np
import pytest

from helpers import detailed_panoramas, direction_panorama, real_panoramas
from texbake import conventions
from texbake.bakers import brdf_lut, cube, ibl as ibl_stages
from texbake.preview import envmap, ibl
from texbake.preview.lighting import PanoramaSums

SIZE = (256, 256)


def half(array):
    return np.asarray(array, np.float32).astype(np.float16).astype(np.float32)


def baked(pano, size=64):
    """What texbake writes for an ibl effect, as read back (rgba16f / rg16f)."""
    spec = cube.CubeSpec(size=size, specular="ggx", sh="sh.json", irradiance="irr.ktx2").validate()
    level0 = cube.bake(spec, pano).levels[0]
    result = ibl_stages.bake_ibl(level0, spec, {}, "test")
    lut = half(brdf_lut.bake(brdf_lut.BrdfLutSpec(size=64).validate()).levels[0])
    return {"cube_levels": [half(level) for level in result.levels], "lut": lut,
            "sh_irradiance": np.array(result.sh["irradiance"]), "irradiance_levels": [half(result.irradiance)],
            "level0": level0}


def source(pano):
    return {"pano": pano, "latlong": "openexr", "yaw": 0.0, "filter": "area"}


def render(pano, files, **changes):
    args = {k: v for k, v in files.items() if k != "level0"}
    args.update(changes)
    return ibl.render(SIZE, source=source(pano), **args)


@pytest.fixture(scope="module")
def skies():
    skies = dict(detailed_panoramas(512), **real_panoramas())
    # a sky that is not mirror-symmetric in any axis, so a mirrored SH shows
    skies["directions"] = np.ascontiguousarray(direction_panorama(256, 512) * 0.5 + 0.6)
    return skies


@pytest.fixture(scope="module")
def files(skies):
    return {name: baked(pano) for name, pano in skies.items()}


@pytest.mark.parametrize("name", ["texture", "edges", "sun", "stars", "directions", "riverwalk_canarywharf",
                                  "bellparkpier_arboretum"])
@pytest.mark.parametrize("diffuse", ["sh", "cube"])
def test_correct_files_pass_on_hard_skies(ctx, skies, files, name, diffuse):
    result = render(skies[name], files[name], diffuse=diffuse)
    check = result.check
    assert check["status"] == "pass", check
    assert check["pixels"] >= 300
    assert check["split_sum_vs_full_brdf"] is not None
    assert result.settings["roughness_columns"] == [0.0, 0.5, 1.0]


@pytest.mark.parametrize("name", ["edges", "riverwalk_canarywharf"])
def test_wrong_roughness_to_lod_mapping_fails(ctx, skies, files, monkeypatch, name):
    monkeypatch.setattr(ibl, "LOD_EXPRESSION", "roughness * float(levels)")
    assert render(skies[name], files[name]).check["status"] == "fail"
    monkeypatch.setattr(ibl, "LOD_EXPRESSION", "roughness * roughness * float(levels - 1)")
    assert render(skies[name], files[name]).check["status"] == "fail"


def test_mirrored_sh_fails(ctx, skies, files):
    mirrored = files["directions"]["sh_irradiance"].copy()
    mirrored[[3, 4, 7]] *= -1  # x -> -x flips the terms odd in x
    assert render(skies["directions"], files["directions"], sh_irradiance=mirrored).check["status"] == "fail"


@pytest.mark.parametrize("name", ["sun", "riverwalk_canarywharf"])
def test_transposed_table_fails(ctx, skies, files, name):
    lut = np.ascontiguousarray(files[name]["lut"].transpose(1, 0, 2))
    assert render(skies[name], files[name], lut=lut).check["status"] == "fail"


def test_irradiance_without_the_cosine_fails(ctx, skies, files):
    energy, light, _, _ = PanoramaSums(skies["sun"], "openexr", 0.0).blocks(8)
    normals = conventions.face_directions(32).reshape(-1, 3)
    uniform = ((normals @ light.T > 0) @ energy / (2 * math.pi)).reshape(6, 32, 32, 3)
    result = render(skies["sun"], files["sun"], diffuse="cube", irradiance_levels=[half(uniform)])
    assert result.check["status"] == "fail"


def test_box_mips_in_place_of_the_ggx_chain_fail(ctx, skies, files):
    from texbake.kernels.mips import cube_mip_chain

    box = cube_mip_chain(files["edges"]["level0"])[:len(files["edges"]["cube_levels"])]
    assert render(skies["edges"], files["edges"], cube_levels=[half(b) for b in box]).check["status"] == "fail"


def test_without_a_source_it_is_unchecked(ctx, files):
    args = {k: v for k, v in files["sun"].items() if k != "level0"}
    assert ibl.render(SIZE, **args).check["status"] == "unchecked"


@pytest.mark.parametrize("name", ["texture", "sun", "stars", "riverwalk_canarywharf"])
def test_envmap_on_a_ggx_chain_passes_and_box_mips_fail(ctx, skies, files, name):
    src = dict(source(skies[name]), specular="ggx")
    levels = files[name]["cube_levels"]
    assert envmap.render(SIZE, levels, 0.5, src).check["status"] == "pass"
    from texbake.kernels.mips import cube_mip_chain

    box = [half(b) for b in cube_mip_chain(files[name]["level0"])[:len(levels)]]
    if name != "stars":  # black with sparse stars: a box and a GGX lobe both average to about black
        assert envmap.render(SIZE, box, 0.5, src).check["status"] == "fail"
