"""K-SVD dictionary learning with the approximate atom update of Rubinstein et al. (2008).

K-SVD (Aharon, Elad and Bruckstein, IEEE TSP 2006) alternates sparse coding of the training
signals (here :func:`~scenelabel.features.omp.batch_omp_sparse`) with an update of each atom
and of the coefficients that use it. The approximate update (Rubinstein, Zibulevsky and
Elad, "Efficient implementation of the K-SVD algorithm using Batch OMP", 2008) replaces the
rank-one SVD of the restricted residual ``E_j`` by one step of power iteration,
``d = E_j g / ||E_j g||, g = E_j^T d``, computed without forming ``E_j``. HMP3D learns its
layer-1 and layer-2 dictionaries this way.

Signals and atoms are ROWS, as in scikit-learn's ``components_``.
"""

from __future__ import annotations

import contextlib
import time
from typing import Callable

import numba
import numpy as np
from joblib import effective_n_jobs
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import threadpool_limits

from scenelabel.errors import InvalidInputError
from scenelabel.features.omp import batch_omp, batch_omp_sparse
from scenelabel.progress import progress
from scenelabel.schema import Int, Num, Obj, Str

__all__ = ["INITS", "KSVD", "SWEEPS"]

# An atom used by fewer signals than this is replaced after the sweep (Rubinstein's ksvd.m
# ``use_thresh``): an atom that explains almost nothing is better spent elsewhere.
_MIN_USE = 4


# --------------------------------------------------------------------------------------------
# Initial dictionaries.
# --------------------------------------------------------------------------------------------


def _init_random(X: np.ndarray, n_components: int, rng: np.random.RandomState) -> np.ndarray:
    """Randomly chosen non-zero training signals, scaled to unit norm.

    With fewer non-zero signals than atoms, the remaining atoms are random unit vectors.
    """
    norms = np.sqrt(np.einsum("ij,ij->i", X, X, dtype=np.float64))
    nonzero = np.flatnonzero(norms > 0)
    rows = nonzero[rng.permutation(nonzero.size)[:n_components]]
    extra = rng.standard_normal((n_components - rows.size, X.shape[1]))
    extra /= np.maximum(np.linalg.norm(extra, axis=1, keepdims=True), np.finfo(np.float64).tiny)
    return np.vstack([X[rows] / norms[rows, None], extra]).astype(np.float32)


def _overcomplete_dct_1d(size: int, n_atoms: int) -> np.ndarray:
    """(n_atoms, size) unit rows: the constant atom, then cosines of growing frequency with
    their mean removed (Rubinstein's ``odctdict``)."""
    t = np.arange(size)
    atoms = np.cos(np.pi * np.outer(np.arange(n_atoms), t) / n_atoms)
    atoms[1:] -= atoms[1:].mean(axis=1, keepdims=True)
    norms = np.linalg.norm(atoms, axis=1, keepdims=True)
    return atoms / np.where(norms > 0, norms, 1.0)


def _init_dct(X: np.ndarray, n_components: int, rng: np.random.RandomState) -> np.ndarray:
    """Overcomplete separable DCT for cubic (p^3) or square (p^2) patches.

    Each axis gets ``ceil(n_components ** (1 / ndim))`` 1-D atoms; the separable products are
    ordered by total frequency (low first) and the first ``n_components`` kept.
    """
    d = X.shape[1]
    for ndim in (3, 2):
        side = round(d ** (1.0 / ndim))
        if side >= 2 and side**ndim == d:
            break
    else:
        raise InvalidInputError(
            f"init='dct' needs square (p*p) or cubic (p*p*p) patches, got {d} features per "
            "sample; use init='random' for other shapes (multi-channel patches included)"
        )
    per_axis = int(np.ceil(n_components ** (1.0 / ndim) - 1e-9))
    basis = _overcomplete_dct_1d(side, per_axis)
    freq = np.indices((per_axis,) * ndim).reshape(ndim, -1).sum(axis=0)
    order = np.argsort(freq, kind="stable")[:n_components]
    grids = np.unravel_index(order, (per_axis,) * ndim)
    atoms = basis[grids[0]]
    for axis in range(1, ndim):
        atoms = np.einsum("ai,aj->aij", atoms, basis[grids[axis]]).reshape(atoms.shape[0], -1)
    atoms /= np.linalg.norm(atoms, axis=1, keepdims=True)
    return atoms.astype(np.float32)


INITS: dict[str, Callable[[np.ndarray, int, np.random.RandomState], np.ndarray]] = {
    "random": _init_random,
    "dct": _init_dct,
}


