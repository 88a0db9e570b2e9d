"""Training windows per second, end to end, for one tabletop class.

Runs ``generate_samples`` (scenes, capture, windows, voxelisation, shard writing) for a
tabletop class into a temporary folder, in scenelabel's default mode (one capture of 3-8
views per scene, every window cut from it) and, in the same run, in the paper's per-object
mode (3-8 views captured for each window, ``capture_mode="window"``), and prints windows per
second and their ratio. With ``--demo`` it also times the ``scenelabel demo`` workload: the
nine classes at a low resolution.

    python benchmarks/samples.py [--class coffee_mug] [--per-class 30] [--resolution 24]
                                 [--demo] [--out benchmarks/results/samples.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from scenelabel.io.atomic import write_text_atomic
from scenelabel.synth.models import CLASSES, ModelLibrary
from scenelabel.synth.samples import generate_samples

REPO = Path(__file__).resolve().parents[1]


def _run(classes, per_class, resolution, mode, library) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        manifest = generate_samples(classes, per_class, tmp, library=library, resolution=resolution, capture_mode=mode)
        seconds = time.perf_counter() - start
    windows = sum(info["count"] for info in manifest["classes"].values())
    scenes = sum(info["scenes"] for info in manifest["classes"].values())
    return {"windows": windows, "scenes": scenes, "seconds": seconds, "windows_per_second": windows / seconds}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--class", dest="class_name", default="coffee_mug")
    parser.add_argument("--per-class", type=int, default=30, help="positives (as many negatives)")
    parser.add_argument("--resolution", type=int, nargs="+", default=[24, 80])
    parser.add_argument("--demo", action="store_true", help="also time 9 classes x 20 positives at resolution 24")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "samples.json")
    args = parser.parse_args()
    library = ModelLibrary.builtin()
    library.typical_size(args.class_name)  # window sizes are estimated once, outside the timing
    results = {}
    print(f"{args.class_name}: {args.per_class} positives + {args.per_class} negatives, one process")
    print(f"{'resolution':>10} {'mode':<28} {'windows/s':>10} {'scenes':>7} {'seconds':>8} {'ratio':>7}")
    for resolution in args.resolution:
        ours = _run([args.class_name], args.per_class, resolution, "scene", library)
        paper = _run([args.class_name], args.per_class, resolution, "window", library)
        for mode, r in (("capture once per scene", ours), ("capture per window (paper)", paper)):
            ratio = r["windows_per_second"] / ours["windows_per_second"]
            print(
                f"{resolution:>10} {mode:<28} {r['windows_per_second']:>10.1f} {r['scenes']:>7} {r['seconds']:>8.2f} "
                f"{ratio:>6.2f}x"
            )
        results[str(resolution)] = {"scene": ours, "window": paper}
    if args.demo:
        for name in CLASSES:
            library.typical_size(name)
        demo = _run(list(CLASSES), 20, 24, "scene", library)
        print(
            f"demo workload: 9 classes x 40 windows at resolution 24: {demo['windows']} windows in "
            f"{demo['seconds']:.1f} s ({demo['windows_per_second']:.1f} windows/s)"
        )
        results["demo"] = demo
    write_text_atomic(
        args.out,
        json.dumps(
            {
                "benchmark": "samples",
                "class": args.class_name,
                "per_class": args.per_class,
                "results": results,
                "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform()},
            },
            indent=1,
        ),
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
