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

import hashlib
import os
import time
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any, Callable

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
    scene_points,
    score_scenes,
)
from scenelabel.features.hmp import HMP3D
from scenelabel.io.checkpoints import CheckpointStore
from scenelabel.learn.image_detectors import ImageDetectors
from scenelabel.learn.model import SceneModel
from scenelabel.parallel import parallel_map
from scenelabel.scene.mrf import PAPER_EPSILON, PAPER_LAMBDA
from scenelabel.scene.pipeline import SceneLabeling, label_scene
from scenelabel.scene.training import train_image_detectors, train_scene_model

# Table I of the HMP3D paper (precision / recall in %, RGB-D Scenes v.2, real data), all four rows.
PAPER_TABLE_I = {
    "Det3DMRF": {
        "bowl": (65.4, 84.7),
        "cap": (62.9, 98.7),
        "cereal_box": (64.2, 96.3),
        "coffee_mug": (48.1, 84.7),
        "soda_can": (61.1, 95.1),
        "coffee_table": (12.7, 15.8),
        "chair": (18.4, 20.8),
        "sofa": (25.1, 30.9),
        "table": (14.6, 22.1),
        "background": (43.9, 99.5),
        "overall": (41.6, 64.9),
    },
    "HMP2D": {
        "bowl": (74.4, 85.0),
        "cap": (74.9, 98.6),
        "cereal_box": (79.9, 98.6),
        "coffee_mug": (64.4, 87.8),
        "soda_can": (78.2, 98.1),
        "coffee_table": (11.9, 17.9),
        "chair": (17.7, 17.2),
        "sofa": (29.3, 39.8),
        "table": (16.4, 23.3),
        "background": (42.9, 99.6),
        "overall": (49.0, 66.6),
    },
    "HMP3D": {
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
    },
    "HMP2D+3D": {
        "bowl": (97.0, 89.1),
        "cap": (82.7, 99.0),
        "cereal_box": (96.2, 99.3),
        "coffee_mug": (81.0, 92.6),
        "soda_can": (97.7, 98.0),
        "coffee_table": (98.7, 98.0),
        "chair": (89.7, 94.5),
        "sofa": (92.5, 92.0),
        "table": (97.6, 96.0),
        "background": (95.8, 95.0),
        "overall": (92.8, 95.3),
    },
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
    detector_scenes : (int, int)
        Tabletop and furniture scenes of the training library whose frames (three views each)
        train the image detectors.
    voxel_size : float
        Scene grid of segmentation and MRF, metres.
    attributes : tuple of tuple of str
        HMP3D's voxel attribute sets, each with its own dictionaries (paper: gray, RGB, occupancy
        and normal; ``benchmarks/attributes.py`` measures them).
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
    detector_scenes: tuple[int, int] = (8, 8)
    voxel_size: float = 0.02
    attributes: tuple[tuple[str, ...], ...] = (("normal",),)


# Bumped when the demo's checkpoints change what they hold or how.
CHECKPOINTS_VERSION = 1

