import numpy as np
import pytest
from sklearn.utils.estimator_checks import parametrize_with_checks

from scenelabel.learn.knn import ChiSquaredKNN, chi2_distances


def test_chi2_distance_by_hand():
    a = np.array([[1.0, 2.0, 0.0, 3.0]])
    b = np.array([[3.0, 2.0, 0.0, 1.0], [1.0, 2.0, 0.0, 3.0]])
    # (1-3)^2/4 + 0 + (0/0 -> 0) + (3-1)^2/4 = 1 + 1
    np.testing.assert_allclose(chi2_distances(a, b), [[2.0, 0.0]])
    rng = np.random.default_rng(0)
    x, y = rng.random((5, 7)), rng.random((4, 7))
    brute = ((x[:, None] - y[None]) ** 2 / (x[:, None] + y[None])).sum(-1)
    np.testing.assert_allclose(chi2_distances(x, y), brute)
    with pytest.raises(ValueError):
        chi2_distances(x, rng.random((3, 6)))


def test_nearest_neighbour_votes_and_ties():
    X = np.array([[1.0, 0.0], [0.9, 0.1], [0.0, 1.0], [0.1, 0.9], [0.2, 0.8]])
    y = np.array(["a", "a", "b", "b", "b"])
    knn = ChiSquaredKNN(n_neighbors=1).fit(X, y)
    assert list(knn.predict([[0.95, 0.05], [0.05, 0.95]])) == ["a", "b"]
    # k = 2 and a 1-1 tie: the nearer neighbour's class wins
    knn2 = ChiSquaredKNN(n_neighbors=2).fit(X[[0, 2]], y[[0, 2]])
    assert list(knn2.predict([[0.6, 0.4], [0.4, 0.6]])) == ["a", "b"]
    # k = 3: two b's outvote the nearest a
    X3 = np.array([[0.5, 0.5], [0.3, 0.7], [0.25, 0.75]])
    assert ChiSquaredKNN(n_neighbors=3).fit(X3, ["a", "b", "b"]).predict([[0.5, 0.5]])[0] == "b"


def test_negative_features_refused():
    with pytest.raises(ValueError, match="non-negative"):
        ChiSquaredKNN().fit(np.array([[-1.0, 0.0], [1.0, 0.0]]), [0, 1])


@parametrize_with_checks([ChiSquaredKNN(n_neighbors=3)])
def test_sklearn_compatible(estimator, check):
    check(estimator)
