"""Surface normals by principal component analysis of each point's neighbourhood.

Two ways to find the neighbourhood, behind one front door, :func:`surface_normals`: the ``k``
nearest points (a k-d tree, any cloud: :func:`estimate_normals`) or, for an organised cloud
(an image of points, as a Kinect frame), the pixels around each pixel
(:func:`estimate_normals_organized`), which needs no tree.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable, Sequence

import numpy as np
from scipy.ndimage import uniform_filter
from scipy.spatial import cKDTree

from scenelabel.errors import InvalidInputError
from scenelabel.types import PointCloud

SCENE_NORMALS_K = 20
"""Neighbours of the normals the scene labeller estimates, and of those of its training windows."""

SCENE_NORMALS_SPACING = 0.005
"""Metres: the labeller and its training windows estimate normals on one point per cell of this
grid, so that the neighbourhood spans about the same surface whatever the scan's density."""

HORIZONTAL_COS = float(np.cos(np.radians(20.0)))
"""A surface whose normal lies within 20 degrees of vertical counts as horizontal."""

# Points per batch of covariance + eigen-decomposition: bounds the (chunk, k, 3) neighbour
# array to a few tens of MB at k = 30.
_CHUNK = 1 << 16
# The coordinate products of a covariance matrix's upper triangle.
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def estimate_normals(
    xyz: np.ndarray,
    *,
    k: int = 30,
    radius: float | None = None,
    viewpoint: np.ndarray | None = None,
    view_origins: np.ndarray | None = None,
    spacing: float | None = None,
    workers: int = -1,
) -> np.ndarray:
    """Unit normals from the smallest principal axis of each point's neighbourhood.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3)
        Points in metres; NaN / inf rows are ignored and get NaN normals.
    k : int, default 30
        Neighbours per point (the point itself included).
    radius : float, optional
        Metres. When given, only those of the ``k`` nearest neighbours within ``radius`` are
        used (a hybrid search, as Open3D's ``KDTreeSearchParamHybrid``).
    viewpoint : ndarray, shape (3,), optional
        Sensor position: every normal is flipped to face it.
    view_origins : ndarray, shape (N, 3), optional
        Per-point sensor positions (a fused cloud remembers which camera saw each point).
    spacing : float, optional
        Metres. When given, the neighbourhoods are taken among one point per cell of a grid of
        this pitch and every point gets its cell's normal: the ``k`` neighbours then span the
        same surface in a dense stride-1 capture as in a sparse one, and a dense cloud costs
        little more than a sparse one.
    workers : int, default -1
        Threads for the k-d tree query (-1: all cores).

    Returns
    -------
    ndarray, shape (N, 3), float32
        Unit normals; NaN for non-finite points and for points with fewer than 3 neighbours.

    Notes
    -----
    Without a viewpoint, normals are flipped to point toward +z (``n_z >= 0``), which is the
    outward side of floors and table tops in a levelled scene; walls keep an arbitrary side.
    The covariance is taken about the neighbourhood mean in float64 and the smallest
    eigenvector comes from one batched ``numpy.linalg.eigh`` per chunk.
    """
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InvalidInputError(f"points must have shape (N, 3), got {xyz.shape}")
    if int(k) != k or k < 3:
        raise InvalidInputError(f"k must be an integer >= 3 neighbours, got {k}")
    if radius is not None and not radius > 0:
        raise InvalidInputError(f"radius must be positive metres, got {radius}")
    if viewpoint is not None and view_origins is not None:
        raise InvalidInputError("give at most one of viewpoint and view_origins")
    n = len(xyz)
    normals = np.full((n, 3), np.nan, dtype=np.float32)
    finite = np.flatnonzero(np.isfinite(xyz).all(axis=1))
    if len(finite) < 3:
        return normals
    if spacing is not None and not spacing > 0:
        raise InvalidInputError(f"spacing must be positive metres, got {spacing}")
    pts = xyz[finite].astype(np.float64)
    toward = _orientation_targets(n, viewpoint, view_origins)
    if spacing is None:
        found = _knn_normals(pts, np.arange(len(pts)), k, radius, workers)
    else:
        cells = np.floor((pts - pts.min(axis=0)) / spacing).astype(np.int64)
        _, first, cell_of = np.unique(cells, axis=0, return_index=True, return_inverse=True)
        kept = pts[first]
        found = _knn_normals(kept, np.arange(len(kept)), k, radius, workers)[cell_of.reshape(-1)]
    normals[finite] = _oriented(found, pts, None if toward is None else toward[finite])
    return normals