# The HMP3D parameters a DemoConfig sets.
_HMP3D_SETTINGS = ("n_atoms", "n_nonzero_coefs", "pool_size", "layer2_patch", "n_patches", "ksvd_iter", "attributes")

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
        # The surface normal and the gray level, each with its own dictionaries: chosen by
        # benchmarks/attributes.py (docs/scene.md, "Voxel attributes"). Clouds without colour
        # are labelled by the normal's features alone (SceneModel.without_colour).
        attributes=(("normal",), ("gray",)),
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
        detector_scenes=(40, 40),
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
        detector_scenes=(1, 1),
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
    n_jobs: int | None = None,
    log: Callable[[str], None] | None = print,
) -> DemoResult:
    """Train on procedural data, label held-out procedural scenes, evaluate, write a report.

    A rerun with the same folder, configuration and seed resumes an interrupted run: the
    training stages done before are read back from ``checkpoints/`` (see
    :func:`build_demo_model`) and their lines say so. A folder whose checkpoints another
    configuration or seed made is refused (:class:`~scenelabel.io.checkpoints.CheckpointStore`).

    Parameters
    ----------
    out_dir : path-like
        Report folder: ``samples/``, ``checkpoints/``, ``model/``, ``scenes/`` (PNG, HTML and
        labelled PLY per test scene), ``confusion.png``, ``table.txt`` and ``report.json``.
    config : {"default", "full", "tiny"} or DemoConfig
    seed : int
        Seeds training data; the test data uses other seeds derived from it.
    n_jobs : int or None
        Worker processes of every stage; None: see :func:`demo_workers`.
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
    checkpoints = CheckpointStore(out / "checkpoints", demo_fingerprint(cfg, seed), log=say).open()

    model = build_demo_model(
        out / "samples", cfg, seed=seed, n_jobs=n_jobs, log=say, steps=7, seconds=seconds, checkpoints=checkpoints
    )
    lam, alpha = model.mrf_lambda, model.mrf_alpha
    t = time.perf_counter()
    model_path = model.save(out / "model")
    # The Det3DMRF row's HOG detectors: the same frames and windows, other features (not part of the model).
    hog = _checkpointed(
        checkpoints,
        "hog-detectors",
        ImageDetectors.load,
        lambda: train_demo_detectors(cfg, model, seed=seed, kind="hog"),
    )
    seconds["validation"] += time.perf_counter() - t

    say(
        f"[5/7] generating {cfg.test_scenes[0]} tabletop and {cfg.test_scenes[1]} furniture test scenes "
        "(unseen seeds and shapes)"
    )
    t = time.perf_counter()
    scenes = make_test_scenes(cfg, seed=seed)
    seconds["test_scenes"] = time.perf_counter() - t

    say(f"[6/7] labelling the test scenes (MRF lambda {lam:g}, image weight alpha {alpha:.3g})")
    t = time.perf_counter()
    predictions, labelings = label_bench_scenes(
        model, scenes, voxel_size=cfg.voxel_size, baseline_detectors=hog, n_jobs=demo_workers(n_jobs)[1], log=say
    )
    predictions["hmp3d_mrf_paper_lambda"] = [
        known_classes(labeling.with_image_weight(1.0).with_mrf(lam=PAPER_LAMBDA).labels, labeling.label_set)
        for labeling in labelings
    ]
    per_scene = [_scene_report(out / "scenes", scene, labeling) for scene, labeling in zip(scenes, labelings)]
    seconds["labelling"] = time.perf_counter() - t

    say("[7/7] evaluating")
    names = list(model.label_set.names)
    y_true = np.concatenate([scene.labels for scene in scenes])
    reports = {m: evaluate_labels(y_true, np.concatenate(p), names) for m, p in predictions.items()}
    scores = score_scenes(
        scenes, {m: predictions[m] for m in ("hmp3d", "hmp3d_mrf", "hmp2d3d_mrf")}, names, model.label_set.background
    )
    table = (
        table_one(reports, lam, alpha)
        + "\n\n"
        + paper_table_one()
        + "\n\n"
        + format_objects(scores, names, TABLE_ORDER)
        + "\n\n"
        + where_fusion_helps(reports["hmp3d_mrf"], reports["hmp2d3d_mrf"])
    )
    plot_confusion_matrix(
        reports["hmp2d3d_mrf"].confusion,
        names,
        out / "confusion.png",
        title="HMP2D+3D + MRF, held-out synthetic scenes",
    )
    plot_confusion_matrix(
        reports["hmp3d"].confusion,
        names,
        out / "confusion_without_mrf.png",
        title="HMP3D alone, held-out synthetic scenes",
    )
    seconds["total"] = time.perf_counter() - started
    evaluation = {
        **{m: r.to_dict() for m, r in reports.items()},
        "objects_and_scenes": {m: {k: v for k, v in r.items() if k != "points"} for m, r in scores["methods"].items()},
        "lambda": lam,
        "lambda_sweep_on_validation": model.mrf_selection["sweep"],
        "alpha": alpha,
        "alpha_sweep_on_validation": model.mrf_selection["alpha_sweep"],
        "paper_lambda": PAPER_LAMBDA,
        "paper_table_i": {
            row: {k: {"precision": p, "recall": r} for k, (p, r) in figures.items()}
            for row, figures in PAPER_TABLE_I.items()
        },
    }
    report = {
        "config": asdict(cfg),
        "seed": seed,
        "model": os.fspath(model_path),
        "checkpoints": os.fspath(checkpoints.folder),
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
    n_jobs: int | None = None,
    log: Callable[[str], None] | None = None,
    steps: int = 4,
    seconds: dict[str, float] | None = None,
    checkpoints: CheckpointStore | None = None,
) -> SceneModel:
    """The demo's model: its first four steps (training windows, HMP3D and classifiers, image
    detectors, lambda and alpha).

    Parameters
    ----------
    samples_dir : path-like
        Where the training windows are written.
    config, seed, n_jobs
        As :func:`run_demo`.
    log : callable, optional
        Stage lines, numbered ``[i/steps]``; a step read back from a checkpoint says so.
    steps : int, default 4
        The number of steps of the caller's whole run (the demo has seven).
    seconds : dict, optional
        Receives the seconds of ``samples``, ``training``, ``detectors`` and ``validation``.
    checkpoints : CheckpointStore, optional
        Keeps each finished step (``windows``: a record of the finished samples folder;
        ``voxel-model``: the model of step 2, and while step 2 runs, ``training/``: its
        dictionaries and features, chunk by chunk; ``image-detectors``; ``model``: the model of
        step 4). A step whose checkpoint is there is not done again, nor are the steps before it.
        The store must be opened for this configuration and seed (:func:`demo_fingerprint`).

    Returns
    -------
    SceneModel
        Unsaved; ``mrf_lambda`` is the lambda chosen on validation scenes, ``mrf_selection``
        records the sweep.
    """
    cfg = _config(config)
    say = log or (lambda message: None)
    seconds = {} if seconds is None else seconds
    seconds.update(samples=0.0, training=0.0, detectors=0.0)
    lines = (
        f"[1/{steps}] generating training windows: {cfg.per_class} positive windows per class "
        f"at {cfg.resolution} voxels",
        f"[2/{steps}] training HMP3D (M1={cfg.n_atoms[0]}, M2={cfg.n_atoms[1]}) and the voxel classifiers",
        f"[3/{steps}] training the image detectors on frames of {sum(cfg.detector_scenes)} scenes",
        f"[4/{steps}] choosing the MRF's lambda and the image weight alpha on {sum(cfg.validation_scenes)} "
        "validation scenes of the training library",
    )
    t = time.perf_counter()
    train_jobs, jobs = demo_workers(n_jobs)
    model = _kept_model(checkpoints, "model", train_jobs)
    if model is not None:
        for line in lines:
            say(_done_before(line))
        seconds["validation"] = time.perf_counter() - t
        return model

    model = _voxel_model(
        Path(samples_dir),
        cfg,
        lines[:2],
        seed=seed,
        workers=(train_jobs, jobs),
        say=say,
        seconds=seconds,
        checkpoints=checkpoints,
    )

    t = time.perf_counter()
    model.detectors = _checkpointed(
        checkpoints,
        "image-detectors",
        ImageDetectors.load,
        lambda: train_demo_detectors(cfg, model, seed=seed, kind="hmp2d", log=say),
        say=say,
        line=lines[2],
    )
    seconds["detectors"] = time.perf_counter() - t

    say(lines[3])
    t = time.perf_counter()
    validation = make_bench_scenes(
        cfg.validation_scenes,
        seed=seed + 7,
        library_seed=seed,
        prefix="validation-",
        stride_factor=cfg.stride_factor,
        with_frames=True,
    )
    labelings = label_validation_scenes(model, validation, cfg.voxel_size, n_jobs=jobs)
    lam, sweep = choose_lambda(model, validation, labelings)
    _say_sweep(say, "lambda", sweep, lam)
    model.mrf_lambda = lam
    alpha, alpha_sweep = choose_alpha(model, validation, labelings, lam)
    _say_sweep(say, "alpha", alpha_sweep, alpha)
    model.mrf_alpha = alpha
    model.mrf_selection = {
        "epsilon": PAPER_EPSILON,
        "chosen_on": f"{len(validation)} validation scenes",
        "sweep": {f"{v:g}": {"precision": p, "recall": r} for v, (p, r) in sweep.items()},
        "alpha_sweep": {f"{v:.3f}": {"precision": p, "recall": r} for v, (p, r) in alpha_sweep.items()},
    }
    if checkpoints is not None:
        checkpoints.save("model", part=model)
    seconds["validation"] = time.perf_counter() - t
    return model


def _voxel_model(
    samples_dir: Path,
    cfg: DemoConfig,
    lines: tuple[str, str],
    *,
    seed: int,
    workers: tuple[int, int],
    say: Callable[[str], None],
    seconds: dict[str, float],
    checkpoints: CheckpointStore | None,
) -> SceneModel:
    """Steps 1 and 2: the training windows, then HMP3D and the voxel classifiers (see build_demo_model);
    ``workers`` are :func:`demo_workers`'s."""
    t = time.perf_counter()
    train_jobs, jobs = workers
    model = _kept_model(checkpoints, "voxel-model", train_jobs)
    if model is not None:
        say(_done_before(lines[0]))
        say(_done_before(lines[1]))
        seconds["training"] = time.perf_counter() - t
    else:
        kept = checkpoints.load("windows", lambda data: data.params["samples"]) if checkpoints is not None else None
        if kept is not None and kept == _samples_digest(samples_dir):
            say(_done_before(lines[0]))
        else:
            say(lines[0])
            generate_training_windows(samples_dir, cfg, seed=seed, n_jobs=jobs)
            if checkpoints is not None:
                checkpoints.save("windows", samples=_samples_digest(samples_dir))
        seconds["samples"] = time.perf_counter() - t

        say(lines[1])
        t = time.perf_counter()
        steps = checkpoints.sub("training") if checkpoints is not None else None
        model = train_demo_model(samples_dir, cfg, seed=seed, n_jobs=train_jobs, log=say, checkpoints=steps)
        if checkpoints is not None:
            checkpoints.save("voxel-model", part=model)
            checkpoints.discard("training")  # the dictionaries and features the model now holds
        seconds["training"] = time.perf_counter() - t
    return model


