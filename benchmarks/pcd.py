"""PCD read speed: scenelabel.io.pcd.read_pcd beside pypcd4 on real files of each DATA kind.

Run by hand: ``python benchmarks/pcd.py [--repeat 7] [--out benchmarks/results/pcd.json]``.
Needs the shared data (``../shared/data``) and, for the comparison, ``pip install pypcd4``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from scenelabel.io.pcd import read_pcd, read_pcd_header

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
FILES = [
    "pcl-mosd/test/test0.pcd",  # binary_compressed, organised 640 x 480
    "bobkov-office-segmentation/room1_gt_fine.pcd",  # binary
    "open3d-testdata/fragment.pcd",  # binary, 8 fields
    "bobkov-office-segmentation/room2_gt_fine.pcd",  # ascii
]


def median_seconds(func, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "pcd.json")
    args = parser.parse_args()
    try:
        from pypcd4 import PointCloud as Pypcd4Cloud
    except ImportError:
        Pypcd4Cloud = None
    rows = []
    print(f"{'file':48s} {'DATA':18s} {'points':>8s} {'ours ms':>9s} {'pypcd4 ms':>10s} {'ratio':>7s}")
    for name in FILES:
        path = DATA / name
        if not path.is_file():
            print(f"{name}: not present, skipped")
            continue
        header = read_pcd_header(path)
        ours = median_seconds(lambda: read_pcd(path), args.repeat)
        theirs = median_seconds(lambda: Pypcd4Cloud.from_path(path).numpy(), args.repeat) if Pypcd4Cloud else None
        ratio = theirs / ours if theirs else None
        rows.append(
            {
                "file": name,
                "data": header.data,
                "points": header.points,
                "ours_s": ours,
                "pypcd4_s": theirs,
                "pypcd4_over_ours": ratio,
            }
        )
        shown = f"{theirs * 1e3:10.1f} {ratio:6.2f}x" if theirs else f"{'n/a':>10s} {'':>7s}"
        print(f"{name:48s} {header.data:18s} {header.points:8d} {ours * 1e3:9.1f} {shown}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"repeat": args.repeat, "results": rows}, indent=2) + "\n")
    print(f"ratio = pypcd4 time / our time (above 1: we are faster); wrote {args.out}")


if __name__ == "__main__":
    main()
