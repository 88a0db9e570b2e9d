"""The foot of what stands on a support, given back to it point by point.

The scene grid's voxels are 1-2 cm, and the support's voxels (the floor, a table top) hold
everything within the ground tolerance (2 cm) of its surface: the lowest centimetres of each
object standing there, which so take the support's label. That is a third of a bowl's or a
cap's points and a tenth of a cereal box's. The support is a plane, so a point of its voxels
that lies higher above it than the plane's own noise is not the support: it goes with the
nearest point of the thing standing above it. Lower than that, within the noise, a point still
goes with what stands there when it lies inside the outline of its foot: a bowl, the lowest
class, has most of its foot in the noise band. Labels move only from the support to what stands
on it, never to background (an object the MRF took away keeps its foot on the support).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, QhullError, cKDTree

from scenelabel.geometry.segment import point_clusters

# The surface's noise is this many robust standard deviations of its points' heights.
NOISE_SIGMAS = 3.0
# Below this height (metres) a point is never taken off the support: without it a noise-free
# surface (a mesh, a smoothed scan) would give away every point a hair above it.
MIN_MARGIN = 0.004
# Below this height (metres) a point is the support's even under a foot: most of the surface's
# noise lies lower, and a foot's outline holds the support seen around and under what stands.
MIN_LIFT = 0.002
# A foot's outline is the convex hull in x/y of its lowest points, thinned to this pitch (metres)
# so that dense and sparse views weigh the same ...
FOOT_PITCH = 0.005
# ... and cut into feet where they part by more than this (metres): two objects a hand apart, or
# a chair's legs, are outlined one by one.
FOOT_GAP = 0.012


@dataclass(frozen=True)
class Contacts:
    """Points of a support's voxels that lie above its surface, and the point of what stands there
    that each goes with.

    Attributes
    ----------
    points : ndarray, shape (C,), int64
        Indices of the contact points.
    above : ndarray, shape (C,), int64
        For each, the index of the nearest point of the thing standing on the support.
    """

    points: np.ndarray
    above: np.ndarray

    @classmethod
    def empty(cls) -> "Contacts":
        """No contacts."""
        return cls(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))

    @classmethod
    def join(cls, parts: list["Contacts"]) -> "Contacts":
        """The contacts of several supports (their points are disjoint)."""
        if not parts:
            return cls.empty()
        return cls(np.concatenate([c.points for c in parts]), np.concatenate([c.above for c in parts]))

    def reindexed(self, index: np.ndarray) -> "Contacts":
        """The same contacts with every point index ``i`` replaced by ``index[i]``."""
        return Contacts(np.asarray(index)[self.points], np.asarray(index)[self.above])

    def apply(self, labels: np.ndarray, background: int) -> np.ndarray:
        """``labels`` (per point) with each contact point given its standing neighbour's label,
        unless that label is ``background``."""
        out = labels.copy()
        standing = labels[self.above]
        take = standing != background
        out[self.points[take]] = standing[take]
        return out


def surface_margin(heights: np.ndarray, tolerance: float) -> float:
    """The height above a support's surface below which a point is the support's own.

    ``heights`` are the support's points' heights over its surface; those within ``tolerance``
    give the noise (the median absolute deviation, as a standard deviation); the margin is
    :data:`NOISE_SIGMAS` of it, at least :data:`MIN_MARGIN` and at most ``tolerance``.
    """
    near = heights[np.abs(heights) <= tolerance]
    if len(near) < 10:
        return tolerance
    sigma = 1.4826 * float(np.median(np.abs(near - np.median(near))))
    return float(np.clip(NOISE_SIGMAS * sigma, MIN_MARGIN, tolerance))


def find_contacts(
    xyz: np.ndarray,
    surface: np.ndarray,
    standing: np.ndarray,
    height: float,
    *,
    tolerance: float,
    reach: float,
) -> Contacts:
    """The contacts between one support and what stands on it.

    Parameters
    ----------
    xyz : ndarray, shape (M, 3)
        Levelled points (up is +z).
    surface : ndarray of int
        Indices of the points of the support's voxels.
    standing : ndarray of int
        Indices of the points of what stands on it (the voxels above its surface).
    height : float
        z of the support's surface.
    tolerance : float
        The ground tolerance: the support's voxels were those within it of the surface.
    reach : float
        Farthest a contact point may be from the nearest standing point, metres (about the
        tolerance plus a voxel: the foot spans the support's top voxel layer).

    Returns
    -------
    Contacts
        Indices into ``xyz``.
    """
    surface = np.asarray(surface, dtype=np.int64)
    standing = np.asarray(standing, dtype=np.int64)
    if len(surface) == 0 or len(standing) == 0:
        return Contacts.empty()
    dz = xyz[surface, 2] - height
    margin = surface_margin(dz, tolerance)
    raised = surface[(dz > margin) & (dz <= reach)]
    # Only the standing points within reach of the surface's top layer can be a contact's nearest.
    standing = standing[xyz[standing, 2] - height <= 2 * reach]
    if len(standing) == 0:
        return Contacts.empty()
    distance, nearest = cKDTree(xyz[standing]).query(xyz[raised], distance_upper_bound=reach)
    found = np.isfinite(distance)
    raised, above = raised[found], standing[nearest[found]]
    # The feet: the raised points and the standing layer just over them.
    lowest = standing[xyz[standing, 2] - height <= reach]
    under, over = _under_feet(
        xyz, surface[(dz > MIN_LIFT) & (dz <= margin)], np.r_[raised, lowest], np.r_[above, lowest], reach
    )
    return Contacts(np.r_[raised, under], np.r_[above, over])


def _under_feet(
    xyz: np.ndarray, low: np.ndarray, feet: np.ndarray, owner: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """The points of ``low`` inside the x/y outline of a foot, and the standing point each goes with.

    ``feet`` are the lowest points of what stands; ``owner[i]`` is the standing point ``feet[i]``
    goes with (itself, or a raised contact's nearest). A foot is a cluster of the feet thinned to
    :data:`FOOT_PITCH`, joined within :data:`FOOT_GAP`; a point inside its convex hull goes with
    the owner of its nearest thinned point of that foot, when that is within ``reach`` (a hull
    as large as a room holds the floor between things, not under them).
    """
    none = np.zeros(0, dtype=np.int64)
    if len(low) == 0 or len(feet) < 4:
        return none, none
    _, first = np.unique(np.floor(xyz[feet] / FOOT_PITCH).astype(np.int64), axis=0, return_index=True)
    feet, owner = feet[first], owner[first]
    cluster = point_clusters(xyz[feet], FOOT_GAP)
    low_tree = cKDTree(xyz[low, :2])
    taken = np.full(len(low), -1, dtype=np.int64)
    order = np.argsort(cluster, kind="stable")
    for members in np.split(order, np.flatnonzero(np.diff(cluster[order])) + 1):
        if len(members) < 4:  # fewer points outline no area to speak of
            continue
        foot = xyz[feet[members], :2]
        lo, hi = foot.min(axis=0), foot.max(axis=0)
        inside = np.asarray(
            low_tree.query_ball_point((lo + hi) / 2, float((hi - lo).max()) / 2, p=np.inf), dtype=np.int64
        )
        inside = inside[taken[inside] < 0]
        if len(inside) == 0:
            continue
        try:
            hull = Delaunay(foot)
        except QhullError:  # a foot seen as a line has no inside
            continue
        inside = inside[hull.find_simplex(xyz[low[inside], :2]) >= 0]
        distance, nearest = cKDTree(xyz[feet[members]]).query(xyz[low[inside]], distance_upper_bound=reach)
        near = np.isfinite(distance)
        taken[inside[near]] = owner[members[nearest[near]]]
    return low[taken >= 0], taken[taken >= 0]
