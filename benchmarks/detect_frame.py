"""Image detectors on one 640 x 480 RGB-D frame, all classes, features included: HMP2D beside HOG.

Trains both kinds of detector for the nine built-in classes on annotated frames of the built-in
library (the demo's recipe, or loads the HMP2D detectors of ``--model``), then times, on the
frames of a fresh synthetic capture at full Kinect resolution and on the real mOSD frame when
present, in one run and alternating: the feature map, the windows of all classes, and the whole
per-pixel distribution; then the fusion of N frames into per-point image evidence (seconds per
frame). Prints medians and the HOG / HMP2D ratio.

    python benchmarks/detect_frame.py [--model scenelabel-demo/model] [--repeats 5]
                                      [--out benchmarks/results/detect_frame.json]

The paper took 4 s per frame (MATLAB) and hoped for 1 s on a GPU; the target here is 0.25 s on
two cores.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from scenelabel.experiments.demo import CONFIGS, train_demo_detectors
from scenelabel.learn.image_detectors import frame_view
from scenelabel.learn.model import SceneModel
from scenelabel.scene.fusion import image_evidence
from scenelabel.synth.capture import capture
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.scenes import make_scene
from scenelabel.types import PointCloud

MOSD_FRAME = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pcl-mosd" / "test" / "test0.pcd"


def _median_seconds(func, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=Path("scenelabel-demo/model"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/detect_frame.json"))
    args = parser.parse_args()

    model = SceneModel.load(args.model)
    if model.detectors is None:
        raise SystemExit(f"{args.model} has no image detectors; run scenelabel demo first")
    hog = train_demo_detectors(CONFIGS["default"], model, seed=0, kind="hog")
    kinds = {"HMP2D": model.detectors, "HOG": hog}

    rng = np.random.default_rng(2024)
    scene = make_scene("tabletop", ModelLibrary.builtin(seed=2024), rng)
    shot = capture(scene, n_views=4, stride=1, depth_noise=True, random_state=rng, return_frames=True)
    frames = shot.frames
    views = {"synthetic 640 x 480": frame_view(frames[0])}
    if MOSD_FRAME.is_file():
        from scenelabel.io.pcd import read_pcd
        from scenelabel.scene.fusion import organized_frame

        views["mOSD test0 (real Kinect)"] = frame_view(organized_frame(read_pcd(MOSD_FRAME)))

    results: dict = {"frames": {}, "fusion": {}}
    for where, view in views.items():
        row = {}
        for name, detectors in kinds.items():
            detectors.probabilities(view, model.label_set)  # warm the compiled kernels
        for name, detectors in kinds.items():
            row[name] = {
                "feature map s": _median_seconds(lambda d=detectors: d.cell_maps(view), args.repeats),
                "all classes s": _median_seconds(
                    lambda d=detectors: d.probabilities(view, model.label_set), args.repeats
                ),
            }
        results["frames"][where] = row
    cloud = PointCloud(shot.cloud.xyz, rgb=shot.cloud.rgb)
    for name, detectors in kinds.items():
        seconds = _median_seconds(
            lambda d=detectors: image_evidence(cloud, d, model.label_set, frames), max(1, args.repeats // 2)
        )
        results["fusion"][name] = {
            "frames": len(frames),
            "points": len(cloud),
            "seconds per frame": seconds / len(frames),
        }

    print(f"Image detectors, {len(model.detectors.classes)} classes, medians of {args.repeats} runs (2 cores):")
    for where, row in results["frames"].items():
        hmp, hog_row = row["HMP2D"], row["HOG"]
        print(
            f"  {where}: HMP2D {hmp['all classes s']:.3f} s (features {hmp['feature map s']:.3f} s), "
            f"HOG {hog_row['all classes s']:.3f} s (features {hog_row['feature map s']:.3f} s); "
            f"HMP2D / HOG {hmp['all classes s'] / hog_row['all classes s']:.1f}x"
        )
    for name, row in results["fusion"].items():
        print(
            f"  fusing {row['frames']} frames into {row['points']} points ({name}): "
            f"{row['seconds per frame']:.3f} s per frame"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
