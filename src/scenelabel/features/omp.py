"""Batch orthogonal matching pursuit: sparse codes of many signals over one dictionary.

Batch OMP (Rubinstein, Zibulevsky and Elad, "Efficient implementation of the K-SVD
algorithm using Batch Orthogonal Matching Pursuit", CS Technion report, 2008) precomputes
the Gram matrix ``G = D D^T`` once and the correlations ``alpha0 = X D^T`` of a whole block
of signals in one float32 matrix product; after that, each signal's greedy steps touch only
``G`` and ``alpha0`` (never the signal itself) and solve the growing least-squares system
with a progressive Cholesky factorisation.

The steps run in a numba kernel that releases the GIL (short codes in lockstep groups of
signals, whose independent chains of scalar work overlap); a vectorised numpy backend gives
the same codes (the tests hold the two against each other). Work is cut into blocks of
signals; with numba the blocks run side by side in threads, each computing its own
correlations with a one-thread BLAS product and then its steps while the correlations are
still in cache.

Conventions follow scikit-learn's ``components_``: signals and atoms are ROWS.
"""

from __future__ import annotations

import functools
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, NamedTuple

import numba
import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import ThreadpoolController

from scenelabel.errors import InvalidInputError
from scenelabel.schema import Int, Num, Obj, Optional, Str

__all__ = ["BACKENDS", "OMPCoder", "SparseCodes", "batch_omp", "batch_omp_sparse"]

# Steps stop when the best remaining correlation is at float32 round-off level relative to
# the signal (scikit-learn's test ``alpha**2 < eps`` made scale-free), or when the new atom
# is linearly dependent on the chosen ones (``Lkk <= eps * G[k, k]``).
_EPS = float(np.finfo(np.float32).eps)

# Fewest signals per block when blocks are spread over threads: each block runs one GEMM
# and allocates its work buffers once, so blocks should not be tiny.
_MIN_BLOCK = 64
# Blocks a threaded backend splits a call into (eight per thread on two cores, for balance).
# A fixed number, not one per thread: a block's GEMM rounds its rows by the block's shape, so
# the codes are then the same bits whatever the threads (a worker process has one).
_BLOCKS = 16

# Correlation rows are padded with zero columns to a multiple of this many atoms: the
# kernel's loops over atoms (argmax, residual-correlation update) run 32 floats per
# iteration (4 x 8-wide, unrolled), and a multiple of 32 leaves no scalar remainder
# (150 atoms padded to 160 took about 10 % less step time). A zero column is never chosen.
_PAD = 32


class SparseCodes(NamedTuple):
    """Sparse OMP codes in a padded row format.

    Attributes
    ----------
    indices : ndarray of shape (n_signals, width), int32
        Atom indices of each signal's code in selection order; ``-1`` pads unused slots.
    values : ndarray of shape (n_signals, width), float32
        The matching coefficients; ``0`` in padded slots.
    n_nonzero : ndarray of shape (n_signals,), int32
        Number of atoms used by each signal.
    residuals : ndarray of shape (n_signals,), float32
        Squared residual norm ``||x - code @ D||^2`` of each signal.
    n_atoms : int
        Dictionary size (the width of the dense codes).
    """

    indices: np.ndarray
    values: np.ndarray
    n_nonzero: np.ndarray
    residuals: np.ndarray
    n_atoms: int

    def toarray(self) -> np.ndarray:
        """Dense codes, shape (n_signals, n_atoms), float32."""
        out = np.zeros((self.indices.shape[0], self.n_atoms), dtype=np.float32)
        _scatter(out, self.indices, self.values)
        return out


def _scatter(out: np.ndarray, indices: np.ndarray, values: np.ndarray) -> None:
    """Write padded sparse rows into the zeroed dense block ``out``."""
    rows, slots = np.nonzero(indices >= 0)
    out[rows, indices[rows, slots]] = values[rows, slots]


# --------------------------------------------------------------------------------------------
# numpy backend: the OMP steps vectorised over the signals of a block that are still active.
# --------------------------------------------------------------------------------------------


