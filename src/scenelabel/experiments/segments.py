"""The segment paper's protocol: features per segment, k-fold cross-validation, weighted P/R/F.

``evaluate_segments(dataset, features=..., classifier=...)`` extracts the requested feature
families for every segment (in parallel through :func:`scenelabel.parallel.parallel_map`),
then for every fold fits what is learned on the training segments only — the bag-of-words
codebooks, the [0, 1] scaling of the eigenvalue features, the classifier and the controls — and
predicts the test segments. The out-of-fold predictions of all folds are pooled and scored with
the support-weighted precision, recall and F of the paper (:func:`scenelabel.eval.metrics.weighted_prf`).

Notes
-----
The paper fits its k-means codebooks on the descriptors of "the entire data set" before cross-
validating; we fit them on each training fold only, so that no test segment shapes the features
it is tested with. The paper does not say how its fold results are combined; we pool the
out-of-fold predictions (each segment is predicted once) and compute the figures on the pool.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from sklearn.dummy import DummyClassifier
from sklearn.preprocessing import MinMaxScaler

from scenelabel.errors import InvalidInputError
from scenelabel.eval.folds import SPLITS
from scenelabel.eval.metrics import evaluate_labels
from scenelabel.features.bow import BagOfWords
from scenelabel.features.color import rgb_histogram
from scenelabel.features.context import context_features
from scenelabel.features.shape import shape_features
from scenelabel.features.sift2d import segment_sift2d
from scenelabel.features.sift3d import segment_sift3d
from scenelabel.io.segments import Segment, SegmentDataset
from scenelabel.learn.knn import ChiSquaredKNN
from scenelabel.learn.rbf_svm import RBFSVMGridSearch
from scenelabel.parallel import parallel_map
from scenelabel.progress import progress


@dataclass(frozen=True)
class FeatureFamily:
    """One feature family: which raw extraction it needs and how it becomes columns.

    ``kind`` is ``"fixed"`` (a vector per segment), or ``"bag"`` (descriptors per segment, turned
    into a word histogram by a codebook fitted on the training fold).
    """

    raw: str
    kind: str
    key: str | None = None  # for raw extractions returning several descriptor sets
    sample_fraction: float = 1.0


# Feature families by name (the paper's: RGB histograms with 4, 8, 16 bins; shape; context;
# 2D SIFT on colour and distance images; 3D SIFT). "sift2d" is both 2D SIFT histograms.
FEATURES: dict[str, tuple[FeatureFamily, ...]] = {
    "rgb4": (FeatureFamily("rgb4", "fixed"),),
    "rgb8": (FeatureFamily("rgb8", "fixed"),),
    "rgb16": (FeatureFamily("rgb16", "fixed"),),
    "shape": (FeatureFamily("shape", "fixed"),),
    "context": (FeatureFamily("context", "fixed"),),
    "sift2d-color": (FeatureFamily("sift2d", "bag", "color"),),
    "sift2d-distance": (FeatureFamily("sift2d", "bag", "distance"),),
    "sift2d": (FeatureFamily("sift2d", "bag", "color"), FeatureFamily("sift2d", "bag", "distance")),
    "sift3d": (FeatureFamily("sift3d", "bag", sample_fraction=0.1),),
}

DEFAULT_FEATURES = ("rgb16", "shape", "context", "sift2d", "sift3d")


def _rgb(bins: int) -> Callable[..., np.ndarray]:
    return lambda segment, bounds, seed: rgb_histogram(segment.rgb, bins=bins)


# Raw extractions: a function of (segment, its scene's bounds, a seed).
_EXTRACTORS: dict[str, Callable[[Segment, np.ndarray, int], Any]] = {
    "rgb4": _rgb(4),
    "rgb8": _rgb(8),
    "rgb16": _rgb(16),
    "shape": lambda segment, bounds, seed: shape_features(segment.points),
    "context": lambda segment, bounds, seed: context_features(segment.points, bounds),
    "sift2d": lambda segment, bounds, seed: segment_sift2d(segment.points, segment.rgb),
    "sift3d": lambda segment, bounds, seed: segment_sift3d(segment.points, segment.rgb, random_state=seed),
}


def _extract_one(job: tuple[Segment, np.ndarray, tuple[str, ...], int]) -> tuple[dict[str, Any], dict[str, float]]:
    segment, bounds, raws, seed = job
    values, seconds = {}, {}
    for raw in raws:
        start = time.process_time()
        values[raw] = _EXTRACTORS[raw](segment, bounds, seed)
        seconds[raw] = time.process_time() - start
    return values, seconds


def parse_features(features: str | Sequence[str]) -> tuple[str, ...]:
    """Feature family names from ``"rgb16,shape"`` or a sequence; unknown names are refused."""
    names = [f.strip() for f in (features.split(",") if isinstance(features, str) else features) if f.strip()]
    unknown = [f for f in names if f not in FEATURES]
    if unknown or not names:
        raise InvalidInputError(f"unknown feature families {unknown or names}; known: {', '.join(FEATURES)}")
    return tuple(dict.fromkeys(names))


@dataclass
class RawFeatures:
    """Per-segment raw features of a dataset: ``values[raw][i]`` for segment i."""

    values: dict[str, list[Any]] = field(default_factory=dict)
    cpu_seconds: dict[str, float] = field(default_factory=dict)
    wall_seconds: float = 0.0


def extract_raw_features(
    dataset: SegmentDataset,
    features: Sequence[str],
    *,
    n_jobs: int = 1,
    scheduler: str | None = None,
    random_state: int = 0,
    cache: RawFeatures | None = None,
) -> RawFeatures:
    """Compute (or complete ``cache`` with) the raw extractions the feature families need.

    Returns
    -------
    RawFeatures
        ``cpu_seconds[raw]``: CPU seconds summed over segments, per extraction.
    """
    cache = cache if cache is not None else RawFeatures()
    needed = tuple(dict.fromkeys(f.raw for name in parse_features(features) for f in FEATURES[name]))
    missing = tuple(r for r in needed if r not in cache.values)
    if not missing:
        return cache
    jobs = [(s, dataset.bounds[s.scene], missing, random_state * 1_000_003 + i) for i, s in enumerate(dataset.segments)]
    start = time.perf_counter()
    results = parallel_map(
        _extract_one, jobs, n_jobs=n_jobs, scheduler=scheduler, desc=f"features ({', '.join(missing)})"
    )
    cache.wall_seconds += time.perf_counter() - start
    for raw in missing:
        cache.values[raw] = [values[raw] for values, _ in results]
        cache.cpu_seconds[raw] = float(sum(seconds[raw] for _, seconds in results))
    return cache


def _bags(raw: RawFeatures, family: FeatureFamily) -> list[np.ndarray]:
    values = raw.values[family.raw]
    return [v[family.key] for v in values] if family.key else list(values)


def _fold_blocks(
    raw: RawFeatures,
    names: Sequence[str],
    train: np.ndarray,
    *,
    n_words: int,
    random_state: int,
) -> list[np.ndarray]:
    """One (S, d) block per feature family, with everything learned fitted on ``train`` only."""
    blocks = []
    for name in names:
        for family in FEATURES[name]:
            if family.kind == "bag":
                bags = _bags(raw, family)
                bow = BagOfWords(n_clusters=n_words, sample_fraction=family.sample_fraction, random_state=random_state)
                bow.fit([bags[i] for i in train])
                blocks.append(bow.transform(bags))
            else:
                X = np.asarray(raw.values[family.raw], dtype=np.float64)
                if family.raw == "shape":  # the paper scales the eigenvalue features to [0, 1]
                    scaler = MinMaxScaler(clip=True).fit(X[train, :3])
                    X = np.c_[scaler.transform(X[:, :3]), X[:, 3:]]
                blocks.append(X)
    return blocks


def _scale_blocks(blocks: list[np.ndarray], train: np.ndarray) -> np.ndarray:
    """Centre every block and divide it by its root total variance, both from ``train``.

    Each family then adds about the same to a squared distance whatever its width, and the bins
    of a histogram keep their relative scale (Chapelle et al. feed raw histograms to the RBF
    kernel); per-feature standardisation instead blows up nearly constant bins.
    """
    out = []
    for X in blocks:
        mean = X[train].mean(axis=0)
        spread = float(np.sqrt(X[train].var(axis=0).sum()))
        out.append((X - mean) / (spread if spread > 0 else 1.0))
    return np.concatenate(out, axis=1)


def _svm(k: int, n_jobs: int, random_state: int):
    return RBFSVMGridSearch(n_jobs=n_jobs, random_state=random_state)


def _knn(k: int, n_jobs: int, random_state: int):
    return ChiSquaredKNN(n_neighbors=k)


# How the SVM's features are scaled: every feature standardised (the default, as Hsu et al.
# scale every attribute), or every feature family as one block (see _scale_blocks).
SCALINGS = ("feature", "block")

# Classifiers by name: the paper's RBF C-SVC with grid search, and chi-squared kNN.
CLASSIFIERS: dict[str, Callable[[int, int, int], Any]] = {"svm-rbf": _svm, "knn-chi2": _knn}

# The paper's controls (Table 1): a uniformly random label, and always the most common class
# ("All 0": class 0, "everything else", is the most common in the Cornell data).
CONTROLS: dict[str, Callable[[int], Any]] = {
    "random": lambda seed: DummyClassifier(strategy="uniform", random_state=seed),
    "all 0": lambda seed: DummyClassifier(strategy="most_frequent"),
}

# The paper's figures (percent P, R, F; 4-fold CV by segment, RBF SVM) by setting and feature set.
PAPER_FIGURES: dict[str, dict[str, tuple[float, float, float]]] = {
    "office": {
        "random": (15.64, 5.23, 7.84),
        "all 0": (15.20, 38.99, 21.87),
        "rgb8": (42.94, 46.03, 44.43),
        "rgb16": (48.92, 50.36, 49.63),
        "shape": (36.02, 40.97, 38.34),
        "context": (36.17, 46.48, 40.68),
        "rgb16,shape,context": (59.08, 57.94, 58.50),
        "sift2d-color": (29.62, 37.73, 33.19),
        "sift2d-distance": (25.30, 37.09, 30.08),
        "sift3d": (36.31, 41.70, 38.82),
        "rgb16,shape,context,sift3d": (59.59, 56.41, 57.95),
    },
    "home": {
        "random": (17.24, 4.87, 7.59),
        "all 0": (20.18, 44.92, 27.84),
        "rgb8": (42.08, 48.81, 45.20),
        "rgb16": (40.73, 49.24, 44.59),
        "shape": (33.92, 50.07, 40.43),
        "context": (40.29, 53.14, 45.83),
        "rgb16,shape,context": (52.19, 57.39, 54.67),
        "sift2d-color": (31.47, 44.49, 36.86),
        "sift2d-distance": (30.00, 44.56, 35.86),
        "sift3d": (37.35, 47.44, 41.79),
        "rgb16,shape,context,sift3d": (56.83, 58.47, 57.64),
    },
}
PAPER_TABLES = {
    "random": "Table 1",
    "all 0": "Table 1",
    "sift2d-color": "Table 4",
    "sift2d-distance": "Table 4",
    "sift3d": "Table 5",
    "rgb16,shape,context,sift3d": "Table 6",
}
ALL_FEATURES_KEY = "rgb16,shape,context,sift3d"


def paper_figures(setting: str | None, features: Sequence[str]) -> dict | None:
    """The paper's (P, R, F) for a setting and feature set: the matching row, else Table 6's.

    Returns
    -------
    dict or None
        ``{"precision", "recall", "f", "row", "table", "exact"}`` in percent, ``exact`` False
        when the feature set has no row of its own and the all-features row is given; None when
        the data is not one of the paper's (Cornell office / home).
    """
    if setting not in PAPER_FIGURES:
        return None
    key = ",".join(sorted(features, key=list(FEATURES).index))
    exact = key in PAPER_FIGURES[setting]
    return _paper_row(setting, key if exact else ALL_FEATURES_KEY, exact)


def _paper_row(setting: str, row: str, exact: bool = True) -> dict:
    p, r, f = PAPER_FIGURES[setting][row]
    return {"precision": p, "recall": r, "f": f, "row": row, "table": PAPER_TABLES.get(row, "Table 3"), "exact": exact}


def evaluate_segments(
    dataset: SegmentDataset,
    *,
    features: str | Sequence[str] = DEFAULT_FEATURES,
    classifier: str = "svm-rbf",
    k: int = 1,
    folds: int = 4,
    split: str = "segment",
    n_words: int = 50,
    scaling: str = "block",
    n_jobs: int = 1,
    scheduler: str | None = None,
    random_state: int = 0,
    raw: RawFeatures | None = None,
    classifier_options: dict | None = None,
) -> dict:
    """Cross-validate a classifier on segment features, with the paper's controls beside it.

    Parameters
    ----------
    dataset : SegmentDataset
    features : str or sequence of str
        Feature families, e.g. ``("rgb16", "shape", "context", "sift3d")`` (see :data:`FEATURES`).
    classifier : {"svm-rbf", "knn-chi2"}
        RBF C-SVC with the Hsu-Chang-Lin grid search (the paper's main classifier) or
        chi-squared kNN (its Table 2).
    k : int, default 1
        Neighbours for ``knn-chi2``.
    folds : int, default 4
        The paper's 4-fold cross-validation.
    split : {"segment", "scene"}
        Stratified folds over segments (the paper) or folds that keep scenes whole.
    n_words : int, default 50
        Codebook size K of every bag of words (the paper's 50).
    scaling : {"feature", "block"}, default "block"
        SVM input scaling: every feature family centred and divided by its root total variance
        (histogram bins keep their relative scale, and wide families such as the 4096-bin RGB
        histogram do not drown narrow ones), or every feature standardised. kNN always sees
        the unscaled, non-negative features.

        Block scaling is the default because per-feature standardisation inflates nearly empty
        histogram bins until they swamp the shape and context features: on synthetic tabletop
        segments the all-features SVM then predicts only the majority class (weighted F 10.7
        against 87.3 with block scaling, ``docs/segments.md``).
    n_jobs : int, default 1
        Parallel feature extraction (and grid-search fits).
    scheduler : str, optional
        A dask.distributed scheduler address for the extraction.
    random_state : int, default 0
        Folds, 3D SIFT keypoints, k-means, SVM search folds, the random control.
    raw : RawFeatures, optional
        Extractions already made for this dataset (reused and completed).
    classifier_options : dict, optional
        Parameters set on the classifier, e.g. ``{"C_grid": [1, 8], "gamma_grid": [0.01]}``.

    Returns
    -------
    dict
        ``result`` (an :class:`~scenelabel.eval.metrics.EvaluationReport` dict: weighted and
        macro P/R/F, per-class figures, confusion matrix), ``controls`` (the same for "random"
        and "all 0"), ``folds`` (train/test sizes and the SVM's chosen C and gamma per fold),
        ``timings`` (seconds), ``paper`` (the paper's figures for Cornell data, else None), and
        the settings.
    """
    start = time.perf_counter()
    names = parse_features(features)
    if classifier not in CLASSIFIERS:
        raise InvalidInputError(f"unknown classifier {classifier!r}; known: {', '.join(CLASSIFIERS)}")
    if split not in SPLITS:
        raise InvalidInputError(f"unknown split {split!r}; known: {', '.join(SPLITS)}")
    if k < 1:
        raise InvalidInputError(f"k must be at least 1, got {k}")
    if scaling not in SCALINGS:
        raise InvalidInputError(f"unknown scaling {scaling!r}; known: {', '.join(SCALINGS)}")
    if len(set(dataset.labels.tolist())) < 2:
        raise InvalidInputError(f"{dataset.name}: segment classification needs at least 2 classes present")
    raw = extract_raw_features(dataset, names, n_jobs=n_jobs, scheduler=scheduler, random_state=random_state, cache=raw)
    y = dataset.labels
    predictions = {"result": np.full(len(y), -1)} | {c: np.full(len(y), -1) for c in CONTROLS}
    fold_info = []
    fit_start = time.perf_counter()
    for train, test in progress(SPLITS[split](dataset, folds, random_state=random_state), total=folds, desc="folds"):
        if len(set(y[train].tolist())) < 2:
            raise InvalidInputError("a training fold holds a single class; use fewer folds or split by segment")
        blocks = _fold_blocks(raw, names, train, n_words=n_words, random_state=random_state)
        by_block = classifier == "svm-rbf" and scaling == "block"
        X = _scale_blocks(blocks, train) if by_block else np.concatenate(blocks, axis=1)
        model = CLASSIFIERS[classifier](k, n_jobs, random_state).set_params(**(classifier_options or {}))
        if by_block:
            model.set_params(standardize=False)
        model.fit(X[train], y[train])
        predictions["result"][test] = model.predict(X[test])
        for control, make in CONTROLS.items():
            predictions[control][test] = make(random_state).fit(X[train], y[train]).predict(X[test])
        info = {"n_train": int(len(train)), "n_test": int(len(test)), "n_features": int(X.shape[1])}
        if hasattr(model, "best_params_"):
            info["best_params"] = dict(model.best_params_)
            info["cv_score"] = model.best_score_
        fold_info.append(info)
    reports = {name: evaluate_labels(y, pred, dataset.class_names) for name, pred in predictions.items()}
    paper = None
    if dataset.paper in PAPER_FIGURES:
        paper = {"result": paper_figures(dataset.paper, names)} | {c: _paper_row(dataset.paper, c) for c in CONTROLS}
    return {
        "dataset": dataset.name,
        "n_segments": len(dataset),
        "n_scenes": len(dataset.bounds),
        "classes": list(dataset.class_names),
        "class_counts": dataset.class_counts().tolist(),
        "features": list(names),
        "classifier": classifier,
        "k": k if classifier == "knn-chi2" else None,
        "folds": folds,
        "split": split,
        "n_words": n_words,
        "scaling": scaling if classifier == "svm-rbf" else None,
        "random_state": random_state,
        "result": reports["result"].to_dict(),
        "controls": {c: reports[c].to_dict() for c in CONTROLS},
        "fold_details": fold_info,
        "paper": paper,
        "timings": {
            "extract_cpu_s": {r: raw.cpu_seconds[r] for r in raw.cpu_seconds},
            "extract_wall_s": raw.wall_seconds,
            "fit_predict_s": time.perf_counter() - fit_start,
            "total_s": time.perf_counter() - start,
        },
    }
