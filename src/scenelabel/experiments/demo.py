"""``scenelabel demo``: the whole HMP3D scene-labelling system on built-in procedural data.

1. generate training windows of the nine classes from virtual scenes (HMP3D section IV);
2. learn the HMP3D dictionaries and the calibrated voxel classifiers (sections III, V.A.1);
3. choose the MRF's lambda on validation scenes made with the training library (the paper's 50
   does not carry over, see :func:`~scenelabel.scene.pipeline.label_scene`) and store it in the
   model;
4. generate held-out test scenes (other seeds, and a model library seeded differently, so every
   test object's shape parameters are new), capture them as fused RGB-D scans;
5. label every point with the classifiers alone, with the MRF, and with the paper's lambda;
6. evaluate per point (Table I: per-class precision / recall, macro average with equal class
   weight) and write a report folder: Table I-style table, JSON, confusion-matrix PNG, a PNG
   render and an interactive HTML page per test scene.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.eval.metrics import evaluate_labels
from scenelabel.eval.report import format_percent, format_table, plot_confusion_matrix, write_json
from scenelabel.experiments.synth_bench import (
    BenchScene,
    format_objects,
    known_classes,
    label_bench_scenes,
    make_bench_scenes,
    scene_class_recall,
    score_scenes,
)
from scenelabel.features.hmp import HMP3D
from scenelabel.learn.model import SceneModel
from scenelabel.scene.mrf import PAPER_EPSILON, PAPER_LAMBDA
from scenelabel.scene.pipeline import SceneLabeling, label_scene
from scenelabel.scene.training import train_scene_model

# Table I of the HMP3D paper, its HMP3D row (precision / recall in %, RGB-D Scenes v.2, real data).
PAPER_HMP3D = {
    "bowl": (100.0, 96.2),
    "cap": (91.3, 98.2),
    "cereal_box": (85.1, 100.0),
    "coffee_mug": (90.0, 93.9),
    "soda_can": (100.0, 81.9),
    "coffee_table": (96.1, 100.0),
    "chair": (57.6, 100.0),
    "sofa": (82.7, 100.0),
    "table": (95.3, 98.7),
    "background": (99.9, 80.0),
    "overall": (89.8, 94.9),
}
# Table I's column order.
TABLE_ORDER = (
    "bowl",
    "cap",
    "cereal_box",
    "coffee_mug",
    "soda_can",
    "coffee_table",
    "chair",
    "sofa",
    "table",
    "background",
)


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of one demo run.

    Attributes
    ----------
    resolution : int
        Voxels along a window's longest side (paper: 80).
    n_atoms, n_nonzero_coefs : (int, int)
        HMP3D dictionary sizes and sparsities (paper: HMP3D's defaults).
    pool_size, layer2_patch : int
        HMP3D pooling cell and layer-2 patch (paper: HMP3D's defaults).
    n_patches, ksvd_iter : (int, int)
        Dictionary-learning patches and K-SVD iterations per layer.
    per_class : int
        Positive training windows per class (as many negatives).
    dictionary_windows : int or None
        Windows per class the dictionaries learn from.
    test_scenes : (int, int)
        Held-out tabletop and furniture scenes.
    validation_scenes : (int, int)
        Tabletop and furniture scenes of the training library on which the MRF's lambda is chosen.
    stride_factor : int
        Multiplies the pixel stride drawn for each validation and test capture (1: the drawn 1-2).
    voxel_size : float
        Scene grid of segmentation and MRF, metres.
    """

    resolution: int
    n_atoms: tuple[int, int]
    n_nonzero_coefs: tuple[int, int]
    pool_size: int
    layer2_patch: int
    n_patches: tuple[int, int]
    ksvd_iter: tuple[int, int]
    per_class: int
    dictionary_windows: int | None
    test_scenes: tuple[int, int]
    validation_scenes: tuple[int, int]
    stride_factor: int
    voxel_size: float = 0.02


# The HMP3D parameters a DemoConfig sets.
_HMP3D_SETTINGS = ("n_atoms", "n_nonzero_coefs", "pool_size", "layer2_patch", "n_patches", "ksvd_iter")

