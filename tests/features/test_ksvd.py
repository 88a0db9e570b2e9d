"""K-SVD: atom recovery on planted data, initialisations, atom replacement, estimator checks."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.utils.estimator_checks import parametrize_with_checks

from scenelabel.errors import InvalidInputError
from scenelabel.features.ksvd import INITS, KSVD, SWEEPS, _clear_dictionary, _Donors, _update_atoms
from scenelabel.features.omp import batch_omp, batch_omp_sparse


def _planted(n, d, n_atoms=150, sparsity=5, noise=0.01, seed=0):
    rng = np.random.default_rng(seed)
    D = rng.standard_normal((n_atoms, d))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    codes = np.zeros((n, n_atoms))
    for row in codes:
        row[rng.choice(n_atoms, sparsity, replace=False)] = rng.standard_normal(sparsity)
    X = codes @ D + noise * rng.standard_normal((n, d))
    return X.astype(np.float32), D


def _recovered(learned, true, threshold=0.99):
    """Fraction of true atoms with a learned atom at |cos| > threshold."""
    return float((np.abs(learned.astype(np.float64) @ true.T).max(axis=0) > threshold).mean())


def test_recovers_planted_atoms():
    X, D = _planted(n=3000, d=100)
    model = KSVD(n_components=150, n_nonzero_coefs=5, max_iter=30, random_state=0).fit(X)
    assert _recovered(model.components_, D) >= 0.9
    rmse = [entry["rmse"] for entry in model.log_]
    assert rmse[-1] < 0.5 * rmse[0]
    assert rmse[-1] < 0.02  # about the noise level (0.01) once the atoms are found


def test_recovers_planted_atoms_in_64_dimensions():
    X, D = _planted(n=6000, d=64, seed=1)
    model = KSVD(n_components=150, n_nonzero_coefs=5, max_iter=50, random_state=0).fit(X)
    assert _recovered(model.components_, D) >= 0.95


def test_sweep_backends_agree():
    X, _ = _planted(n=800, d=30, n_atoms=40)
    rng = np.random.default_rng(1)
    D = rng.standard_normal((40, 30)).astype(np.float32)
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    D[7] = -D[3]  # a copy OMP never needs: unused, so replaced by a donor
    codes = batch_omp_sparse(X, D, n_nonzero_coefs=4)
    assert not (codes.indices == 7).any() or not (codes.indices == 3).any()
    results = []
    for name in sorted(SWEEPS):
        atoms, values = D.copy(), codes.values.copy()
        replaced = _update_atoms(
            X, atoms, codes.indices, values, _Donors(X, codes.residuals), np.random.RandomState(0), sweep=name
        )
        results.append((atoms, values, replaced))
    (a1, v1, r1), (a2, v2, r2) = results
    np.testing.assert_array_equal(r1, r2)
    assert r1.any()
    np.testing.assert_allclose(a1, a2, atol=1e-5)
    np.testing.assert_allclose(v1, v2, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(a1, axis=1), 1.0, rtol=1e-5)
    # The sweep lowers the error of the fixed supports (the codes were optimal for the old D).
    before = ((X - codes.toarray() @ D) ** 2).sum()
    after = ((X - codes._replace(values=v1).toarray() @ a1) ** 2).sum()
    assert after < before


def test_fitted_state_and_log():
    X, _ = _planted(n=600, d=36, n_atoms=40)
    model = KSVD(n_components=40, max_iter=4, random_state=0).fit(X)
    assert model.components_.shape == (40, 36) and model.components_.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(model.components_, axis=1), 1.0, rtol=1e-5)
    assert model.n_iter_ == len(model.log_) == 4
    assert [entry["iteration"] for entry in model.log_] == [1, 2, 3, 4]
    for entry in model.log_:
        assert set(entry) == {"iteration", "rmse", "replaced_unused", "replaced_coherent", "seconds"}
        assert entry["rmse"] > 0 and entry["seconds"] >= 0
    np.testing.assert_array_equal(model.transform(X), batch_omp(X, model.components_, n_nonzero_coefs=5))
    again = KSVD(n_components=40, max_iter=4, random_state=0, n_jobs=1).fit(X)
    np.testing.assert_allclose(again.components_, model.components_, atol=1e-5)


def test_stops_when_converged():
    X, _ = _planted(n=400, d=16, n_atoms=20, noise=0.0)
    model = KSVD(n_components=20, max_iter=50, tol=0.5, random_state=0).fit(X)
    assert model.n_iter_ < 50


def test_duplicate_and_unused_atoms_are_replaced():
    rng = np.random.default_rng(0)
    # Half the samples are one repeated signal: a random initial dictionary has many copies
    # of it; OMP uses one, and the unused copies must be replaced by other signals.
    X = rng.standard_normal((200, 20)).astype(np.float32)
    X[::2] = X[0]
    model = KSVD(n_components=30, n_nonzero_coefs=3, max_iter=3, random_state=0).fit(X)
    assert model.log_[0]["replaced_unused"] + model.log_[0]["replaced_coherent"] > 0
    G = np.abs(model.components_ @ model.components_.T)
    np.fill_diagonal(G, 0)
    assert (G > 0.99).sum() <= 2  # at most one near-duplicate pair left
    assert np.isfinite(model.components_).all()


def test_coherent_atoms_are_replaced_by_the_worst_signal():
    rng = np.random.default_rng(0)
    D = rng.standard_normal((6, 10)).astype(np.float32)
    D[4] = D[1] + 0.01 * rng.standard_normal(10)
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    X = rng.standard_normal((8, 10)).astype(np.float32)
    residuals = np.arange(8, dtype=np.float32)  # signal 7 is the worst represented
    before = D.copy()
    replaced = _clear_dictionary(D, np.full(6, 10), np.zeros(6, dtype=bool), 0.99, _Donors(X, residuals))
    assert replaced == 1
    np.testing.assert_allclose(D[1], X[7] / np.linalg.norm(X[7]), rtol=1e-6)  # first of the pair
    np.testing.assert_array_equal(np.delete(D, 1, axis=0), np.delete(before, 1, axis=0))
    # A rarely used atom goes too, and a freshly replaced one is left alone.
    D = before.copy()
    usecount = np.array([10, 10, 10, 1, 10, 2])
    fresh = np.array([False, True, False, False, True, True])
    assert _clear_dictionary(D, usecount, fresh, 0.99, _Donors(X, residuals)) == 1
    np.testing.assert_allclose(D[3], X[7] / np.linalg.norm(X[7]), rtol=1e-6)


@pytest.mark.parametrize(("side", "ndim"), [(5, 3), (8, 2)])
def test_dct_init(side, ndim):
    rng = np.random.default_rng(0)
    X = rng.standard_normal((50, side**ndim)).astype(np.float32)
    model = KSVD(n_components=150, init="dct", max_iter=1, random_state=0)
    atoms = INITS["dct"](X, 150, np.random.RandomState(0))
    assert atoms.shape == (150, side**ndim)
    np.testing.assert_allclose(np.linalg.norm(atoms, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(atoms[0], atoms[0].mean(), rtol=1e-5)  # the DC atom first
    # Separable: each atom reshaped to the patch has rank one along the first axis.
    patch = atoms[7].reshape(side, -1)
    assert np.linalg.matrix_rank(patch, tol=1e-4) == 1
    assert model.fit(X).components_.shape == (150, side**ndim)


def test_dct_init_refuses_other_shapes():
    X = np.random.default_rng(0).standard_normal((30, 375)).astype(np.float32)  # 3 x 5^3
    with pytest.raises(InvalidInputError, match="cubic"):
        KSVD(n_components=10, init="dct").fit(X)


@pytest.mark.parametrize(
    "params",
    [
        {"n_components": 0},
        {"n_nonzero_coefs": 2.5},
        {"max_iter": -1},
        {"tol": -1.0},
        {"init": "pca"},
        {"coherence_threshold": 1.5},
        {"n_components": True},
        {"max_iter": None},
        {"tol": float("nan")},
        {"coherence_threshold": 0},
    ],
)
def test_bad_parameters_are_refused(params):
    ((name, value),) = params.items()
    with pytest.raises(InvalidInputError, match=f"^KSVD.{name}: expected .*, got {value!r}$"):
        KSVD(**params).fit(np.ones((10, 4)))


@parametrize_with_checks([KSVD(max_iter=3)])
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)
