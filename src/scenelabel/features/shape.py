"""Shape features of a segment: scatter-matrix eigenvalues and minimum bounding-box proportions.

The segment paper (section 3.2) uses six shape features: three from the sorted eigenvalues of
the segment's scatter matrix (as Koppula et al.) and three bounding-box proportions after
rotating the segment to minimise its box. The box rotation is also the canonical frame in
which the 2D SIFT images are rendered (:mod:`scenelabel.features.sift2d`).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from scenelabel.errors import InvalidInputError


def _check_points(points: np.ndarray, minimum: int = 1) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InvalidInputError(f"segment points must have shape (N, 3), got {points.shape}")
    if len(points) < minimum:
        raise InvalidInputError(f"a segment needs at least {minimum} points, got {len(points)}")
    if not np.isfinite(points).all():
        raise InvalidInputError("segment points must be finite (drop NaN points first)")
    return points


def scatter_eigenvalues(points: np.ndarray) -> np.ndarray:
    """Eigenvalues of the segment's scatter matrix, sorted from lowest to highest.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Segment points in metres.

    Returns
    -------
    ndarray, shape (3,), float64
        ``[lambda0, lambda1, lambda2]`` with ``lambda0 <= lambda1 <= lambda2``, in m^2.

    Notes
    -----
    The scatter matrix is taken about the centroid and divided by N (the covariance), so that
    the features do not grow with the point density of a segment.
    """
    points = _check_points(points)
    centred = points - points.mean(axis=0)
    scatter = centred.T @ centred / len(points)
    return np.clip(np.linalg.eigvalsh(scatter), 0.0, None)


def _paper_convention(lam: np.ndarray) -> np.ndarray:
    return np.array([lam[1] - lam[0], lam[1] - lam[2], lam[0]])


def _lalonde_convention(lam: np.ndarray) -> np.ndarray:
    return np.array([lam[2] - lam[1], lam[1] - lam[0], lam[0]])


# How the three features are read off the ascending eigenvalues (see eigenvalue_features).
EIGEN_CONVENTIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "paper": _paper_convention,
    "lalonde": _lalonde_convention,
}


def eigenvalue_features(points: np.ndarray, *, convention: str = "paper") -> np.ndarray:
    """Linearity, planarity and scatter of a segment from its scatter-matrix eigenvalues.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    convention : {"paper", "lalonde"}, default "paper"
        ``"paper"``: with the eigenvalues sorted ascending ``[l0, l1, l2]``, linearity
        ``l1 - l0``, planarity ``l1 - l2`` and scatter ``l0``, exactly as the segment paper
        writes them. ``"lalonde"``: the usual definitions on the same ordering, linearity
        ``l2 - l1``, planarity ``l1 - l0``, scatter ``l0``.

    Returns
    -------
    ndarray, shape (3,), float64
        In m^2, unscaled. The paper scales each to [0, 1] over the data set; the segment
        protocol does so with a min-max scaler fitted on the training folds.

    Notes
    -----
    The paper's formulas do not match their names. Written for ascending eigenvalues, its
    "linearity" ``l1 - l0`` is the usual planarity (large for a plane, 0 for a line or a ball)
    and its "planariness" ``l1 - l2`` is minus the usual linearity (very negative for a line, 0
    for a plane or a ball). The three numbers carry the same information either way once they
    are min-max scaled, so we keep the paper's as the default and offer the usual ones.
    """
    if convention not in EIGEN_CONVENTIONS:
        raise InvalidInputError(f"unknown eigenvalue convention {convention!r}; known: {', '.join(EIGEN_CONVENTIONS)}")
    return EIGEN_CONVENTIONS[convention](scatter_eigenvalues(points))


def _hull_points(points: np.ndarray) -> np.ndarray:
    """The convex-hull vertices (a box depends on nothing else), in 2D or 3D; all points if degenerate."""
    if len(points) <= points.shape[1] + 1:
        return points
    from scipy.spatial import ConvexHull, QhullError

    try:
        return points[ConvexHull(points).vertices]
    except (QhullError, ValueError):
        return points  # flat or collinear: no full-dimensional hull


def _best_rotation(u: np.ndarray, v: np.ndarray, angles: np.ndarray) -> tuple[float, float]:
    """The angle (radians) of a rotation in the (u, v) plane minimising the two extents' sum."""
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    ru = c * u - s * v
    rv = s * u + c * v
    cost = np.ptp(ru, axis=1) + np.ptp(rv, axis=1)
    best = int(np.argmin(cost))
    return float(angles[best]), float(cost[best])