CONFIGS: dict[str, DemoConfig] = {
    # Sized to finish in under ten minutes on two cores.
    "default": DemoConfig(
        resolution=32,
        n_atoms=(48, 192),
        n_nonzero_coefs=(4, 8),
        pool_size=4,
        layer2_patch=3,
        n_patches=(20_000, 10_000),
        ksvd_iter=(5, 5),
        per_class=80,
        dictionary_windows=16,
        test_scenes=(3, 3),
        validation_scenes=(2, 2),
        stride_factor=1,
    ),
    # The paper's settings (section V.A.1, HMP3D's defaults) with many more windows: hours on a laptop.
    "full": DemoConfig(
        resolution=80,
        **{name: value for name, value in HMP3D().get_params().items() if name in _HMP3D_SETTINGS},
        per_class=500,
        dictionary_windows=100,
        test_scenes=(7, 7),
        validation_scenes=(4, 4),
        stride_factor=1,
    ),
    # A seconds-long smoke run for tests.
    "tiny": DemoConfig(
        resolution=16,
        n_atoms=(12, 24),
        n_nonzero_coefs=(2, 3),
        pool_size=4,
        layer2_patch=2,
        n_patches=(3_000, 1_500),
        ksvd_iter=(2, 2),
        per_class=4,
        dictionary_windows=4,
        test_scenes=(1, 1),
        validation_scenes=(1, 0),
        stride_factor=8,
        voxel_size=0.03,
    ),
}


@dataclass
class DemoResult:
    """What a demo run measured and where it wrote it."""

    out_dir: Path
    model_path: Path
    table: str
    evaluation: dict
    seconds: dict[str, float] = field(default_factory=dict)


def run_demo(
    out_dir: str | os.PathLike = "scenelabel-demo",
    *,
    config: str | DemoConfig = "default",
    seed: int = 0,
    n_jobs: int = 1,
    log: Callable[[str], None] | None = print,
) -> DemoResult:
    """Train on procedural data, label held-out procedural scenes, evaluate, write a report.

    Parameters
    ----------
    out_dir : path-like
        Report folder: ``samples/``, ``model/``, ``scenes/`` (PNG, HTML and labelled PLY per test
        scene), ``confusion.png``, ``table.txt`` and ``report.json``.
    config : {"default", "full", "tiny"} or DemoConfig
    seed : int
        Seeds training data; the test data uses other seeds derived from it.
    n_jobs : int
        Worker processes for sample generation and HMP3D.
    log : callable or None
        Receives progress lines (default ``print``).

    Returns
    -------
    DemoResult
    """
    cfg = _config(config)
    say = log or (lambda message: None)
    out = Path(out_dir)
    seconds: dict[str, float] = {}
    started = time.perf_counter()

    model = build_demo_model(out / "samples", cfg, seed=seed, n_jobs=n_jobs, log=say, steps=6, seconds=seconds)
    lam = model.mrf_lambda
    t = time.perf_counter()
    model_path = model.save(out / "model")
    seconds["validation"] += time.perf_counter() - t

    say(
        f"[4/6] generating {cfg.test_scenes[0]} tabletop and {cfg.test_scenes[1]} furniture test scenes "
        "(unseen seeds and shapes)"
    )
    t = time.perf_counter()
    scenes = make_test_scenes(cfg, seed=seed)
    seconds["test_scenes"] = time.perf_counter() - t

    say(f"[5/6] labelling the test scenes (MRF lambda {lam:g})")
    t = time.perf_counter()
    predictions, labelings = label_bench_scenes(model, scenes, voxel_size=cfg.voxel_size, log=say)
    predictions["hmp3d_mrf_paper_lambda"] = [
        known_classes(labeling.with_mrf(lam=PAPER_LAMBDA).labels, labeling.label_set) for labeling in labelings
    ]
    per_scene = [_scene_report(out / "scenes", scene, labeling) for scene, labeling in zip(scenes, labelings)]
    seconds["labelling"] = time.perf_counter() - t

    say("[6/6] evaluating")
    names = list(model.label_set.names)
    y_true = np.concatenate([scene.labels for scene in scenes])
    without, with_mrf, with_paper_mrf = (
        evaluate_labels(y_true, np.concatenate(predictions[m]), names)
        for m in ("hmp3d", "hmp3d_mrf", "hmp3d_mrf_paper_lambda")
    )
    scores = score_scenes(
        scenes, {m: predictions[m] for m in ("hmp3d", "hmp3d_mrf")}, names, model.label_set.background
    )
    table = table_one(without, with_mrf, with_paper_mrf, lam) + "\n\n" + format_objects(scores, names, TABLE_ORDER)
    plot_confusion_matrix(
        with_mrf.confusion, names, out / "confusion.png", title="HMP3D + MRF, held-out synthetic scenes"
    )
    plot_confusion_matrix(
        without.confusion, names, out / "confusion_without_mrf.png", title="HMP3D alone, held-out synthetic scenes"
    )
    seconds["total"] = time.perf_counter() - started
    evaluation = {
        "hmp3d": without.to_dict(),
        "hmp3d_mrf": with_mrf.to_dict(),
        "hmp3d_mrf_paper_lambda": with_paper_mrf.to_dict(),
        "objects_and_scenes": {m: {k: v for k, v in r.items() if k != "points"} for m, r in scores["methods"].items()},
        "lambda": lam,
        "lambda_sweep_on_validation": model.mrf_selection["sweep"],
        "paper_lambda": PAPER_LAMBDA,
        "paper_hmp3d_table_i": {k: {"precision": p, "recall": r} for k, (p, r) in PAPER_HMP3D.items()},
    }
    report = {
        "config": asdict(cfg),
        "seed": seed,
        "model": os.fspath(model_path),
        "model_summary": model.to_dict(),
        "evaluation": evaluation,
        "scenes": per_scene,
        "seconds": {k: round(v, 2) for k, v in seconds.items()},
    }
    write_json(out / "report.json", report)
    from scenelabel.io.atomic import write_text_atomic

    write_text_atomic(out / "table.txt", table + "\n")
    say(table)
    say(f"report: {out} ({seconds['total']:.0f} s)")
    return DemoResult(out, Path(model_path), table, evaluation, seconds)


