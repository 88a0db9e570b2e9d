"""Which voxel attributes HMP3D codes: the paper's four (gray, RGB, occupancy, normal) measured.

The paper computes grayscale intensity, RGB, binary occupancy and the surface normal for every
voxel, each with its own dictionaries (HMP3D section III). This benchmark trains the demo's
voxel classifiers again on the demo's own training windows, once per choice of attributes (each
attribute its own first- and second-layer dictionaries, everything else as the demo), gives
each the demo model's MRF lambda, and labels with each, side by side in one run:

- fresh synthetic scenes (``scenelabel bench scenes --dataset synth``'s scenes: exact normals
  dropped, capture settings drawn per scene) of a seed apart from the benchmark's, from the
  training and validation seeds and from the seeds the scene rules were developed on;
- the real mOSD Kinect scenes, where present (tabletop mode, as ``bench scenes --dataset mosd``).

Each labels with its voxel classifiers alone (the demo model's alpha is 1), so the image
detectors are left out. Printed: per choice, the synthetic scenes' macro precision / recall
(HMP3D + MRF), objects found, scenes with a class below half and the worst scene; mOSD's object
precision / recall and table F; and the seconds to train and to label, as ratios to normals
alone.

    python benchmarks/attributes.py [--model scenelabel-demo/model] [--seed 5000017] [--scenes 10,10]
        [--mosd ../shared/data/pcl-mosd] [--choices normal/normal,occupancy/...] [-j 2]
        [--out benchmarks/results/attributes.json]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from scenelabel.cli._options import int_pair
from scenelabel.errors import InvalidInputError
from scenelabel.eval.report import format_percent, format_table, write_json
from scenelabel.experiments.demo import CONFIGS, train_demo_model
from scenelabel.experiments.mosd import evaluate_mosd
from scenelabel.experiments.synth_bench import check_scene_counts, iter_bench_scenes, label_bench_scenes, score_scenes
from scenelabel.learn.model import SceneModel
from scenelabel.types import PointCloud

# Apart from the benchmark's seed (7 340 033), the demo's training and validation seeds and the
# seeds the table rules were developed on (5 000 011 and 5 000 013).
SEED = 5_000_017
CHOICES = ("normal", "normal,occupancy", "normal,gray", "normal,rgb", "gray,rgb,occupancy,normal")


def train_choices(demo: SceneModel, choices: list[str], n_jobs: int) -> dict[str, tuple[SceneModel, float]]:
    """Per choice, the demo's voxel model trained on the demo's windows with those attributes,
    with the demo model's MRF lambda and alpha and no image detectors; and its training seconds."""
    cfg = CONFIGS["default"]
    if demo.resolution != cfg.resolution:
        raise SystemExit(f"the model has {demo.resolution} voxels; this benchmark retrains the default demo's")
    samples = Path(demo.params["samples"]["path"])
    seed = int(demo.params["hmp3d"]["random_state"])
    models = {}
    for choice in choices:
        started = time.perf_counter()
        print(f"training with {choice}", flush=True)
        sets = tuple((name,) for name in choice.split(","))
        model = train_demo_model(samples, replace(cfg, attributes=sets), seed=seed, n_jobs=n_jobs)
        seconds = time.perf_counter() - started
        models[choice] = (replace(model, mrf_lambda=demo.mrf_lambda, mrf_alpha=demo.mrf_alpha), seconds)
        twin = _demo_classifiers(demo, sets)
        if twin is not None:
            # Equal to the last bit only with the demo's worker count (-j 1): otherwise the features
            # differ in their last bits, and the linear SVMs amplify that.
            gap = max(
                float(np.abs(model.classifiers[c].coef_ - twin[c].coef_).max()) / float(np.abs(twin[c].coef_).max())
                for c in twin
            )
            print(f"  largest difference from the demo's classifier weights of these attributes: {100 * gap:.2g} %")
    return models


def _demo_classifiers(demo: SceneModel, sets: tuple[tuple[str, ...], ...]) -> dict | None:
    """The demo model's classifiers trained on the attribute sets ``sets``, if it has them: its own,
    or its shape classifiers."""
    if sets == demo.hmp.attributes:
        return demo.classifiers
    shape = tuple(demo.hmp.attributes[i] for i in demo.hmp.shape_sets())
    return demo.shape_classifiers if demo.shape_classifiers and sets == shape else None