# --------------------------------------------------------------------------------------------
# One dictionary update.
# --------------------------------------------------------------------------------------------


class _Donors:
    """The worst-represented training signals, handed out once each to replace atoms."""

    def __init__(self, X: np.ndarray, residuals: np.ndarray):
        self._X = X
        self._order = np.argsort(-residuals, kind="stable")
        self._order = self._order[residuals[self._order] > 0]
        self._next = 0

    def take(self) -> np.ndarray | None:
        """The next donor signal as a unit float32 atom, or None when none is left."""
        while self._next < self._order.size:
            row = self._X[self._order[self._next]].astype(np.float64)
            self._next += 1
            norm = np.linalg.norm(row)
            if norm > 0:
                return (row / norm).astype(np.float32)
        return None


def _sweep_numpy(X, D, indices, values, slots_of, starts, order) -> np.ndarray:
    """Approximate K-SVD update of the atoms in ``order``; D and values change in place.

    ``indices``/``values`` (n, width) are the padded sparse codes of ``X``;
    ``slots_of[starts[j]:starts[j + 1]]`` are the flat positions of atom j's coefficients.
    Returns the mask of atoms that no signal uses (left for the caller to replace).
    """
    n_atoms = D.shape[0]
    width = indices.shape[1]
    safe_idx = np.maximum(indices, 0)  # padded slots hold 0, so any atom index will do
    flat_values = values.reshape(-1)
    unused = np.zeros(n_atoms, dtype=bool)
    for j in order:
        slots = slots_of[starts[j] : starts[j + 1]]
        rows = slots // width
        g = flat_values[slots]
        if rows.size:
            Xr = X[rows]
            idx_r = safe_idx[rows]
            val_r = values[rows]
            # E_j g = X_I^T g - sum_{k != j} d_k (Gamma_k,I . g), without forming E_j.
            weights = np.bincount(idx_r.ravel(), weights=(val_r * g[:, None]).ravel(), minlength=n_atoms)
            weights[j] = 0.0
            atom = g @ Xr - weights.astype(np.float32) @ D
            norm = float(np.linalg.norm(atom))
        if not rows.size or not norm > 0:
            unused[j] = True
            continue
        atom /= norm
        # g = E_j^T d: the signals' residuals (atom j left out) projected on the new atom.
        proj = D @ atom
        proj[j] = 0.0
        flat_values[slots] = Xr @ atom - np.einsum("nt,nt->n", val_r, proj[idx_r])
        D[j] = atom
    return unused


# Reassociating a dot product changes only its rounding; it lets the loop vectorise.
@numba.njit(cache=True, fastmath={"reassoc"})
def _dot(a, b):
    s = 0.0
    for k in range(a.shape[0]):
        s += np.float64(a[k]) * np.float64(b[k])
    return s


@numba.njit(cache=True, fastmath=False)
def _sweep_numba(X, D, indices, values, slots_of, starts, order):
    """Same contract as :func:`_sweep_numpy`, touching only the atoms that share signals
    with the one being updated (their rows of D once each, not all of D)."""
    n_atoms, d = D.shape
    width = indices.shape[1]
    flat_values = values.reshape(-1)
    unused = np.zeros(n_atoms, dtype=np.bool_)
    acc = np.empty(d)
    atom = np.empty(d, dtype=np.float32)
    weight = np.zeros(n_atoms)
    proj = np.zeros(n_atoms)
    seen = np.full(n_atoms, -1, dtype=np.int64)
    support = np.empty(n_atoms, dtype=np.int64)
    for step in range(order.shape[0]):
        j = order[step]
        lo, hi = starts[j], starts[j + 1]
        if hi == lo:
            unused[j] = True
            continue
        # acc = E_j g = sum_i g_i x_i - sum_{k != j} weight_k d_k, weight = Gamma_{k,I} g.
        acc[:] = 0.0
        n_support = 0
        for p in range(lo, hi):
            i = slots_of[p] // width
            g = np.float64(flat_values[slots_of[p]])
            xi = X[i]
            for k in range(d):
                acc[k] += g * xi[k]
            for t in range(width):
                a = indices[i, t]
                if a >= 0 and a != j:
                    if seen[a] != step:
                        seen[a] = step
                        weight[a] = 0.0
                        support[n_support] = a
                        n_support += 1
                    weight[a] += g * values[i, t]
        for q in range(n_support):
            a = support[q]
            c = weight[a]
            da = D[a]
            for k in range(d):
                acc[k] -= c * da[k]
        norm = np.sqrt(_dot(acc, acc))
        if not norm > 0:
            unused[j] = True
            continue
        for k in range(d):
            atom[k] = acc[k] / norm
        # g = E_j^T atom: each signal's residual (atom j left out) projected on the atom.
        for q in range(n_support):
            proj[support[q]] = _dot(D[support[q]], atom)
        for p in range(lo, hi):
            i = slots_of[p] // width
            gi = _dot(X[i], atom)
            for t in range(width):
                a = indices[i, t]
                if a >= 0 and a != j:
                    gi -= values[i, t] * proj[a]
            flat_values[slots_of[p]] = gi
        D[j] = atom
    return unused