def demo_workers(n_jobs: int | None) -> tuple[int, int]:
    """The worker processes of the demo's HMP3D training and of its other stages.

    ``n_jobs`` for both; None: 1 for HMP3D's training, whose dictionaries move in their last
    bits with the count (which the linear SVMs then amplify, see ``docs/scene.md``), so that the
    default model is one whatever the machine, and every core (-1) for the training windows and
    the labelling of the validation and test scenes, whose results do not depend on it.
    """
    return (1, -1) if n_jobs is None else (n_jobs, n_jobs)


def _kept_model(checkpoints: CheckpointStore | None, name: str, n_jobs: int) -> SceneModel | None:
    """The scene model an earlier run kept as checkpoint ``name``, with this run's workers; or None."""
    model = checkpoints.load_part(name, SceneModel.load) if checkpoints is not None else None
    if model is not None:
        model.hmp.set_params(n_jobs=n_jobs)
    return model


def _samples_digest(samples_dir: Path) -> str | None:
    """SHA-256 of the samples folder's manifest (None when it has none): tells a finished folder."""
    try:
        return hashlib.sha256((samples_dir / "manifest.json").read_bytes()).hexdigest()
    except OSError:
        return None


def _checkpointed(
    checkpoints: CheckpointStore | None,
    name: str,
    loader: Callable[[Path], Any],
    make: Callable[[], Any],
    *,
    say: Callable[[str], None] | None = None,
    line: str | None = None,
) -> Any:
    """``make()``, kept as checkpoint ``name``; or what an earlier run kept there.

    Parameters
    ----------
    checkpoints : CheckpointStore or None
        None: ``make()``, kept nowhere.
    name : str
    loader : callable
        Reads the kept model's folder (``ImageDetectors.load``).
    make : callable
        Computes it.
    say, line : optional
        ``say`` receives the stage ``line`` before the work, or marked as done before.
    """
    kept = checkpoints.load_part(name, loader) if checkpoints is not None else None
    if kept is not None:
        if line is not None:
            say(_done_before(line))
        return kept
    if line is not None:
        say(line)
    value = make()
    if checkpoints is not None:
        checkpoints.save(name, part=value)
    return value