def _knn_normals(pts: np.ndarray, rows: np.ndarray, k: int, radius: float | None, workers: int) -> np.ndarray:
    """Unoriented PCA normals, shape (len(rows), 3) float64, of ``pts[rows]`` over their ``k``
    nearest neighbours among all of ``pts`` (finite, float64); NaN with fewer than 3."""
    tree = cKDTree(pts)
    k = int(min(k, len(pts)))
    upper = np.inf if radius is None else float(radius)
    out = np.full((len(rows), 3), np.nan)
    for start in range(0, len(rows), _CHUNK):
        query = pts[rows[start : start + _CHUNK]]
        dist, index = tree.query(query, k=k, distance_upper_bound=upper, workers=workers)
        valid = np.isfinite(dist)  # missing neighbours (beyond radius) have index == len(pts)
        counts = valid.sum(axis=1)
        if counts.min() == k:
            neighbours = pts[index]
            centred = neighbours - neighbours.mean(axis=1, keepdims=True)
        else:
            neighbours = pts[np.where(valid, index, 0)]
            weights = valid[:, :, None].astype(np.float64)
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = (neighbours * weights).sum(axis=1) / counts[:, None]
            centred = (neighbours - mean[:, None, :]) * weights
        cov = centred.transpose(0, 2, 1) @ centred
        ok = counts >= 3
        chunk = out[start : start + _CHUNK]
        if ok.any():
            _, vectors = np.linalg.eigh(cov[ok])
            chunk[ok] = vectors[:, :, 0]  # eigh sorts eigenvalues ascending
    return out


def _oriented(normals: np.ndarray, pts: np.ndarray, toward: np.ndarray | None) -> np.ndarray:
    """``normals`` flipped to face ``toward`` (per-point positions), or +z when None."""
    facing = normals[:, 2] if toward is None else np.einsum("ij,ij->i", normals, toward - pts)
    normals = normals.copy()
    normals[facing < 0] *= -1
    return normals