SWEEPS: dict[str, Callable] = {"numba": _sweep_numba, "numpy": _sweep_numpy}


def _update_atoms(X, D, indices, values, donors, rng, sweep="numba") -> np.ndarray:
    """One approximate K-SVD sweep over the atoms in random order, then the unused atoms
    replaced by donor signals; D and values change in place. Returns the replaced mask.

    Replacing after the sweep is the same as replacing on the way: an unused atom is in no
    signal's support, so no other atom's update sees it.
    """
    n_atoms = D.shape[0]
    flat = indices.ravel()
    used = np.nonzero(flat >= 0)[0]
    # Slots grouped by atom: slots_of[starts[j]:starts[j + 1]] are the code entries of atom j.
    slots_of = used[np.argsort(flat[used], kind="stable")]
    starts = np.searchsorted(flat[slots_of], np.arange(n_atoms + 1))
    order = rng.permutation(n_atoms)
    unused = SWEEPS[sweep](X, D, indices, values, slots_of, starts, order)
    replaced = np.zeros(n_atoms, dtype=bool)
    for j in order[unused[order]]:
        new = donors.take()
        if new is None:
            break
        D[j] = new
        replaced[j] = True
    return replaced


def _clear_dictionary(D, usecount, fresh, threshold, donors) -> int:
    """Replace near-duplicate or rarely used atoms by donor signals; returns how many.

    Atoms are visited in index order against the current dictionary, so of two near-copies
    only the first is replaced. ``fresh`` marks atoms that were just replaced (kept as they are).
    """
    coherence = np.abs(D @ D.T)
    np.fill_diagonal(coherence, 0.0)
    candidates = np.nonzero(((coherence > threshold).any(axis=1) | (usecount < _MIN_USE)) & ~fresh)[0]
    replaced = 0
    for j in candidates:
        cj = np.abs(D @ D[j])
        cj[j] = 0.0
        if cj.max() > threshold or usecount[j] < _MIN_USE:
            new = donors.take()
            if new is None:
                break
            D[j] = new
            replaced += 1
    return replaced


@contextlib.contextmanager
def _thread_limit(n_jobs):
    """Limit BLAS and numba threads to ``n_jobs`` (None: leave the defaults)."""
    if n_jobs is None:
        yield
        return
    n = effective_n_jobs(n_jobs)
    previous = numba.get_num_threads()
    try:
        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
        with threadpool_limits(n):
            yield
    finally:
        numba.set_num_threads(previous)


# --------------------------------------------------------------------------------------------
# Estimator.
# --------------------------------------------------------------------------------------------