def _done_before(line: str) -> str:
    return f"{line}: done in an earlier run (checkpoint), skipped"


def demo_fingerprint(cfg: DemoConfig, seed: int) -> dict:
    """What the demo's checkpoints depend on: the configuration, the seed and the versions of the
    code that made them (not the workers: a run resumes with any ``n_jobs``)."""
    from scenelabel import __version__
    from scenelabel.experiments.default_model import MODEL_REVISION
    from scenelabel.synth.samples import FORMAT_VERSION

    return {
        "config": asdict(cfg),
        "seed": int(seed),
        "scenelabel": __version__,
        # The default model is the demo's: its revision changes whenever the demo's training does.
        "training_revision": MODEL_REVISION,
        "samples_format": FORMAT_VERSION,
        "checkpoints_version": CHECKPOINTS_VERSION,
    }


def _say_sweep(say: Callable[[str], None], name: str, sweep: dict, chosen: float) -> None:
    for value, (p, r) in sweep.items():
        say(
            f"  {name} {value:.3g}: macro precision {100 * p:.1f} %, recall {100 * r:.1f} %"
            + ("  <- chosen" if value == chosen else "")
        )


def train_demo_detectors(cfg: DemoConfig, model: SceneModel, *, seed: int, kind: str, log=None):
    """Image detectors of ``kind`` for the model's classes, on annotated frames of the training library."""
    return train_image_detectors(model, cfg.detector_scenes, kind=kind, library_seed=seed, seed=seed + 11, log=log)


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
    samples_dir: Path,
    cfg: DemoConfig,
    *,
    seed: int,
    n_jobs: int = 1,
    log: Callable[[str], None] | None = None,
    checkpoints: CheckpointStore | None = None,
) -> SceneModel:
    """The demo's scene model from its training windows (``checkpoints``: see :func:`train_scene_model`)."""
    hmp = HMP3D(**{name: getattr(cfg, name) for name in _HMP3D_SETTINGS}, random_state=seed, n_jobs=n_jobs)
    return train_scene_model(
        samples_dir,
        hmp=hmp,
        dictionary_windows=cfg.dictionary_windows,
        random_state=seed,
        log=log,
        checkpoints=checkpoints,
    )


