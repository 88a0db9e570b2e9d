"""Planes: RANSAC fitting, the ground plane, and levelling a scene so the ground is z = 0."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from scenelabel.errors import InvalidInputError
from scenelabel.types import PointCloud

# Hypotheses are scored on at most this many points (drawn once per fit); the winner is then
# re-scored on all points. 20 000 points estimate an inlier ratio to about +/- 0.7 %.
_SCORE_SAMPLE = 20000
_HYPOTHESES_PER_BATCH = 128
_LOCAL_NEIGHBOURS = 64
_REFITS = 5
# Stop early once a better plane would have been drawn with this probability (Fischler-Bolles).
_CONFIDENCE = 0.999
# Cells (metres) of a plane's footprint, in which what lies under it is counted (_held_up), and
# how many inlier distances under it that is: a noisy floor's points lie within two.
_FOOTPRINT_CELL = 0.05
_HELD_DEPTH = 3.0


class NoPlaneFoundError(InvalidInputError):
    """No plane with enough inliers (and within the allowed tilt) exists in the points."""


@dataclass
class Plane:
    """The plane ``normal . x + offset = 0``.

    Parameters
    ----------
    normal : ndarray, shape (3,)
        Unit normal (normalised on construction); its side is the plane's positive side.
    offset : float
        Metres: minus the signed distance of the plane from the origin along ``normal``.
    """

    normal: np.ndarray
    offset: float

    def __post_init__(self) -> None:
        normal = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        norm = np.linalg.norm(normal)
        if normal.shape != (3,) or not np.isfinite(norm) or norm == 0:
            raise InvalidInputError(f"a plane needs a non-zero finite 3-vector normal, got {normal.tolist()}")
        self.normal = normal / norm
        self.offset = float(self.offset) / norm

    def distance(self, xyz: np.ndarray) -> np.ndarray:
        """Signed distances in metres, shape (N,), positive on the normal's side."""
        return np.asarray(xyz, dtype=np.float64).reshape(-1, 3) @ self.normal + self.offset

    def flipped(self) -> "Plane":
        """The same plane with the opposite normal."""
        return Plane(-self.normal, -self.offset)


def _unit(vector: Sequence[float], name: str) -> np.ndarray:
    vector = np.asarray(vector, dtype=np.float64).reshape(-1)
    norm = np.linalg.norm(vector)
    if vector.shape != (3,) or not np.isfinite(norm) or norm == 0:
        raise InvalidInputError(f"{name} must be a non-zero finite 3-vector, got {vector.tolist()}")
    return vector / norm


def _least_squares_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares plane (normal, offset) through points, shape (M, 3), M >= 3."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    _, vectors = np.linalg.eigh(centred.T @ centred)
    normal = vectors[:, 0]
    return normal, -float(normal @ centroid)


