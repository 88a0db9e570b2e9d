"""Train a scene model from a folder of synthetic training windows.

HMP3D sections III-IV and V.A.1: the dictionaries are learned without labels on windows of all
classes; then, per class, a linear SVM separates the features of that class's positive windows
from its negatives (other objects, and the class's own objects off-centre), and a sigmoid turns
its scores into probabilities. The samples folder is what
:func:`scenelabel.synth.samples.generate_samples` writes.
"""

from __future__ import annotations

import hashlib
import os
import time
from typing import Callable, Sequence

import numpy as np
from sklearn.base import clone

from scenelabel.errors import InvalidInputError
from scenelabel.features.hmp import HMP3D
from scenelabel.io.checkpoints import CheckpointStore
from scenelabel.io.modelfile import ModelData
from scenelabel.learn.model import SceneModel
from scenelabel.learn.voxel_classifier import VoxelClassifier
from scenelabel.progress import counter
from scenelabel.synth.models import FURNITURE_CLASSES, TABLETOP_CLASSES
from scenelabel.synth.samples import load_samples
from scenelabel.synth.scenes import LABELS
from scenelabel.types import LabelSet

# Classes unknown to the built-in lists are furniture when their window is taller than this (m).
_FURNITURE_MIN_HEIGHT = 0.5
# Windows per chunk of the feature pass, each chunk one checkpoint: about half a minute of work
# at 80 voxels with the paper's dictionaries (benchmarks/demo_full.py), so an interrupted pass
# loses little.
FEATURE_CHUNK = 64
# The checkpoint of the learned dictionaries (see train_scene_model's checkpoints).
DICTIONARIES = "hmp3d"


