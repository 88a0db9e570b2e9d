"""Seconds to extract each segment feature family, beside naive reference implementations.

Synthetic segments of realistic size (2 000 - 20 000 points: box, cylinder, sphere and plane
surfaces with textured colours, randomly rotated) go through every family of the segment paper.
Where a naive implementation makes sense it runs on the same segments and its results are
checked against ours:

- rgb16: ``np.histogramdd`` with 16 bins per channel;
- shape: the same eigenvalues and box search, but every candidate rotation applied to all the
  points (no 2D convex hull);
- sift3d: a Python loop over keypoints and window voxels (on a subset, extrapolated).

Times are single-threaded CPU seconds (``time.process_time``, OpenCV limited to one thread):
the development machine is shared, and CPU time is what a busy machine does not distort.

Run by hand: ``python benchmarks/segment_features.py [--n 1000] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from scenelabel.features.color import rgb_histogram
from scenelabel.features.context import context_features
from scenelabel.features.shape import eigenvalue_features, shape_features
from scenelabel.features.sift2d import segment_sift2d
from scenelabel.features.sift3d import ORIENTATION_BINS, segment_sift3d, sift3d_descriptors, voxel_image
from scenelabel.io.atomic import write_text_atomic


def make_segment(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One synthetic segment: points (n, 3) in metres and colours (n, 3) uint8."""
    n = int(rng.integers(2000, 20001))
    kind = rng.integers(0, 4)
    size = rng.uniform(0.05, 1.0, 3)
    u = rng.uniform(-1, 1, (n, 2))
    if kind == 0:  # box surface
        face = rng.integers(0, 6, n)
        pts = np.zeros((n, 3))
        for f in range(6):
            axis = f // 2
            others = [a for a in range(3) if a != axis]
            pts[face == f, axis] = 1.0 if f % 2 else -1.0
            pts[np.ix_(face == f, others)] = u[face == f]
        pts *= size / 2
    elif kind == 1:  # cylinder
        angle = u[:, 0] * np.pi
        pts = np.c_[np.cos(angle) * size[0] / 2, np.sin(angle) * size[0] / 2, u[:, 1] * size[2] / 2]
    elif kind == 2:  # sphere
        v = rng.normal(size=(n, 3))
        pts = v / np.linalg.norm(v, axis=1, keepdims=True) * size[0] / 2
    else:  # plane patch
        pts = np.c_[u * size[:2] / 2, rng.normal(0, 0.002, n)]
    pts = pts + rng.normal(0, 0.002, pts.shape)
    pts = pts @ Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix().T + rng.uniform(-2, 2, 3)
    base = rng.integers(0, 256, 3)
    stripes = (np.sin(pts[:, 0] * rng.uniform(10, 40)) > 0)[:, None] * rng.integers(-80, 80, 3)
    rgb = np.clip(base + stripes + rng.normal(0, 10, (n, 3)), 0, 255).astype(np.uint8)
    return pts, rgb


def naive_rgb16(rgb: np.ndarray) -> np.ndarray:
    counts, _ = np.histogramdd(rgb.astype(np.float64), bins=(16, 16, 16), range=[(0, 256)] * 3)
    counts = counts.ravel() + 1.0
    return counts / counts.sum()


def naive_box_proportions(points: np.ndarray) -> np.ndarray:
    """The same PCA start and axis sweeps, each candidate rotation applied to all points."""
    centred = points - points.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)
    local = centred @ vectors[:, ::-1]
    coarse = np.deg2rad(np.arange(0.0, 90.0, 1.0))
    for _ in range(3):
        improved = False
        for axis in range(3):
            i, j = [k for k in range(3) if k != axis]
            best = (np.ptp(local[:, i]) + np.ptp(local[:, j]), 0.0)
            for grid in (coarse, None):
                angles = coarse if grid is not None else best[1] + np.deg2rad(np.linspace(-1, 1, 41))
                for a in angles:
                    c, s = np.cos(a), np.sin(a)
                    cost = np.ptp(c * local[:, i] - s * local[:, j]) + np.ptp(s * local[:, i] + c * local[:, j])
                    if cost < best[0] - 1e-12:
                        best = (cost, a)
            if best[1] != 0.0:
                c, s = np.cos(best[1]), np.sin(best[1])
                local[:, i], local[:, j] = c * local[:, i] - s * local[:, j], s * local[:, i] + c * local[:, j]
                improved = True
        if not improved:
            break
    extents = np.sort(np.ptp(local, axis=0))
    return extents / extents.sum()


def naive_shape(points: np.ndarray) -> np.ndarray:
    return np.concatenate([eigenvalue_features(points), naive_box_proportions(points)])


def naive_sift3d(image: np.ndarray, keypoints: np.ndarray, subcube: int = 4, clip: float = 0.2) -> np.ndarray:
    """3D SIFT with explicit Python loops over keypoints and window voxels."""
    padded = np.pad(image.astype(np.float64), subcube + 1)
    out = np.zeros((len(keypoints), 8 * len(ORIENTATION_BINS)))
    sigma2 = 2.0 * subcube**2
    for k, point in enumerate(keypoints):
        cx, cy, cz = (int(v) + subcube + 1 for v in point)
        for dx in range(-subcube, subcube):
            for dy in range(-subcube, subcube):
                for dz in range(-subcube, subcube):
                    x, y, z = cx + dx, cy + dy, cz + dz
                    g = (
                        np.array(
                            [
                                padded[x + 1, y, z] - padded[x - 1, y, z],
                                padded[x, y + 1, z] - padded[x, y - 1, z],
                                padded[x, y, z + 1] - padded[x, y, z - 1],
                            ]
                        )
                        * 0.5
                    )
                    magnitude = float(np.sqrt(g @ g))
                    if magnitude == 0.0:
                        continue
                    cell = 4 * (dx >= 0) + 2 * (dy >= 0) + (dz >= 0)
                    weight = np.exp(-((dx + 0.5) ** 2 + (dy + 0.5) ** 2 + (dz + 0.5) ** 2) / sigma2)
                    out[k, cell * 80 + int(np.argmax(ORIENTATION_BINS @ g))] += weight * magnitude
        norm = np.linalg.norm(out[k])
        if norm > 0:
            out[k] = np.minimum(out[k] / norm, clip)
            out[k] /= np.linalg.norm(out[k])
    return out


