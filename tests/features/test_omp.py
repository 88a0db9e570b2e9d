"""Batch OMP against scikit-learn's orthogonal_mp_gram, plus the edge cases of the front door."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from sklearn.linear_model import orthogonal_mp_gram
from sklearn.utils.estimator_checks import parametrize_with_checks

from scenelabel.errors import InvalidInputError
from scenelabel.features.omp import BACKENDS, OMPCoder, batch_omp, batch_omp_sparse

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # sklearn's premature-stop warning


def _unit(a):
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def _random_data(seed=0, n=400, d=64, k=150):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, d)).astype(np.float32), _unit(rng.standard_normal((k, d))).astype(np.float32)


def _dct_dictionary(p=8, per_axis=11):
    """Overcomplete separable 2-D DCT over p x p patches (coherent atoms: a harder case)."""
    t = np.arange(p)
    basis = np.cos(np.pi * np.outer(np.arange(per_axis), t) / per_axis)
    basis[1:] -= basis[1:].mean(axis=1, keepdims=True)
    basis = _unit(basis)
    return _unit(np.einsum("ai,bj->abij", basis, basis).reshape(per_axis * per_axis, p * p))


def _planted_data(seed=1, n=400, sparsity=4, noise=0.01):
    rng = np.random.default_rng(seed)
    D = _dct_dictionary().astype(np.float32)
    codes = np.zeros((n, D.shape[0]))
    for row in codes:
        row[rng.choice(D.shape[0], sparsity, replace=False)] = rng.uniform(0.5, 2, sparsity) * rng.choice(
            [-1, 1], sparsity
        )
    X = codes @ D + noise * rng.standard_normal((n, D.shape[1]))
    return X.astype(np.float32), D


def _sklearn_codes(X, D, **mode):
    X64, D64 = X.astype(np.float64), D.astype(np.float64)
    gram, xy = D64 @ D64.T, D64 @ X64.T
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.atleast_2d(orthogonal_mp_gram(gram, xy, norms_squared=(X64**2).sum(1), **mode).T)


def _assert_same_codes(codes, ref):
    assert codes.dtype == np.float32
    np.testing.assert_array_equal(codes != 0, ref != 0)
    nz = ref != 0
    np.testing.assert_allclose(codes[nz], ref[nz], rtol=1e-4, atol=1e-6 * np.abs(ref).max())


DATA = {"random": _random_data, "planted-dct": _planted_data}
MODES = {"T=5": {"n_nonzero_coefs": 5}, "T=12": {"n_nonzero_coefs": 12}, "tol": {"tol": 0.05}}


@pytest.mark.parametrize("backend", sorted(BACKENDS))
@pytest.mark.parametrize("data", sorted(DATA))
@pytest.mark.parametrize("mode", sorted(MODES))
def test_codes_equal_sklearn(backend, data, mode):
    X, D = DATA[data]()
    if mode == "tol" and data == "random":
        kwargs = {"tol": 0.3 * float(np.median((X.astype(np.float64) ** 2).sum(1)))}
    else:
        kwargs = MODES[mode]
    ref = _sklearn_codes(X, D, **kwargs)
    assert (ref != 0).sum(1).max() > 1  # the case exercises more than one step
    _assert_same_codes(batch_omp(X, D, backend=backend, **kwargs), ref)


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_planted_codes_are_recovered(backend):
    # An incoherent random dictionary and 3-sparse noiseless signals: OMP finds the planted code.
    rng = np.random.default_rng(3)
    D = _unit(rng.standard_normal((150, 100))).astype(np.float32)
    planted = np.zeros((300, 150), dtype=np.float32)
    for row in planted:
        row[rng.choice(150, 3, replace=False)] = rng.uniform(1, 2, 3) * rng.choice([-1, 1], 3)
    codes = batch_omp(planted @ D, D, n_nonzero_coefs=3, backend=backend)
    exact = np.all(np.abs(codes - planted) < 1e-4, axis=1)
    assert exact.mean() >= 0.99


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_zero_signals_get_zero_codes(backend):
    X, D = _random_data(n=50)
    X[::3] = 0
    for kwargs in ({"n_nonzero_coefs": 5}, {"tol": 1.0}):
        codes = batch_omp(X, D, backend=backend, **kwargs)
        assert not codes[::3].any()
        assert (codes[1::3] != 0).any(axis=1).all()


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_chunking_and_sparse_form_agree(backend):
    X, D = _random_data(n=120)
    whole = batch_omp(X, D, tol=20.0, backend=backend)
    chunked = batch_omp(X, D, tol=20.0, chunk_size=7, backend=backend)
    # BLAS may round a 7-row product differently from a 120-row one: equal up to float32.
    np.testing.assert_array_equal(whole != 0, chunked != 0)
    np.testing.assert_allclose(whole, chunked, rtol=1e-4, atol=1e-5)
    sparse = batch_omp_sparse(X, D, tol=20.0, chunk_size=50, backend=backend)
    np.testing.assert_array_equal(sparse.toarray(), batch_omp(X, D, tol=20.0, chunk_size=50, backend=backend))
    assert sparse.indices.shape[1] == sparse.n_nonzero.max()
    np.testing.assert_array_equal(sparse.n_nonzero, (whole != 0).sum(1))
    true_residuals = ((X.astype(np.float64) - whole.astype(np.float64) @ D) ** 2).sum(1)
    np.testing.assert_allclose(sparse.residuals, true_residuals, rtol=1e-3, atol=1e-3)
    assert (sparse.residuals <= 20.0 * (1 + 1e-5)).all()


@pytest.mark.parametrize("backend", sorted(BACKENDS))
@pytest.mark.parametrize("mode", ["T=5", "tol"])
def test_code_does_not_depend_on_neighbours(backend, mode):
    # Signals that stop at different steps for different reasons side by side in one block
    # (the numba kernel runs signals in lockstep groups): each code is the one it gets alone.
    X, D = _random_data(n=37)
    X[2] = 0  # no atom at all
    X[5] = 3 * D[7]  # exact after one atom: the next correlation is at round-off level
    X[11] = D[3] - 2 * D[40]  # exact after two atoms
    X[13] *= 0.1  # within the tolerance from the start
    energy = (X.astype(np.float64) ** 2).sum(1)
    kwargs = {"n_nonzero_coefs": 5} if mode == "T=5" else {"tol": 0.3 * float(np.median(energy))}
    together = batch_omp_sparse(X, D, backend=backend, **kwargs)
    if mode == "T=5":
        assert together.n_nonzero[[2, 5, 11]].tolist() == [0, 1, 2]
    assert len(set(together.n_nonzero.tolist())) >= 4
    for i in range(X.shape[0]):
        alone = batch_omp_sparse(X[i : i + 1], D, backend=backend, **kwargs)
        assert alone.n_nonzero[0] == together.n_nonzero[i]
        m = alone.n_nonzero[0]
        np.testing.assert_array_equal(alone.indices[0, :m], together.indices[i, :m])
        np.testing.assert_allclose(alone.values[0, :m], together.values[i, :m], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(alone.residuals[0], together.residuals[i], rtol=1e-3, atol=1e-4 * energy[i])


def test_backends_agree():
    X, D = _planted_data(n=200)
    a, b = (batch_omp(X, D, n_nonzero_coefs=6, backend=name) for name in ("numpy", "numba"))
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_signal_within_tolerance_gets_no_atom():
    X, D = _random_data(n=10)
    energies = (X.astype(np.float64) ** 2).sum(1)
    codes = batch_omp(X, D, tol=float(np.median(energies)))
    assert not codes[energies <= np.median(energies)].any()
    assert codes[energies > np.median(energies)].any(axis=1).all()


def test_float64_input_and_precomputed_gram():
    X, D = _random_data(n=40)
    expected = batch_omp(X, D, n_nonzero_coefs=3)
    got = batch_omp(X.astype(np.float64), D.astype(np.float64), n_nonzero_coefs=3, gram=D.astype(np.float64) @ D.T)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    assert batch_omp(X[:0], D, n_nonzero_coefs=3).shape == (0, D.shape[0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"X": np.ones((3, 5))}, "features"),
        ({"X": np.array([[np.nan] * 8])}, "NaN"),
        ({"n_nonzero_coefs": 0}, "positive integer"),
        ({"n_nonzero_coefs": 11}, "exceeds"),
        ({"tol": -1.0}, "tol"),
        ({"backend": "fortran"}, "backend"),
        ({"gram": np.eye(3)}, "gram"),
        ({"dictionary": np.zeros((10, 8))}, "all-zero atom"),
        ({"n_nonzero_coefs": True}, "positive integer"),
        ({"n_nonzero_coefs": 2.5}, "positive integer"),
        ({"tol": float("nan")}, "tol"),
        ({"tol": "0.1"}, "tol"),
        ({"chunk_size": 0}, "chunk_size: expected a positive integer, got 0"),
        ({"chunk_size": None}, "chunk_size"),
    ],
)
def test_bad_input_is_refused(kwargs, match):
    args = {"X": np.ones((3, 8)), "dictionary": _unit(np.random.default_rng(0).standard_normal((10, 8)))}
    args.update(kwargs)
    X, D = args.pop("X"), args.pop("dictionary")
    with pytest.raises(InvalidInputError, match=match):
        batch_omp(X, D, **args)


def test_coder_uses_given_dictionary():
    X, D = _random_data(n=30)
    coder = OMPCoder(dictionary=D, n_nonzero_coefs=4).fit(X)
    np.testing.assert_array_equal(coder.transform(X), batch_omp(X, D, n_nonzero_coefs=4))
    with pytest.raises(InvalidInputError, match="features"):
        OMPCoder(dictionary=D[:, :10]).fit(X)


@parametrize_with_checks([OMPCoder()])
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)