def train_scene_model(
    samples_dir: str | os.PathLike,
    *,
    classes: Sequence[str] | None = None,
    hmp: HMP3D | None = None,
    dictionary_windows: int | None = None,
    C: float = 1.0,
    calibration_cv: int = 3,
    random_state: int | None = 0,
    log: Callable[[str], None] | None = None,
    checkpoints: CheckpointStore | None = None,
) -> SceneModel:
    """Learn HMP3D dictionaries and one calibrated linear SVM per class.

    Parameters
    ----------
    samples_dir : path-like
        A folder written by :func:`~scenelabel.synth.samples.generate_samples`.
    classes : sequence of str, optional
        Classes to train (default: every class in the folder).
    hmp : HMP3D, optional
        The unfitted feature extractor whose dictionaries are learned here (it is cloned, not
        changed). Default: ``HMP3D(random_state=random_state)`` with the paper's settings
        (normals, M1 = 150, M2 = 1000, T = 5 / 10, 5^3 patches, 4^3 layer-2 patches, pyramid
        1-2-3). Its ``n_jobs`` sets the worker processes.
    dictionary_windows : int, optional
        Windows per class the dictionaries learn from (default: all; positives first). Learning
        is unsupervised, so any windows serve.
    C, calibration_cv : float, int
        Voxel classifier parameters (see :class:`~scenelabel.learn.voxel_classifier.VoxelClassifier`).
    random_state : int or None
        Seeds the choice of dictionary windows and the classifiers' calibration folds.
    log : callable, optional
        Receives a line per stage.
    checkpoints : CheckpointStore, optional
        Keeps the dictionaries once learned (``hmp3d``) and the features a chunk of windows at a
        time (:func:`window_features`); a rerun with the same store reads them back instead of
        computing them again. The store must belong to one set of samples and settings (its
        fingerprint says which).

    Returns
    -------
    SceneModel
        With the label set background + classes (colours of the built-in label set where the
        names match), each class's window size and smaller objects' length
        (:func:`_smaller_objects_length`), the samples' resolution and every parameter.
    """
    say = log or (lambda message: None)
    started = time.perf_counter()
    everything = load_samples(samples_dir) if classes is None else load_samples(samples_dir, list(classes))
    classes = tuple(dict.fromkeys(everything.classes.tolist())) if classes is None else tuple(classes)
    if not classes:
        raise InvalidInputError(f"{samples_dir}: no training windows")
    sets = {}
    for name in classes:
        sets[name] = everything.select(everything.classes == name)
        targets = np.asarray(sets[name].targets)
        if len(set(targets.tolist())) < 2:
            raise InvalidInputError(
                f"{samples_dir}: class {name!r} needs positive and negative windows, "
                f"has {int((targets == 1).sum())} and {int((targets == 0).sum())}"
            )
        say(f"  {name}: {int((targets == 1).sum())} positive, {int((targets == 0).sum())} negative windows")
    del everything
    resolution = _common_resolution(samples_dir, sets)

    hmp = HMP3D(random_state=random_state) if hmp is None else clone(hmp)
    kept = checkpoints.load_part(DICTIONARIES, HMP3D.load) if checkpoints is not None else None
    if kept is not None:
        # The workers are this run's to choose; the dictionaries are the earlier run's.
        hmp = kept.set_params(n_jobs=hmp.n_jobs, scheduler=hmp.scheduler)
        say(f"HMP3D dictionaries: learned in an earlier run ({checkpoints.path(DICTIONARIES)})")
    else:
        rng = np.random.default_rng(random_state)
        pool = [g for name in classes for g in _dictionary_windows(sets[name], dictionary_windows, rng)]
        say(f"learning HMP3D dictionaries (M1={hmp.n_atoms[0]}, M2={hmp.n_atoms[1]}) on {len(pool)} windows")
        t = time.perf_counter()
        hmp.fit(pool)
        say(f"  dictionaries: {time.perf_counter() - t:.1f} s")
        if checkpoints is not None:
            checkpoints.save(DICTIONARIES, part=hmp)

    def new_classifier() -> VoxelClassifier:
        return VoxelClassifier(C=C, calibration_cv=calibration_cv, random_state=random_state)

    classifiers, shape_classifiers = {}, {}
    # A model that codes colour also learns each class from its shape sets alone, for clouds
    # without colour (SceneModel.without_colour).
    shape_sets = hmp.shape_sets()
    shape_columns = hmp.set_columns(shape_sets) if len(shape_sets) not in (0, len(hmp.attributes)) else None
    with counter(sum(len(sets[name]) for name in classes), desc="HMP3D features", unit="windows") as bar:
        for name in classes:
            t = time.perf_counter()
            X = window_features(hmp, sets[name].grids, checkpoints=checkpoints, key=f"features-{name}", done=bar.update)
            y = np.asarray(sets[name].targets).astype(np.int64)
            clf = new_classifier().fit(X, y)
            train_accuracy = float((clf.predict(X) == y).mean())
            classifiers[name] = clf
            if shape_columns is not None:
                shape_classifiers[name] = new_classifier().fit(X[:, shape_columns], y)
            say(
                f"  classifier {name}: {len(y)} windows, {X.shape[1]} features, training accuracy "
                f"{train_accuracy:.3f} ({time.perf_counter() - t:.1f} s)"
            )

    label_set = _label_set(classes)
    window_sizes = {name: np.asarray(sets[name].window_size, dtype=np.float64) for name in classes}
    lengths = {name: _smaller_objects_length(sets[name]) for name in classes}
    voxel_attributes = tuple(dict.fromkeys(a for group in hmp.attributes for a in group))
    params = {
        "hmp3d": {k: v for k, v in hmp.get_params().items() if k not in ("n_jobs", "scheduler")},
        "classifier": {"C": C, "calibration_cv": calibration_cv, "random_state": random_state},
        "dictionary_windows": dictionary_windows,
        "samples": {"path": os.fspath(samples_dir), "windows": {c: int(len(sets[c].grids)) for c in classes}},
        "training_seconds": round(time.perf_counter() - started, 2),
    }
    return SceneModel(
        hmp=hmp,
        classifiers=classifiers,
        label_set=label_set,
        window_sizes=window_sizes,
        groups={name: _group_of(name, window_sizes[name]) for name in classes},
        resolution=resolution,
        voxel_attributes=voxel_attributes,
        params=params,
        object_lengths={name: length for name, length in lengths.items() if length is not None},
        shape_classifiers=shape_classifiers,
    )


def window_features(
    hmp: HMP3D,
    grids: Sequence,
    *,
    checkpoints: CheckpointStore | None = None,
    key: str = "features",
    chunk: int = FEATURE_CHUNK,
    done: Callable[[int], object] | None = None,
) -> np.ndarray:
    """HMP3D features of windows, ``chunk`` windows at a time.

    Parameters
    ----------
    hmp : HMP3D
        Fitted.
    grids : sequence of VoxelGrid
    checkpoints : CheckpointStore, optional
        Each chunk is kept there once computed (checkpoint ``<key>-<i>``) and a chunk kept by an
        earlier run is read back instead, so an interrupted pass resumes at the chunk it was
        computing. A kept chunk of other dictionaries or of another size is computed again.
    key : str
        Names this pass's chunks in the store.
    chunk : int
        Windows per chunk.
    done : callable, optional
        Called with the number of windows of each chunk once it is there (a progress bar's update).

    Returns
    -------
    ndarray, shape (len(grids), hmp.n_features_), float32
        ``hmp.transform(grids)``.
    """
    grids = list(grids)
    stamp = {"dictionaries": _dictionaries_digest(hmp)} if checkpoints is not None else {}
    parts = []
    for i, start in enumerate(range(0, len(grids), chunk)):
        windows = grids[start : start + chunk]
        name = f"{key}-{i:05d}"
        shape = (len(windows), hmp.n_features_)
        X = None if checkpoints is None else checkpoints.load(name, lambda data: _kept_features(data, stamp, shape))
        if X is None:
            X = hmp.transform(windows)
            if checkpoints is not None:
                checkpoints.save(name, arrays={"features": X}, **stamp)
        parts.append(X)
        if done is not None:
            done(len(windows))
    return np.concatenate(parts) if parts else np.zeros((0, hmp.n_features_), np.float32)


