"""Surface normals by principal component analysis of each point's neighbourhood."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from scenelabel.errors import InvalidInputError
from scenelabel.types import PointCloud

SCENE_NORMALS_K = 20
"""Neighbours of the normals the scene labeller estimates, and of those of its training windows."""

HORIZONTAL_COS = float(np.cos(np.radians(20.0)))
"""A surface whose normal lies within 20 degrees of vertical counts as horizontal."""

# Points per batch of covariance + eigen-decomposition: bounds the (chunk, k, 3) neighbour
# array to a few tens of MB at k = 30.
_CHUNK = 1 << 16


def estimate_normals(
    xyz: np.ndarray,
    *,
    k: int = 30,
    radius: float | None = None,
    viewpoint: np.ndarray | None = None,
    view_origins: np.ndarray | None = None,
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
    pts = xyz[finite].astype(np.float64)
    toward = _orientation_targets(n, viewpoint, view_origins)
    tree = cKDTree(pts)
    k = int(min(k, len(pts)))
    upper = np.inf if radius is None else float(radius)
    for start in range(0, len(pts), _CHUNK):
        query = pts[start : start + _CHUNK]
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
        chunk_normals = np.full((len(query), 3), np.nan)
        if ok.any():
            _, vectors = np.linalg.eigh(cov[ok])
            chunk_normals[ok] = vectors[:, :, 0]  # eigh sorts eigenvalues ascending
        rows = finite[start : start + _CHUNK]
        if toward is None:
            facing = chunk_normals[:, 2]
        else:
            facing = np.einsum("ij,ij->i", chunk_normals, toward[rows] - query)
        chunk_normals[facing < 0] *= -1
        normals[rows] = chunk_normals
    return normals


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
