"""Texture validation on construction."""

import numpy as np
import pytest

from texbake.errors import BakeError
from texbake.texture import Texture, full_chain_length


def test_valid_kinds_and_extent():
    assert Texture("2d", [np.zeros((3, 5, 2))]).extent == (5, 3, 1)
    assert Texture("cube", [np.zeros((6, 4, 4, 3)), np.zeros((6, 2, 2, 3))]).extent == (4, 4, 1)
    assert Texture("volume", [np.zeros((2, 3, 4, 1)), np.zeros((1, 1, 2, 1))]).extent == (4, 3, 2)
    assert Texture("2d", [np.zeros((3, 5, 2), np.float64)]).levels[0].dtype == np.float32
    assert full_chain_length(5, 3) == 3 and full_chain_length(1) == 1 and full_chain_length(1024) == 11


@pytest.mark.parametrize(
    "kind,levels,message",
    [
        ("2d", [np.zeros((4, 4, 5))], "1 to 4 channels"),
        ("2d", [np.zeros((4, 4))], "3 dimensions"),
        ("cube", [np.zeros((5, 4, 4, 3))], r"\(6, N, N, C\)"),
        ("cube", [np.zeros((6, 4, 2, 3))], r"\(6, N, N, C\)"),
        ("2d", [np.zeros((4, 4, 1)), np.zeros((3, 2, 1))], "level 1 has shape"),
        ("2d", [np.zeros((1, 1, 1)), np.zeros((1, 1, 1))], "more than a full chain"),
        ("2d", [np.full((2, 2, 1), np.nan)], "NaN/Inf"),
        ("sphere", [np.zeros((2, 2, 1))], "kind must be one of"),
    ],
)
def test_invalid_textures(kind, levels, message):
    with pytest.raises(BakeError, match=message):
        Texture(kind, levels)


def test_nonfinite_allowed_when_asked():
    texture = Texture("2d", [np.full((2, 2, 1), np.inf)], allow_nonfinite=True)
    assert np.isinf(texture.levels[0]).all()
