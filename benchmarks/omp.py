"""Batch OMP speed: scenelabel against scikit-learn and SPAMS, and against the X·D product.

Run by hand::

    python benchmarks/omp.py                 # both shapes, writes benchmarks/results/omp.json
    python benchmarks/omp.py --quick         # smaller sizes, for a smoke test
    env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python benchmarks/omp.py --out /tmp/omp.json

Shapes (HMP3D, first paper): layer 1 = 50 000 patches of 375 values (5x5x5 voxels x 3 normal
components), 150 atoms, T = 5; layer 2 = 5 000 patches of 9 600 values, 1 000 atoms, T = 10.
Signals are Gaussian noise and atoms random unit vectors (the cost of batch OMP does not
depend on the content in sparsity mode).

- scenelabel: ``batch_omp`` (dense codes, numba backend and numpy backend) given the Gram
  matrix computed once beforehand (a dictionary's Gram is shared by every call, as in
  scikit-learn's ``orthogonal_mp_gram``), and once more computing it inside the call.
- X·D: the float32 product of all signals with the dictionary alone (BLAS, all threads): the
  roofline, since batch OMP must at least compute it.
- scikit-learn: ``orthogonal_mp_gram`` (float64, its reference precision) on a subset of the
  signals, the X·D product of the subset included, the Gram precomputed; scaled per signal.
- SPAMS (``spams-bin``, where importable): ``spams.omp`` in float64 on all signals (its
  float32 path has been seen returning all-zero codes, which this script checks and reports).

Every time is the median of ``--repeats`` runs (at most 3 for scikit-learn and SPAMS, which
are slow) after two untimed warm-up runs of the same call (for every method), as wall time and as CPU time of the whole
process (all threads): on a machine shared with other jobs the CPU time is the steadier
measure of the work each method does. Codes of scikit-learn and SPAMS are checked against
scenelabel's on the scikit-learn subset.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_info

from scenelabel.features.omp import BACKENDS, batch_omp
from scenelabel.io.atomic import write_text_atomic

CASES = {
    "layer1": {"n_signals": 50_000, "n_features": 375, "n_atoms": 150, "T": 5, "sklearn_signals": 2_000},
    "layer2": {"n_signals": 5_000, "n_features": 9_600, "n_atoms": 1_000, "T": 10, "sklearn_signals": 300},
}
QUICK = {
    "layer1": {"n_signals": 10_000, "n_features": 375, "n_atoms": 150, "T": 5, "sklearn_signals": 500},
    "layer2": {"n_signals": 1_000, "n_features": 9_600, "n_atoms": 1_000, "T": 10, "sklearn_signals": 100},
}


# Untimed runs before the timed ones, for every method alike: the first full-size calls of a
# process pay one-time costs (the allocator maps fresh memory for a large output twice before
# it reuses it: about 20 ms of page faults for layer 1's 30 MB of dense codes).
WARMUP = 2


def _timed(func, repeats: int) -> dict:
    """Median wall and CPU seconds (all threads of the process) over ``repeats`` runs.

    The CPU time is what the run costs when it gets the cores to itself, so it stays
    meaningful on a machine shared with other jobs, where wall times swing. ``WARMUP``
    untimed runs come first.
    """
    for _ in range(WARMUP):
        func()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        func()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return {"seconds": statistics.median(wall), "times": wall, "cpu_seconds": statistics.median(cpu)}


def _agreement(codes: np.ndarray, reference: np.ndarray) -> dict:
    """Share of signals with the same support, and the largest relative coefficient gap there."""
    same = ((codes != 0) == (reference != 0)).all(axis=1)
    gap = 0.0
    if same.any():
        ref = reference[same]
        nz = ref != 0
        if nz.any():
            gap = float((np.abs(codes[same][nz] - ref[nz]) / np.abs(ref[nz])).max())
    return {"same_support": float(same.mean()), "max_rel_coef_diff_on_same_support": gap}


def _sklearn_codes(X64: np.ndarray, D64: np.ndarray, gram64: np.ndarray, T: int) -> np.ndarray:
    from sklearn.linear_model import orthogonal_mp_gram

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return orthogonal_mp_gram(gram64, D64 @ X64.T, n_nonzero_coefs=T).T


def run_case(name: str, case: dict, repeats: int, rng: np.random.Generator) -> dict:
    n, d, k, T, n_sk = (case[key] for key in ("n_signals", "n_features", "n_atoms", "T", "sklearn_signals"))
    print(f"\n[{name}] {n} signals x {d} features, {k} atoms, T = {T}", flush=True)
    X = rng.standard_normal((n, d), dtype=np.float32)
    D = rng.standard_normal((k, d), dtype=np.float32)
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    rows: list[dict] = []

    def add(method, signals, timing, note=""):
        rows.append(
            {
                "method": method,
                "signals": signals,
                **timing,
                "patches_per_second": signals / timing["seconds"],
                "patches_per_cpu_second": signals / timing["cpu_seconds"],
                "note": note,
            }
        )

    product = np.empty((n, k), dtype=np.float32)
    np.matmul(X[:100], D.T, out=product[:100])
    add("X·D (roofline)", n, _timed(lambda: np.matmul(X, D.T, out=product), repeats), "float32 BLAS, all threads")

    gram = D @ D.T
    batch_omp(X[:100], D, n_nonzero_coefs=T)  # numba compile / cache load outside the timing
    for backend in sorted(BACKENDS, reverse=True):  # numba first
        runs = repeats if backend == "numba" else 1
        timing = _timed(lambda: batch_omp(X, D, n_nonzero_coefs=T, gram=gram, backend=backend), runs)
        add(f"scenelabel ({backend})", n, timing, "dense float32 codes, Gram given" + ("" if runs > 1 else ", 1 run"))
        if backend == "numba":
            timing = _timed(lambda: batch_omp(X, D, n_nonzero_coefs=T), runs)
            add("scenelabel (numba, Gram inside)", n, timing, "as above, computing D·D^T in the call")
    ours = batch_omp(X[:n_sk], D, n_nonzero_coefs=T, gram=gram)

    X64, D64 = X[:n_sk].astype(np.float64), D.astype(np.float64)
    gram64 = D64 @ D64.T
    timing = _timed(lambda: _sklearn_codes(X64, D64, gram64, T), max(1, min(repeats, 3)))
    sk_codes = _sklearn_codes(X64, D64, gram64, T)
    add(
        "scikit-learn orthogonal_mp_gram",
        n_sk,
        timing,
        f"float64, on the first {n_sk} signals (their X·D included, Gram precomputed), rate per signal",
    )
    checks = {"scenelabel_vs_sklearn": _agreement(ours, sk_codes)}

    spams_info = _run_spams(X, D, T, repeats, n_sk, sk_codes, add)
    checks.update(spams_info.pop("checks", {}))

    xd = rows[0]["seconds"]
    numba_row = next(r for r in rows if r["method"] == "scenelabel (numba)")
    sk_row = next(r for r in rows if r["method"].startswith("scikit-learn"))
    spams_row = next((r for r in rows if r["method"].startswith("SPAMS")), None)

    def speedup(other, key):
        return numba_row[key] / other[key] if other else None

    summary = {
        "speedup_vs_sklearn": speedup(sk_row, "patches_per_second"),
        "speedup_vs_spams": speedup(spams_row, "patches_per_second"),
        "cpu_speedup_vs_sklearn": speedup(sk_row, "patches_per_cpu_second"),
        "cpu_speedup_vs_spams": speedup(spams_row, "patches_per_cpu_second"),
        "omp_total_over_xd": numba_row["seconds"] / xd,
        "omp_steps_over_xd": (numba_row["seconds"] - xd) / xd,
        "omp_total_over_xd_cpu": numba_row["cpu_seconds"] / rows[0]["cpu_seconds"],
    }
    print(
        f"{'method':<33}{'signals':>8}{'wall s':>9}{'patches/s':>12}{'ours is':>9}"
        f"{'CPU s':>9}{'per CPU-s':>12}{'ours is':>9}  note"
    )
    for r in rows:
        wall_ratio = numba_row["patches_per_second"] / r["patches_per_second"]
        cpu_ratio = numba_row["patches_per_cpu_second"] / r["patches_per_cpu_second"]
        print(
            f"{r['method']:<33}{r['signals']:>8}{r['seconds']:>9.4f}{r['patches_per_second']:>12,.0f}{wall_ratio:>8.2f}x"
            f"{r['cpu_seconds']:>9.4f}{r['patches_per_cpu_second']:>12,.0f}{cpu_ratio:>8.2f}x  {r['note']}"
        )
    print(
        f"OMP total / X·D = {summary['omp_total_over_xd']:.2f} wall, {summary['omp_total_over_xd_cpu']:.2f} CPU"
        f"  (steps beyond X·D: {summary['omp_steps_over_xd']:.2f} x X·D wall)"
    )
    for key, value in checks.items():
        print(f"codes {key}: {value}")
    if "spams_float32_nonzero_codes" in spams_info:
        print(
            f"SPAMS float32 path: {spams_info['spams_float32_nonzero_codes']} non-zero coefficients on {n_sk} signals"
        )
    return {"case": name, **case, "rows": rows, "summary": summary, "checks": checks, **spams_info}


def _run_spams(X, D, T, repeats, n_sk, sk_codes, add) -> dict:
    try:
        import spams
    except ImportError as exc:
        print(f"SPAMS not available ({exc}); pip install spams-bin to include it")
        return {"spams": f"not installed: {exc}"}
    threads = os.cpu_count() or 1
    X64, D64 = np.asfortranarray(X.T, dtype=np.float64), np.asfortranarray(D.T, dtype=np.float64)
    timing = _timed(lambda: spams.omp(X64, D64, L=T, numThreads=threads), max(1, min(repeats, 3)))
    add("SPAMS omp", X.shape[0], timing, f"float64 (inputs converted beforehand), numThreads={threads}")
    codes = np.asarray(spams.omp(X64[:, :n_sk], D64, L=T, numThreads=threads).toarray().T)
    f32 = spams.omp(np.asfortranarray(X[:n_sk].T), np.asfortranarray(D.T), L=T, numThreads=threads)
    ours = batch_omp(X[:n_sk], D, n_nonzero_coefs=T)
    return {
        "checks": {"spams_vs_sklearn": _agreement(codes, sk_codes), "spams_vs_scenelabel": _agreement(codes, ours)},
        "spams_float32_nonzero_codes": int(f32.nnz),
    }


def environment() -> dict:
    import numba

    batch_omp(np.ones((1, 2), np.float32), np.eye(2, dtype=np.float32), n_nonzero_coefs=1)  # starts numba's threads
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "numba": numba.__version__,
        "numba_threading_layer": numba.threading_layer(),
        "numba_threads": numba.get_num_threads(),
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
        "OPENBLAS_L2_SIZE": os.environ.get("OPENBLAS_L2_SIZE"),
        "blas": [
            {k: lib.get(k) for k in ("internal_api", "version", "architecture", "num_threads")}
            for lib in threadpool_info()
            if lib.get("user_api") == "blas"
        ],
        "load_average_start": os.getloadavg(),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "omp.json")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="smaller sizes (smoke test)")
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=sorted(CASES))
    args = parser.parse_args(argv)
    env = environment()
    print("environment:", json.dumps({k: v for k, v in env.items() if k != "blas"}))
    for lib in env["blas"]:
        print(
            f"  BLAS {lib['internal_api']} {lib['version']} kernel={lib['architecture']} threads={lib['num_threads']}"
        )
    rng = np.random.default_rng(0)
    table = QUICK if args.quick else CASES
    results = [run_case(name, table[name], args.repeats, rng) for name in args.cases]
    env["load_average_end"] = os.getloadavg()
    print(f"\nload average start {env['load_average_start']}, end {env['load_average_end']} (2 cores shared)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps({"environment": env, "quick": args.quick, "results": results}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
