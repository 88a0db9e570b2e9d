"""Fresh synthetic scenes that nothing was tuned on, labelled and scored per point, per object, per scene.

``scenelabel bench scenes --dataset synth``. The scenes are made from a model library and scene
streams seeded apart from every seed that training and validation use (:data:`BENCH_SEED`), and
each is captured with its own settings drawn at random (:func:`draw_capture_settings`: 3-8
views on a circle or at random, pixel stride 1 or 2, Gaussian or Kinect depth noise of random
strength). The labeller gets only what a real scan carries: positions and colours. The
generator's exact normals and its ``label`` / ``instance`` fields are kept apart as the truth.

Three views of the result, because an average can hide a scene where everything vanished:

- Table I form: per-class per-point precision / recall and their macro average, all scenes pooled;
- per object: the share of objects whose points are mostly (more than half) given their own class;
- per scene: each class's recall in each scene where it is present, and the worst of them.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from typing import Callable, Iterable, Iterator, Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.eval.report import format_percent
from scenelabel.types import PointCloud

BENCH_SEED = 7_340_033
"""Seeds the benchmark's model library and scene streams. The demo and the default model use
seeds below 2 000 000 (training ``seed``, validation ``seed + 7``, test
``seed + 1 000 003``), so these scenes share neither shapes nor layouts with any of them."""

KINDS = ("tabletop", "furniture")
OBJECT_FOUND = 0.5
"""An object is found when more than this share of its points get its class."""


@dataclass(frozen=True)
class CaptureSettings:
    """How one benchmark scene is captured (see :func:`scenelabel.synth.capture.capture`)."""

    n_views: int
    trajectory: str
    stride: int
    noise: str  # "gaussian" (isotropic, ``noise_sigma``) or "kinect" (depth-dependent, along the ray)
    noise_sigma: float
    sensor_artifacts: bool = False  # with "kinect" noise: disparity levels, missing and flying pixels too
    floor: bool = True  # False: the floor's points left out, as a scan cropped above its floor


def draw_capture_settings(rng: np.random.Generator) -> CaptureSettings:
    """Random capture settings: 3-8 views, circle or random trajectory, stride 1-2, noise kind and level."""
    from scenelabel.synth.capture import NOISE_KINDS, NOISE_SIGMA_RANGE

    return CaptureSettings(
        n_views=int(rng.integers(3, 9)),
        trajectory=str(rng.choice(["circle", "random"])),
        stride=int(rng.integers(1, 3)),
        noise=str(rng.choice(NOISE_KINDS)),
        noise_sigma=float(rng.uniform(*NOISE_SIGMA_RANGE)),
    )


@dataclass
class BenchScene:
    """A captured scene stripped to what a scan carries, with its truth kept apart.

    Attributes
    ----------
    name : str
    kind : str
    cloud : PointCloud or None
        Positions and colours only (None for a real scan scored from its truth alone).
    labels : ndarray, shape (N,), int64
        True class id per point (the built-in label set).
    instances : ndarray, shape (N,), int64
        True object id per point (0: floor and other background).
    settings : CaptureSettings or None
        None for a real scan.
    frames : list of RGBDFrame
        The posed colour and depth frames of the capture (no per-pixel truth), when asked for.
    """

    name: str
    kind: str
    cloud: PointCloud
    labels: np.ndarray
    instances: np.ndarray
    settings: CaptureSettings
    frames: list = field(default_factory=list)


def check_scene_counts(counts: tuple[int, int]) -> None:
    """Refuse tabletop and furniture scene counts that are negative or make no scene at all
    (nothing to score)."""
    if min(counts) < 0 or sum(counts) == 0:
        raise InvalidInputError(f"scene counts must be >= 0 with at least one scene, got {tuple(counts)}")


def make_bench_scenes(counts: tuple[int, int], **options) -> list[BenchScene]:
    """All the scenes of :func:`iter_bench_scenes` at once (same arguments)."""
    return list(iter_bench_scenes(counts, **options))


def iter_bench_scenes(
    counts: tuple[int, int],
    *,
    seed: int = BENCH_SEED,
    library_seed: int | None = None,
    prefix: str = "",
    stride_factor: int = 1,
    with_frames: bool = False,
    sensor_artifacts: bool = False,
    floor: bool = True,
) -> Iterator[BenchScene]:
    """``counts`` tabletop and furniture scenes, each with its own random capture settings, made one
    at a time (only the current one is held).

    Parameters
    ----------
    counts : (int, int)
        Tabletop and furniture scenes.
    seed : int
        Seeds the scene layouts and captures; scene ``i`` of a kind has its own stream, so the
        first scenes are the same whatever the counts.
    library_seed : int, optional
        Seeds the procedural model library (default ``seed``: unseen shapes).
    prefix : str
        Put before each scene's name.
    stride_factor : int
        Multiplies each drawn pixel stride (quick runs and tests; 1 for the benchmark).
    with_frames : bool
        Keep each capture's RGB-D frames (for the image detectors), without their truth fields.
    sensor_artifacts : bool, default False
        Give the scenes drawn with Kinect noise the sensor's other artifacts too (disparity
        levels, missing returns at grazing angles and depth edges, flying pixels:
        :func:`~scenelabel.synth.capture.capture` ``sensor_artifacts``), as a single raw frame
        has them. Off by default: a fused reconstruction averages them away, while a union of
        raw frames keeps, at 3-5 m, floors terraced in 2.5-7 cm steps (each scene has its own
        stream, so the Gaussian-noise scenes are the same either way).
    floor : bool, default True
        False leaves the floor's points out of every scene's cloud and its truth, as
        segmentation datasets' scans and rooms cropped above the floor come; the scenes are
        otherwise the same, and their frames still show the floor.
    """
    from scenelabel.synth.capture import capture, without_floor
    from scenelabel.synth.models import ModelLibrary
    from scenelabel.synth.scenes import make_scene

    check_scene_counts(counts)
    library = ModelLibrary.builtin(seed=seed if library_seed is None else library_seed)
    for k, (kind, count) in enumerate(zip(KINDS, counts)):
        for i in range(count):
            rng = np.random.default_rng([seed, k, i])
            settings = draw_capture_settings(rng)
            scene = make_scene(kind, library, rng)
            settings = replace(
                settings,
                stride=settings.stride * stride_factor,
                sensor_artifacts=sensor_artifacts and settings.noise == "kinect",
                floor=floor,
            )
            shot = capture(
                scene,
                n_views=settings.n_views,
                trajectory=settings.trajectory,
                stride=settings.stride,
                noise_sigma=settings.noise_sigma,
                depth_noise=settings.noise == "kinect",
                sensor_artifacts=settings.sensor_artifacts,
                random_state=rng,
                return_frames=with_frames,
            )
            frames = [replace(f, fields={}) for f in shot.frames]
            shot = shot.cloud
            if not floor:
                shot = without_floor(shot)
            yield BenchScene(
                f"{prefix}{kind}{i}",
                kind,
                PointCloud(shot.xyz, rgb=shot.rgb),
                np.asarray(shot.fields["label"], np.int64),
                np.asarray(shot.fields["instance"], np.int64),
                settings,
                frames,
            )


def object_recall(labels: np.ndarray, instances: np.ndarray, predicted: np.ndarray) -> list[dict]:
    """Per true object (instance > 0, distractors included): its class id, points, and the share given its class."""
    out = []
    for instance in np.unique(instances[instances > 0]):
        mine = instances == instance
        cls = int(np.bincount(labels[mine]).argmax())
        share = float((predicted[mine] == cls).mean())
        out.append({"instance": int(instance), "class": cls, "points": int(mine.sum()), "share": share})
    return out


def scene_class_recall(labels: np.ndarray, predicted: np.ndarray, names: Sequence[str], background: int) -> dict:
    """Recall of each object class present in one scene (background left out)."""
    out = {}
    for cls in np.unique(labels):
        if cls != background:
            out[names[cls]] = float((predicted[labels == cls] == cls).mean())
    return out


def score_scenes(
    scenes: Sequence[BenchScene], predictions: dict[str, list[np.ndarray]], names: Sequence[str], background: int
) -> dict:
    """Table I, per-object and per-scene figures of several labellings of the same scenes.

    Parameters
    ----------
    scenes : sequence of BenchScene
    predictions : dict of str -> list of ndarray
        Per method (``"hmp3d"``, ``"hmp3d_mrf"``, ...), the predicted class id per point of each scene.
    names : sequence of str
        The model's label names by id; the truth's ids must mean the same.
    background : int
    """
    from scenelabel.eval.metrics import evaluate_labels

    truth = np.concatenate([s.labels for s in scenes])
    result: dict = {"methods": {}}
    for method, preds in predictions.items():
        report = evaluate_labels(truth, np.concatenate(preds), list(names))
        objects, per_scene = [], []
        for scene, pred in zip(scenes, preds):
            found = [o for o in object_recall(scene.labels, scene.instances, pred) if o["class"] != background]
            recall = scene_class_recall(scene.labels, pred, names, background)
            objects.extend(found)
            per_scene.append(
                {
                    "scene": scene.name,
                    "class_recall": recall,
                    "worst_class": min(recall, key=recall.get) if recall else None,
                    "worst_recall": min(recall.values()) if recall else float("nan"),
                    "objects_found": sum(o["share"] > OBJECT_FOUND for o in found),
                    "objects": len(found),
                }
            )
        by_class = {}
        for cls in sorted({o["class"] for o in objects}):
            mine = [o for o in objects if o["class"] == cls]
            by_class[names[cls]] = {"objects": len(mine), "found": sum(o["share"] > OBJECT_FOUND for o in mine)}
        worst = min(per_scene, key=lambda s: np.nan_to_num(s["worst_recall"], nan=2.0)) if per_scene else None
        result["methods"][method] = {
            "points": report.to_dict(),
            "objects": {
                "total": len(objects),
                "found": sum(o["share"] > OBJECT_FOUND for o in objects),
                "by_class": by_class,
            },
            "scenes": per_scene,
            "worst_scene": worst,
            "scenes_with_a_class_below_half": sum(s["worst_recall"] < 0.5 for s in per_scene),
        }
    return result


def known_classes(labels: np.ndarray, label_set) -> np.ndarray:
    """Predicted ids of a labelling's ``label_set`` with its ``object`` label counted as background."""
    from scenelabel.scene.pipeline import OBJECT_LABEL

    if OBJECT_LABEL not in label_set.names:
        return labels
    return np.where(labels == label_set.id_of(OBJECT_LABEL), label_set.background, labels)