def synthetic(models: dict, counts: tuple[int, int], seed: int) -> dict[str, dict]:
    """Each choice's scores on the same fresh scenes, made once and labelled by every model."""
    scenes, predictions = [], {choice: [] for choice in models}
    seconds = dict.fromkeys(models, 0.0)
    for scene in iter_bench_scenes(counts, seed=seed):
        print(f"  {scene.name}: {len(scene.cloud)} points", flush=True)
        for choice, (model, _) in models.items():
            started = time.perf_counter()
            labels, _ = label_bench_scenes(model, [scene])
            seconds[choice] += time.perf_counter() - started
            predictions[choice].extend(labels["hmp3d_mrf"])
        scenes.append(replace(scene, cloud=PointCloud(np.zeros((0, 3), np.float32)), frames=[]))
    label_set = next(iter(models.values()))[0].label_set
    out = {}
    for choice in models:
        scored = score_scenes(scenes, {"hmp3d_mrf": predictions[choice]}, label_set.names, label_set.background)
        scored = scored["methods"]["hmp3d_mrf"]
        scored["label_seconds"] = seconds[choice]
        out[choice] = scored
    return out


def mosd(models: dict, root: Path) -> dict[str, dict]:
    out = {}
    for choice, (model, _) in models.items():
        started = time.perf_counter()
        result = evaluate_mosd(model, root)
        out[choice] = dict(result["overall"]["ours"], label_seconds=time.perf_counter() - started)
    return out


def table(models: dict, synth: dict, real: dict) -> str:
    base = synth["normal"]["label_seconds"] if "normal" in synth else None
    rows = []
    for choice, (_, train_seconds) in models.items():
        s = synth[choice]
        macro = s["points"]["macro"]
        worst = s["worst_scene"]
        row = [
            choice.replace(",", " + "),
            f"{train_seconds:.0f}",
            f"{format_percent(macro['precision'])} / {format_percent(macro['recall'])}",
            f"{s['objects']['found']} / {s['objects']['total']}",
            s["scenes_with_a_class_below_half"],
            f"{worst['scene']} {worst['worst_class']} {format_percent(worst['worst_recall'])}",
            f"{s['label_seconds'] / base:.2f}" if base else "-",
        ]
        if real:
            r = real[choice]
            row += [
                f"{format_percent(r['object']['precision'])} / {format_percent(r['object']['recall'])}",
                f"{r['table']['f1']:.3f}",
            ]
        rows.append(row)
    header = ["attributes", "train s", "synth P / R %", "objects", "< 50 %", "worst scene", "label time x"]
    if real:
        header += ["mOSD object P / R %", "mOSD table F"]
    return format_table(rows, header)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=Path("scenelabel-demo/model"))
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--scenes", type=int_pair, default=(10, 10), help="tabletop,furniture scenes")
    parser.add_argument("--mosd", type=Path, default=Path("../shared/data/pcl-mosd"))
    parser.add_argument("--choices", default="/".join(CHOICES), help="attribute choices, '/'-separated")
    parser.add_argument("-j", "--jobs", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/attributes.json"))
    args = parser.parse_args()
    counts = args.scenes
    try:
        check_scene_counts(counts)
    except InvalidInputError as exc:
        parser.error(f"--scenes: {exc}")
    choices = args.choices.split("/")

    demo = SceneModel.load(args.model)
    started = time.perf_counter()
    models = train_choices(demo, choices, args.jobs)
    print(f"labelling {counts[0]} tabletop and {counts[1]} furniture scenes (seed {args.seed})", flush=True)
    synth = synthetic(models, counts, args.seed)
    real = mosd(models, args.mosd) if args.mosd.is_dir() else {}
    text = (
        f"Voxel attributes, the demo's windows and settings; {sum(counts)} fresh synthetic scenes (seed {args.seed})"
        + (" and the mOSD scenes" if real else "")
        + ":\n"
        + table(models, synth, real)
    )
    print(text)
    write_json(
        args.out,
        {
            "model": str(args.model),
            "seed": args.seed,
            "counts": list(counts),
            "train_seconds": {c: s for c, (_, s) in models.items()},
            "synthetic": synth,
            "mosd": real,
            "seconds": round(time.perf_counter() - started, 1),
            "table": text,
        },
    )


if __name__ == "__main__":
    main()