def _axis_rotation(axis: int, angle: float) -> np.ndarray:
    i, j = [k for k in range(3) if k != axis]
    rot = np.eye(3)
    c, s = np.cos(angle), np.sin(angle)
    rot[i, i], rot[i, j], rot[j, i], rot[j, j] = c, s, -s, c
    return rot


def minimum_bounding_box(
    points: np.ndarray, *, step_deg: float = 1.0, sweeps: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotate a segment so that its axis-aligned box is as small as possible.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Segment points in metres.
    step_deg : float, default 1.0
        Angle step of the coarse search about each axis (refined to 1/20 of it).
    sweeps : int, default 3
        Passes of the search over the three axes (it stops early when nothing improves).

    Returns
    -------
    rotation : ndarray, shape (3, 3)
        Orthonormal columns: the box axes in the input frame. ``(points - centre) @ rotation``
        are the points in the box frame.
    extents : ndarray, shape (3,)
        Box side lengths along those axes, in metres.
    centre : ndarray, shape (3,)
        Box centre in the input frame.

    Notes
    -----
    The paper rotates the segment "about each of the 3 axes so that the length of each of the 3
    dimensions is minimized". We start from the principal axes (which makes the result
    independent of how the segment was oriented) and then, about each box axis in turn, search
    rotation angles in [0, 90) degrees for the one minimising the sum of the other two extents,
    sweeping until no rotation helps. Each search rotates only the 2D convex hull of the points'
    projection, which gives the same box at a fraction of the cost.
    """
    points = _check_points(points)
    centroid = points.mean(axis=0)
    centred = points - centroid
    _, vectors = np.linalg.eigh(centred.T @ centred)
    rotation = vectors[:, ::-1].copy()  # largest spread first
    if np.linalg.det(rotation) < 0:
        rotation[:, 2] *= -1
    turned = centred @ rotation
    coarse = np.deg2rad(np.arange(0.0, 90.0, step_deg))
    fine_offsets = np.deg2rad(np.linspace(-step_deg, step_deg, 41))
    best_cost = float(np.ptp(turned, axis=0).sum())
    for _ in range(max(1, sweeps)):
        improved = False
        for axis in range(3):
            i, j = [k for k in range(3) if k != axis]
            outline = _hull_points(turned[:, [i, j]])  # the rotation about `axis` sees only this
            angle, _ = _best_rotation(outline[:, 0], outline[:, 1], coarse)
            angle, _ = _best_rotation(outline[:, 0], outline[:, 1], angle + fine_offsets)
            turn = _axis_rotation(axis, angle)
            candidate = turned @ turn
            cost = float(np.ptp(candidate, axis=0).sum())
            if cost < best_cost - 1e-12 * max(1.0, best_cost):
                turned, rotation, best_cost, improved = candidate, rotation @ turn, cost, True
        if not improved:
            break
    local = centred @ rotation
    lo, hi = local.min(axis=0), local.max(axis=0)
    centre = centroid + rotation @ ((lo + hi) / 2)
    return rotation, hi - lo, centre


def bounding_box_proportions(points: np.ndarray) -> np.ndarray:
    """Sorted side lengths of the minimum bounding box divided by their sum.

    Parameters
    ----------
    points : ndarray, shape (N, 3)

    Returns
    -------
    ndarray, shape (3,), float64
        Ascending, summing to 1 (all 1/3 for a single point). Invariant to rotating and moving
        the segment.
    """
    _, extents, _ = minimum_bounding_box(points)
    extents = np.sort(extents)
    total = extents.sum()
    return extents / total if total > 0 else np.full(3, 1.0 / 3.0)


def shape_features(points: np.ndarray, *, convention: str = "paper") -> np.ndarray:
    """The paper's six shape features: eigenvalue features then bounding-box proportions.

    Returns
    -------
    ndarray, shape (6,), float64
        ``eigenvalue_features(points)`` (unscaled) followed by ``bounding_box_proportions(points)``.
    """
    return np.concatenate([eigenvalue_features(points, convention=convention), bounding_box_proportions(points)])