def make_test_scenes(cfg: DemoConfig, *, seed: int) -> list[BenchScene]:
    """Held-out scenes: a model library and scene streams seeded apart from the training data.

    Made like the benchmark's (:func:`~scenelabel.experiments.synth_bench.make_bench_scenes`):
    capture settings drawn per scene, positions and colours only.
    """
    return make_bench_scenes(cfg.test_scenes, seed=seed + 1_000_003, stride_factor=cfg.stride_factor, with_frames=True)


LAMBDA_GRID = (0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 50.0)
# The voxel term's weight in eq. 2, from the paper's 1/6 to the voxel classifiers alone.
ALPHA_GRID = (1 / 6, 1 / 3, 1 / 2, 2 / 3, 5 / 6, 1.0)
VALIDATION_MARGIN = 0.01  # one percentage point of summed precision, recall and worst recall


def label_validation_scenes(
    model: SceneModel, scenes: list[BenchScene], voxel_size: float, *, n_jobs: int | None = 1
) -> list[SceneLabeling]:
    """Each validation scene labelled once, without the MRF, with its frames' image evidence when it
    has any; ``n_jobs`` scenes at once in worker processes (the labellings do not depend on it)."""
    work = partial(_validation_labeling, model=model.for_scene_workers(n_jobs), voxel_size=voxel_size)
    return parallel_map(work, scenes, n_jobs=n_jobs, cost=scene_points)