def _omp_steps_numpy(Xb, alpha0, gram64, gram32, max_atoms, tol, use_tol, indices, values, counts, residuals, dense):
    """Batch OMP steps of one block of signals, filling the output arrays in place.

    ``Xb`` (n, d) float32 signals and ``alpha0 = Xb @ D.T`` (n, K') float32 their
    correlations, zero-padded to K' >= K atoms; ``gram64`` the (K, K) Gram matrix and
    ``gram32`` the same in float32, its columns zero-padded to K';
    ``max_atoms`` the largest support; ``tol`` the squared-residual target (used when
    ``use_tol``). Outputs: ``indices``/``values`` (n, max_atoms) padded codes, ``counts`` (n,)
    atoms used (-1 for a row with non-finite correlations), ``residuals`` (n,) squared
    residual norms, and ``dense`` (n, K) rows to write the dense codes into, whole (or 0
    rows to skip).
    """
    n, n_atoms = alpha0.shape
    sqnorm = np.einsum("ij,ij->i", Xb, Xb, dtype=np.float64)
    residuals[:] = sqnorm
    counts[:] = 0
    finite = np.isfinite(alpha0).all(axis=1)
    counts[~finite] = -1
    rows = np.nonzero(finite)[0]
    if use_tol:
        rows = rows[sqnorm[rows] > tol]
    alpha = np.abs(alpha0[rows])
    cap = min(max_atoms, 8)
    chol = np.zeros((rows.size, cap, cap))
    sel = np.zeros((rows.size, max_atoms), dtype=np.int64)
    a0 = np.zeros((rows.size, max_atoms))
    diag = np.diag(gram64)
    for k in range(max_atoms):
        if rows.size == 0:
            break
        lam = np.argmax(alpha, axis=1)
        best = alpha[np.arange(rows.size), lam].astype(np.float64)
        ok = (best * best > _EPS * sqnorm[rows]) & ~(sel[:, :k] == lam[:, None]).any(axis=1)
        w = np.empty((rows.size, k))
        if k:
            if k >= cap:  # grow the Cholesky factors (tolerance mode with many atoms)
                cap = min(max_atoms, 2 * cap)
                grown = np.zeros((rows.size, cap, cap))
                grown[:, :k, :k] = chol[:, :k, :k]
                chol = grown
            rhs = gram64[sel[:, :k], lam[:, None]]
            for r in range(k):
                w[:, r] = (rhs[:, r] - np.einsum("nc,nc->n", chol[:, r, :r], w[:, :r])) / chol[:, r, r]
        lkk = diag[lam] - np.einsum("nc,nc->n", w, w)
        ok &= lkk > _EPS * diag[lam]
        keep = np.nonzero(ok)[0]
        rows, lam, w, lkk = rows[keep], lam[keep], w[keep], lkk[keep]
        chol, sel, a0 = chol[keep], sel[keep], a0[keep]
        chol[:, k, :k] = w
        chol[:, k, k] = np.sqrt(lkk)
        sel[:, k] = lam
        a0[:, k] = alpha0[rows, lam]
        m = k + 1
        # L L^T gamma = alpha0[support]: forward then backward substitution.
        y = np.empty((rows.size, m))
        for r in range(m):
            y[:, r] = (a0[:, r] - np.einsum("nc,nc->n", chol[:, r, :r], y[:, :r])) / chol[:, r, r]
        gamma = np.empty((rows.size, m))
        for r in range(m - 1, -1, -1):
            gamma[:, r] = (y[:, r] - np.einsum("nc,nc->n", chol[:, r + 1 : m, r], gamma[:, r + 1 :])) / chol[:, r, r]
        # For the least-squares gamma, ||x - gamma D_I||^2 = ||x||^2 - gamma . alpha0_I.
        res = sqnorm[rows] - np.einsum("nc,nc->n", gamma, a0[:, :m])
        indices[rows, :m] = sel[:, :m]
        values[rows, :m] = gamma
        counts[rows] = m
        residuals[rows] = np.maximum(res, 0.0)
        go = np.ones(rows.size, dtype=bool) if m < max_atoms else np.zeros(rows.size, dtype=bool)
        if use_tol:
            go &= res > tol
        keep = np.nonzero(go)[0]
        rows, sel, a0, chol, gamma = rows[keep], sel[keep], a0[keep], chol[keep], gamma[keep]
        alpha = alpha0[rows].copy()
        for r in range(m):
            alpha -= gamma[:, r, None].astype(np.float32) * gram32[sel[:, r]]
        alpha = np.abs(alpha)
    if dense.shape[0]:
        dense[:] = 0
        _scatter(dense, indices, values)


# --------------------------------------------------------------------------------------------
# numba backend: one signal per iteration, parallel over blocks of signals.
# --------------------------------------------------------------------------------------------

# float32 bit patterns: with the sign bit cleared, the int32 order is the order of |x|, and
# anything at or above the infinity pattern is inf or NaN. Integer max/min reductions
# vectorise without fast-math, so the argmax over |alpha| runs in SIMD.
_ABS_MASK = np.int32(0x7FFFFFFF)
_INF_BITS = np.int32(0x7F800000)


# Reassociating a sum of squares changes only its rounding; it lets the loop vectorise.
@numba.njit(cache=True, fastmath={"reassoc"})
def _sqnorm(row):
    s = 0.0
    for j in range(row.shape[0]):
        v = np.float64(row[j])
        s += v * v
    return s


