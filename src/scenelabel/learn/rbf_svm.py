"""C-SVC with an RBF kernel, C and gamma chosen by grid search (the segment paper, section 5.1).

The paper follows Hsu, Chang and Lin's "A practical guide to support vector classification":
LIBSVM's C-SVC with a Gaussian kernel, C and gamma from the grid C = 2^-5, 2^-3, ..., 2^15 and
gamma = 2^-15, 2^-13, ..., 2^3 by 4-fold cross-validation, a stopping tolerance of 0.1 during the
search and 1e-4 for the final model, the shrinking heuristic on, all classes weighted equally.
scikit-learn's ``SVC`` is LIBSVM.
"""

from __future__ import annotations

import warnings

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.model_selection import GridSearchCV, StratifiedKFold
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

# Hsu, Chang and Lin's coarse grid (section 3.2 of their guide), the paper's choice.
C_GRID = 2.0 ** np.arange(-5, 16, 2)
GAMMA_GRID = 2.0 ** np.arange(-15, 4, 2)


class RBFSVMGridSearch(ClassifierMixin, BaseEstimator):
    """RBF-kernel C-SVC on standardised features, with (C, gamma) picked by cross-validated grid search.

    Parameters
    ----------
    C_grid, gamma_grid : array-like of float
        The candidate values; default the Hsu-Chang-Lin grid (11 x 10 pairs).
    cv : int, default 4
        Folds of the stratified search (the paper's 4). Lowered to the size of the largest class
        when that is smaller.
    search_tol, final_tol : float, default 0.1 and 1e-4
        LIBSVM stopping tolerance during the search and for the final fit (the paper's values).
    shrinking : bool, default True
        LIBSVM's shrinking heuristic (on in the paper).
    standardize : bool, default True
        Standardise every feature (fitted on the training data) before the SVM; False when the
        caller has scaled the features already.
    scoring : str, default "accuracy"
        What the search maximises (Hsu et al. use cross-validation accuracy); any scikit-learn
        scorer name.
    n_jobs : int, default 1
        Parallel fits of the search (scikit-learn's joblib-backed ``GridSearchCV``).
    random_state : int, RandomState or None
        Shuffling of the search folds.

    Attributes
    ----------
    best_params_ : dict
        ``{"C": float, "gamma": float}``.
    best_score_ : float
        Mean cross-validated score of the best pair.
    cv_results_ : dict
        ``GridSearchCV.cv_results_`` of the search.
    model_ : sklearn.pipeline.Pipeline
        The final standardiser + SVC, fitted on all the data with ``final_tol``.
    classes_ : ndarray

    Notes
    -----
    Hsu et al. scale every feature linearly to [-1, 1] before training; we standardise each to
    zero mean and unit variance (fitted on the training data only), which serves the same end of
    keeping large-valued features from dominating the kernel. Classes with fewer members than
    folds make scikit-learn warn on every split; that warning is silenced here because the
    paper's data sets have such classes by design.
    """

    def __init__(
        self,
        *,
        C_grid=C_GRID,
        gamma_grid=GAMMA_GRID,
        cv: int = 4,
        search_tol: float = 0.1,
        final_tol: float = 1e-4,
        shrinking: bool = True,
        standardize: bool = True,
        scoring: str = "accuracy",
        n_jobs: int | None = 1,
        random_state=None,
    ):
        self.C_grid = C_grid
        self.gamma_grid = gamma_grid
        self.cv = cv
        self.search_tol = search_tol
        self.final_tol = final_tol
        self.shrinking = shrinking
        self.standardize = standardize
        self.scoring = scoring
        self.n_jobs = n_jobs
        self.random_state = random_state

    def _pipeline(self, tol: float) -> Pipeline:
        svc = SVC(kernel="rbf", tol=tol, shrinking=self.shrinking, class_weight=None)
        return Pipeline([("scale", StandardScaler() if self.standardize else "passthrough"), ("svc", svc)])

    def fit(self, X, y):
        """Search (C, gamma) by cross-validation, then fit the final model on all of ``X``."""
        X, y = validate_data(self, X, y, dtype=np.float64)
        check_classification_targets(y)
        classes, counts = np.unique(y, return_counts=True)
        if len(classes) < 2:
            raise ValueError(f"RBFSVMGridSearch needs at least 2 classes, got 1 class ({classes[0]!r})")
        grid = {
            "svc__C": [float(c) for c in np.ravel(self.C_grid)],
            "svc__gamma": [float(g) for g in np.ravel(self.gamma_grid)],
        }
        n_splits = int(min(self.cv, counts.max()))
        if n_splits >= 2:
            folds = StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=self.random_state)
            search = GridSearchCV(
                self._pipeline(self.search_tol), grid, scoring=self.scoring, cv=folds, n_jobs=self.n_jobs
            )
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="The least populated class", category=UserWarning)
                search.fit(X, y)
            best = {"C": search.best_params_["svc__C"], "gamma": search.best_params_["svc__gamma"]}
            self.best_score_ = float(search.best_score_)
            self.cv_results_ = search.cv_results_
        else:  # one example per class: nothing to cross-validate, take the grid's middle
            best = {
                "C": grid["svc__C"][len(grid["svc__C"]) // 2],
                "gamma": grid["svc__gamma"][len(grid["svc__gamma"]) // 2],
            }
            self.best_score_ = float("nan")
            self.cv_results_ = {}
        self.best_params_ = best
        self.model_ = clone(self._pipeline(self.final_tol)).set_params(svc__C=best["C"], svc__gamma=best["gamma"])
        self.model_.fit(X, y)
        self.classes_ = self.model_.classes_
        return self

    def predict(self, X) -> np.ndarray:
        """Predicted classes, shape (n,)."""
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return self.model_.predict(X)

    def decision_function(self, X) -> np.ndarray:
        """The final SVC's decision values (one-vs-one aggregated to one-vs-rest, as SVC)."""
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return self.model_.decision_function(X)
