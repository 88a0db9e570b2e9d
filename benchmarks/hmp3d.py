"""HMP3D feature extraction speed and memory at the paper's settings on real PSB meshes.

Times ``HMP3D.transform`` (80 voxels, M1 = 150, M2 = 1000, T = 5 / 10) per object on PSB test
meshes, with the dictionaries learned quickly (few patches, few K-SVD iterations) on a few
training meshes: this benchmark times feature extraction, not learning. Beside it, in the
same run: the same pipeline with scikit-learn's ``orthogonal_mp_gram`` as the encoder on a
couple of objects, and the paper's figure (about 10 s per object, single-threaded MATLAB).

    python benchmarks/hmp3d.py [--meshes 10] [--train 4] [--out benchmarks/results/hmp3d.json]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import resource
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

import scenelabel.features.hmp as hmp
from scenelabel.experiments.shapes import mesh_to_grid
from scenelabel.features.hmp import HMP3D
from scenelabel.io.atomic import write_text_atomic

PAPER_SECONDS_PER_OBJECT = 10.0  # paper 000, V.A.3: "around ten seconds per object", single-threaded MATLAB
TARGET_SECONDS, TARGET_PEAK_GIB = 0.5, 2.0
REPO = Path(__file__).resolve().parents[1]


def _psb_meshes(root: Path, split: str, n: int) -> list[Path]:
    with open(root / "MANIFEST.tsv", newline="") as f:
        rows = [r for r in csv.DictReader(f, delimiter="\t") if r["split"] == split]
    step = max(1, len(rows) // n)  # spread over the classes rather than the first few
    return [root / r["local_path"] for r in rows[::step][:n]]


def _sklearn_batch_omp(X, dictionary, *, n_nonzero_coefs=None, gram=None, **_):
    from sklearn.linear_model import orthogonal_mp_gram

    X64 = np.asarray(X, dtype=np.float64)
    D64 = np.asarray(dictionary, dtype=np.float64)
    codes = orthogonal_mp_gram(gram, (X64 @ D64.T).T, n_nonzero_coefs=n_nonzero_coefs, copy_Gram=False).T
    return np.asarray(codes.reshape(len(X64), -1), dtype=np.float32)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "psb")
    parser.add_argument("--meshes", type=int, default=10, help="test meshes timed")
    parser.add_argument("--train", type=int, default=4, help="training meshes for the quick dictionaries")
    parser.add_argument("--sklearn-meshes", type=int, default=2, help="meshes timed with scikit-learn's OMP")
    parser.add_argument("--resolution", type=int, default=80)
    parser.add_argument("--atoms", default="150,1000")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "hmp3d.json")
    args = parser.parse_args()
    if not (args.data / "MANIFEST.tsv").is_file():
        print(f"no PSB data at {args.data} (give --data)", file=sys.stderr)
        return 2
    m1, m2 = (int(v) for v in args.atoms.split(","))

    t = time.perf_counter()
    train = [mesh_to_grid(p, resolution=args.resolution) for p in _psb_meshes(args.data, "train", args.train)]
    test_paths = _psb_meshes(args.data, "test", args.meshes)
    test = [mesh_to_grid(p, resolution=args.resolution) for p in test_paths]
    voxelise_s = (time.perf_counter() - t) / (len(train) + len(test))

    t = time.perf_counter()
    model = HMP3D(n_atoms=(m1, m2), n_patches=(20_000, 4 * m2), ksvd_iter=(2, 1), random_state=0).fit(train)
    fit_s = time.perf_counter() - t
    model.transform(test[:1])  # compile the numba kernels outside the timing

    load_before = os.getloadavg()[0]
    tracemalloc.start()
    times, cpu_times = [], []
    for grid in test:
        t, c = time.perf_counter(), time.process_time()
        model.transform([grid])
        times.append(time.perf_counter() - t)
        cpu_times.append(time.process_time() - c)
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    maxrss_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux

    original = hmp.batch_omp
    hmp.batch_omp = _sklearn_batch_omp
    try:
        sk_times = []
        for grid in test[: args.sklearn_meshes]:
            t = time.perf_counter()
            model.transform([grid])
            sk_times.append(time.perf_counter() - t)
    finally:
        hmp.batch_omp = original

    ours = statistics.median(times)
    ours_same = statistics.median(times[: len(sk_times)]) if sk_times else float("nan")
    sk = statistics.median(sk_times) if sk_times else float("nan")
    voxels = [len(g) for g in test]
    result = {
        "settings": {
            "resolution": args.resolution,
            "n_atoms": [m1, m2],
            "n_nonzero_coefs": [5, 10],
            "meshes": [str(p.relative_to(args.data)) for p in test_paths],
        },
        "machine": {
            "python": platform.python_version(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "load_average_1min": [load_before, os.getloadavg()[0]],
        },
        "occupied_voxels": {"median": statistics.median(voxels), "min": min(voxels), "max": max(voxels)},
        "seconds_per_object": {"median": ours, "mean": statistics.fmean(times), "max": max(times), "all": times},
        "cpu_seconds_per_object": {"median": statistics.median(cpu_times), "all": cpu_times},
        "sklearn_omp_seconds_per_object": {"median": sk, "all": sk_times, "ours_on_same_meshes": ours_same},
        "paper_seconds_per_object": PAPER_SECONDS_PER_OBJECT,
        "speedup_vs_paper": PAPER_SECONDS_PER_OBJECT / ours,
        "speedup_vs_sklearn_omp": sk / ours_same,
        "peak_traced_gib": traced_peak / 2**30,
        "peak_rss_gib": maxrss_gib,
        "voxelise_seconds_per_mesh": voxelise_s,
        "quick_fit_seconds": fit_s,
        "n_features": model.n_features_,
    }
    print(
        f"HMP3D transform, {args.resolution} voxels, M1={m1}, M2={m2}, {len(test)} PSB test meshes "
        f"({result['occupied_voxels']['median']:.0f} occupied voxels median)"
    )
    print(f"{'':32}{'s / object':>12}{'ratio':>10}")
    print(f"{'scenelabel (median)':32}{ours:>12.3f}{1.0:>10.2f}")
    print(f"{'paper, MATLAB 1 thread':32}{PAPER_SECONDS_PER_OBJECT:>12.3f}{PAPER_SECONDS_PER_OBJECT / ours:>10.1f}x")
    print(
        f"{'scikit-learn OMP encoder':32}{sk:>12.3f}{sk / ours_same:>10.1f}x  "
        f"(on {len(sk_times)} of the meshes; ours there {ours_same:.3f})"
    )
    print(
        f"CPU time (all threads) per object: {statistics.median(cpu_times):.3f} s median; "
        f"machine load average {load_before:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(f"peak memory: {traced_peak / 2**30:.3f} GiB traced (numpy), {maxrss_gib:.3f} GiB max RSS (whole process)")
    print(
        f"target: <= {TARGET_SECONDS} s / object and <= {TARGET_PEAK_GIB} GiB: "
        f"{'met' if ours <= TARGET_SECONDS and maxrss_gib <= TARGET_PEAK_GIB else 'NOT met'}"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(result, indent=2) + "\n")
    print(f"results written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