def estimate_normals_organized(
    xyz: np.ndarray,
    pixels: np.ndarray,
    image_shape: Sequence[int],
    *,
    k: int = 30,
    viewpoint: np.ndarray | None = None,
    depth_change_factor: float = 0.02,
    workers: int = -1,
) -> np.ndarray:
    """Unit normals of an organised cloud from the pixels around each point, without a k-d tree.

    Each point's covariance is taken over the valid pixels of a square window about its pixel
    (side ``s``, the smallest odd side with ``s * s >= k``), from box-filtered sums of the
    coordinates and their products, as PCL's ``IntegralImageNormalEstimation`` does with
    integral images. Windows that reach across a depth discontinuity (neighbouring pixels whose
    ranges differ by more than ``depth_change_factor`` times the range) or an invalid pixel
    would mix two surfaces; their points, and those with fewer than 3 valid pixels, take the
    k-nearest-neighbour normals of :func:`estimate_normals` instead.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3)
        Finite points in metres (any frame).
    pixels : ndarray, shape (N,), int
        Each point's pixel, as a row-major index into the image (``row * width + col``).
    image_shape : (int, int)
        ``(height, width)`` of the image.
    k : int, default 30
        About the number of neighbours per point (window pixels; k-d tree neighbours where
        the window falls back).
    viewpoint : ndarray, shape (3,), optional
        Sensor position, in the frame of ``xyz``: every normal is flipped to face it, and the
        ranges of the discontinuity test are measured from it. Without it normals face +z and
        ranges are measured from the origin (where an organised cloud's camera sits in its
        own frame).
    depth_change_factor : float, default 0.02
        Relative range step that counts as a discontinuity (PCL's default, 2 %).
    workers : int, default -1
        Threads for the k-d tree of the fallback points.

    Returns
    -------
    ndarray, shape (N, 3), float32

    Notes
    -----
    ``benchmarks/label_frame.py`` prints the time of both estimators in the whole ``label``
    command on an mOSD frame, and how many points fell back to the k-d tree.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    pixels = np.asarray(pixels, dtype=np.int64)
    height, width = (int(v) for v in image_shape)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or pixels.shape != (len(xyz),):
        raise InvalidInputError(f"points must have shape (N, 3) and pixels (N,), got {xyz.shape} and {pixels.shape}")
    if not np.isfinite(xyz).all():
        raise InvalidInputError("organised normals take the finite points only, each with its pixel")
    if len(pixels) and (
        pixels.min() < 0
        or pixels.max() >= height * width
        or np.count_nonzero(np.bincount(pixels, minlength=height * width) > 1)
    ):
        raise InvalidInputError(f"pixels must be distinct indices into a {height} x {width} image")
    if int(k) != k or k < 3:
        raise InvalidInputError(f"k must be an integer >= 3 neighbours, got {k}")
    n = len(xyz)
    if n < 3:
        return np.full((n, 3), np.nan, dtype=np.float32)
    sensor = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)
    side = int(np.ceil(np.sqrt(k)))
    side += 1 - side % 2

    # Planes of the image: validity, the coordinates about their mean (so the products keep
    # precision) and their six products, box-filtered together.
    centre = xyz.mean(axis=0)
    local = xyz - centre
    planes = np.zeros((10, height * width))
    planes[0, pixels] = 1.0
    planes[1:4, pixels] = local.T
    planes[4:, pixels] = np.stack([local[:, a] * local[:, b] for a, b in _PAIRS])
    sums = uniform_filter(planes.reshape(10, height, width), size=(1, side, side), mode="constant")
    sums = sums.reshape(10, -1)[:, pixels]  # means over the window (the box filter divides by side^2)
    count = sums[0] * side * side
    mean = sums[1:4] / np.maximum(sums[0], 1e-12)
    second = sums[4:] / np.maximum(sums[0], 1e-12)
    cov = np.empty((n, 3, 3))
    for (a, b), m in zip(_PAIRS, second):
        cov[:, a, b] = cov[:, b, a] = m - mean[a] * mean[b]

    # Pixels whose window meets an edge: a valid pixel beside an invalid one, or a range step.
    rng_ = np.full(height * width, np.nan)
    rng_[pixels] = np.linalg.norm(xyz - sensor, axis=1)
    rng_ = rng_.reshape(height, width)
    edge = np.zeros((height, width), dtype=bool)
    with np.errstate(invalid="ignore"):
        for axis in (0, 1):
            a, b = (rng_[:-1], rng_[1:]) if axis == 0 else (rng_[:, :-1], rng_[:, 1:])
            step = ~(np.abs(a - b) <= depth_change_factor * np.fmin(a, b))  # NaN beside a value: an edge
            step &= np.isfinite(a) | np.isfinite(b)
            if axis == 0:
                edge[:-1] |= step
                edge[1:] |= step
            else:
                edge[:, :-1] |= step
                edge[:, 1:] |= step
    near_edge = uniform_filter(edge.astype(np.float32), size=side, mode="constant").ravel()[pixels] > 0
    fallback = near_edge | (count < 3 - 1e-6)

    normals = np.full((n, 3), np.nan)
    inner = np.flatnonzero(~fallback)
    normals[inner] = _smallest_eigenvectors(cov[inner])
    rows = np.flatnonzero(fallback)
    if len(rows):
        # A point's k nearest neighbours lie a few pixels from it in the image (nearby in 3D is
        # nearby on screen), so the tree need only hold the points within 2 windows of these.
        marked = np.zeros(height * width, dtype=np.float32)
        marked[pixels[rows]] = 1.0
        band = uniform_filter(marked.reshape(height, width), size=4 * side + 1, mode="constant").ravel()[pixels] > 0
        members = np.flatnonzero(band)  # ascending, and holds every fallback row
        normals[rows] = _knn_normals(xyz[members], np.searchsorted(members, rows), k, None, workers)
    toward = None if viewpoint is None else np.broadcast_to(sensor, (n, 3))
    return _oriented(normals, xyz, toward).astype(np.float32)


def _smallest_eigenvectors(cov: np.ndarray) -> np.ndarray:
    """Unit eigenvectors, shape (M, 3), of the smallest eigenvalue of symmetric 3 x 3 matrices.

    In closed form (the trigonometric solution of the characteristic cubic, then the largest
    cross product of two rows of ``cov - lambda I``), which is quicker than a batched
    ``numpy.linalg.eigh`` and agrees with it to 1e-5 degrees on planar patches. NaN for
    isotropic matrices, which define no normal.
    """
    a = cov
    q = np.trace(a, axis1=1, axis2=2) / 3
    p1 = a[:, 0, 1] ** 2 + a[:, 0, 2] ** 2 + a[:, 1, 2] ** 2
    p2 = (a[:, 0, 0] - q) ** 2 + (a[:, 1, 1] - q) ** 2 + (a[:, 2, 2] - q) ** 2 + 2 * p1
    p = np.sqrt(p2 / 6)
    with np.errstate(invalid="ignore", divide="ignore"):
        b = (a - q[:, None, None] * np.eye(3)) / p[:, None, None]
        r = np.clip(np.linalg.det(b) / 2, -1.0, 1.0)
        smallest = q + 2 * p * np.cos(np.arccos(r) / 3 + 2 * np.pi / 3)
        shifted = a - smallest[:, None, None] * np.eye(3)
        crosses = np.stack(
            [
                np.cross(shifted[:, 0], shifted[:, 1]),
                np.cross(shifted[:, 0], shifted[:, 2]),
                np.cross(shifted[:, 1], shifted[:, 2]),
            ],
            axis=1,
        )
        lengths = np.linalg.norm(crosses, axis=2)
        best = np.argmax(lengths, axis=1)
        rows = np.arange(len(a))
        return crosses[rows, best] / lengths[rows, best, None]


def surface_normals(
    xyz: np.ndarray,
    *,
    method: str = "auto",
    pixels: np.ndarray | None = None,
    image_shape: Sequence[int] | None = None,
    k: int = 30,
    viewpoint: np.ndarray | None = None,
    spacing: float | None = None,
) -> np.ndarray:
    """Unit normals by the estimator of ``method``; the front door of this module.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3)
        Points in metres.
    method : {"auto", "knn", "image"}
        ``"knn"``: :func:`estimate_normals` (k nearest neighbours, any cloud; NaN rows get NaN);
        ``"image"``: :func:`estimate_normals_organized` (needs ``pixels`` and ``image_shape``,
        finite points); ``"auto"``: ``"image"`` when ``pixels`` and ``image_shape`` are given,
        else ``"knn"``.
    pixels : ndarray, shape (N,), int, optional
        Row-major pixel index of each point of an organised cloud.
    image_shape : (int, int), optional
        ``(height, width)`` of that image.
    k : int, default 30
    viewpoint : ndarray, shape (3,), optional
        Sensor position: normals face it.
    spacing : float, optional
        The ``"knn"`` estimator's grid (see :func:`estimate_normals`); the image estimator's
        neighbourhoods are pixels already.

    Returns
    -------
    ndarray, shape (N, 3), float32
    """
    organised = pixels is not None and image_shape is not None
    if method == "auto":
        method = "image" if organised else "knn"
    if method not in NORMAL_ESTIMATORS:
        raise InvalidInputError(
            f"unknown normal estimator {method!r}; estimators are auto, {', '.join(NORMAL_ESTIMATORS)}"
        )
    if method == "image" and not organised:
        raise InvalidInputError("image-space normals need each point's pixel and the image shape (an organised cloud)")
    return NORMAL_ESTIMATORS[method](
        xyz, k=k, viewpoint=viewpoint, pixels=pixels, image_shape=image_shape, spacing=spacing
    )


def orient_outward(xyz: np.ndarray, normals: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Normals turned to point away from ``reference``; those of horizontal surfaces point up.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3)
        Points, in a frame with +z up.
    normals : ndarray, shape (N, 3)
        Unit normals of any sign (NaN rows stay NaN).
    reference : ndarray, shape (3,)
        A point inside or below the object, such as the bottom centre of a classifier window.

    Returns
    -------
    ndarray, shape (N, 3), float32

    Notes
    -----
    A scan without its sensor positions gives normals whose sign is arbitrary wherever the
    surface is not horizontal, and a voxel's mean normal then cancels to nothing. This rule
    needs no sensor: it depends on the geometry and the reference alone, so training windows
    and labelled windows get the same signs whatever made their normals. It is outward for
    convex objects; inner walls (a bowl's, a mug's) point outward too, unlike a sensor's view.
    """
    normals = np.asarray(normals, dtype=np.float32)
    away = np.asarray(xyz, dtype=np.float64) - np.asarray(reference, dtype=np.float64).reshape(1, 3)
    facing = np.einsum("ij,ij->i", normals.astype(np.float64), away)
    flat = np.abs(normals[:, 2]) >= HORIZONTAL_COS
    flip = np.where(flat, normals[:, 2] < 0, facing < 0)
    return np.where(flip[:, None], -normals, normals)