def fit_plane_ransac(
    xyz: np.ndarray,
    *,
    distance_threshold: float = 0.02,
    max_iterations: int = 1000,
    min_inliers: int = 3,
    axis: Sequence[float] | None = None,
    max_angle_deg: float | None = None,
    random_state: int | np.random.Generator | None = None,
) -> tuple[Plane, np.ndarray]:
    """The plane with the most points within ``distance_threshold``, by RANSAC.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3)
        Points in metres; non-finite rows are ignored (never inliers).
    distance_threshold : float, default 0.02
        Inlier distance in metres (2 cm, PCL's usual table-top setting).
    max_iterations : int, default 1000
        Most three-point hypotheses drawn; fewer when the adaptive stopping rule is met.
    min_inliers : int, default 3
        Fewest inliers the result may have.
    axis : sequence of 3 float, optional
        Only planes whose normal is within ``max_angle_deg`` of this direction are accepted;
        the result's normal then points along ``axis`` (``normal . axis > 0``).
    max_angle_deg : float, optional
        Allowed tilt of the normal from ``axis``; 10 degrees when ``axis`` is given alone.
    random_state : int, Generator or None
        Seed for the hypotheses.

    Returns
    -------
    plane : Plane
        Refitted by total least squares on the inliers; without ``axis`` its normal has
        ``n_z >= 0``.
    inliers : ndarray, shape (N,), bool
        Points within ``distance_threshold`` of the refitted plane.

    Raises
    ------
    NoPlaneFoundError
        When no accepted plane has ``min_inliers`` inliers.

    Notes
    -----
    Hypotheses are drawn and scored in vectorised batches of 128 on a fixed random subset of at
    most 20 000 points; only the winner is scored on every point. This keeps a fit on a million
    points at a few tenths of a second, at the price of an inlier-count estimate whose error
    is well below one percent of the points. Every other hypothesis is a local triple (the
    second and third points among the first one's 64 nearest sample points), which finds a
    plane holding a few percent of the points far more often than uniform triples (probability
    about w instead of w^3); the winner is then refitted on its inliers while that gains
    inliers (up to 5 times, as in LO-RANSAC), which repairs the tilt of a local triple.
    """
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InvalidInputError(f"points must have shape (N, 3), got {xyz.shape}")
    if not distance_threshold > 0:
        raise InvalidInputError(f"distance_threshold must be positive metres, got {distance_threshold}")
    if max_iterations < 1:
        raise InvalidInputError(f"max_iterations must be at least 1, got {max_iterations}")
    axis_unit = None if axis is None else _unit(axis, "axis")
    if max_angle_deg is not None and axis_unit is None:
        raise InvalidInputError("max_angle_deg needs an axis")
    min_cos = np.cos(np.radians(10.0 if max_angle_deg is None else max_angle_deg))
    rng = np.random.default_rng(random_state)
    finite = np.flatnonzero(np.isfinite(xyz).all(axis=1))
    if len(finite) < max(3, min_inliers):
        raise NoPlaneFoundError(f"a plane needs at least {max(3, min_inliers)} finite points, got {len(finite)}")
    points = xyz[finite].astype(np.float64)
    sample = points if len(points) <= _SCORE_SAMPLE else points[rng.choice(len(points), _SCORE_SAMPLE, replace=False)]
    # Local triples: the second and third points among the first one's nearest sample points,
    # so a plane holding a few percent of the points is still drawn often.
    local = min(_LOCAL_NEIGHBOURS, len(sample))
    tree = cKDTree(sample)

    best_count, best = -1, None
    drawn, needed = 0, max_iterations
    while drawn < min(max_iterations, needed):
        batch = min(_HYPOTHESES_PER_BATCH, max_iterations - drawn)
        drawn += batch
        first = rng.integers(0, len(sample), batch)
        others = rng.integers(0, len(sample), (2, batch))
        is_local = np.arange(batch) % 2 == 1  # every other hypothesis
        _, near = tree.query(sample[first[is_local]], k=local)
        near = near.reshape(-1, local)
        picks = rng.integers(1 if local > 1 else 0, local, (2, len(near)))
        others[:, is_local] = np.take_along_axis(near, picks.T, axis=1).T
        a, b, c = sample[first], sample[others[0]], sample[others[1]]
        normals = np.cross(b - a, c - a)
        norms = np.linalg.norm(normals, axis=1)
        keep = norms > 1e-12
        normals = normals[keep] / norms[keep, None]
        a = a[keep]
        if axis_unit is not None:
            normals *= np.sign(normals @ axis_unit + 1e-300)[:, None]
            upright = normals @ axis_unit >= min_cos
            normals, a = normals[upright], a[upright]
        if len(normals) == 0:
            continue
        offsets = -np.einsum("ij,ij->i", normals, a)
        counts = (np.abs(sample @ normals.T + offsets) <= distance_threshold).sum(axis=0)
        top = int(np.argmax(counts))
        if counts[top] > best_count:
            best_count, best = int(counts[top]), (normals[top], offsets[top])
            ratio = best_count / len(sample)
            if ratio >= 1:
                needed = 0
            elif ratio > 0:
                needed = int(np.ceil(np.log(1 - _CONFIDENCE) / np.log1p(-(ratio**3))))
    if best is None:
        raise NoPlaneFoundError(f"no plane within {np.degrees(np.arccos(min_cos)):.1f} degrees of the axis was found")

    normal, offset = best
    inliers = np.abs(points @ normal + offset) <= distance_threshold
    # Local optimisation (Chum et al.'s LO-RANSAC): refit on the inliers while that gains some.
    for _ in range(_REFITS):
        if inliers.sum() < 3:
            break
        refit_normal, refit_offset = _least_squares_plane(points[inliers])
        refit = np.abs(points @ refit_normal + refit_offset) <= distance_threshold
        if refit.sum() < inliers.sum():
            break
        grew = refit.sum() > inliers.sum()
        normal, offset, inliers = refit_normal, refit_offset, refit
        if not grew:
            break
    count = int(inliers.sum())
    if count < min_inliers:
        raise NoPlaneFoundError(f"the best plane has {count} inliers, fewer than the {min_inliers} required")
    plane = Plane(normal, offset)
    if (plane.normal @ (axis_unit if axis_unit is not None else np.array([0.0, 0.0, 1.0]))) < 0:
        plane = plane.flipped()
    mask = np.zeros(len(xyz), dtype=bool)
    mask[finite[inliers]] = True
    return plane, mask