def build_demo_model(
    samples_dir: str | os.PathLike,
    config: str | DemoConfig = "default",
    *,
    seed: int = 0,
    n_jobs: int = 1,
    log: Callable[[str], None] | None = None,
    steps: int = 3,
    seconds: dict[str, float] | None = None,
) -> SceneModel:
    """The demo's model: its first three steps (training windows, HMP3D and classifiers, lambda).

    Parameters
    ----------
    samples_dir : path-like
        Where the training windows are written.
    config, seed, n_jobs
        As :func:`run_demo`.
    log : callable, optional
        Stage lines, numbered ``[i/steps]``.
    steps : int, default 3
        The number of steps of the caller's whole run (the demo has six).
    seconds : dict, optional
        Receives the seconds of ``samples``, ``training`` and ``validation``.

    Returns
    -------
    SceneModel
        Unsaved; ``mrf_lambda`` is the lambda chosen on validation scenes, ``mrf_selection``
        records the sweep.
    """
    cfg = _config(config)
    say = log or (lambda message: None)
    seconds = {} if seconds is None else seconds
    say(
        f"[1/{steps}] generating training windows: {cfg.per_class} positive windows per class "
        f"at {cfg.resolution} voxels"
    )
    t = time.perf_counter()
    samples_dir = generate_training_windows(Path(samples_dir), cfg, seed=seed, n_jobs=n_jobs)
    seconds["samples"] = time.perf_counter() - t

    say(f"[2/{steps}] training HMP3D (M1={cfg.n_atoms[0]}, M2={cfg.n_atoms[1]}) and the voxel classifiers")
    t = time.perf_counter()
    model = train_demo_model(samples_dir, cfg, seed=seed, n_jobs=n_jobs, log=say)
    seconds["training"] = time.perf_counter() - t

    say(
        f"[3/{steps}] choosing the MRF's lambda on {sum(cfg.validation_scenes)} validation scenes "
        "of the training library"
    )
    t = time.perf_counter()
    validation = make_bench_scenes(
        cfg.validation_scenes, seed=seed + 7, library_seed=seed, prefix="validation-", stride_factor=cfg.stride_factor
    )
    lam, sweep = choose_lambda(model, validation, cfg.voxel_size)
    for value, (p, r) in sweep.items():
        say(
            f"  lambda {value:g}: macro precision {100 * p:.1f} %, recall {100 * r:.1f} %"
            + ("  <- chosen" if value == lam else "")
        )
    model.mrf_lambda = lam
    model.mrf_selection = {
        "epsilon": PAPER_EPSILON,
        "chosen_on": f"{len(validation)} validation scenes",
        "sweep": {f"{v:g}": {"precision": p, "recall": r} for v, (p, r) in sweep.items()},
    }
    seconds["validation"] = time.perf_counter() - t
    return model


