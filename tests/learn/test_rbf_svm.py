import numpy as np
import pytest

from scenelabel.learn.rbf_svm import C_GRID, GAMMA_GRID, RBFSVMGridSearch


def test_default_grid_is_hsu_chang_lin():
    np.testing.assert_allclose(C_GRID, [2.0**e for e in range(-5, 16, 2)])
    np.testing.assert_allclose(GAMMA_GRID, [2.0**e for e in range(-15, 4, 2)])
    est = RBFSVMGridSearch()
    assert est.cv == 4 and est.search_tol == 0.1 and est.final_tol == 1e-4 and est.shrinking


def test_grid_search_picks_a_pair_and_classifies_rings():
    rng = np.random.default_rng(0)
    radius = np.r_[rng.uniform(0, 1, 60), rng.uniform(2, 3, 60)]
    angle = rng.uniform(0, 2 * np.pi, 120)
    X = np.c_[radius * np.cos(angle), radius * np.sin(angle)] * 100.0  # scale: standardised first
    y = np.r_[np.zeros(60, int), np.ones(60, int)]
    est = RBFSVMGridSearch(C_grid=2.0 ** np.array([-5, 1, 7]), gamma_grid=2.0 ** np.array([-15, -1, 3]), random_state=0)
    est.fit(X, y)
    assert est.best_params_["C"] in 2.0 ** np.array([-5, 1, 7])
    assert len(est.cv_results_["params"]) == 9
    assert est.best_score_ > 0.9
    assert est.model_.named_steps["svc"].tol == 1e-4
    assert (est.predict(X) == y).mean() > 0.95


def test_one_class_refused():
    with pytest.raises(ValueError, match="2 classes"):
        RBFSVMGridSearch().fit(np.ones((4, 2)), [1, 1, 1, 1])
