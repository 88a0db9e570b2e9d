import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scenelabel.errors import InvalidInputError
from scenelabel.features.shape import (
    bounding_box_proportions,
    eigenvalue_features,
    minimum_bounding_box,
    scatter_eigenvalues,
    shape_features,
)

rng = np.random.default_rng(0)
LINE = np.c_[rng.uniform(-1, 1, 2000), rng.normal(0, 1e-3, 2000), rng.normal(0, 1e-3, 2000)]
PLANE = np.c_[rng.uniform(-1, 1, 2000), rng.uniform(-1, 1, 2000), rng.normal(0, 1e-3, 2000)]
_ball = rng.normal(size=(4000, 3))
BALL = _ball / np.linalg.norm(_ball, axis=1, keepdims=True) * rng.uniform(0, 1, (4000, 1)) ** (1 / 3)


def test_eigenvalues_sorted_ascending():
    lam = scatter_eigenvalues(PLANE)
    assert np.all(np.diff(lam) >= 0)
    np.testing.assert_allclose(lam, [0, 1 / 3, 1 / 3], atol=0.03)  # variance of U(-1, 1) is 1/3


def test_line_plane_ball_paper_convention():
    # paper: linearity l1 - l0, planarity l1 - l2, scatter l0 (eigenvalues ascending)
    lin, plan, scat = eigenvalue_features(LINE)
    assert abs(lin) < 1e-4 and plan == pytest.approx(-1 / 3, abs=0.03) and scat < 1e-5
    lin, plan, scat = eigenvalue_features(PLANE)
    assert lin == pytest.approx(1 / 3, abs=0.03) and abs(plan) < 0.03 and scat < 1e-5
    lin, plan, scat = eigenvalue_features(BALL)
    assert abs(lin) < 0.03 and abs(plan) < 0.03 and scat == pytest.approx(0.2, abs=0.02)  # E[x^2] in a unit ball


def test_line_plane_ball_lalonde_convention():
    line = eigenvalue_features(LINE, convention="lalonde")
    plane = eigenvalue_features(PLANE, convention="lalonde")
    ball = eigenvalue_features(BALL, convention="lalonde")
    assert np.argmax([line[0], plane[0], ball[0]]) == 0  # linearity highest for the line
    assert np.argmax([line[1], plane[1], ball[1]]) == 1  # planarity highest for the plane
    assert np.argmax([line[2], plane[2], ball[2]]) == 2  # scatter highest for the ball
    with pytest.raises(InvalidInputError):
        eigenvalue_features(LINE, convention="nope")


def _box_points(sides, n=3000, seed=1):
    r = np.random.default_rng(seed)
    return (r.uniform(-0.5, 0.5, size=(n, 3)) * np.asarray(sides)) + [2.0, -1.0, 0.5]


def test_bounding_box_of_a_box_recovers_its_sides():
    pts = _box_points([0.6, 0.2, 0.1])
    turned = pts @ Rotation.from_euler("xyz", [30, -50, 70], degrees=True).as_matrix().T
    rotation, extents, centre = minimum_bounding_box(turned)
    np.testing.assert_allclose(np.sort(extents), [0.1, 0.2, 0.6], atol=0.01)
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
    local = (turned - centre) @ rotation
    np.testing.assert_allclose(np.ptp(local, axis=0), extents)
    np.testing.assert_allclose((local.min(axis=0) + local.max(axis=0)) / 2, 0, atol=1e-9)


def test_square_plate_is_not_left_diagonal():
    # PCA is degenerate in a square's plane; the rotation search must still find its edges.
    r = np.random.default_rng(2)
    plate = np.c_[r.uniform(0, 1, 3000), r.uniform(0, 1, 3000), r.normal(0, 1e-4, 3000)]
    plate = plate @ Rotation.from_euler("z", 30, degrees=True).as_matrix().T
    np.testing.assert_allclose(np.sort(minimum_bounding_box(plate)[1])[1:], [1, 1], atol=0.01)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_proportions_unchanged_by_rotation(seed):
    pts = _box_points([0.5, 0.3, 0.05], seed=seed)
    base = bounding_box_proportions(pts)
    assert base.sum() == pytest.approx(1.0) and np.all(np.diff(base) >= 0)
    np.testing.assert_allclose(base, np.array([0.05, 0.3, 0.5]) / 0.85, atol=0.01)
    for angles in Rotation.random(4, random_state=seed).as_matrix():
        np.testing.assert_allclose(bounding_box_proportions(pts @ angles.T + 3.0), base, atol=2e-3)


def test_shape_features_layout_and_errors():
    f = shape_features(PLANE)
    assert f.shape == (6,)
    np.testing.assert_allclose(f[:3], eigenvalue_features(PLANE))
    with pytest.raises(InvalidInputError):
        shape_features(np.array([[0.0, np.nan, 0.0]]))
    np.testing.assert_allclose(bounding_box_proportions(np.zeros((1, 3))), [1 / 3] * 3)