def _config(config: str | DemoConfig) -> DemoConfig:
    if isinstance(config, DemoConfig):
        return config
    if config not in CONFIGS:
        raise InvalidInputError(f"unknown demo configuration {config!r}; known: {', '.join(CONFIGS)}")
    return CONFIGS[config]


def generate_training_windows(samples_dir: Path, cfg: DemoConfig, *, seed: int, n_jobs: int = 1) -> Path:
    """Training windows of the nine classes from the built-in library seeded with ``seed``."""
    from scenelabel.synth.models import CLASSES, ModelLibrary
    from scenelabel.synth.samples import generate_samples

    generate_samples(
        CLASSES,
        cfg.per_class,
        samples_dir,
        library=ModelLibrary.builtin(seed=seed),
        resolution=cfg.resolution,
        negatives_per_positive=1.0,
        seed=seed,
        n_jobs=n_jobs,
    )
    return Path(samples_dir)


def train_demo_model(
    samples_dir: Path, cfg: DemoConfig, *, seed: int, n_jobs: int = 1, log: Callable[[str], None] | None = None
) -> SceneModel:
    """The demo's scene model from its training windows."""
    hmp = HMP3D(**{name: getattr(cfg, name) for name in _HMP3D_SETTINGS}, random_state=seed, n_jobs=n_jobs)
    return train_scene_model(
        samples_dir, hmp=hmp, dictionary_windows=cfg.dictionary_windows, random_state=seed, log=log
    )


def make_test_scenes(cfg: DemoConfig, *, seed: int) -> list[BenchScene]:
    """Held-out scenes: a model library and scene streams seeded apart from the training data.

    Made like the benchmark's (:func:`~scenelabel.experiments.synth_bench.make_bench_scenes`):
    capture settings drawn per scene, positions and colours only.
    """
    return make_bench_scenes(cfg.test_scenes, seed=seed + 1_000_003, stride_factor=cfg.stride_factor)


LAMBDA_GRID = (0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 50.0)
LAMBDA_MARGIN = 0.01  # one percentage point of summed precision, recall and worst recall


def choose_lambda(
    model: SceneModel, scenes: list[BenchScene], voxel_size: float, grid: tuple[float, ...] = LAMBDA_GRID
) -> tuple[float, dict[float, tuple[float, float]]]:
    """The MRF lambda of ``grid`` that does best on labelled validation scenes.

    Each scene is labelled once; the MRF is then re-solved for every lambda on the same evidence.
    The score is the pooled macro precision + recall plus the mean over scenes of the worst
    class recall in each: a lambda that merges one scene's small objects into their table
    loses there even when the pooled figures barely move. The smallest lambda within
    :data:`LAMBDA_MARGIN` of the best score is taken: the sweep is often flat over a wide range,
    and a larger lambda than the validation scenes need is what erases small objects elsewhere.

    Returns
    -------
    lam : float
    sweep : dict of float -> (precision, recall)
        The pooled macro figures of each lambda.
    """
    names = list(model.label_set.names)
    background = model.label_set.background
    labels = {lam: [] for lam in grid}
    for scene in scenes:
        labeling = label_scene(scene.cloud, model, mode="floor", voxel_size=voxel_size, use_mrf=False)
        for lam in grid:
            labels[lam].append(known_classes(labeling.with_mrf(lam=lam).labels, labeling.label_set))
    y = np.concatenate([scene.labels for scene in scenes])
    sweep, score = {}, {}
    for lam in grid:
        report = evaluate_labels(y, np.concatenate(labels[lam]), names)
        sweep[lam] = (float(report.macro_precision), float(report.macro_recall))
        worst = [
            min(scene_class_recall(s.labels, pred, names, background).values(), default=1.0)
            for s, pred in zip(scenes, labels[lam])
        ]
        score[lam] = float(np.nan_to_num(sum(sweep[lam]))) + float(np.mean(worst))
    top = max(score.values())
    return min(lam for lam in grid if score[lam] >= top - LAMBDA_MARGIN), sweep