@numba.njit(cache=True, fastmath=False)
def _argmax_abs(bits):
    """(index, abs-bit-pattern) of the largest |x| of a float32 array seen as int32.

    Kept in int32 throughout (numba would widen to int64 and halve the SIMD width).
    """
    n = bits.shape[0]
    top = np.int32(0)
    for j in range(n):
        v = np.int32(bits[j] & _ABS_MASK)
        top = v if v > top else top
    none = np.int32(n)
    lam = none
    for j in range(n):
        c = np.int32(j) if np.int32(bits[j] & _ABS_MASK) == top else none
        lam = c if c < lam else lam
    return lam, top


@numba.njit(cache=True, fastmath=False)
def _residual_correlations(alpha, a0row, gram32, sel, gamma, g, m):
    """alpha = alpha0 - G[support].T gamma for signal ``g`` of a group, one Gram row at a time.

    ``sel`` and ``gamma`` are (max_atoms, group). A function of its own: inlined in the
    step loop, the same loops ran about twice slower.
    """
    n_atoms = alpha.shape[0]
    c = np.float32(gamma[0, g])
    row = gram32[sel[0, g]]
    for j in range(n_atoms):
        alpha[j] = a0row[j] - c * row[j]
    for r in range(1, m):
        c = np.float32(gamma[r, g])
        row = gram32[sel[r, g]]
        for j in range(n_atoms):
            alpha[j] -= c * row[j]


