"""Context features: a segment's size and position relative to its scene (the segment paper, 3.3)."""

from __future__ import annotations

import numpy as np

from scenelabel.errors import InvalidInputError


def context_features(points: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Size and position of a segment relative to its scene.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        The segment's points, in the scene's frame (metres).
    bounds : ndarray, shape (2, 3)
        The scene's axis-aligned bounds: minimum corner, then maximum corner
        (:func:`scenelabel.io.segments.scene_bounds`).

    Returns
    -------
    ndarray, shape (6,), float64
        The segment's axis-aligned extents divided by the scene's (x, y, z), then the position of
        the segment's centre within the scene, ``(centre - scene_min) / scene_extent``; all in
        [0, 1] for a segment inside the scene.

    Notes
    -----
    The paper relates "the dimensions of the segment to the corresponding dimensions of the
    scene by simple division" and "the center of the segment to its relative position within
    the scene". We take the centre as the middle of the segment's axis-aligned box, and measure
    in the scene's own axes (so with z up, the third position feature is relative height). A
    scene dimension of zero length gives 0 for that axis.
    """
    points = np.asarray(points, dtype=np.float64)
    bounds = np.asarray(bounds, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise InvalidInputError(f"a segment needs points of shape (N, 3) with N >= 1, got {points.shape}")
    if bounds.shape != (2, 3):
        raise InvalidInputError(f"scene bounds must have shape (2, 3), got {bounds.shape}")
    lo, hi = points.min(axis=0), points.max(axis=0)
    scene_extent = bounds[1] - bounds[0]
    safe = np.where(scene_extent > 0, scene_extent, 1.0)
    size = np.where(scene_extent > 0, (hi - lo) / safe, 0.0)
    position = np.where(scene_extent > 0, ((lo + hi) / 2 - bounds[0]) / safe, 0.0)
    return np.concatenate([size, position])
