"""Benchmark: build and solve the HMP3D voxel MRF on a surface-like scene of ~100 000 voxels.

The scene is the surface voxels (2 cm) of a 5 m x 5 m floor with furniture-sized boxes and
table-top objects standing on it, 10 labels, 26 neighbours, the paper's lambda = 50 and
epsilon = 1/4 (and a lambda ten times smaller). The unary costs are -ln p of a simulated
voxel classifier that is right on average but noisy per voxel and biased per object.
Reported: seconds to build the pairs and weights, seconds to solve, energies before and
after, the per-voxel error rate, median of
``--repeats`` runs, for our PyMaxflow alpha-expansion (full moves, and with local retries) and
for the competitors run in the same process: GCO's alpha-expansion (``gco-wrapper``, when
importable; GCO's licence is for research use only, so it is no dependency of ours) and a plain
vectorised ICM. Each lambda in ``--lam`` is one run (default: the paper's 50, and 5).

Run: ``python benchmarks/mrf.py [--voxels 100000] [--repeats 3] [--lam 50 5] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix

from scenelabel.io.atomic import write_text_atomic
from scenelabel.scene.mrf import mrf_energy, neighbour_pairs, pairwise_weights, solve_mrf

N_LABELS = 10


def _box_surface(lo, hi, normals_sum: dict) -> None:
    """Add the surface voxels of box [lo, hi) (without its hidden bottom face) with face normals."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    grid = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
    normal = np.zeros((len(grid), 3))
    for axis in range(3):
        normal[grid[:, axis] == hi[axis] - 1, axis] += 1
        if axis < 2:
            normal[grid[:, axis] == lo[axis], axis] -= 1
    on = np.abs(normal).sum(axis=1) > 0
    for c, n in zip(map(tuple, grid[on]), normal[on]):
        normals_sum.setdefault(c, np.zeros(3))
        normals_sum[c] += n


