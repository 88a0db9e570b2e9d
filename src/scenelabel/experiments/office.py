"""Real-data check: the synthetic-only scene model on a real office scan.

The scan is ``room2_gt_coarse.pcd`` of Bobkov et al. (VISAPP 2017, a NavVis multi-view scan of
a meeting room: 123 692 points, no colour, no frames) with a per-point object id and no class
names. :data:`OFFICE_TRUTH` names the ids of the objects of our classes, read from their sizes
and places in the cloud: eight segments 0.65-0.72 m wide and 0.92-0.96 m high stand around one
2.6 x 1.5 m segment at table height, the chairs around a meeting table. The rest fits none of
our classes and is background, as the distractors of the synthetic benchmark are: id 0 (the
walls and floor, 59 323 points), two stacked cabinets (1, 2), a low sideboard (4) and a bin (5).
The snapshot's other two files are the same room's fine (object-part) ids and another room's
fine ids, whose parts would need naming one by one; they are not scored.

The scene is labelled in floor mode as ``scenelabel label`` labels it and scored with the
synthetic benchmark's tables (:func:`~scenelabel.experiments.synth_bench.score_scenes`): per
point, per object (the share of each chair's and the table's points given its class) and the
worst class.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.experiments.default_model import load_model
from scenelabel.experiments.synth_bench import BenchScene, format_results, known_classes, score_scenes
from scenelabel.types import LabelSet, PointCloud

OFFICE_TRUTH: dict[str, dict[str, tuple[int, ...]]] = {
    "room2_gt_coarse.pcd": {"chair": (6, 8, 9, 10, 11, 12, 13, 14), "table": (16,)},
}
"""Per scan of the data set, the object ids of each class; every other id is background."""

METHODS = ("hmp3d", "hmp3d_mrf")  # the scan has no frames: the voxel rows only


def office_truth(name: str, segments: np.ndarray, classes: dict[str, tuple[int, ...]], labels: LabelSet) -> BenchScene:
    """The truth of a scan as the synthetic benchmark keeps it: class id and object id per point.

    Parameters
    ----------
    name : str
        The scan's name in the tables.
    segments : ndarray, shape (N,)
        The scan's object id per point.
    classes : dict of str -> tuple of int
        The ids of each class's objects (:data:`OFFICE_TRUTH`'s entry).
    labels : LabelSet
        The model's classes.

    Returns
    -------
    BenchScene
        ``labels`` the class ids (background elsewhere), ``instances`` the object ids of the
        named objects (0 elsewhere); no cloud, settings or frames.
    """
    segments = np.asarray(segments, dtype=np.int64)
    truth = np.full(len(segments), labels.background, dtype=np.int64)
    instances = np.zeros(len(segments), dtype=np.int64)
    for class_name, ids in classes.items():
        if class_name not in labels.names:
            raise InvalidInputError(f"the office truth names {class_name!r}, which the model has no class for")
        mine = np.isin(segments, ids)
        truth[mine] = labels.id_of(class_name)
        instances[mine] = segments[mine]
    return BenchScene(name, "office", None, truth, instances, None)


def run_office_benchmark(
    root: str | os.PathLike,
    *,
    model: str | os.PathLike | None = None,
    out: str | os.PathLike = "benchmarks/results/scenes_office.json",
    other_objects: bool = True,
    log: Callable[[str], None] | None = print,
) -> dict:
    """``scenelabel bench scenes --dataset office``: label the office scans, score them, write JSON.

    Without ``model`` the default model is used. The returned dict's ``table`` is the summary
    to print.

    Raises
    ------
    InvalidInputError
        If ``root`` holds none of the scans of :data:`OFFICE_TRUTH`.
    """
    from scenelabel.eval.report import write_json
    from scenelabel.experiments.demo import TABLE_ORDER
    from scenelabel.io.pcd import read_pcd
    from scenelabel.scene.pipeline import label_scene

    say = log or (lambda message: None)
    root = Path(root)
    paths = [root / name for name in OFFICE_TRUTH if (root / name).is_file()]
    if not paths:
        raise InvalidInputError(f"{root}: none of the office scans ({', '.join(OFFICE_TRUTH)})")
    scene_model, model_path = load_model(model, log=say)
    names = scene_model.label_set.names
    started = time.perf_counter()
    scenes, predictions, counts = [], {m: [] for m in METHODS}, {}
    for path in paths:
        cloud = read_pcd(path)
        if "label" not in cloud.fields:
            raise InvalidInputError(f"{path}: no 'label' field; not a segmented office scan")
        scenes.append(office_truth(path.stem, cloud.fields["label"], OFFICE_TRUTH[path.name], scene_model.label_set))
        # Positions only, as the scan carries them: its segment ids are the truth.
        labeling = label_scene(PointCloud(cloud.xyz), scene_model, mode="floor", other_objects=other_objects)
        for method, labels in zip(METHODS, (labeling.labels_unary, labeling.labels)):
            predictions[method].append(known_classes(labels, labeling.label_set))
        counts[path.stem] = {k: v for k, v in labeling.points_per_class().items() if v}
        say(f"  {path.stem}: {len(cloud)} points, " + ", ".join(f"{k} {v}" for k, v in counts[path.stem].items()))
    result = score_scenes(scenes, predictions, names, scene_model.label_set.background)
    result.update(
        model=os.fspath(model_path),
        truth={name: {c: list(ids) for c, ids in classes.items()} for name, classes in OFFICE_TRUTH.items()},
        other_objects=other_objects,
        points_per_class=counts,
        seconds=round(time.perf_counter() - started, 1),
    )
    write_json(out, result)
    # Rows for the classes in the truth or the labels: the tabletop classes have no objects here.
    confusion = np.asarray(result["methods"]["hmp3d_mrf"]["points"]["confusion"])
    order = [n for n in TABLE_ORDER if n in names] + [n for n in names if n not in TABLE_ORDER]
    shown = [n for n in order if confusion[:, names.index(n)].sum() + confusion[names.index(n)].sum() > 0]
    result["table"] = (
        f"{len(scenes)} real office scan(s), {sum(len(s.labels) for s in scenes)} points "
        "(chairs and a table; walls, cabinets and a bin are background):\n" + format_results(result, names, shown)
    )
    return result
