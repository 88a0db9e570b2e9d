"""Real-data check: the synthetic-only scene model on the Kinect table-top scenes of mOSD.

mOSD (the modified Object Segmentation Database, Richtsfeld et al. 2012, as shipped with PCL)
holds organised 640 x 480 Kinect frames of objects on a table with a per-point ``label``:
0 invalid (no depth), 1-9 parts of the supporting table, 20 and above parts of the objects
(object k is 10 k ... 10 k + 9). The labels are segments, not our classes, so the check is
two-sided: is each point told table or object correctly?

Our labels map to sides as follows: ``table`` and ``coffee_table`` -> table, background -> table
("not an object": in tabletop mode background is what lies on or below the support or what no
tabletop classifier accepted), every other class -> object (in tabletop mode only the tabletop
classifiers look at what stands on the support). :data:`MOSD_MAPPING` is this definition, the
``mosd`` preset of ``scenelabel evaluate --map``. A geometry-only labelling
(every point above the support plane is an object) is scored beside it, to show what the
classifiers add or lose.
"""

from __future__ import annotations

import os
import time
from functools import partial
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.eval.mapping import LabelMapping
from scenelabel.eval.report import format_percent
from scenelabel.learn.model import SUPPORT_CLASSES, SceneModel
from scenelabel.types import LabelSet

SPLITS = ("test", "learn")
SIDES = ("table", "object")
TABLE, OBJECT, IGNORED = 0, 1, -1
# mOSD README: 0 invalid, 1-9 parts of the table, 10 k ... 10 k + 9 parts of object k >= 2.
MOSD_MAPPING = LabelMapping.from_pairs(
    {
        "1-9": SIDES[TABLE],
        "20-": SIDES[OBJECT],
        **{c: SIDES[TABLE] for c in (*SUPPORT_CLASSES, "background")},
        "*": SIDES[OBJECT],
    }
)


def mosd_scenes(root: str | os.PathLike, splits: Sequence[str] = SPLITS) -> list[Path]:
    """The mOSD ``.pcd`` files under ``root/<split>/``, sorted by split then number.

    Raises
    ------
    InvalidInputError
        If ``root`` holds none.
    """
    root = Path(root)
    paths = []
    for split in splits:
        folder = root / split
        found = sorted(folder.glob("*.pcd"), key=lambda p: (len(p.stem), p.stem)) if folder.is_dir() else []
        paths.extend(found)
    if not paths:
        raise InvalidInputError(f"{root}: no mOSD scenes (expected .pcd files in {', '.join(splits)}/)")
    return paths


def truth_sides(labels: np.ndarray) -> np.ndarray:
    """mOSD labels to sides, shape (N,), int8: 0 table (1-9), 1 object (>= 20), -1 otherwise (invalid)."""
    return MOSD_MAPPING.map_truth(labels, SIDES).astype(np.int8)


def predicted_sides(labels: np.ndarray, label_set: LabelSet) -> np.ndarray:
    """Our label ids to sides, shape (N,), int8: support classes and background 0 (table), the rest 1 (object)."""
    sides = np.array([SIDES.index(MOSD_MAPPING.target_of(name)) for name in label_set.names], dtype=np.int8)
    return sides[np.asarray(labels, dtype=np.int64)]


def side_scores(truth: np.ndarray, predicted: np.ndarray) -> dict:
    """Per-side precision / recall / F1 and their macro average over the valid points."""
    keep = truth != IGNORED
    t, p = truth[keep], predicted[keep]
    out: dict = {"points": int(keep.sum())}
    ps, rs = [], []
    for side, name in enumerate(SIDES):
        tp = int(((t == side) & (p == side)).sum())
        n_pred, n_true = int((p == side).sum()), int((t == side).sum())
        precision = tp / n_pred if n_pred else float("nan")
        recall = tp / n_true if n_true else float("nan")
        f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else float("nan")
        out[name] = {"precision": precision, "recall": recall, "f1": f1, "support": n_true}
        ps.append(precision)
        rs.append(recall)
    out["macro"] = {"precision": float(np.nanmean(ps)), "recall": float(np.nanmean(rs))}
    out["accuracy"] = float((t == p).mean()) if len(t) else float("nan")
    return out


