"""The calibrated linear voxel classifier."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError, ModelFileError
from scenelabel.learn.voxel_classifier import VoxelClassifier, fit_platt


def _data(n=240, d=40, noise=2.0, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d)).astype(np.float32)
    w = rng.normal(size=d)
    y = (X @ w + noise * rng.normal(size=n) > 0).astype(int)
    return X, y


def test_probabilities_are_in_open_interval_and_ordered_like_scores():
    X_all, y_all = _data(n=480)
    X, y = X_all[:240], y_all[:240]
    clf = VoxelClassifier(random_state=0).fit(X, y)
    scores = clf.decision_function(X)
    p = clf.predict_proba(X)
    assert p.shape == (len(X),)
    assert np.all((p > 0) & (p < 1))
    order = np.argsort(scores)
    assert np.all(np.diff(p[order]) >= 0)
    assert clf.platt_a_ < 0
    # A separable-ish problem: calibrated probabilities beat chance on held-out data.
    assert (clf.predict(X_all[240:]) == y_all[240:]).mean() > 0.7


def test_platt_matches_reference_fit():
    rng = np.random.default_rng(1)
    s = rng.normal(size=400)
    y = (s + rng.normal(size=400) > 0).astype(int)
    a, b = fit_platt(s, y)
    # Reference values of Platt's method (scikit-learn's _sigmoid_calibration gives the same).
    from sklearn.calibration import _sigmoid_calibration

    ra, rb = _sigmoid_calibration(s, y)
    assert a == pytest.approx(ra, rel=1e-4, abs=1e-6)
    assert b == pytest.approx(rb, rel=1e-4, abs=1e-6)


def test_uninformative_scores_fall_back_to_prior():
    s = np.linspace(-1, 1, 40)
    y = (s < 0).astype(int)  # scores rank the class last
    with pytest.warns(RuntimeWarning):
        a, b = fit_platt(s, y)
    assert a < 0
    p = 1 / (1 + np.exp(a * s + b))
    assert np.allclose(p, 0.5, atol=0.05)


def test_arrays_round_trip_gives_identical_outputs():
    X, y = _data()
    clf = VoxelClassifier(C=0.5, random_state=3).fit(X, y)
    back = VoxelClassifier.from_arrays(clf.to_arrays(), clf.get_params())
    np.testing.assert_array_equal(back.predict_proba(X), clf.predict_proba(X))
    assert back.get_params() == clf.get_params()


def test_bad_inputs_are_refused():
    X, y = _data(n=30)
    with pytest.raises(InvalidInputError):
        VoxelClassifier().fit(X, np.zeros(len(X)))  # one class only
    with pytest.raises(InvalidInputError):
        VoxelClassifier().fit(X, y * 2)
    clf = VoxelClassifier(random_state=0).fit(X, y)
    with pytest.raises(InvalidInputError):
        clf.predict_proba(X[:, :5])
    with pytest.raises(InvalidInputError):
        VoxelClassifier().predict_proba(X)
    broken = clf.to_arrays()
    broken["platt"] = np.array([np.nan, 0.0])
    with pytest.raises(ModelFileError):
        VoxelClassifier.from_arrays(broken)