def find_ground_plane(
    cloud: PointCloud | np.ndarray,
    *,
    up_hint: Sequence[float] = (0.0, 0.0, 1.0),
    distance_threshold: float = 0.02,
    max_angle_deg: float = 30.0,
    min_fraction: float = 0.05,
    max_planes: int = 4,
    max_below: float = 0.05,
    max_held: float = 0.01,
    max_iterations: int = 1000,
    random_state: int | np.random.Generator | None = None,
) -> tuple[Plane, np.ndarray]:
    """The ground: the lowest large plane roughly perpendicular to ``up_hint``, with nothing much under it.

    Parameters
    ----------
    cloud : PointCloud or ndarray, shape (N, 3)
        The scene, metres.
    up_hint : sequence of 3 float, default +z
        Roughly which way is up (for a Kinect camera frame, about ``(0, -1, 0)``).
    distance_threshold : float, default 0.02
        Inlier distance in metres.
    max_angle_deg : float, default 30
        Most tilt of the ground's normal from ``up_hint``.
    min_fraction : float, default 0.05
        A candidate plane must hold at least this fraction of the finite points.
    max_planes : int, default 4
        Most horizontal candidate planes extracted.
    max_below : float, default 0.05
        A candidate with more than this fraction of the finite points lying more than five
        ``distance_threshold`` under it is not the ground: a floor has nothing under it but its
        noise, where the seats and table tops of a scan without its floor have chairs' and
        tables' legs.
    max_held : float, default 0.01
        Nor is a candidate with more points under it (three ``distance_threshold`` or more),
        within its own footprint, than this fraction of its inliers: a table top, with its legs
        under it, in a scan without the floor, where the top and its legs are most of the points.
    max_iterations, random_state
        As in :func:`fit_plane_ransac`.

    Returns
    -------
    plane : Plane
        Normal pointing up (``normal . up_hint > 0``).
    inliers : ndarray, shape (N,), bool
        Points within ``distance_threshold`` of the ground.

    Notes
    -----
    Heuristic: planes tilted at most ``max_angle_deg`` from ``up_hint`` are peeled off the
    cloud one after another by constrained RANSAC (removing each one's points within twice the
    threshold, so a noisy floor does not come back as a parallel twin), while they hold at
    least ``min_fraction`` of the points; of these candidates, those with little under them
    (``max_below``, ``max_held``), the one whose inliers have the lowest median height along
    ``up_hint`` is the ground. In a room this is the floor below table tops; in a table-top scan with no floor
    in view it is the table; a room scanned without its floor has none.
    """
    xyz = cloud.xyz if isinstance(cloud, PointCloud) else np.asarray(cloud)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InvalidInputError(f"points must have shape (N, 3), got {xyz.shape}")
    up = _unit(up_hint, "up_hint")
    finite = np.isfinite(xyz).all(axis=1)
    min_points = max(3, int(np.ceil(min_fraction * finite.sum())))
    rng = np.random.default_rng(random_state)
    remaining = np.flatnonzero(finite)
    finite_xyz = xyz[finite]
    candidates: list[tuple[float, Plane]] = []
    for _ in range(max_planes):
        if len(remaining) < min_points:
            break
        try:
            plane, inliers = fit_plane_ransac(
                xyz[remaining],
                distance_threshold=distance_threshold,
                max_iterations=max_iterations,
                min_inliers=min_points,
                axis=up,
                max_angle_deg=max_angle_deg,
                random_state=rng,
            )
        except NoPlaneFoundError:
            break
        depth = plane.distance(finite_xyz)
        on = xyz[remaining[inliers]]
        held = _held_up(on, finite_xyz[depth < -_HELD_DEPTH * distance_threshold], plane)
        if (depth < -5 * distance_threshold).mean() <= max_below and held <= max_held * len(on):
            candidates.append((float(np.median(on @ up)), plane))
        remaining = remaining[np.abs(plane.distance(xyz[remaining])) > 2 * distance_threshold]
    if not candidates:
        raise NoPlaneFoundError(
            f"no plane within {max_angle_deg} degrees of up {up.round(3).tolist()} holds "
            f"{min_fraction:.0%} of the points with at most {max_below:.0%} of them under it "
            f"and at most {max_held:.0%} of its own under its footprint"
        )
    ground = min(candidates, key=lambda c: c[0])[1]
    with np.errstate(invalid="ignore"):
        mask = np.abs(ground.distance(xyz)) <= distance_threshold
    return ground, mask