def _orientation_targets(n: int, viewpoint, view_origins) -> np.ndarray | None:
    """Per-point positions the normals must face, shape (N, 3), or None for +z."""
    if viewpoint is not None:
        viewpoint = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
        if viewpoint.shape != (3,) or not np.isfinite(viewpoint).all():
            raise InvalidInputError(f"viewpoint must be a finite 3-vector, got {viewpoint.tolist()}")
        return np.broadcast_to(viewpoint, (n, 3))
    if view_origins is not None:
        view_origins = np.asarray(view_origins, dtype=np.float64)
        if view_origins.shape != (n, 3):
            raise InvalidInputError(f"view_origins must have shape ({n}, 3), got {view_origins.shape}")
        return view_origins
    return None


def with_normals(cloud: PointCloud, **kwargs) -> PointCloud:
    """A copy of ``cloud`` with ``normals`` filled by :func:`estimate_normals`.

    Keyword arguments go to :func:`estimate_normals`. Unless ``viewpoint`` or ``view_origins``
    is given, normals face the sensor position of ``cloud.viewpoint`` when the cloud has one.
    """
    if cloud.viewpoint is not None and "viewpoint" not in kwargs and "view_origins" not in kwargs:
        kwargs["viewpoint"] = np.asarray(cloud.viewpoint, dtype=np.float64).reshape(-1)[:3]
    return replace(cloud, normals=estimate_normals(cloud.xyz, **kwargs), fields=dict(cloud.fields))


# Estimator name -> function(xyz, *, k, viewpoint, pixels, image_shape, spacing), for surface_normals.
NORMAL_ESTIMATORS: dict[str, Callable[..., np.ndarray]] = {
    "knn": lambda xyz, *, k, viewpoint, pixels, image_shape, spacing: estimate_normals(
        xyz, k=k, viewpoint=viewpoint, spacing=spacing
    ),
    "image": lambda xyz, *, k, viewpoint, pixels, image_shape, spacing: estimate_normals_organized(
        xyz, pixels, image_shape, k=k, viewpoint=viewpoint
    ),
}