def _validation_labeling(scene: BenchScene, *, model: SceneModel, voxel_size: float) -> SceneLabeling:
    return label_scene(
        scene.cloud, model, mode="floor", voxel_size=voxel_size, use_mrf=False, frames=scene.frames or None
    )


def choose_lambda(
    model: SceneModel,
    scenes: list[BenchScene],
    labelings: list[SceneLabeling],
    grid: tuple[float, ...] = LAMBDA_GRID,
) -> tuple[float, dict[float, tuple[float, float]]]:
    """The MRF lambda of ``grid`` that does best on labelled validation scenes (voxel classifiers only).

    The MRF is re-solved for every lambda on each scene's evidence (:func:`label_validation_scenes`,
    the image term weighed zero), and the values are scored by :func:`choose_on_validation`. The
    smallest lambda within :data:`VALIDATION_MARGIN` of the best score is taken: the sweep is
    often flat over a wide range, and a larger lambda than the validation scenes need is what
    erases small objects elsewhere.

    Returns
    -------
    lam : float
    sweep : dict of float -> (precision, recall)
        The pooled macro figures of each lambda.
    """
    voxels_only = [
        lab.with_image_weight(1.0, use_mrf=False) if lab.voxel_image_unary is not None else lab for lab in labelings
    ]
    labels = {lam: [known_classes(lab.with_mrf(lam=lam).labels, lab.label_set) for lab in voxels_only] for lam in grid}
    return choose_on_validation(model, scenes, labels)


def choose_alpha(
    model: SceneModel,
    scenes: list[BenchScene],
    labelings: list[SceneLabeling],
    lam: float,
    grid: tuple[float, ...] = ALPHA_GRID,
) -> tuple[float, dict[float, tuple[float, float]]]:
    """The weight alpha of the voxel term against the image term (eq. 2) that does best on validation.

    Each scene's evidence (with its frames') is re-weighed for every alpha of ``grid`` and put
    through the MRF with ``lam``; scored as :func:`choose_lambda`, the largest alpha (the most
    weight on the voxel classifiers) within :data:`VALIDATION_MARGIN` of the best is taken: the
    image detectors are the weaker evidence on unseen scenes, so a near tie goes to the voxels.
    """
    if any(lab.voxel_image_unary is None for lab in labelings):
        raise InvalidInputError("choosing alpha needs a model with image detectors and scenes with frames")
    at_lambda = [replace(lab, mrf_params=(lam, PAPER_EPSILON)) for lab in labelings]
    labels = {
        alpha: [known_classes(lab.with_image_weight(alpha).labels, lab.label_set) for lab in at_lambda]
        for alpha in grid
    }
    return choose_on_validation(model, scenes, labels, prefer=max)