def _held_up(on: np.ndarray, under: np.ndarray, plane: Plane) -> int:
    """How many of the points ``under`` a plane lie within the footprint of its points ``on``: in
    the :data:`_FOOTPRINT_CELL` cells of the plane that they occupy."""
    if len(under) == 0:
        return 0
    normal = plane.normal
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    basis = np.stack([u / np.linalg.norm(u), np.cross(normal, u / np.linalg.norm(u))], axis=1)
    cells_on = np.floor(on @ basis / _FOOTPRINT_CELL).astype(np.int64)
    cells_under = np.floor(under @ basis / _FOOTPRINT_CELL).astype(np.int64)
    lo = np.minimum(cells_on.min(axis=0), cells_under.min(axis=0))
    shape = np.maximum(cells_on.max(axis=0), cells_under.max(axis=0)) - lo + 1
    occupied = np.zeros(int(np.prod(shape)), dtype=bool)
    occupied[np.ravel_multi_index((cells_on - lo).T, shape)] = True
    return int(occupied[np.ravel_multi_index((cells_under - lo).T, shape)].sum())


def level_transform(plane: Plane, *, up_hint: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """The rigid 4 x 4 transform that turns ``plane`` into z = 0 with its upper side toward +z.

    The normal is first flipped, if needed, to point along ``up_hint``; the rotation is the
    smallest one taking it to +z (so headings are disturbed as little as possible), and the
    translation is along z only.
    """
    normal, offset = plane.normal, plane.offset
    if normal @ _unit(up_hint, "up_hint") < 0:
        normal, offset = -normal, -offset
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(normal, z)
    sin, cos = np.linalg.norm(axis), float(normal @ z)
    if sin < 1e-12:
        rotation = np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        skew = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rotation = np.eye(3) + skew + skew @ skew * ((1 - cos) / sin**2)
    transform = np.eye(4)
    transform[:3, :3] = rotation
    # A plane point x has normal . x = -offset, i.e. height -offset after the rotation.
    transform[2, 3] = offset
    return transform


def transform_cloud(cloud: PointCloud, transform: np.ndarray) -> PointCloud:
    """Apply a 4 x 4 affine transform to points, normals and the viewpoint.

    Normals go through the inverse transpose of the linear part and are renormalised, so they
    stay normal under any transform with a positive determinant (rotations just rotate them). ``xyz`` keeps
    its dtype; every other field is kept.
    """
    transform = np.asarray(transform, dtype=np.float64)
    if transform.shape != (4, 4) or not np.isfinite(transform).all():
        raise InvalidInputError(f"a transform must be a finite 4 x 4 matrix, got shape {transform.shape}")
    if not np.allclose(transform[3], [0, 0, 0, 1]):
        raise InvalidInputError(f"a transform's last row must be 0 0 0 1, got {transform[3].tolist()}")
    linear, shift = transform[:3, :3], transform[:3, 3]
    if not np.linalg.det(linear) > 1e-12:
        raise InvalidInputError("a transform's 3 x 3 part must be invertible and keep handedness (det > 0)")
    xyz = (cloud.xyz.astype(np.float64) @ linear.T + shift).astype(cloud.xyz.dtype)
    normals = None
    if cloud.normals is not None:
        normals = cloud.normals.astype(np.float64) @ np.linalg.inv(linear)
        with np.errstate(invalid="ignore", divide="ignore"):
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    viewpoint = None
    if cloud.viewpoint is not None:
        viewpoint = np.asarray(cloud.viewpoint, dtype=np.float64).copy()
        viewpoint[:3] = linear @ viewpoint[:3] + shift
        w, x, y, z = viewpoint[3:7]
        # from_matrix takes the nearest rotation when the linear part also scales.
        turned = Rotation.from_matrix(linear) * Rotation.from_quat([x, y, z, w])
        qx, qy, qz, qw = turned.as_quat()
        viewpoint[3:7] = [qw, qx, qy, qz]
    return replace(cloud, xyz=xyz, normals=normals, viewpoint=viewpoint, fields=dict(cloud.fields))