def label_bench_scenes(
    model,
    scenes: Iterable[BenchScene],
    *,
    voxel_size: float | None = None,
    other_objects: bool = True,
    baseline_detectors=None,
    keep_labelings: bool = True,
    n_jobs: int | None = 1,
    log: Callable[[str], None] | None = None,
) -> tuple[dict[str, list[np.ndarray]], list]:
    """Label each scene (floor mode) with and without the MRF; the labellings are returned too.

    With ``other_objects`` the ``object`` label counts as background in the predictions, as the
    truth has no such class: the figures then say what labelling other objects costs the
    known classes.

    When the model has image detectors and the scenes their frames, the rows of Table I are
    all made from one labelling: ``hmp3d`` / ``hmp3d_mrf`` weigh the image term by zero
    (alpha = 1), ``hmp2d_mrf`` the voxel term by zero (alpha = 0), ``hmp2d3d`` / ``hmp2d3d_mrf``
    use the model's alpha, and ``det3dmrf`` replaces the image evidence by that of
    ``baseline_detectors`` (the HOG detectors of the Det3DMRF row) with alpha = 0. The
    labellings returned are the model's own (fused where it can); without ``keep_labelings``
    the list is empty (a benchmark that scores the rows only keeps no scene's voxels).

    ``n_jobs`` scenes are labelled at once in worker processes (:func:`~scenelabel.parallel.parallel_imap`,
    which draws ``scenes`` lazily); a scene's labels do not depend on it.
    """
    from scenelabel.parallel import parallel_imap

    say = log or (lambda message: None)
    predictions: dict[str, list[np.ndarray]] = {}
    labelings = []
    background = model.label_set.background
    work = partial(
        _label_bench_scene,
        model=model.for_scene_workers(n_jobs),
        voxel_size=voxel_size,
        other_objects=other_objects,
        baseline_detectors=baseline_detectors,
        keep_labeling=keep_labelings,
    )
    # A list of scenes goes largest first to the workers; a stream as it comes.
    cost = scene_points if isinstance(scenes, Sequence) else None
    for scene, rows, labeling, seconds in parallel_imap(work, scenes, n_jobs=n_jobs, cost=cost):
        for method, labels in rows.items():
            predictions.setdefault(method, []).append(labels)
        if keep_labelings:
            labelings.append(labeling)
        best = "hmp2d3d_mrf" if "hmp2d3d_mrf" in rows else "hmp3d_mrf"
        recall = scene_class_recall(scene.labels, predictions[best][-1], model.label_set.names, background)
        say(
            f"  {scene.name} ({scene.settings.n_views} views, {scene.settings.trajectory}, "
            f"stride {scene.settings.stride}, "
            f"{scene.settings.noise} noise{' and artifacts' if scene.settings.sensor_artifacts else ''}"
            f"{'' if scene.settings.floor else ', no floor'}): "
            f"{len(scene.labels)} points, "
            + ", ".join(f"{k} {100 * v:.0f} %" for k, v in recall.items())
            + f" recall ({seconds:.1f} s)"
        )
    return predictions, labelings