class KSVD(TransformerMixin, BaseEstimator):
    """Dictionary learning by approximate K-SVD with batch-OMP sparse coding.

    Parameters
    ----------
    n_components : int, default 150
        Number of atoms (HMP3D's layer-1 M1 = 150; layer 2 uses M2 = 1000).
    n_nonzero_coefs : int, default 5
        Sparsity T of the training codes and of :meth:`transform` (HMP3D's T1 = 5); clipped
        to ``n_components``.
    max_iter : int, default 10
        K-SVD iterations (sparse coding + dictionary update).
    tol : float, default 1e-6
        Stop early once the training RMSE improves by less than ``tol`` (relative) from one
        iteration to the next and no atom was replaced.
    init : {"random", "dct"}, default "random"
        Initial dictionary: random non-zero training samples scaled to unit norm, or an
        overcomplete separable DCT (square or cubic patches only).
    coherence_threshold : float, default 0.99
        After each sweep an atom whose |cosine| with another exceeds this is replaced by the
        worst-represented signal (as are atoms used by fewer than 4 signals).
    n_jobs : int, optional
        Threads for BLAS and the OMP kernel during :meth:`fit` (None: library defaults).
    random_state : int, RandomState or None
        Seeds the initial dictionary and the atom order.
    verbose : bool, default False
        Print one line per iteration.

    Attributes
    ----------
    components_ : ndarray of shape (n_components, n_features), float32
        The learned unit-norm atoms.
    n_iter_ : int
        Iterations run.
    log_ : list of dict
        Per iteration: ``iteration``, ``rmse`` (root mean squared residual per feature of the
        iteration's sparse coding step, i.e. of the previous dictionary), ``replaced_unused``,
        ``replaced_coherent`` (atoms replaced by donor signals) and ``seconds``.
    n_features_in_ : int
        Features seen by :meth:`fit`.

    Notes
    -----
    Deviations from Rubinstein's reference ``ksvd.m``, for speed: donor signals for atom
    replacement are ranked by their residual at the sparse-coding step of the iteration
    rather than recomputed after each atom update; a donor is used at most once per
    iteration. The training RMSE is the one the OMP step reports, so it costs nothing.
    """

    # Checked at fit; n_jobs goes to joblib and random_state to scikit-learn, which check them.
    _constraints = Obj(
        {
            "n_components": Int(1),
            "n_nonzero_coefs": Int(1),
            "max_iter": Int(1),
            "tol": Num(0.0),
            "init": Str(choices=tuple(INITS)),
            "coherence_threshold": Num(0.0, 1.0, lo_open=True),
        },
        extra=True,
    )

    def __init__(
        self,
        *,
        n_components: int = 150,
        n_nonzero_coefs: int = 5,
        max_iter: int = 10,
        tol: float = 1e-6,
        init: str = "random",
        coherence_threshold: float = 0.99,
        n_jobs: int | None = None,
        random_state=None,
        verbose: bool = False,
    ):
        self.n_components = n_components
        self.n_nonzero_coefs = n_nonzero_coefs
        self.max_iter = max_iter
        self.tol = tol
        self.init = init
        self.coherence_threshold = coherence_threshold
        self.n_jobs = n_jobs
        self.random_state = random_state
        self.verbose = verbose

    def fit(self, X, y=None) -> "KSVD":
        """Learn the dictionary from training signals ``X`` (n_samples, n_features); returns self."""
        self._constraints.check(self.get_params(deep=False), "KSVD")
        X = validate_data(self, X, dtype=np.float32)
        # One layout for the numba sweep (each layout or a read-only array compiles anew),
        # and contiguous rows make the gathers cheap.
        X = np.ascontiguousarray(X) if X.flags.writeable else np.array(X, order="C")
        rng = check_random_state(self.random_state)
        n_features = X.shape[1]
        n_nonzero = min(self.n_nonzero_coefs, self.n_components)
        D = INITS[self.init](X, self.n_components, rng)
        self.log_ = []
        previous = np.inf
        with _thread_limit(self.n_jobs):
            for iteration in progress(
                range(1, self.max_iter + 1), desc=f"K-SVD iterations ({self.n_components} atoms)"
            ):
                start = time.perf_counter()
                codes = batch_omp_sparse(X, D, n_nonzero_coefs=n_nonzero)
                rmse = float(np.sqrt(np.mean(codes.residuals, dtype=np.float64) / n_features))
                donors = _Donors(X, codes.residuals)
                fresh = _update_atoms(X, D, codes.indices, codes.values, donors, rng)
                usecount = np.bincount(codes.indices[codes.values != 0], minlength=D.shape[0])
                coherent = _clear_dictionary(D, usecount, fresh, self.coherence_threshold, donors)
                unused = int(fresh.sum())
                self.log_.append(
                    {
                        "iteration": iteration,
                        "rmse": rmse,
                        "replaced_unused": unused,
                        "replaced_coherent": coherent,
                        "seconds": time.perf_counter() - start,
                    }
                )
                if self.verbose:
                    print(
                        f"KSVD iteration {iteration}: rmse {rmse:.6g}, "
                        f"replaced {unused} unused and {coherent} coherent atoms"
                    )
                converged = iteration > 1 and previous - rmse <= self.tol * previous and unused + coherent == 0
                previous = rmse
                if converged:
                    break
        self.components_ = D
        self.n_iter_ = iteration
        return self

    def transform(self, X) -> np.ndarray:
        """Batch-OMP codes of ``X`` over the learned atoms, shape (n_samples, n_components), float32."""
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float32, reset=False)
        return batch_omp(X, self.components_, n_nonzero_coefs=min(self.n_nonzero_coefs, self.n_components))

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.transformer_tags.preserves_dtype = ["float32"]
        return tags
