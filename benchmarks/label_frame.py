"""The whole ``scenelabel label`` command on one organised 640 x 480 Kinect frame (mOSD test0),
with k-d tree normals and with image-space normals, side by side in one run.

Runs ``scenelabel -q label FRAME --normals knn`` and ``--normals auto`` (image-space normals
for an organised cloud) in child processes, alternating, ``--repeats`` times each, and prints
the median seconds of every stage (from the summary JSON), of the whole command (wall clock,
start-up included) and of start-up alone (``scenelabel --version``).

    python benchmarks/label_frame.py [--model MODEL] [--frame ../shared/data/pcl-mosd/test/test0.pcd]
                                     [--repeats 3] [--out benchmarks/results/label_frame.json]

Without ``--model`` the demo's model (``scenelabel-demo/model``) is used, trained first when absent.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from label import ensure_model  # benchmarks/label.py, beside this script

METHODS = {"k-d tree": "knn", "image": "auto"}


def timed(command: list[str]) -> tuple[float, subprocess.CompletedProcess]:
    start = time.perf_counter()
    child = subprocess.run(command, capture_output=True, text=True)
    return time.perf_counter() - start, child


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--frame", type=Path, default=Path("../shared/data/pcl-mosd/test/test0.pcd"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/label_frame.json"))
    args = parser.parse_args()
    if not args.frame.is_file():
        print(f"no frame at {args.frame} (the mOSD data set is not here)", file=sys.stderr)
        return 2

    from scenelabel.eval.report import format_table, write_json

    model = ensure_model(args.model)
    cli = [sys.executable, "-m", "scenelabel.cli"]
    startup = [timed(cli + ["--version"])[0] for _ in range(args.repeats)]
    runs: dict[str, list[dict]] = {name: [] for name in METHODS}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for name, method in METHODS.items():
                out = Path(tmp) / method
                wall, child = timed(
                    cli + ["-q", "label", str(args.frame), "--model", str(model), "-o", str(out), "--normals", method]
                )
                if child.returncode != 0:
                    print(child.stderr, file=sys.stderr)
                    return child.returncode
                summary = json.loads((out / f"{args.frame.name.split('.')[0]}.summary.json").read_text())
                runs[name].append({**summary["seconds"], "command": wall})
    stages = list(runs["k-d tree"][0])
    medians = {name: {s: statistics.median(r[s] for r in rs) for s in stages} for name, rs in runs.items()}
    rows = [
        [
            stage,
            f"{medians['k-d tree'][stage]:.2f}",
            f"{medians['image'][stage]:.2f}",
            f"{medians['k-d tree'][stage] / max(medians['image'][stage], 1e-9):.1f}",
        ]
        for stage in stages
    ]
    rows.append(["start-up (--version)", f"{statistics.median(startup):.2f}", "", ""])
    print(
        f"{args.frame.name}, median of {args.repeats} runs each, seconds (load average "
        f"{os.getloadavg()[0]:.1f} at the end):"
    )
    print(format_table(rows, ["stage", "k-d tree normals", "image normals", "ratio"]))
    write_json(
        args.out,
        {
            "frame": args.frame.name,
            "model": str(model),
            "repeats": args.repeats,
            "median_seconds": medians,
            "startup_seconds": statistics.median(startup),
            "runs": runs,
            "load_average": os.getloadavg()[0],
            "cpus": os.cpu_count(),
        },
    )
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