def _label_bench_scene(
    scene: BenchScene, *, model, voxel_size, other_objects: bool, baseline_detectors, keep_labeling: bool
) -> tuple[BenchScene, dict[str, np.ndarray], object, float]:
    """One scene of :func:`label_bench_scenes`: the scene's truth (its points and frames left behind,
    which the caller has), its Table I rows as known-class ids, its labelling unless not kept, and the
    seconds taken."""
    from scenelabel.scene.pipeline import label_scene

    started = time.perf_counter()
    labeling = label_scene(
        scene.cloud,
        model,
        mode="floor",
        voxel_size=voxel_size,
        other_objects=other_objects,
        frames=scene.frames or None,
    )
    rows = {
        method: known_classes(labels, labeling.label_set)
        for method, labels in _table_rows(labeling, scene, baseline_detectors).items()
    }
    return _truth_of(scene), rows, labeling if keep_labeling else None, time.perf_counter() - started


def scene_points(scene: BenchScene) -> int:
    """The points of a scene: what its labelling's time grows with."""
    return len(scene.labels)


def _truth_of(scene: BenchScene) -> BenchScene:
    """The scene without its points and frames: what scoring needs."""
    return replace(scene, cloud=PointCloud(np.zeros((0, 3), np.float32)), frames=[])