def _kept_features(data: ModelData, stamp: dict, shape: tuple[int, int]) -> np.ndarray | None:
    """A kept chunk's features when they were made with the same dictionaries (else None)."""
    if data.params.get("dictionaries") != stamp["dictionaries"]:
        return None
    return data.array("features", shape, np.float32)


def _dictionaries_digest(hmp: HMP3D) -> str:
    """SHA-256 of a fitted HMP3D's dictionaries: what its features depend on beyond its parameters."""
    digest = hashlib.sha256()
    for layers in hmp.dictionaries_:
        for atoms in layers:
            digest.update(np.ascontiguousarray(atoms).tobytes())
    return digest.hexdigest()


def _common_resolution(samples_dir, sets) -> int:
    """The window resolution of the samples (one per samples folder)."""
    values = {int(s.manifest["resolution"]) for s in sets.values()}
    if len(values) != 1:
        raise InvalidInputError(f"{samples_dir}: classes were voxelised at different resolutions {sorted(values)}")
    return values.pop()


def _smaller_objects_length(samples) -> float | None:
    """The longer horizontal side of a class's smaller objects: the 5th percentile over the
    objects its positive windows are centred on (a few odd models aside, the smallest). None
    where the samples do not record the objects' sizes (format version 3 and older)."""
    sizes = samples.meta.get("object_size")
    if sizes is None or len(sizes) == 0:
        return None
    sizes = np.asarray(sizes, dtype=np.float64).reshape(-1, 3)[np.asarray(samples.targets) == 1]
    long_sides = sizes[:, :2].max(axis=1)
    long_sides = long_sides[np.isfinite(long_sides)]
    return float(np.percentile(long_sides, 5)) if len(long_sides) else None


def _dictionary_windows(samples, limit: int | None, rng: np.random.Generator) -> list:
    """Up to ``limit`` windows of one class for dictionary learning, positives first."""
    targets = np.asarray(samples.targets)
    order = np.concatenate(
        [rng.permutation(np.flatnonzero(targets == 1)), rng.permutation(np.flatnonzero(targets != 1))]
    )
    if limit is not None:
        order = order[: int(limit)]
    return [samples.grids[i] for i in order]


def _label_set(classes: Sequence[str]) -> LabelSet:
    """Background + classes, with the built-in colours for the built-in class names."""
    names = (LABELS.names[LABELS.background],) + tuple(classes)
    builtin = {n: c for n, c in zip(LABELS.names, np.asarray(LABELS.colors))}
    fallback = LabelSet.from_names(classes, background=names[0])
    colors = np.array([builtin.get(n, fallback.colors[i]) for i, n in enumerate(names)], dtype=np.uint8)
    return LabelSet(names, colors, 0)


def _group_of(name: str, window_size: np.ndarray) -> str:
    """``furniture`` or ``tabletop`` for a class (built-in lists, else by window height)."""
    if name in FURNITURE_CLASSES:
        return "furniture"
    if name in TABLETOP_CLASSES:
        return "tabletop"
    return "furniture" if float(window_size[2]) > _FURNITURE_MIN_HEIGHT else "tabletop"


def train_image_detectors(
    model: SceneModel,
    scenes: tuple[int, int] = (8, 8),
    *,
    kind: str = "hmp2d",
    library_seed: int = 0,
    seed: int = 11,
    log: Callable[[str], None] | None = None,
):
    """Sliding-window image detectors for the model's classes, on annotated synthetic frames.

    Parameters
    ----------
    model : SceneModel
        Gives the classes, their label ids and their windows.
    scenes : (int, int)
        Tabletop and furniture scenes of the built-in library seeded ``library_seed``, three
        views each (:func:`scenelabel.synth.frames.annotated_frames`).
    kind : {"hmp2d", "hog"}
    seed : int
        Seeds the scenes' layouts and viewpoints.

    Returns
    -------
    ImageDetectors
    """
    from scenelabel.learn.image_detectors import train_detectors
    from scenelabel.synth.frames import annotated_frames
    from scenelabel.synth.models import ModelLibrary

    unknown = sorted(set(model.classes) - set(LABELS.names))
    if unknown:
        raise InvalidInputError(
            f"image detectors are trained on the built-in library's classes; {', '.join(unknown)} are not among them"
        )
    frames = annotated_frames(scenes, library=ModelLibrary.builtin(seed=library_seed), seed=seed)
    return train_detectors(frames, LABELS, model.window_sizes, kind=kind, random_state=library_seed, log=log)