def evaluate_mosd(
    model: SceneModel,
    root: str | os.PathLike,
    *,
    splits: Sequence[str] = SPLITS,
    use_mrf: bool = True,
    other_objects: bool = True,
    max_scenes: int | None = None,
    out_dir: str | os.PathLike | None = None,
    baseline_detectors=None,
    n_jobs: int | None = 1,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Label every mOSD scene in tabletop mode and score table / object per point.

    Parameters
    ----------
    model : SceneModel
        Trained on synthetic data only.
    root : path-like
        The mOSD folder (``test/`` and ``learn/`` of ``.pcd`` files).
    splits : sequence of str
        Which sub-folders to use.
    use_mrf : bool
    other_objects : bool
        Things on the table that fit no class are ``object`` (see :func:`label_scene`), which
        the mOSD mapping counts as object.
    max_scenes : int, optional
        Only the first scenes (in :func:`mosd_scenes` order).
    out_dir : path-like, optional
        Also write each scene's labelling there (PLY, JSON, PNG, HTML).
    baseline_detectors : ImageDetectors, optional
        The HOG detectors of the Det3DMRF row.
    n_jobs : int, default 1
        Scenes labelled at once in worker processes, the largest files first (the scores do
        not depend on it).
    log : callable, optional

    Returns
    -------
    dict
        ``scenes`` (per scene: sides scores of the model and of the geometry-only baseline,
        seconds) and ``overall`` (all scenes' points pooled), plus the mapping used. ``ours``
        is the model's labelling (with its image detectors when it has them: every frame is
        organised and in colour); such a model's scores also have the Table I rows ``hmp3d``
        (image term weighed zero), ``hmp2d`` (voxel term weighed zero), ``hmp2d3d`` (the
        model's alpha) and, with ``baseline_detectors``, ``det3dmrf``.
    """
    from scenelabel.parallel import parallel_imap
    from scenelabel.scene.batch import file_size

    say = log or (lambda message: None)
    scenes: list[dict] = []
    # Per method, the scenes' sides: the image rows cover only the scenes with image evidence
    # (a cloud stored unorganised has no frame).
    truths: dict[str, list[np.ndarray]] = {}
    predictions: dict[str, list[np.ndarray]] = {}
    work = partial(
        _scored_scene,
        model=model.for_scene_workers(n_jobs),
        use_mrf=use_mrf,
        other_objects=other_objects,
        out_dir=out_dir,
        baseline_detectors=baseline_detectors,
    )
    paths = mosd_scenes(root, splits)[:max_scenes]
    for result, truth, sides in parallel_imap(work, paths, n_jobs=n_jobs, cost=file_size):
        scenes.append(result)
        for method, side in sides.items():
            predictions.setdefault(method, []).append(side)
            truths.setdefault(method, []).append(truth)
        ours = result["ours"]
        say(
            f"  {result['scene']}: object P/R {_pp(ours['object'])}, table P/R {_pp(ours['table'])} "
            f"(geometry only: object {_pp(result['geometry_only']['object'])}) {result['seconds']:.1f} s"
        )
    return {
        "mapping": MOSD_MAPPING.to_pairs(),
        "use_mrf": use_mrf,
        "other_objects": other_objects,
        "scenes": scenes,
        "overall": {
            m: {**side_scores(np.concatenate(truths[m]), np.concatenate(v)), "scenes": len(v)}
            for m, v in predictions.items()
        },
    }


def _scored_scene(
    path: Path, *, model: SceneModel, use_mrf: bool, other_objects: bool, out_dir, baseline_detectors
) -> tuple[dict, np.ndarray, dict[str, np.ndarray]]:
    """One scene of :func:`evaluate_mosd`: its result row, its true sides and each method's sides."""
    from scenelabel.io.pcd import read_pcd
    from scenelabel.scene.fusion import image_evidence
    from scenelabel.scene.pipeline import label_scene

    cloud = read_pcd(path)
    if "label" not in cloud.fields:
        raise InvalidInputError(f"{path}: no 'label' field; not an mOSD scene")
    truth = truth_sides(cloud.fields["label"])
    started = time.perf_counter()
    labeling = label_scene(
        cloud, model, mode="tabletop", up_hint=(0.0, -1.0, 0.0), use_mrf=use_mrf, other_objects=other_objects
    )
    seconds = time.perf_counter() - started
    labels = {"ours": labeling.labels}
    if labeling.voxel_image_unary is not None:
        for method, alpha in (("hmp3d", 1.0), ("hmp2d", 0.0), ("hmp2d3d", None)):
            weighed = labeling if alpha is None else labeling.with_image_weight(alpha, use_mrf=use_mrf)
            labels[method] = weighed.labels
        if baseline_detectors is not None:
            hog = image_evidence(cloud, baseline_detectors, labeling.label_set).log_probabilities
            labels["det3dmrf"] = labeling.with_image(hog, alpha=0.0).labels
    sides = {m: predicted_sides(v, labeling.label_set) for m, v in labels.items()}
    sides["geometry_only"] = _above_support(cloud, labeling)
    result = {
        "scene": f"{path.parent.name}/{path.stem}",
        **{m: side_scores(truth, v) for m, v in sides.items()},
        "seconds": round(seconds, 2),
        "points_per_class": {k: v for k, v in labeling.points_per_class().items() if v},
        "image_evidence": labeling.image,
    }
    if out_dir is not None:
        labeling.write(out_dir, path.stem, cloud)
    return result, truth, sides


def _above_support(cloud, labeling) -> np.ndarray:
    """Geometry-only sides: 1 where a finite point lies above the support plane by 2 cm, else 0."""
    xyz = np.asarray(cloud.xyz, dtype=np.float64)
    height = xyz @ labeling.transform[2, :3] + labeling.transform[2, 3]
    with np.errstate(invalid="ignore"):
        return (height > 0.02).astype(np.int8)


def _pp(scores: dict) -> str:
    return f"{format_percent(scores['precision'])}/{format_percent(scores['recall'])}"


# The printed rows: the model's own labelling, Table I's rows where the model has image detectors.
MOSD_ROWS = {
    "ours": "ours (the model)",
    "det3dmrf": "Det3DMRF (HOG)",
    "hmp2d": "HMP2D",
    "hmp3d": "HMP3D",
    "hmp2d3d": "HMP2D+3D",
    "geometry_only": "geometry only",
}


def run_mosd_benchmark(
    root: str | os.PathLike,
    *,
    model: str | os.PathLike | None = None,
    out: str | os.PathLike = "benchmarks/results/scenes_mosd.json",
    use_mrf: bool = True,
    other_objects: bool = True,
    n_jobs: int | None = 1,
    log: Callable[[str], None] | None = print,
) -> dict:
    """``scenelabel bench scenes --dataset mosd``: label mOSD, score it, write JSON.

    Without ``model``, the default model is used (:mod:`scenelabel.experiments.default_model`,
    built on first use). The returned dict's ``table`` is the printed summary table.
    """
    from scenelabel.eval.report import format_table, write_json
    from scenelabel.experiments.default_model import load_model

    say = log or (lambda message: None)
    mosd_scenes(root)  # fail early, before any training, when the data is absent
    scene_model, model = load_model(model, log=say)
    say(
        f"labelling mOSD scenes in {root} with {model} (tabletop mode, MRF {'on' if use_mrf else 'off'}"
        f"{', other objects labelled object' if other_objects else ''})"
    )
    baseline = None
    if scene_model.detectors is not None:
        from scenelabel.scene.training import train_image_detectors

        say("training the Det3DMRF row's HOG detectors on synthetic frames")
        baseline = train_image_detectors(scene_model, kind="hog")
    result = evaluate_mosd(
        scene_model,
        root,
        use_mrf=use_mrf,
        other_objects=other_objects,
        baseline_detectors=baseline,
        n_jobs=n_jobs,
        log=say,
    )
    result["model"] = os.fspath(model)
    rows = []
    for method, title in MOSD_ROWS.items():
        if method not in result["overall"]:
            continue
        s = result["overall"][method]
        rows.append(
            [
                title,
                s["scenes"],
                format_percent(s["table"]["precision"]),
                format_percent(s["table"]["recall"]),
                format_percent(s["object"]["precision"]),
                format_percent(s["object"]["recall"]),
                format_percent(s["macro"]["precision"]),
                format_percent(s["macro"]["recall"]),
                format_percent(s["accuracy"]),
            ]
        )
    result["table"] = (
        f"mOSD, {len(result['scenes'])} scenes, {result['overall']['ours']['points']} valid points, "
        "per point (the image rows on the scenes stored as organised frames):\n"
        + format_table(
            rows,
            [
                "labelling",
                "scenes",
                "table P %",
                "table R %",
                "object P %",
                "object R %",
                "macro P %",
                "macro R %",
                "accuracy %",
            ],
        )
    )
    write_json(out, result)
    return result