def _truths_kept(scenes: Iterable[BenchScene], truths: list[BenchScene]) -> Iterator[BenchScene]:
    """Pass ``scenes`` on, appending each one's truth to ``truths``."""
    for scene in scenes:
        truths.append(_truth_of(scene))
        yield scene


def _table_rows(labeling, scene: BenchScene, baseline_detectors) -> dict[str, np.ndarray]:
    """Per Table I method, the point labels of one scene (see :func:`label_bench_scenes`)."""
    from scenelabel.scene.fusion import image_evidence

    if labeling.voxel_image_unary is None:
        return {"hmp3d": labeling.labels_unary, "hmp3d_mrf": labeling.labels}
    voxels_only = labeling.with_image_weight(1.0)
    rows = {
        "hmp3d": voxels_only.labels_unary,
        "hmp3d_mrf": voxels_only.labels,
        "hmp2d_mrf": labeling.with_image_weight(0.0).labels,
        "hmp2d3d": labeling.labels_unary,
        "hmp2d3d_mrf": labeling.labels,
    }
    if baseline_detectors is not None:
        hog = image_evidence(scene.cloud, baseline_detectors, labeling.label_set, scene.frames)
        rows["det3dmrf"] = labeling.with_image(hog.log_probabilities, alpha=0.0).labels
    return rows


# Table I's rows in its order (each with the MRF but for "alone").
METHOD_TITLES = {
    "det3dmrf": "Det3DMRF (HOG + MRF)",
    "hmp2d_mrf": "HMP2D + MRF",
    "hmp3d": "HMP3D alone",
    "hmp3d_mrf": "HMP3D + MRF",
    "hmp2d3d": "HMP2D+3D alone",
    "hmp2d3d_mrf": "HMP2D+3D + MRF",
}


def format_results(result: dict, names: Sequence[str], order: Sequence[str]) -> str:
    """Table I (per-class P / R %), then :func:`format_objects`."""
    from scenelabel.eval.report import format_table

    methods = sorted(result["methods"], key=lambda m: list(METHOD_TITLES).index(m) if m in METHOD_TITLES else 99)
    rows = []
    for name in [n for n in order if n in names]:
        i = list(names).index(name)
        cells = []
        for method in methods:
            per_class = result["methods"][method]["points"]["per_class"]
            cells.append(
                f"{format_percent(per_class['precision'][i], 5)} / {format_percent(per_class['recall'][i], 5)}"
            )
        rows.append([name, *cells])
    macro = [result["methods"][m]["points"]["macro"] for m in methods]
    rows.append(
        ["overall (macro)", *(f"{format_percent(a['precision'], 5)} / {format_percent(a['recall'], 5)}" for a in macro)]
    )
    return "\n".join(
        [
            "Per-point precision / recall (%)",
            format_table(rows, ["class", *(METHOD_TITLES.get(m, m) for m in methods)]),
            "",
            format_objects(result, names, order),
        ]
    )


