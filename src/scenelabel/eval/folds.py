"""Cross-validation folds of segment datasets: by segment (stratified k-fold, the segment
paper's protocol) or by scene (grouped k-fold, as Koppula et al.)."""

from __future__ import annotations

import warnings
from typing import Callable

import numpy as np
from sklearn.model_selection import GroupKFold, StratifiedKFold

from scenelabel.errors import InvalidInputError
from scenelabel.io.segments import SegmentDataset


def segment_folds(dataset: SegmentDataset, n_folds: int = 4, random_state=0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stratified k-fold over segments (the segment paper's protocol; scenes may share folds).

    Returns
    -------
    list of (train_index, test_index)
        ``n_folds`` pairs of disjoint index arrays whose test parts cover every segment once.
    """
    labels = dataset.labels
    if n_folds < 2 or n_folds > len(dataset):
        raise InvalidInputError(f"{n_folds} folds need 2 <= folds <= {len(dataset)} segments")
    counts = np.bincount(labels)
    if counts.max() < n_folds:
        raise InvalidInputError(
            f"{n_folds} folds need a class with at least {n_folds} segments (largest has {counts.max()})"
        )
    splitter = StratifiedKFold(n_splits=n_folds, shuffle=True, random_state=random_state)
    with warnings.catch_warnings():  # rare classes (fewer segments than folds) are expected
        warnings.filterwarnings("ignore", message="The least populated class", category=UserWarning)
        return [(train, test) for train, test in splitter.split(np.zeros(len(labels)), labels)]


def scene_folds(dataset: SegmentDataset, n_folds: int = 4, random_state=0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Grouped k-fold: every scene's segments fall in one fold (Koppula et al.'s split by scene)."""
    scenes = dataset.scenes
    n_scenes = len(set(scenes.tolist()))
    if n_folds < 2 or n_folds > n_scenes:
        raise InvalidInputError(f"{n_folds} folds by scene need 2 <= folds <= {n_scenes} scenes")
    splitter = GroupKFold(n_splits=n_folds, shuffle=True, random_state=random_state)
    return [(train, test) for train, test in splitter.split(np.zeros(len(scenes)), groups=scenes)]


# Cross-validation splits by name.
SPLITS: dict[str, Callable[..., list[tuple[np.ndarray, np.ndarray]]]] = {"segment": segment_folds, "scene": scene_folds}