# Inlined into the block loop (numba IR inlining): as a call it cost about 10 % more.
@numba.njit(cache=True, fastmath=False, inline="always")
def _omp_one(
    bits0, a0row, x2, gram64, gram32, max_atoms, tol, use_tol, chol, inv, alpha, bits, sel, a0, y, gamma, sel2, gamma2
):
    """OMP steps of one signal into ``sel[:m], gamma[:m]``; returns (m, squared residual).

    ``bits0`` is ``a0row`` viewed as int32 (``bits`` likewise for ``alpha``); m = -1 flags a
    non-finite correlation. ``chol`` holds the Cholesky factor packed by rows (row r
    starts at r (r + 1) / 2), ``inv`` the reciprocals of its diagonal. ``sel2``/``gamma2``
    are ``sel``/``gamma`` seen as one-lane groups (max_atoms, 1).
    """
    lam, top = _argmax_abs(bits0)
    if top >= _INF_BITS:
        return -1, 0.0
    res = x2
    m = 0
    if use_tol and x2 <= tol:
        return 0, res
    thresh = _EPS * x2
    while True:
        best = np.float64(abs(a0row[lam])) if m == 0 else np.float64(abs(alpha[lam]))
        if best * best <= thresh:
            break
        dup = False
        for r in range(m):
            dup |= sel[r] == lam
        if dup:
            break
        # New Cholesky row: solve L w = G[support, lam], w written straight into row m.
        base = m * (m + 1) // 2
        ww = 0.0
        for r in range(m):
            rb = r * (r + 1) // 2
            s = gram64[sel[r], lam]
            for c in range(r):
                s -= chol[rb + c] * chol[base + c]
            s *= inv[r]
            chol[base + r] = s
            ww += s * s
        lkk = gram64[lam, lam] - ww
        if lkk <= _EPS * gram64[lam, lam]:
            break
        chol[base + m] = np.sqrt(lkk)
        inv[m] = 1.0 / chol[base + m]
        sel[m] = lam
        a0[m] = a0row[lam]
        m += 1
        # L L^T gamma = alpha0[support]: forward then backward substitution.
        for r in range(m):
            rb = r * (r + 1) // 2
            s = a0[r]
            for c in range(r):
                s -= chol[rb + c] * y[c]
            y[r] = s * inv[r]
        for r in range(m - 1, -1, -1):
            s = y[r]
            for c in range(r + 1, m):
                s -= chol[c * (c + 1) // 2 + r] * gamma[c]
            gamma[r] = s * inv[r]
        # For the least-squares gamma, ||x - gamma D_I||^2 = ||x||^2 - gamma . alpha0_I.
        res = x2
        for r in range(m):
            res -= gamma[r] * a0[r]
        if m == max_atoms or (use_tol and res <= tol):
            break
        _residual_correlations(alpha, a0row, gram32, sel2, gamma2, 0, m)
        lam, top = _argmax_abs(bits)
    return m, max(res, 0.0)


@numba.njit(cache=True, fastmath=False)
def _omp_steps_single(Xb, alpha0, gram64, gram32, max_atoms, tol, use_tol, indices, values, counts, residuals, dense):
    """:func:`_omp_steps_numba` one signal after the other (for long codes)."""
    n, n_atoms = alpha0.shape
    bits0 = alpha0.view(np.int32)
    chol = np.empty(max_atoms * (max_atoms + 1) // 2)
    inv = np.empty(max_atoms)
    alpha = np.empty(n_atoms, dtype=np.float32)
    bits = alpha.view(np.int32)
    sel = np.empty(max_atoms, dtype=np.int64)
    a0 = np.empty(max_atoms)
    y = np.empty(max_atoms)
    gamma = np.empty(max_atoms)
    sel2, gamma2 = sel.reshape((max_atoms, 1)), gamma.reshape((max_atoms, 1))
    for i in range(n):
        m, res = _omp_one(
            bits0[i],
            alpha0[i],
            _sqnorm(Xb[i]),
            gram64,
            gram32,
            max_atoms,
            tol,
            use_tol,
            chol,
            inv,
            alpha,
            bits,
            sel,
            a0,
            y,
            gamma,
            sel2,
            gamma2,
        )
        counts[i] = m
        residuals[i] = res
        for r in range(m):
            indices[i, r] = sel[r]
            values[i, r] = gamma[r]
        if dense.shape[0]:
            dense[i] = 0
            for r in range(m):
                dense[i, sel[r]] = gamma[r]


@numba.njit(cache=True, fastmath=False, inline="always")
def _emit(i, g, m, res, sel, gamma, indices, values, counts, residuals, dense):
    """Write signal ``g`` of the group (row ``i`` of the block): its first m atoms."""
    counts[i] = m
    residuals[i] = res
    for r in range(m):
        indices[i, r] = sel[r, g]
        values[i, r] = gamma[r, g]
    if dense.shape[0]:
        for r in range(m):
            dense[i, sel[r, g]] = gamma[r, g]


# Signals whose steps run interleaved: one signal's step is a chain of dependent
# scalar operations (Gram look-ups, square root, divisions, substitutions), so the core
# waits on latencies; _GROUP independent chains side by side keep it busy. A group runs
# until its longest code is done, so only short codes are grouped: with up to
# _GROUP_MAX_ATOMS atoms the lengths cannot differ much, while in tolerance mode
# (lengths from 0 to hundreds) the lockstep work on finished lanes took up to about
# twice the time of one signal at a time.
_GROUP = 8
_GROUP_MAX_ATOMS = 16


# error_model="numpy": lanes of stopped signals may divide by zero; their results are
# discarded, and no exception check sits in the loops.
@numba.njit(cache=True, fastmath=False, error_model="numpy")
def _omp_steps_grouped(Xb, alpha0, gram64, gram32, max_atoms, tol, use_tol, indices, values, counts, residuals, dense):
    """:func:`_omp_steps_numba` for short codes.

    Signals go through the steps in groups of ``_GROUP`` in lockstep (all live signals
    of a group hold the same number of atoms); each signal's arithmetic is the same, in
    the same order, as in :func:`_omp_steps_single`. The Cholesky factor is packed by rows (row r starts at
    r (r + 1) / 2), ``inv`` holds the reciprocals of its diagonal.
    """
    n, n_atoms = alpha0.shape
    G = _GROUP
    bits0 = alpha0.view(np.int32)
    chol = np.empty((max_atoms * (max_atoms + 1) // 2, G))
    inv = np.empty((max_atoms, G))
    alpha = np.empty((G, n_atoms), dtype=np.float32)
    bits = alpha.view(np.int32)
    sel = np.zeros((max_atoms, G), dtype=np.int64)
    a0 = np.zeros((max_atoms, G))
    y = np.empty((max_atoms, G))
    gamma = np.zeros((max_atoms, G))
    x2 = np.zeros(G)
    res = np.zeros(G)
    lam = np.zeros(G, dtype=np.int64)
    live = np.zeros(G, dtype=np.bool_)
    s = np.empty(G)
    ww = np.empty(G)
    for i0 in range(0, n, G):
        size = min(G, n - i0)
        # The caller's dense rows are not zeroed beforehand: zeroing them here, just
        # before the codes land, spares a serial pass over the whole output.
        if dense.shape[0]:
            dense[i0 : i0 + size] = 0
        n_live = 0
        for g in range(G):
            live[g] = False
            lam[g] = 0
            if g >= size:
                continue
            i = i0 + g
            x2[g] = _sqnorm(Xb[i])
            lam[g], top = _argmax_abs(bits0[i])
            if top >= _INF_BITS:
                counts[i] = -1
                residuals[i] = 0.0
            elif use_tol and x2[g] <= tol:
                counts[i] = 0
                residuals[i] = x2[g]
            else:
                live[g] = True
                n_live += 1
        m = 0
        while n_live:
            # Stop tests that come before the new atom: correlation at round-off level,
            # atom already chosen.
            for g in range(size):
                if live[g]:
                    best = np.float64(abs(alpha0[i0 + g, lam[g]])) if m == 0 else np.float64(abs(alpha[g, lam[g]]))
                    stop = best * best <= _EPS * x2[g]
                    for r in range(m):
                        stop |= sel[r, g] == lam[g]
                    if stop:
                        live[g] = False
                        n_live -= 1
                        left = max(res[g], 0.0) if m else x2[g]  # the residual energy after m atoms
                        _emit(i0 + g, g, m, left, sel, gamma, indices, values, counts, residuals, dense)
            if n_live == 0:
                break
            # New Cholesky row: solve L w = G[support, lam], w written straight into row m.
            base = m * (m + 1) // 2
            for g in range(G):
                ww[g] = 0.0
            for r in range(m):
                rb = r * (r + 1) // 2
                for g in range(G):
                    s[g] = gram64[sel[r, g], lam[g]]
                for c in range(r):
                    for g in range(G):
                        s[g] -= chol[rb + c, g] * chol[base + c, g]
                for g in range(G):
                    v = s[g] * inv[r, g]
                    chol[base + r, g] = v
                    ww[g] += v * v
            for g in range(G):
                d = gram64[lam[g], lam[g]]
                lkk = d - ww[g]
                if live[g] and not lkk > _EPS * d:
                    live[g] = False
                    n_live -= 1
                    left = max(res[g], 0.0) if m else x2[g]
                    _emit(i0 + g, g, m, left, sel, gamma, indices, values, counts, residuals, dense)
                root = np.sqrt(lkk) if live[g] else 1.0
                chol[base + m, g] = root
                inv[m, g] = 1.0 / root
                sel[m, g] = lam[g]
                a0[m, g] = alpha0[i0 + g, lam[g]] if g < size else 0.0
            if n_live == 0:
                break
            m += 1
            # L L^T gamma = alpha0[support]: forward then backward substitution.
            for r in range(m):
                rb = r * (r + 1) // 2
                for g in range(G):
                    s[g] = a0[r, g]
                for c in range(r):
                    for g in range(G):
                        s[g] -= chol[rb + c, g] * y[c, g]
                for g in range(G):
                    y[r, g] = s[g] * inv[r, g]
            for r in range(m - 1, -1, -1):
                for g in range(G):
                    s[g] = y[r, g]
                for c in range(r + 1, m):
                    cb = c * (c + 1) // 2 + r
                    for g in range(G):
                        s[g] -= chol[cb, g] * gamma[c, g]
                for g in range(G):
                    gamma[r, g] = s[g] * inv[r, g]
            # For the least-squares gamma, ||x - gamma D_I||^2 = ||x||^2 - gamma . alpha0_I.
            for g in range(G):
                s[g] = x2[g]
            for r in range(m):
                for g in range(G):
                    s[g] -= gamma[r, g] * a0[r, g]
            for g in range(size):
                if live[g]:
                    res[g] = s[g]
                    if m == max_atoms or (use_tol and s[g] <= tol):
                        live[g] = False
                        n_live -= 1
                        _emit(i0 + g, g, m, max(s[g], 0.0), sel, gamma, indices, values, counts, residuals, dense)
                    else:
                        _residual_correlations(alpha[g], alpha0[i0 + g], gram32, sel, gamma, g, m)
                        lam[g], top = _argmax_abs(bits[g])


@numba.njit(nogil=True, cache=True)
def _omp_steps_numba(Xb, alpha0, gram64, gram32, max_atoms, tol, use_tol, indices, values, counts, residuals, dense):
    """Batch OMP steps of one block (same contract as :func:`_omp_steps_numpy`).

    Serial and free of the GIL: blocks run side by side in Python threads.
    """
    if max_atoms <= _GROUP_MAX_ATOMS:
        _omp_steps_grouped(
            Xb, alpha0, gram64, gram32, max_atoms, tol, use_tol, indices, values, counts, residuals, dense
        )
    else:
        _omp_steps_single(
            Xb, alpha0, gram64, gram32, max_atoms, tol, use_tol, indices, values, counts, residuals, dense
        )


class _Backend(NamedTuple):
    steps: Callable  # the OMP steps of one block, see _omp_steps_numpy
    threaded: bool  # releases the GIL: blocks run in parallel threads, one BLAS thread each


BACKENDS: dict[str, _Backend] = {
    "numba": _Backend(_omp_steps_numba, threaded=True),
    "numpy": _Backend(_omp_steps_numpy, threaded=False),
}


# --------------------------------------------------------------------------------------------
# Front door.
# --------------------------------------------------------------------------------------------


def _check_matrix(name: str, a, ndim: int = 2) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != ndim:
        raise InvalidInputError(f"{name} must be a {ndim}-D array, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise InvalidInputError(f"{name} must hold real numbers, got dtype {a.dtype}")
    return a


def _gram(D32: np.ndarray) -> np.ndarray:
    """``D D^T`` in float32 BLAS, as float64.

    Small products run on one thread: waking BLAS threads costs more than the product
    itself, and far more on a loaded machine.
    """
    n_atoms, n_features = D32.shape
    if n_atoms * n_atoms * n_features > 1 << 26:
        return (D32 @ D32.T).astype(np.float64)
    with _blas_controller().limit(limits=1, user_api="blas"):
        return (D32 @ D32.T).astype(np.float64)


@functools.cache
def _blas_controller() -> ThreadpoolController:
    return ThreadpoolController()


# The rules for the scalar arguments of batch_omp, batch_omp_sparse and OMPCoder.
_CONSTRAINTS = Obj(
    {
        "n_nonzero_coefs": Optional(Int(1)),
        "tol": Optional(Num(0.0)),
        "chunk_size": Int(1),
        "backend": Str(choices=("auto", *BACKENDS)),
    }
)


def _resolve(X, dictionary, n_nonzero_coefs, tol, gram, chunk_size, backend):
    """Validate the arguments; returns (X, D32, G64, G32, max_atoms, tol, use_tol, backend)."""
    _CONSTRAINTS.check(
        {"n_nonzero_coefs": n_nonzero_coefs, "tol": tol, "chunk_size": chunk_size, "backend": backend}, "batch_omp"
    )
    X = _check_matrix("X", X)
    D = _check_matrix("dictionary", dictionary)
    n_atoms, n_features = D.shape
    if n_atoms == 0 or n_features == 0:
        raise InvalidInputError(f"dictionary must have at least one atom and one feature, got shape {D.shape}")
    if X.shape[1] != n_features:
        raise InvalidInputError(f"X has {X.shape[1]} features per signal but the dictionary's atoms have {n_features}")
    # Always a fresh C-order copy: one numba specialisation (a read-only or F-order
    # dictionary would compile another) and no aliasing of the caller's array.
    D32 = np.array(D, dtype=np.float32, order="C")
    if not np.isfinite(D32).all():
        raise InvalidInputError("dictionary contains NaN or infinite values")
    if gram is None:
        G64 = _gram(D32)
    else:
        G64 = np.array(_check_matrix("gram", gram), dtype=np.float64, order="C")
        if G64.shape != (n_atoms, n_atoms):
            raise InvalidInputError(f"gram must have shape ({n_atoms}, {n_atoms}), got {G64.shape}")
        if not np.isfinite(G64).all():
            raise InvalidInputError("gram contains NaN or infinite values")
    if np.any(np.diag(G64) <= 0):
        raise InvalidInputError("dictionary has an all-zero atom (atoms must be unit-norm rows)")
    if n_nonzero_coefs is None:
        # tol alone: at most min(n_atoms, n_features) atoms are linearly independent.
        max_atoms = min(n_atoms, n_features) if tol is not None else max(int(0.1 * n_atoms), 1)
    else:
        if n_nonzero_coefs > n_atoms:
            raise InvalidInputError(f"n_nonzero_coefs={n_nonzero_coefs} exceeds the number of atoms ({n_atoms})")
        max_atoms = int(n_nonzero_coefs)
    use_tol = tol is not None
    tol = float(tol) if use_tol else 0.0
    steps = BACKENDS["numba" if backend == "auto" else backend]
    return X, D32, G64, G64.astype(np.float32), max_atoms, tol, use_tol, steps


def _blocks(X, D32, G64, G32, max_atoms, tol, use_tol, backend, chunk_size, dense=None):
    """Run batch OMP block by block; returns [(start, indices, values, counts, residuals)].

    Each block converts its signals to float32, computes their correlations with one GEMM
    and runs the OMP steps on them while they are in cache. With a threaded backend the
    blocks run side by side, each on one BLAS thread, so the cores never hand work back and
    forth between BLAS threads and kernel threads. Blocks are at most ``chunk_size`` signals,
    which bounds the memory in flight. When ``dense`` (n_signals, n_atoms) float32 is given
    the codes are written there (every row whole, zeros included) and the sparse parts are
    not kept.
    """
    n = X.shape[0]
    if D32.shape[0] == 1:
        # BLAS turns a one-column product into a matrix-vector product whose rounding depends
        # on where the row sits; a zero second column keeps each row's result independent of
        # its neighbours. The zero atom is never chosen: its correlation is always 0.
        D32 = np.vstack([D32, np.zeros_like(D32)])
        G64, G32 = np.pad(G64, (0, 1)), np.pad(G32, (0, 1))
    n_atoms = D32.shape[0]
    padded = -(-n_atoms // _PAD) * _PAD
    G32 = np.pad(G32, ((0, 0), (0, padded - n_atoms)))
    threads = numba.get_num_threads() if backend.threaded else 1
    block = int(chunk_size)
    if backend.threaded:
        block = min(block, max(_MIN_BLOCK, -(-n // _BLOCKS)))
    starts = range(0, n, block)
    no_dense = np.zeros((0, n_atoms), dtype=np.float32)
    local = threading.local()

    def run(start):
        Xb = np.ascontiguousarray(X[start : start + block], dtype=np.float32)
        if not Xb.flags.writeable:  # a read-only array would need its own numba compilation
            Xb = Xb.copy()
        m = Xb.shape[0]
        # One correlation buffer per thread: a fresh large buffer per block would be
        # page-faulted in again every time. Its padding columns stay zero.
        work = getattr(local, "work", None)
        if work is None:
            work = local.work = np.zeros((min(block, n), padded), dtype=np.float32)
        alpha0 = work[:m]
        np.matmul(Xb, D32.T, out=alpha0[:, :n_atoms])
        indices = np.full((m, max_atoms), -1, dtype=np.int32)
        values = np.zeros((m, max_atoms), dtype=np.float32)
        counts = np.empty(m, dtype=np.int32)
        residuals = np.empty(m, dtype=np.float32)
        out = no_dense if dense is None else dense[start : start + m]
        backend.steps(Xb, alpha0, G64, G32, max_atoms, tol, use_tol, indices, values, counts, residuals, out)
        # Non-finite input always reaches the correlations (NaN * 0 is NaN), which the
        # kernels check on their first pass.
        if counts.min(initial=0) < 0:
            bad = start + int(np.argmin(counts))
            raise InvalidInputError(f"X row {bad} contains NaN or infinite values (or overflows float32)")
        if dense is not None:
            return None
        # Trim to the block's widest code at once: in tolerance mode ``max_atoms`` can be as
        # wide as the dictionary.
        width = int(counts.max(initial=0))
        return start, indices[:, :width].copy(), values[:, :width].copy(), counts, residuals

    if threads == 1 or len(starts) == 1:
        return [run(start) for start in starts]
    with _blas_controller().limit(limits=1, user_api="blas"), ThreadPoolExecutor(threads) as pool:
        return list(pool.map(run, starts))


def batch_omp(
    X,
    dictionary,
    *,
    n_nonzero_coefs: int | None = None,
    tol: float | None = None,
    gram=None,
    chunk_size: int = 4096,
    backend: str = "auto",
) -> np.ndarray:
    """Sparse codes of many signals by batch orthogonal matching pursuit.

    Parameters
    ----------
    X : array-like of shape (n_signals, n_features)
        Signals in rows; converted to float32 one block at a time.
    dictionary : array-like of shape (n_atoms, n_features)
        Unit-norm atoms in rows (scikit-learn's ``components_`` convention).
    n_nonzero_coefs : int, optional
        Sparsity target T: the most atoms per code. Default: ``max(int(0.1 * n_atoms), 1)``
        when ``tol`` is also None (scikit-learn's default), else no limit beyond
        ``min(n_atoms, n_features)``.
    tol : float, optional
        Error target: stop a signal once its squared residual norm ``||x - code @ D||^2``
        is at most ``tol`` (scikit-learn's ``orthogonal_mp_gram(tol=...)``).
    gram : array-like of shape (n_atoms, n_atoms), optional
        Precomputed ``dictionary @ dictionary.T``; computed (in float32) when omitted.
    chunk_size : int, default 4096
        Most signals per block: the memory in flight stays below
        ``threads * chunk_size * (n_features + n_atoms)`` floats besides the output.
    backend : {"auto", "numba", "numpy"}, default "auto"
        Kernel for the OMP steps; "auto" is numba.

    Returns
    -------
    codes : ndarray of shape (n_signals, n_atoms), float32
        Dense codes; ``X ~= codes @ dictionary``. All-zero signals get all-zero codes.

    Raises
    ------
    InvalidInputError
        On mismatched shapes, NaN or infinite values, or bad parameters.

    Notes
    -----
    The codes match :func:`sklearn.linear_model.orthogonal_mp_gram` (same supports,
    coefficients to float32 precision), with three deliberate differences:

    - a signal whose squared norm is already at most ``tol`` gets no atom at all
      (scikit-learn always takes a first atom);
    - given both ``n_nonzero_coefs`` and ``tol``, a signal stops at whichever comes first
      (scikit-learn ignores ``n_nonzero_coefs`` then);
    - the "correlation too small" stop is relative to the signal's energy
      (``alpha**2 <= eps32 * ||x||^2``) rather than absolute, so codes do not depend on the
      scale of the data.

    The correlations and the residual updates are float32 (the products that dominate the
    cost), the Cholesky factor and coefficients float64.

    With the numba backend the blocks run in ``numba.get_num_threads()`` threads, and BLAS is
    held to one thread per block for the duration of the call (process-wide, through
    threadpoolctl). Threads rather than a numba ``prange``: numba's own matrix product is
    several times slower than numpy's, and alternating numpy's threaded product with a
    ``prange`` kernel on the same cores lost more to the hand-over than the steps cost.
    """
    args = _resolve(X, dictionary, n_nonzero_coefs, tol, gram, chunk_size, backend)
    X, D32 = args[0], args[1]
    codes = np.empty((X.shape[0], D32.shape[0]), dtype=np.float32)  # every row is written
    _blocks(*args, chunk_size, dense=codes)
    return codes


def batch_omp_sparse(
    X,
    dictionary,
    *,
    n_nonzero_coefs: int | None = None,
    tol: float | None = None,
    gram=None,
    chunk_size: int = 4096,
    backend: str = "auto",
) -> SparseCodes:
    """Batch OMP returning the codes in a padded sparse row format.

    Same parameters and codes as :func:`batch_omp`, without materialising the dense
    (n_signals, n_atoms) matrix: useful for pooling (max over the codes of many patches) and
    for K-SVD, which also needs each signal's residual.

    Returns
    -------
    SparseCodes
        ``indices`` / ``values`` of shape (n_signals, width), width = the largest support
        actually used (at most ``n_nonzero_coefs``), ``-1`` / ``0`` padded; ``n_nonzero``,
        ``residuals`` (squared residual norms) of shape (n_signals,); ``n_atoms``.
    """
    args = _resolve(X, dictionary, n_nonzero_coefs, tol, gram, chunk_size, backend)
    X, D32 = args[0], args[1]
    n = X.shape[0]
    parts = _blocks(*args, chunk_size)
    width = max([p[1].shape[1] for p in parts], default=0)
    if len(parts) == 1:
        _, indices, values, counts, residuals = parts[0]
        return SparseCodes(indices, values, counts, residuals, D32.shape[0])
    indices = np.full((n, width), -1, dtype=np.int32)
    values = np.zeros((n, width), dtype=np.float32)
    counts = np.zeros(n, dtype=np.int32)
    residuals = np.zeros(n, dtype=np.float32)
    for start, idx, val, cnt, res in parts:
        stop = start + cnt.size
        indices[start:stop, : idx.shape[1]] = idx
        values[start:stop, : val.shape[1]] = val
        counts[start:stop] = cnt
        residuals[start:stop] = res
    return SparseCodes(indices, values, counts, residuals, D32.shape[0])


# --------------------------------------------------------------------------------------------
# Estimator.
# --------------------------------------------------------------------------------------------

# Atoms an OMPCoder without a dictionary takes from its training samples.
_MAX_SAMPLE_ATOMS = 256


def _unit_rows(X: np.ndarray) -> np.ndarray:
    """The non-zero rows of ``X`` scaled to unit norm (float32)."""
    X = np.asarray(X, dtype=np.float64)
    norms = np.linalg.norm(X, axis=1)
    keep = norms > 0
    return (X[keep] / norms[keep, None]).astype(np.float32)


class OMPCoder(TransformerMixin, BaseEstimator):
    """Transformer mapping signals to batch-OMP codes over a fixed dictionary.

    Parameters
    ----------
    dictionary : array-like of shape (n_atoms, n_features), optional
        Unit-norm atoms in rows. When None, :meth:`fit` takes the first 256 non-zero
        training samples, scaled to unit norm, as atoms (a nearest-exemplar code).
    n_nonzero_coefs : int, optional
        Sparsity target T (see :func:`batch_omp`).
    tol : float, optional
        Squared-residual target (see :func:`batch_omp`).
    backend : {"auto", "numba", "numpy"}, default "auto"
        OMP kernel.

    Attributes
    ----------
    components_ : ndarray of shape (n_atoms, n_features), float32
        The dictionary used by :meth:`transform`.
    n_features_in_ : int
        Features seen by :meth:`fit`.

    Examples
    --------
    >>> import numpy as np
    >>> D = np.eye(4, dtype=np.float32)
    >>> OMPCoder(dictionary=D, n_nonzero_coefs=1).fit_transform(np.array([[0, 3, 1, 0.]]))
    array([[0., 3., 0., 0.]], dtype=float32)
    """

    def __init__(
        self, *, dictionary=None, n_nonzero_coefs: int | None = None, tol: float | None = None, backend: str = "auto"
    ):
        self.dictionary = dictionary
        self.n_nonzero_coefs = n_nonzero_coefs
        self.tol = tol
        self.backend = backend

    def fit(self, X, y=None) -> "OMPCoder":
        """Check the dictionary against ``X`` (or build one from ``X``); returns self."""
        X = validate_data(self, X, dtype=[np.float32, np.float64])
        if self.dictionary is None:
            atoms = _unit_rows(X[: 4 * _MAX_SAMPLE_ATOMS])[:_MAX_SAMPLE_ATOMS]
            if atoms.shape[0] == 0:
                raise InvalidInputError("OMPCoder without a dictionary needs a non-zero training sample")
        else:
            atoms = np.array(self.dictionary, dtype=np.float32)
        _resolve(X[:1], atoms, self.n_nonzero_coefs, self.tol, None, 1, self.backend)
        self.components_ = atoms
        return self

    def transform(self, X) -> np.ndarray:
        """Codes of ``X``, shape (n_samples, n_atoms), float32."""
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float32, reset=False)
        return batch_omp(X, self.components_, n_nonzero_coefs=self.n_nonzero_coefs, tol=self.tol, backend=self.backend)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.transformer_tags.preserves_dtype = ["float32"]
        return tags