def _scene_report(folder: Path, scene: BenchScene, labeling: SceneLabeling) -> dict:
    """Write one test scene's PNG (prediction and truth), HTML page and labelled PLY; return its figures."""
    from scenelabel.eval.html import write_html_view
    from scenelabel.eval.render import frame_points, render_views
    from scenelabel.io.ply import write_ply

    name, cloud, truth = scene.name, scene.cloud, scene.labels
    label_set = labeling.label_set
    summary = labeling.summary()
    accuracy = float((known_classes(labeling.labels, label_set) == truth).mean())
    accuracy_plain = float((known_classes(labeling.labels_unary, label_set) == truth).mean())
    summary.update(accuracy=accuracy, accuracy_without_mrf=accuracy_plain, capture=asdict(scene.settings))
    # The pictures show what stands on the floor and half a metre around it, not the whole floor.
    view = frame_points(cloud.xyz, cloud.xyz[:, 2] > 0.05, margin=0.5)
    shown = cloud.select(view)
    render_views(
        shown, label_set.colors_of(labeling.labels[view]), folder / f"{name}.png", title=f"{name}: HMP3D + MRF"
    )
    render_views(shown, label_set.colors_of(truth[view]), folder / f"{name}.truth.png", title=f"{name}: ground truth")
    write_html_view(shown, labeling.labels[view], label_set, folder / f"{name}.html", summary=summary)
    write_ply(
        folder / f"{name}.labelled.ply",
        cloud.with_fields(label=labeling.labels.astype(np.int32), truth=truth.astype(np.int32)),
        labels=label_set,
    )
    return {
        "name": name,
        "n_points": int(len(cloud)),
        "capture": asdict(scene.settings),
        "accuracy": accuracy,
        "accuracy_without_mrf": accuracy_plain,
        "energy_initial": labeling.energy_initial,
        "energy_final": labeling.energy_final,
        "seconds": summary["seconds"],
        "blobs": summary["blobs"],
    }


def _pr(report, name: str) -> str:
    i = report.names.index(name)
    p, r = report.precision[i], report.recall[i]
    return f"{format_percent(p, 5)} / {format_percent(r, 5)}"


def table_one(without, with_mrf, with_paper_mrf, lam: float) -> str:
    """Table I layout: rows are the classes and the macro average, columns the methods (P / R %)."""
    reports = (without, with_mrf, with_paper_mrf)
    rows = []
    for name in TABLE_ORDER:
        if name not in without.names:
            continue
        rows.append([name, *(_pr(r, name) for r in reports), "{:5.1f} / {:5.1f}".format(*PAPER_HMP3D[name])])
    rows.append(
        [
            "overall (macro)",
            *(f"{format_percent(r.macro_precision, 5)} / {format_percent(r.macro_recall, 5)}" for r in reports),
            "{:5.1f} / {:5.1f}".format(*PAPER_HMP3D["overall"]),
        ]
    )
    header = [
        "class",
        "HMP3D alone",
        f"HMP3D + MRF (lambda {lam:g})",
        f"HMP3D + MRF (paper lambda {PAPER_LAMBDA:g})",
        "paper HMP3D, Table I",
    ]
    title = (
        "Per-point precision / recall (%) on held-out synthetic scenes (ours); "
        "the last column is the paper's HMP3D row on real RGB-D Scenes v.2"
    )
    return title + "\n" + format_table(rows, header)
