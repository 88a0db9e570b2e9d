import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.features.context import context_features
from scenelabel.io.segments import scene_bounds


def test_relative_size_and_position():
    scene = np.array([[0.0, 0.0, 0.0], [4.0, 2.0, 1.0], [np.nan, np.nan, np.nan]])
    bounds = scene_bounds(scene)
    np.testing.assert_allclose(bounds, [[0, 0, 0], [4, 2, 1]])
    segment = np.array([[1.0, 0.5, 0.5], [2.0, 1.5, 1.0]])
    f = context_features(segment, bounds)
    np.testing.assert_allclose(f, [0.25, 0.5, 0.5, 0.375, 0.5, 0.75])


def test_flat_scene_axis_gives_zero():
    bounds = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    f = context_features(np.array([[0.5, 0.5, 0.0]]), bounds)
    assert f[2] == 0 and f[5] == 0


def test_bad_input():
    with pytest.raises(InvalidInputError):
        context_features(np.zeros((0, 3)), np.zeros((2, 3)))
    with pytest.raises(InvalidInputError):
        scene_bounds(np.full((2, 3), np.nan))
