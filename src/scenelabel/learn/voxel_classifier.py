"""One voxel classifier: a linear SVM on HMP3D window features, calibrated to a probability.

HMP3D section V.A.1: "SVM training was performed using LIBLINEAR and the outputs are
transformed by a sigmoid to yield probabilities for the scene labeling MRF". Each class has its
own binary classifier on the features of windows of that class's size; this module is that
classifier. The learned state is a weight vector, a bias and the two sigmoid parameters, all
plain arrays, so a model file holds data only.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.special import expit

from scenelabel.errors import InvalidInputError, ModelFileError

# Platt's fit is skipped (the sigmoid falls back to the class prior) when the held-out decision
# values rank positives below negatives: a calibrated probability must grow with the score.
_MIN_SLOPE = 1e-6


class VoxelClassifier:
    """A linear SVM (liblinear) with Platt scaling: ``p(y = 1 | x) = 1 / (1 + exp(A f(x) + B))``.

    Parameters
    ----------
    C : float, default 1.0
        SVM regularisation (liblinear's default; the paper gives no value).
    class_weight : {"balanced"} or None, default "balanced"
        Class weights of the SVM, as scikit-learn's ``LinearSVC``.
    calibration_cv : int, default 3
        Folds of the cross-validation whose out-of-fold decision values fit the sigmoid.
    max_iter : int, default 5000
        Liblinear iterations.
    random_state : int or None
        Seeds the folds and liblinear.

    Attributes
    ----------
    coef_ : ndarray, shape (d,), float32
    intercept_ : float
    platt_a_, platt_b_ : float
        The sigmoid's slope (negative) and offset.
    n_features_in_ : int

    Notes
    -----
    The paper does not say how its sigmoid was fitted. Platt's method on out-of-fold decision
    values (Platt 1999, with the Newton solver of Lin, Lin and Weng 2007) keeps the sigmoid from
    trusting the training margins, which on a few hundred high-dimensional windows are nearly
    all beyond +/-1. With fewer than two examples of a class in the data, folds are impossible
    and the sigmoid is fitted on the training decision values instead.
    """

    def __init__(
        self,
        *,
        C: float = 1.0,
        class_weight: str | None = "balanced",
        calibration_cv: int = 3,
        max_iter: int = 5000,
        random_state: int | None = None,
    ) -> None:
        self.C = C
        self.class_weight = class_weight
        self.calibration_cv = calibration_cv
        self.max_iter = max_iter
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: np.ndarray) -> "VoxelClassifier":
        """Train the SVM on all of ``X`` and the sigmoid on out-of-fold decision values.

        Parameters
        ----------
        X : ndarray, shape (n, d)
            Window features.
        y : ndarray, shape (n,)
            1 for windows of the class, 0 for the others.
        """
        from sklearn.model_selection import StratifiedKFold

        X, y = _check_xy(X, y)
        counts = np.bincount(y, minlength=2)
        folds = min(int(self.calibration_cv), int(counts.min()))
        if folds >= 2:
            held_out = np.empty(len(y), dtype=np.float64)
            splitter = StratifiedKFold(n_splits=folds, shuffle=True, random_state=self.random_state)
            for train, test in splitter.split(X, y):
                svm = self._svm().fit(X[train], y[train])
                held_out[test] = svm.decision_function(X[test])
        else:
            held_out = None
        svm = self._svm().fit(X, y)
        self.coef_ = svm.coef_.ravel().astype(np.float32)
        self.intercept_ = float(svm.intercept_[0])
        self.n_features_in_ = X.shape[1]
        scores = self.decision_function(X) if held_out is None else held_out
        self.platt_a_, self.platt_b_ = fit_platt(scores, y)
        return self

    def _svm(self):
        from sklearn.svm import LinearSVC

        return LinearSVC(
            C=self.C,
            class_weight=self.class_weight,
            max_iter=self.max_iter,
            dual="auto",
            random_state=self.random_state,
        )

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """Signed SVM scores, shape (n,), float64 (positive: the class)."""
        X = self._check_features(X)
        return X @ self.coef_.astype(np.float64) + self.intercept_

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Calibrated ``p(class | window)``, shape (n,), strictly inside (0, 1)."""
        return self.probability(self.decision_function(X))

    def shift_prior(self, log_odds: float) -> "VoxelClassifier":
        """Move the calibrated probabilities to other class priors: every logit gains ``log_odds``.

        A sigmoid fitted on ``n_pos`` positives and ``n_neg`` negatives gives posteriors at that
        prior; ``shift_prior(np.log(n_neg / n_pos))`` makes them those of equal priors.
        """
        self.platt_b_ = float(self.platt_b_) - float(log_odds)
        return self

    def probability(self, scores: np.ndarray) -> np.ndarray:
        """The calibrated probability of decision values ``scores`` (the sigmoid alone)."""
        p = expit(-(self.platt_a_ * np.asarray(scores, dtype=np.float64) + self.platt_b_))
        return np.clip(p, 1e-12, 1 - 1e-12)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """1 where the calibrated probability is at least one half, else 0; shape (n,), int64."""
        return (self.predict_proba(X) >= 0.5).astype(np.int64)

    def _check_features(self, X: np.ndarray) -> np.ndarray:
        if not hasattr(self, "coef_"):
            raise InvalidInputError("this VoxelClassifier is not fitted yet")
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise InvalidInputError(f"features must have shape (n, {self.n_features_in_}), got {X.shape}")
        return X

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The learned state as plain arrays (for a model file)."""
        return {
            "coef": self.coef_,
            "intercept": np.array([self.intercept_], dtype=np.float64),
            "platt": np.array([self.platt_a_, self.platt_b_], dtype=np.float64),
        }

    def get_params(self) -> dict:
        """The constructor parameters (scikit-learn convention)."""
        return {
            "C": self.C,
            "class_weight": self.class_weight,
            "calibration_cv": self.calibration_cv,
            "max_iter": self.max_iter,
            "random_state": self.random_state,
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], params: dict | None = None) -> "VoxelClassifier":
        """Rebuild a fitted classifier from :meth:`to_arrays` output; ``params`` are its parameters."""
        try:
            coef = np.asarray(arrays["coef"], dtype=np.float32).ravel()
            intercept = np.asarray(arrays["intercept"], dtype=np.float64).ravel()
            platt = np.asarray(arrays["platt"], dtype=np.float64).ravel()
        except KeyError as exc:
            raise ModelFileError(f"voxel classifier arrays lack {exc.args[0]!r}") from None
        if (
            intercept.shape != (1,)
            or platt.shape != (2,)
            or not (np.isfinite(coef).all() and np.isfinite(intercept).all() and np.isfinite(platt).all())
        ):
            raise ModelFileError(
                "voxel classifier arrays are malformed (need finite coef (d,), intercept (1,), platt (2,))"
            )
        model = cls(**(params or {}))
        model.coef_ = coef
        model.intercept_ = float(intercept[0])
        model.platt_a_, model.platt_b_ = float(platt[0]), float(platt[1])
        model.n_features_in_ = len(coef)
        return model


def fit_platt(scores: np.ndarray, y: np.ndarray, *, max_iter: int = 100) -> tuple[float, float]:
    """Platt's sigmoid ``p = 1 / (1 + exp(A s + B))`` fitted to scores and binary targets.

    Parameters
    ----------
    scores : ndarray, shape (n,)
        Decision values.
    y : ndarray, shape (n,)
        Targets in {0, 1}.
    max_iter : int
        Newton iterations.

    Returns
    -------
    A, B : float
        With ``A < 0``, so probabilities grow with the score.

    Notes
    -----
    Platt's regularised targets ``(n+ + 1) / (n+ + 2)`` and ``1 / (n- + 2)`` and the
    backtracking Newton method of Lin, Lin and Weng (2007). When the best slope is not negative
    (the scores carry no usable ranking), the slope is set to a tiny negative value and ``B`` to
    the prior log-odds, so the output is close to the class frequency and still monotone.
    """
    scores = np.asarray(scores, dtype=np.float64).ravel()
    y = np.asarray(y).ravel().astype(bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    t = np.where(y, (n_pos + 1.0) / (n_pos + 2.0), 1.0 / (n_neg + 2.0))
    a, b = 0.0, float(np.log((n_neg + 1.0) / (n_pos + 1.0)))

    def objective(a: float, b: float) -> float:
        f = a * scores + b
        # sum of t*f + log(1 + exp(-f)), written stably.
        return float(np.sum(t * f + np.logaddexp(0.0, -f)))

    value = objective(a, b)
    for _ in range(max_iter):
        f = a * scores + b
        p = expit(-f)  # model probability of the positive class
        q = 1.0 - p
        d2 = p * q
        h11 = float(np.sum(scores * scores * d2)) + 1e-12
        h22 = float(np.sum(d2)) + 1e-12
        h21 = float(np.sum(scores * d2))
        d1 = t - p
        g1 = float(np.sum(scores * d1))
        g2 = float(np.sum(d1))
        if abs(g1) < 1e-5 and abs(g2) < 1e-5:
            break
        det = h11 * h22 - h21 * h21
        da = -(h22 * g1 - h21 * g2) / det
        db = -(-h21 * g1 + h11 * g2) / det
        gd = g1 * da + g2 * db
        step = 1.0
        while step >= 1e-10:
            na, nb = a + step * da, b + step * db
            new = objective(na, nb)
            if new < value + 1e-4 * step * gd:
                a, b, value = na, nb, new
                break
            step /= 2.0
        else:
            break
    if not a < -_MIN_SLOPE:
        warnings.warn(
            "held-out SVM scores do not rank the class above the others; probabilities fall back to the prior",
            RuntimeWarning,
            stacklevel=2,
        )
        a, b = -_MIN_SLOPE, float(np.log((n_neg + 1.0) / (n_pos + 1.0)))
    return float(a), float(b)


def _check_xy(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y).ravel()
    if X.ndim != 2 or len(X) != len(y):
        raise InvalidInputError(f"need features (n, d) and n targets, got {X.shape} and {y.shape}")
    if not np.isfinite(X).all():
        raise InvalidInputError("features hold NaN or infinite values")
    if not np.isin(y, (0, 1)).all():
        raise InvalidInputError("targets must be 0 (other) or 1 (the class)")
    y = y.astype(np.int64)
    if len(np.unique(y)) < 2:
        raise InvalidInputError("a voxel classifier needs windows of its class and of others")
    return X, y