def make_scene(target_voxels: int, seed: int = 0, noise: float = 0.7):
    """Coords (V, 3), unit normals (V, 3), true labels (V,) and unary costs (V, 10).

    A 250 x 250 voxel floor (label 0) with furniture boxes (labels 1-4) in the cells of a 5 x 5
    layout, each carrying a few small table-top boxes (labels 5-9) on its top, added until
    the scene has ``target_voxels`` surface voxels.
    """
    rng = np.random.default_rng(seed)
    side, cell = 250, 50
    floor = np.stack(np.meshgrid(np.arange(side), np.arange(side), [0], indexing="ij"), -1).reshape(-1, 3)
    voxels: dict = {tuple(c): np.array([0.0, 0.0, 1.0]) for c in floor}
    owner: dict = {tuple(c): 0 for c in floor}
    labels_of = [0]

    def add_box(lo, size, label):
        keys_before = set(voxels)
        _box_surface(lo, lo + size, voxels)
        for c in set(voxels) - keys_before:
            owner[c] = len(labels_of)
        labels_of.append(label)

    for k in rng.permutation(25):
        if len(voxels) >= target_voxels:
            break
        size = rng.integers([20, 20, 15], [46, 46, 40])
        lo = np.r_[
            (k // 5) * cell + rng.integers(1, cell - size[0]), (k % 5) * cell + rng.integers(1, cell - size[1]), 1
        ]
        add_box(lo, size, 1 + k % 4)
        for _ in range(rng.integers(0, 4)):
            small = rng.integers([3, 3, 3], [9, 9, 12])
            spot = lo[:2] + rng.integers(0, size[:2] - small[:2])
            add_box(np.r_[spot, lo[2] + size[2]], small, 5 + rng.integers(0, 5))
    coords = np.array(list(voxels.keys()), dtype=np.int64)
    order = np.lexsort(coords.T[::-1])
    coords = coords[order]
    normals = np.array(list(voxels.values()))[order]
    normals += rng.normal(0, 0.03, normals.shape)  # about 2 degrees of scatter
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    objects = np.array([owner[tuple(c)] for c in coords])
    truth = np.asarray(labels_of)[objects]
    # Classifier responses are given per blob (paper section V.A.1): one response per object,
    # right on average (+3 logits) with an object-level error, plus per-voxel noise.
    logits = rng.normal(0, 1.0, (len(labels_of), N_LABELS))
    logits[np.arange(len(labels_of)), labels_of] += 3.0
    logits = logits[objects] + rng.normal(0, noise, (len(coords), N_LABELS))
    log_p = logits - np.logaddexp.reduce(logits, axis=1, keepdims=True)
    return coords, normals.astype(np.float32), truth, -log_p


def _icm(unary, pairs, weights, coords, sweeps=10):
    """Iterated conditional modes, all voxels of one parity class (x, y, z mod 2) at a time.

    No two 26-neighbours share a parity class, so each class update is exact coordinate
    descent and the energy never rises.
    """
    n = len(unary)
    adjacency = coo_matrix(
        (np.r_[weights, weights], (np.r_[pairs[:, 0], pairs[:, 1]], np.r_[pairs[:, 1], pairs[:, 0]])), shape=(n, n)
    ).tocsr()
    total = np.asarray(adjacency.sum(axis=1)).ravel()
    colour = (coords[:, 0] % 2) * 4 + (coords[:, 1] % 2) * 2 + coords[:, 2] % 2
    classes = [np.flatnonzero(colour == c) for c in range(8)]
    labels = np.argmin(unary, axis=1)
    for _ in range(sweeps):
        changed = 0
        for members in classes:
            onehot = coo_matrix((np.ones(n), (np.arange(n), labels)), shape=(n, unary.shape[1])).tocsr()
            agree = (adjacency[members] @ onehot).toarray()
            cost = unary[members] + total[members, None] - agree
            new = np.argmin(cost, axis=1)
            changed += int((new != labels[members]).sum())
            labels[members] = new
        if changed == 0:
            break
    return labels


def _gco_solver():
    try:
        import gco  # noqa: F401  (optional competitor: pip install gco-wrapper)
    except ImportError:
        return None

    def solve(unary, pairs, weights):
        potts = 1.0 - np.eye(unary.shape[1])
        return gco.cut_general_graph(
            np.sort(pairs, axis=1).astype(np.int32), weights, unary, potts, n_iter=5, algorithm="expansion"
        )

    return solve


def _median_time(func, repeats: int):
    """Median wall and CPU seconds of ``repeats`` calls, and the last result.

    Every solver here runs on one thread, so its CPU seconds are what the wall time would be
    on an otherwise idle machine; on a shared one the wall time also counts waiting.
    """
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        out = func()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return statistics.median(walls), statistics.median(cpus), out


def run(voxels: int, repeats: int, lams: list[float]) -> dict:
    coords, normals, truth, unary = make_scene(voxels)
    init = np.argmin(unary, axis=1)
    results: dict = {
        "voxels": len(coords),
        "labels": N_LABELS,
        "neighbourhood": 26,
        "repeats": repeats,
        "error_initial": float((init != truth).mean()),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "load_average": os.getloadavg()},
        "runs": [],
    }
    gco_solve = _gco_solver()
    results["gco_available"] = gco_solve is not None
    for lam in lams:

        def build():
            pairs = neighbour_pairs(coords)
            return pairs, pairwise_weights(coords, normals, pairs, lam=lam)

        build_seconds, build_cpu, (pairs, weights) = _median_time(build, repeats)
        run_result = {
            "lam": lam,
            "edges": len(pairs),
            "build_seconds": build_seconds,
            "build_cpu_seconds": build_cpu,
            "energy_initial": mrf_energy(unary, pairs, weights, init),
            "solvers": {},
        }
        solvers = {
            "ours: expansion": lambda: solve_mrf(unary, pairs, weights).labels,
            "ours: expansion, local retries": lambda: solve_mrf(unary, pairs, weights, retry_rings=2).labels,
            "ICM (8-colour, vectorised)": lambda: _icm(unary, pairs, weights, coords),
        }
        if gco_solve is not None:
            solvers["GCO expansion (gco-wrapper)"] = lambda: gco_solve(unary, pairs, weights)
        for name, solve in solvers.items():
            seconds, cpu, labels = _median_time(solve, repeats)
            run_result["solvers"][name] = {
                "solve_seconds": seconds,
                "total_seconds": seconds + build_seconds,
                "solve_cpu_seconds": cpu,
                "total_cpu_seconds": cpu + build_cpu,
                "energy_final": mrf_energy(unary, pairs, weights, np.asarray(labels)),
                "error": float((np.asarray(labels) != truth).mean()),
            }
        results["runs"].append(run_result)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--voxels", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--lam", type=float, nargs="+", default=[50.0, 5.0], help="lambda values (paper: 50)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "mrf.json")
    args = parser.parse_args()
    results = run(args.voxels, args.repeats, args.lam)
    print(
        f"{results['voxels']} voxels, {N_LABELS} labels, 26 neighbours; median of {args.repeats}; "
        f"load average {results['machine']['load_average'][0]:.1f} on {results['machine']['cpus']} CPUs"
    )
    print(f"argmin of the unary costs: voxel error {results['error_initial']:.3f}")
    for run_result in results["runs"]:
        print(
            f"\nlambda = {run_result['lam']:g}: {run_result['edges']} edges, build (pairs + weights) "
            f"{run_result['build_seconds']:.3f} s wall / {run_result['build_cpu_seconds']:.3f} s CPU, "
            f"initial energy {run_result['energy_initial']:.1f}"
        )
        ours = run_result["solvers"]["ours: expansion"]
        print(
            f"  {'solver':32s} {'solve s':>8s} {'total s':>8s} {'total CPU s':>12s} {'CPU / ours':>11s} "
            f"{'energy':>12s} {'error':>6s}"
        )
        for name, r in run_result["solvers"].items():
            print(
                f"  {name:32s} {r['solve_seconds']:8.3f} {r['total_seconds']:8.3f} {r['total_cpu_seconds']:12.3f} "
                f"{r['solve_cpu_seconds'] / ours['solve_cpu_seconds']:10.2f}x "
                f"{r['energy_final']:12.1f} {r['error']:6.3f}"
            )
    if not results["gco_available"]:
        print("\nGCO competitor skipped: gco-wrapper is not importable (pip install gco-wrapper)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