def choose_on_validation(
    model: SceneModel, scenes: list[BenchScene], labels: dict[float, list[np.ndarray]], *, prefer=min
) -> tuple[float, dict[float, tuple[float, float]]]:
    """The value whose labels score within :data:`VALIDATION_MARGIN` of the best (the smallest such,
    or ``prefer``'s pick of them), and the sweep.

    The score is the pooled macro precision + recall plus the mean over scenes of the worst
    class recall in each: a setting that merges one scene's small objects into their table loses
    there even when the pooled figures barely move.
    """
    names = list(model.label_set.names)
    background = model.label_set.background
    y = np.concatenate([scene.labels for scene in scenes])
    sweep, score = {}, {}
    for value, predicted in labels.items():
        report = evaluate_labels(y, np.concatenate(predicted), names)
        sweep[value] = (float(report.macro_precision), float(report.macro_recall))
        worst = [
            min(scene_class_recall(s.labels, pred, names, background).values(), default=1.0)
            for s, pred in zip(scenes, predicted)
        ]
        score[value] = float(np.nan_to_num(sum(sweep[value]))) + float(np.mean(worst))
    top = max(score.values())
    return prefer(v for v in labels if score[v] >= top - VALIDATION_MARGIN), sweep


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


# Table I's rows as the demo measures them: method key, column title.
DEMO_ROWS = (
    ("det3dmrf", "Det3DMRF"),
    ("hmp2d_mrf", "HMP2D"),
    ("hmp3d", "HMP3D alone"),
    ("hmp3d_mrf", "HMP3D"),
    ("hmp2d3d_mrf", "HMP2D+3D"),
    ("hmp3d_mrf_paper_lambda", "HMP3D, paper lambda"),
)


def _macro(report) -> str:
    return f"{format_percent(report.macro_precision, 5)} / {format_percent(report.macro_recall, 5)}"


def table_one(reports: dict, lam: float, alpha: float) -> str:
    """Table I layout: rows are the classes and the macro average, columns the methods (P / R %).

    All rows but "HMP3D alone" go through the MRF; Det3DMRF and HMP2D use the image term alone
    (HOG and HMP2D detectors), HMP3D the voxel term alone, HMP2D+3D both with weight ``alpha``.
    """
    methods = [(key, title) for key, title in DEMO_ROWS if key in reports]
    first = reports[methods[0][0]]
    rows = [[name, *(_pr(reports[key], name) for key, _ in methods)] for name in TABLE_ORDER if name in first.names]
    rows.append(["overall (macro)", *(_macro(reports[key]) for key, _ in methods)])
    title = (
        f"Per-point precision / recall (%) on held-out synthetic scenes (ours; MRF lambda {lam:g}, "
        f"alpha {alpha:.3g}, paper lambda {PAPER_LAMBDA:g})"
    )
    return title + "\n" + format_table(rows, ["class", *(title for _, title in methods)])


def paper_table_one() -> str:
    """The paper's Table I (real RGB-D Scenes v.2), in the layout of :func:`table_one`."""
    rows = [
        [name, *("{:5.1f} / {:5.1f}".format(*PAPER_TABLE_I[row][name]) for row in PAPER_TABLE_I)]
        for name in (*TABLE_ORDER, "overall")
    ]
    return "The paper's Table I (RGB-D Scenes v.2, real data)\n" + format_table(rows, ["class", *PAPER_TABLE_I])


def where_fusion_helps(voxels_only, fused) -> str:
    """A line per class whose F-measure the image term changed by at least one point, and the macro F."""
    lines = []
    for i, name in enumerate(fused.names):
        before, after = voxels_only.f1[i], fused.f1[i]
        if np.isfinite(before) and np.isfinite(after) and abs(after - before) >= 0.01:
            lines.append(f"  {name}: F {100 * before:.1f} -> {100 * after:.1f}")
    head = (
        f"Image evidence (HMP2D+3D against HMP3D, both with the MRF): macro F {100 * voxels_only.macro_f:.1f} -> "
        f"{100 * fused.macro_f:.1f}"
    )
    return "\n".join([head, *(lines or ["  no class changed by a point of F"])])
