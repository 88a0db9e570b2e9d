"""The whole ``scenelabel label`` command on a synthetic scene of about a million points.

Builds a furniture scene with the built-in library, captures it from enough views to pass the
point count, writes it as PLY, then runs ``scenelabel label`` in a child process and reads the
seconds per stage from its summary and the child's peak resident memory from the OS. Printed
beside the issue's targets (60 s, 4 GiB) as ratios.

    python benchmarks/label.py [--model MODEL] [--points 1000000] [--out benchmarks/results/label.json]

Without ``--model`` the demo's model (``scenelabel-demo/model``) is used, trained first when absent.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_SECONDS = 60.0
TARGET_BYTES = 4 * 2**30


def build_scene(points: int, seed: int) -> "PointCloud":  # noqa: F821
    from scenelabel.synth.capture import capture
    from scenelabel.synth.models import ModelLibrary
    from scenelabel.synth.scenes import make_scene
    from scenelabel.types import PointCloud

    rng = np.random.default_rng(seed)
    library = ModelLibrary.builtin(seed=seed)
    scene = make_scene("furniture", library, rng)
    views = 2
    while True:
        cloud = capture(scene, n_views=views, trajectory="circle", random_state=seed).cloud
        if len(cloud) >= points or views >= 32:
            break
        views = int(np.ceil(views * points / max(len(cloud), 1) * 1.05))
    keep = np.sort(rng.choice(len(cloud), size=min(points, len(cloud)), replace=False))
    cloud = cloud.select(keep)
    return PointCloud(cloud.xyz, rgb=cloud.rgb, fields={"label": cloud.fields["label"]})


def ensure_model(path: Path | None) -> Path:
    if path is not None:
        return path
    from scenelabel.experiments.demo import CONFIGS, generate_training_windows, train_demo_model

    path = Path("scenelabel-demo/model")
    if not (path / "manifest.json").is_file():
        print(f"training the demo model into {path} (no --model given)")
        cfg = CONFIGS["default"]
        samples = generate_training_windows(Path("scenelabel-demo/samples"), cfg, seed=0)
        train_demo_model(samples, cfg, seed=0).save(path)
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/label.json"))
    args = parser.parse_args()

    from scenelabel.eval.report import format_table, write_json
    from scenelabel.io.clouds import write_cloud

    model = ensure_model(args.model)
    started = time.perf_counter()
    cloud = build_scene(args.points, args.seed)
    print(f"scene: {len(cloud)} points ({time.perf_counter() - started:.1f} s to build)")
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "million.ply"
        write_cloud(scene, cloud)
        out = Path(tmp) / "out"
        command = [
            sys.executable,
            "-m",
            "scenelabel.cli",
            "-q",
            "label",
            str(scene),
            "--model",
            str(model),
            "-o",
            str(out),
        ]
        t = time.perf_counter()
        child = subprocess.run(command, capture_output=True, text=True)
        wall = time.perf_counter() - t
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024  # kilobytes on Linux
        if child.returncode != 0:
            print(child.stderr, file=sys.stderr)
            return child.returncode
        summary = json.loads((out / "million.summary.json").read_text())
    stages = summary["seconds"]
    rows = [[stage, f"{seconds:.2f}"] for stage, seconds in stages.items()]
    print(format_table(rows, ["stage", "seconds"]))
    outputs = wall - stages["total"]
    results = {
        "points": len(cloud),
        "voxels": summary["n_voxels"],
        "blobs": len(summary["blobs"]),
        "stages": stages,
        "label_seconds": stages["total"],
        "command_seconds": round(wall, 2),
        "reading_and_writing_seconds": round(outputs, 2),
        "peak_rss_bytes": int(peak),
        "target_seconds": TARGET_SECONDS,
        "target_bytes": TARGET_BYTES,
        "model": str(model),
    }
    print(
        format_table(
            [
                ["whole label command, s", f"{wall:.1f}", f"{TARGET_SECONDS:.0f}", f"{wall / TARGET_SECONDS:.2f}"],
                [
                    "peak memory, GiB",
                    f"{peak / 2**30:.2f}",
                    f"{TARGET_BYTES / 2**30:.0f}",
                    f"{peak / TARGET_BYTES:.2f}",
                ],
            ],
            ["measure", "scenelabel", "target", "ratio"],
        )
    )
    write_json(args.out, results)
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