def format_objects(result: dict, names: Sequence[str], order: Sequence[str]) -> str:
    """The per-object table (objects of each class found) and the worst scene of each method."""
    from scenelabel.eval.report import format_table

    methods = list(result["methods"])
    classes = [n for n in order if any(n in result["methods"][m]["objects"]["by_class"] for m in methods)]
    rows = []
    for name in classes:
        cells = []
        for method in methods:
            c = result["methods"][method]["objects"]["by_class"].get(name, {"objects": 0, "found": 0})
            cells.append(f"{c['found']} / {c['objects']}")
        rows.append([name, *cells])
    rows.append(["all objects", *(_share(result["methods"][m]["objects"]) for m in methods)])
    lines = [
        f"Objects given their own class on more than {100 * OBJECT_FOUND:.0f} % of their points",
        format_table(rows, ["class", *(METHOD_TITLES.get(m, m) for m in methods)]),
        "",
    ]
    for method in methods:
        m = result["methods"][method]
        worst = m["worst_scene"]
        if worst is not None:
            lines.append(
                f"{METHOD_TITLES.get(method, method)}: worst scene {worst['scene']} ({worst['worst_class']} "
                f"{format_percent(worst['worst_recall'])} % recall); {m['scenes_with_a_class_below_half']} of "
                f"{len(m['scenes'])} scenes have a class below 50 % recall"
            )
    return "\n".join(lines)


def _share(objects: dict) -> str:
    total = objects["total"]
    share = objects["found"] / total if total else None
    return f"{objects['found']} / {total} ({format_percent(share, 5)} %)"


def run_synth_benchmark(
    *,
    model: str | os.PathLike | None = None,
    counts: tuple[int, int] = (20, 20),
    seed: int = BENCH_SEED,
    other_objects: bool = True,
    out: str | os.PathLike = "benchmarks/results/scenes_synth.json",
    log: Callable[[str], None] | None = print,
    sensor_artifacts: bool = False,
    floor: bool = True,
    n_jobs: int | None = 1,
) -> dict:
    """``scenelabel bench scenes --dataset synth``: make fresh scenes, label and score them, write JSON.

    Without ``model`` the default model is used (:mod:`scenelabel.experiments.default_model`,
    built on first use). The returned dict's ``table`` is the summary to print.
    ``sensor_artifacts`` and ``floor`` go to :func:`iter_bench_scenes`; ``n_jobs`` scenes are labelled at
    once (the figures do not depend on it).
    """
    from scenelabel.eval.report import write_json
    from scenelabel.experiments.default_model import load_model
    from scenelabel.experiments.demo import TABLE_ORDER, paper_table_one
    from scenelabel.synth.scenes import LABELS

    check_scene_counts(counts)  # before the model is loaded or built
    say = log or (lambda message: None)
    scene_model, model_path = load_model(model, log=say)
    if tuple(scene_model.label_set.names) != tuple(LABELS.names):
        raise InvalidInputError(
            f"{model_path}: the benchmark's truth uses the built-in classes "
            f"({', '.join(LABELS.names)}); this model has {', '.join(scene_model.label_set.names)}"
        )
    started = time.perf_counter()
    say(f"making {counts[0]} tabletop and {counts[1]} furniture scenes (seed {seed}, capture settings drawn per scene)")
    baseline = None
    if scene_model.detectors is not None:
        from scenelabel.scene.training import train_image_detectors

        say("training the Det3DMRF row's HOG detectors on synthetic frames")
        baseline = train_image_detectors(scene_model, kind="hog")
    say(f"labelling them with {model_path} (positions and colours, and the frames for the image detectors)")
    # Scenes are made as the workers take them; a scene's points and frames go once it is labelled.
    stream = iter_bench_scenes(
        counts,
        seed=seed,
        with_frames=scene_model.detectors is not None,
        sensor_artifacts=sensor_artifacts,
        floor=floor,
    )
    scenes: list[BenchScene] = []
    predictions, _ = label_bench_scenes(
        scene_model,
        _truths_kept(stream, scenes),
        other_objects=other_objects,
        baseline_detectors=baseline,
        keep_labelings=False,
        n_jobs=n_jobs,
        log=say,
    )
    result = score_scenes(scenes, predictions, scene_model.label_set.names, scene_model.label_set.background)
    result.update(
        model=os.fspath(model_path),
        seed=seed,
        counts=list(counts),
        other_objects=other_objects,
        settings={s.name: asdict(s.settings) for s in scenes},
        seconds=round(time.perf_counter() - started, 1),
    )
    write_json(out, result)
    result["table"] = (
        f"{len(scenes)} fresh synthetic scenes, {sum(len(s.labels) for s in scenes)} points:\n"
        + format_results(result, scene_model.label_set.names, TABLE_ORDER)
        + "\n\n"
        + paper_table_one()
    )
    return result
