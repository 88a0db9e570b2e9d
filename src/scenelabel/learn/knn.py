"""k-nearest-neighbour classification with the chi-squared distance (the segment paper, Table 2).

Chapelle et al. (1999) found the chi-squared distance particularly good for colour histograms;
the segment paper uses it with k = 1, 3 and 5.
"""

from __future__ import annotations

import numba
import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data


@numba.njit(parallel=True, cache=True)
def _chi2_kernel(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    out = np.empty((a.shape[0], b.shape[0]))
    for i in numba.prange(a.shape[0]):
        for j in range(b.shape[0]):
            total = 0.0
            for k in range(a.shape[1]):
                s = a[i, k] + b[j, k]
                if s != 0.0:
                    d = a[i, k] - b[j, k]
                    total += d * d / s
            out[i, j] = total
    return out


def chi2_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Chi-squared distances between the rows of two non-negative arrays.

    Parameters
    ----------
    a : ndarray, shape (M, D)
    b : ndarray, shape (N, D)

    Returns
    -------
    ndarray, shape (M, N), float64
        ``d[i, j] = sum_k (a[i, k] - b[j, k])**2 / (a[i, k] + b[j, k])``, a term with
        ``a + b = 0`` counting 0 (no factor 1/2).
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"chi-squared distances need two 2D arrays with equal widths, got {a.shape} and {b.shape}")
    return _chi2_kernel(a, b)


class ChiSquaredKNN(ClassifierMixin, BaseEstimator):
    """k-nearest-neighbour classifier under the chi-squared distance.

    Parameters
    ----------
    n_neighbors : int, default 1
        k; the paper reports k = 1, 3 and 5 and finds k = 1 about as good as any.

    Attributes
    ----------
    classes_ : ndarray, shape (C,)
    n_features_in_ : int

    Notes
    -----
    Features must be non-negative (histograms, min-max scaled values). A vote tie goes to the
    tied class whose nearest member is closest.
    """

    def __init__(self, *, n_neighbors: int = 1):
        self.n_neighbors = n_neighbors

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.positive_only = True
        return tags

    def _check_non_negative(self, X: np.ndarray) -> None:
        if X.size and X.min() < 0:
            raise ValueError(
                "Negative values in data passed to ChiSquaredKNN: the chi-squared distance needs non-negative features"
            )

    def fit(self, X, y):
        """Store the training examples. ``X`` (n, d) non-negative, ``y`` (n,)."""
        X, y = validate_data(self, X, y, dtype=np.float64)
        check_classification_targets(y)
        self._check_non_negative(X)
        if not isinstance(self.n_neighbors, (int, np.integer)) or self.n_neighbors < 1:
            raise ValueError(f"n_neighbors must be a positive integer, got {self.n_neighbors!r}")
        self.classes_, self._y_index = np.unique(y, return_inverse=True)
        self._X = X
        return self

    def predict(self, X) -> np.ndarray:
        """Majority class among the k nearest training examples, shape (n,)."""
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        self._check_non_negative(X)
        k = min(int(self.n_neighbors), len(self._X))
        dist = chi2_distances(X, self._X)
        nearest = np.argsort(dist, axis=1, kind="stable")[:, :k]
        votes = np.zeros((len(X), len(self.classes_)))
        neighbour_class = self._y_index[nearest]
        np.add.at(votes, (np.arange(len(X))[:, None], neighbour_class), 1.0)
        # Tie-break: a bonus below one vote, larger for a class met earlier in distance order
        # (the loop runs backwards so that a class's nearest member writes last).
        bonus = np.zeros_like(votes)
        rows = np.arange(len(X))
        for column in range(k - 1, -1, -1):
            bonus[rows, neighbour_class[:, column]] = (k - column) / (k + 1.0)
        return self.classes_[np.argmax(votes + bonus, axis=1)]