def _time_each(func, items) -> tuple[list[float], list]:
    seconds, results = [], []
    for item in items:
        start = time.process_time()
        results.append(func(*item))
        seconds.append(time.process_time() - start)
    return seconds, results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="segments (default 1000)")
    parser.add_argument(
        "--naive-sift3d", type=int, default=10, help="segments for the Python-loop 3D SIFT (default 10)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "segment_features.json")
    args = parser.parse_args()
    import cv2

    cv2.setNumThreads(1)

    rng = np.random.default_rng(args.seed)
    segments = [make_segment(rng) for _ in range(args.n)]
    sizes = [len(p) for p, _ in segments]
    bounds = np.array([[-3.0, -3.0, -3.0], [3.0, 3.0, 3.0]])
    print(f"{args.n} segments, {min(sizes)}-{max(sizes)} points (median {int(np.median(sizes))})")

    # warm up numba / OpenCV / imports outside the timings
    p0, c0 = segments[0]
    for f in (
        lambda: rgb_histogram(c0),
        lambda: shape_features(p0),
        lambda: segment_sift2d(p0, c0),
        lambda: segment_sift3d(p0, c0, random_state=0),
    ):
        f()

    families = {
        "rgb16": (lambda p, c, i: rgb_histogram(c, bins=16), lambda p, c, i: naive_rgb16(c)),
        "shape": (lambda p, c, i: shape_features(p), lambda p, c, i: naive_shape(p)),
        "context": (lambda p, c, i: context_features(p, bounds), None),
        "sift2d": (lambda p, c, i: segment_sift2d(p, c), None),
        "sift3d": (lambda p, c, i: segment_sift3d(p, c, random_state=i), None),
    }
    items = [(p, c, i) for i, (p, c) in enumerate(segments)]
    report = {
        "n_segments": args.n,
        "points": {"min": min(sizes), "median": float(np.median(sizes)), "max": max(sizes)},
        "machine": platform.platform(),
        "clock": "process_time (CPU seconds, one thread)",
        "families": {},
    }
    print("CPU seconds, one thread")
    print(f"{'family':<8} {'ours s':>9} {'per seg ms':>11} {'naive s':>9} {'naive/ours':>10}  check")
    for name, (ours, naive) in families.items():
        seconds, results = _time_each(ours, items)
        entry = {"seconds": sum(seconds), "median_ms": 1000 * statistics.median(seconds)}
        naive_text, check = "-", ""
        if naive is not None:
            naive_seconds, naive_results = _time_each(naive, items)
            entry["naive_seconds"] = sum(naive_seconds)
            entry["naive_median_ms"] = 1000 * statistics.median(naive_seconds)
            entry["ratio"] = entry["naive_seconds"] / entry["seconds"]
            entry["max_abs_diff"] = float(max(np.abs(a - b).max() for a, b in zip(results, naive_results)))
            naive_text, check = (
                f"{entry['naive_seconds']:9.2f} {entry['ratio']:10.1f}",
                f"max |diff| {entry['max_abs_diff']:.1e}",
            )
        if name == "sift3d":
            subset = items[: args.naive_sift3d]
            ours_core, naive_core, diffs = [], [], []
            for p, c, i in subset:
                image, occupied = voxel_image(p, c)
                cells = np.argwhere(occupied)
                keypoints = cells[np.random.default_rng(i).choice(len(cells), size=min(40, len(cells)), replace=False)]
                t0 = time.process_time()
                fast = sift3d_descriptors(image, keypoints)
                t1 = time.process_time()
                slow = naive_sift3d(image, keypoints)
                t2 = time.process_time()
                ours_core.append(t1 - t0)
                naive_core.append(t2 - t1)
                diffs.append(float(np.abs(fast - slow).max()))
            ratio = statistics.median(naive_core) / statistics.median(ours_core)
            entry.update(
                {
                    "descriptor_median_ms": 1000 * statistics.median(ours_core),
                    "naive_descriptor_median_ms": 1000 * statistics.median(naive_core),
                    "naive_segments": len(subset),
                    "ratio": ratio,
                    "naive_seconds_extrapolated": statistics.median(naive_core) * args.n,
                    "max_abs_diff": max(diffs),
                }
            )
            naive_text = f"{entry['naive_seconds_extrapolated']:9.1f} {ratio:10.1f}"
            check = (
                f"descriptors only, Python loop on {len(subset)} segments, extrapolated; max |diff| {max(diffs):.1e}"
            )
        report["families"][name] = entry
        print(f"{name:<8} {entry['seconds']:9.2f} {entry['median_ms']:11.2f} {naive_text:>20}  {check}")
    total = sum(e["seconds"] for e in report["families"].values())
    report["total_seconds"] = total
    print(f"all families: {total:.1f} s for {args.n} segments")
    write_text_atomic(args.out, json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
