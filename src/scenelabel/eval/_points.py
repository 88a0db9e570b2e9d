"""What the PNG renderer and the HTML page share: the drawn subsample, the up frame, class counts."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.types import LabelSet, PointCloud

UNLABELLED = "unlabelled"
UNLABELLED_COLOR = (128, 128, 128)  # what LabelSet.colors_of gives ids outside the set


def class_counts(label_set: LabelSet, labels: np.ndarray) -> tuple[np.ndarray, int]:
    """Points per class id, shape (K,), and the number of ids outside the label set."""
    labels = np.asarray(labels).ravel()
    if labels.size and not np.issubdtype(labels.dtype, np.integer):
        raise InvalidInputError(f"labels must be integer class ids, got dtype {labels.dtype}")
    inside = (labels >= 0) & (labels < len(label_set))
    counts = np.bincount(labels[inside].astype(np.int64), minlength=len(label_set))
    return counts, int(np.count_nonzero(~inside))


def finite_subsample(cloud: PointCloud, max_points: int, random_state: int) -> np.ndarray:
    """Sorted indices of the finite points, a seeded uniform random ``max_points`` of them when more."""
    if max_points < 1:
        raise InvalidInputError(f"max_points must be at least 1, got {max_points}")
    index = np.flatnonzero(cloud.finite_mask())
    if len(index) == 0:
        raise InvalidInputError("the cloud has no points with finite coordinates to draw")
    if len(index) > max_points:
        index = np.sort(np.random.default_rng(random_state).choice(index, max_points, replace=False))
    return index


def up_basis(up: Sequence[float]) -> np.ndarray:
    """Rows ``e1, e2, up``: a right-handed orthonormal frame whose third axis is ``up``."""
    up = np.asarray(up, dtype=np.float64)
    norm = np.linalg.norm(up)
    if up.shape != (3,) or not np.isfinite(norm) or norm == 0:
        raise InvalidInputError(f"up must be a non-zero 3-vector, got {up.tolist()}")
    up = up / norm
    # e1 is world x made perpendicular to up (world y when up is along x), so z-up gives x, y, z.
    seed = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = seed - seed.dot(up) * up
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(up, e1), up])
