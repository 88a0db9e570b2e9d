"""Segments of occupied voxels: neighbour pairs, connected components, region growing, blobs."""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from scenelabel.errors import InvalidInputError
from scenelabel.types import VoxelGrid

_CONNECTIVITY_ORDER = {6: 1, 18: 2, 26: 3}  # max |offset|_1 of each neighbourhood
# A dense lookup table / label volume is used while the bounding box holds at most this many
# cells per occupied voxel (or this many cells in all): surface-like scenes stay sparse.
_DENSE_CELLS_PER_VOXEL = 32
_DENSE_MIN_CELLS = 1 << 22


def _check_connectivity(connectivity: int) -> int:
    if connectivity not in _CONNECTIVITY_ORDER:
        raise InvalidInputError(f"connectivity must be 6, 18 or 26, got {connectivity}")
    return _CONNECTIVITY_ORDER[connectivity]


def half_offsets(connectivity: int = 26) -> np.ndarray:
    """One offset of each +/- pair of a 6-, 18- or 26-neighbourhood, shape (3 | 9 | 13, 3).

    An offset is kept when its first non-zero component is positive.
    """
    order = _check_connectivity(connectivity)
    grid = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    l1 = np.abs(grid).sum(axis=1)
    first = grid[np.arange(len(grid)), np.argmax(grid != 0, axis=1)]
    return grid[(l1 > 0) & (l1 <= order) & (first > 0)].astype(np.int64)


def neighbour_pairs(coords: np.ndarray, *, connectivity: int = 26) -> np.ndarray:
    """Every unordered pair of occupied voxels that are neighbours, once.

    Parameters
    ----------
    coords : ndarray, shape (V, 3), int
        Distinct voxel indices (any order).
    connectivity : {6, 18, 26}
        Face, face + edge, or face + edge + corner neighbours.

    Returns
    -------
    ndarray, shape (E, 2), int64
        Rows ``(i, j)`` of ``coords`` with ``coords[j] - coords[i]`` one of :func:`half_offsets`,
        grouped by offset.

    Notes
    -----
    Voxels are keyed by their linear index in the bounding box; neighbours are found by one
    vectorised lookup per offset: a dense table when the box is small next to the voxel count,
    otherwise ``searchsorted`` in the sorted keys (no Python loop over voxels).
    """
    coords = np.asarray(coords)
    if coords.ndim != 2 or coords.shape[1] != 3:
        raise InvalidInputError(f"voxel coords must have shape (V, 3), got {coords.shape}")
    offsets = half_offsets(connectivity)
    if len(coords) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    # Shift so that every neighbour of an occupied voxel has non-negative indices.
    shifted = coords.astype(np.int64) - coords.min(axis=0) + 1
    dims = shifted.max(axis=0) + 2
    if float(np.prod(dims.astype(np.float64))) >= 2.0**62:
        raise InvalidInputError(f"voxel grid of extent {dims.tolist()} is too large to index")
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
    keys = shifted @ strides
    deltas = offsets @ strides
    n_cells = int(np.prod(dims))
    source, target = [], []
    if n_cells <= max(_DENSE_MIN_CELLS, _DENSE_CELLS_PER_VOXEL * len(coords)):
        table = np.full(n_cells, -1, dtype=np.int32 if len(keys) < 2**31 else np.int64)
        table[keys] = np.arange(len(keys))
        for delta in deltas:
            found = table[keys + delta]
            hit = np.flatnonzero(found >= 0)
            source.append(hit)
            target.append(found[hit].astype(np.int64))
    else:
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
        for delta in deltas:
            query = keys + delta
            pos = np.minimum(np.searchsorted(sorted_keys, query), len(keys) - 1)
            hit = np.flatnonzero(sorted_keys[pos] == query)
            source.append(hit)
            target.append(order[pos[hit]])
    return np.stack([np.concatenate(source), np.concatenate(target)], axis=1)


def _mask_of(grid: VoxelGrid, mask: np.ndarray | None) -> np.ndarray:
    if mask is None:
        return np.ones(len(grid), dtype=bool)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (len(grid),):
        raise InvalidInputError(f"voxel mask must have shape ({len(grid)},), got {mask.shape}")
    return mask


def _first_seen_ids(labels: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Renumber component labels 0, 1, ... in order of each one's first kept voxel; -1 elsewhere."""
    out = np.full(len(labels), -1, dtype=np.int64)
    if keep.any():
        _, first, inverse = np.unique(labels[keep], return_index=True, return_inverse=True)
        rank = np.empty(len(first), dtype=np.int64)
        rank[np.argsort(first, kind="stable")] = np.arange(len(first))
        out[keep] = rank[inverse]
    return out


def _components_of_pairs(n: int, pairs: np.ndarray, keep: np.ndarray) -> np.ndarray:
    pairs = pairs[keep[pairs[:, 0]] & keep[pairs[:, 1]]]
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return _first_seen_ids(labels, keep)


def _components_sparse(grid: VoxelGrid, keep: np.ndarray, connectivity: int) -> np.ndarray:
    return _components_of_pairs(len(grid), neighbour_pairs(grid.coords, connectivity=connectivity), keep)


def _components_dense(grid: VoxelGrid, keep: np.ndarray, connectivity: int) -> np.ndarray:
    coords = grid.coords[keep].astype(np.int64)
    if len(coords) == 0:
        return np.full(len(grid), -1, dtype=np.int64)
    lo = coords.min(axis=0)
    local = coords - lo
    volume = np.zeros(tuple(local.max(axis=0) + 1), dtype=bool)
    volume[tuple(local.T)] = True
    structure = ndimage.generate_binary_structure(3, _CONNECTIVITY_ORDER[connectivity])
    labelled, _ = ndimage.label(volume, structure=structure)
    labels = np.zeros(len(grid), dtype=np.int64)
    labels[keep] = labelled[tuple(local.T)]
    return _first_seen_ids(labels, keep)


_COMPONENT_METHODS: dict[str, Callable[[VoxelGrid, np.ndarray, int], np.ndarray]] = {
    "sparse": _components_sparse,
    "dense": _components_dense,
}


def voxel_components(
    grid: VoxelGrid, *, mask: np.ndarray | None = None, connectivity: int = 26, method: str = "auto"
) -> np.ndarray:
    """Connected components of the occupied voxels.

    Parameters
    ----------
    grid : VoxelGrid
    mask : ndarray, shape (V,), bool, optional
        Voxels to take part; the others get -1 and do not connect anything.
    connectivity : {6, 18, 26}, default 26
        The HMP3D MRF's neighbourhood by default.
    method : {"auto", "dense", "sparse"}
        ``dense`` labels a boolean volume of the bounding box with ``scipy.ndimage.label``;
        ``sparse`` finds neighbour pairs and runs ``scipy.sparse.csgraph.connected_components``;
        ``auto`` takes ``dense`` while the box holds at most 32 cells per voxel.

    Returns
    -------
    ndarray, shape (V,), int64
        Component id per voxel, numbered 0, 1, ... in the order of each component's first voxel
        in ``grid.coords`` (the same for every method); -1 where masked out.
    """
    _check_connectivity(connectivity)
    keep = _mask_of(grid, mask)
    if method == "auto":
        coords = grid.coords[keep]
        cells = float(np.prod(coords.max(axis=0) - coords.min(axis=0) + 1.0)) if len(coords) else 0.0
        method = "dense" if cells <= max(_DENSE_MIN_CELLS, _DENSE_CELLS_PER_VOXEL * len(coords)) else "sparse"
    if method not in _COMPONENT_METHODS:
        raise InvalidInputError(f"unknown component method {method!r}; known: auto, {', '.join(_COMPONENT_METHODS)}")
    return _COMPONENT_METHODS[method](grid, keep, connectivity)


def region_grow(
    grid: VoxelGrid,
    *,
    max_normal_angle_deg: float = 15.0,
    connectivity: int = 26,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """Smoothness-constrained region growing over the voxels' normals.

    Neighbouring voxels join one region when their normals differ by at most
    ``max_normal_angle_deg`` (up to sign); a region is everything reachable that way.

    Parameters
    ----------
    grid : VoxelGrid
        Needs the ``normal`` attribute; voxels with a zero normal join nothing.
    max_normal_angle_deg : float, default 15
        Smoothness threshold between neighbours, degrees.
    connectivity : {6, 18, 26}, default 26
    mask : ndarray, shape (V,), bool, optional
        Voxels to take part; the others get -1.

    Returns
    -------
    ndarray, shape (V,), int64
        Region id per voxel, numbered by first voxel; -1 where masked out.

    Notes
    -----
    This is PCL's ``RegionGrowing`` with the curvature test switched off: growth from every
    seed stops only at normal creases, so the result does not depend on seed order and is the
    connected components of the graph of smooth neighbour pairs. Normals are compared up to
    sign (as PCL does) because PCA normals of unoriented data have no preferred side.
    """
    if "normal" not in grid.attributes:
        raise InvalidInputError("region growing needs a voxel grid with the 'normal' attribute")
    if not 0 <= max_normal_angle_deg <= 180:
        raise InvalidInputError(f"max_normal_angle_deg must be in [0, 180], got {max_normal_angle_deg}")
    keep = _mask_of(grid, mask)
    normals = grid.attributes["normal"].astype(np.float64)
    pairs = neighbour_pairs(grid.coords, connectivity=connectivity)
    cos = np.abs(np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]]))
    nonzero = np.abs(normals).sum(axis=1) > 0
    smooth = (cos >= np.cos(np.radians(max_normal_angle_deg)) - 1e-9) & nonzero[pairs[:, 0]] & nonzero[pairs[:, 1]]
    return _components_of_pairs(len(grid), pairs[smooth], keep)


def blobs(
    grid: VoxelGrid, *, min_voxels: int = 10, mask: np.ndarray | None = None, connectivity: int = 26
) -> list[np.ndarray]:
    """Isolated blobs of occupied voxels, largest first.

    Parameters
    ----------
    grid : VoxelGrid
    min_voxels : int, default 10
        Smaller blobs (sensor speckle) are dropped.
    mask : ndarray, shape (V,), bool, optional
        Voxels to consider, e.g. all but the ground plane's.
    connectivity : {6, 18, 26}, default 26

    Returns
    -------
    list of ndarray, int64
        Rows of ``grid.coords`` of each blob, ascending; blobs by decreasing size, ties by
        first voxel.
    """
    ids = voxel_components(grid, mask=mask, connectivity=connectivity)
    kept = ids >= 0
    if not kept.any():
        return []
    rows = np.flatnonzero(kept)
    order = np.argsort(ids[rows], kind="stable")
    rows, sorted_ids = rows[order], ids[rows][order]
    starts = np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])
    groups = np.split(rows, starts[1:])
    groups = [g for g in groups if len(g) >= min_voxels]
    groups.sort(key=len, reverse=True)  # stable: equal sizes keep id (first-voxel) order
    return groups


def point_clusters(xyz: np.ndarray, radius: float) -> np.ndarray:
    """Connected components of the points, two points joining when closer than ``radius``.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3)
    radius : float
        Metres.

    Returns
    -------
    ndarray, shape (N,), int64
        Cluster id per point, numbered 0, 1, ... in the order of each cluster's first point.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if radius <= 0:
        raise InvalidInputError(f"radius must be > 0, got {radius}")
    pairs = cKDTree(xyz).query_pairs(radius, output_type="ndarray").astype(np.int64).reshape(-1, 2)
    return _components_of_pairs(len(xyz), pairs, np.ones(len(xyz), dtype=bool))


def split_blob(
    voxels: np.ndarray,
    point_voxel: np.ndarray,
    xyz: np.ndarray,
    centres: np.ndarray,
    radius: float,
    *,
    min_voxels: int = 10,
) -> list[np.ndarray]:
    """A blob cut where its points part by more than ``radius``, though its voxels touch.

    Objects a few millimetres apart share voxels of a centimetre grid and come out one blob;
    their points do not touch. Each voxel goes to the cluster (:func:`point_clusters`) of most
    of its points; the voxels of a cluster with fewer than ``min_voxels`` voxels go to the
    nearest voxel of a larger one.

    Parameters
    ----------
    voxels : ndarray of int
        The blob's voxels (rows of the grid), ascending (as :func:`blobs` gives them).
    point_voxel : ndarray, shape (M,), int
        The voxel of each of the blob's points (values from ``voxels``).
    xyz : ndarray, shape (M, 3)
        The blob's points.
    centres : ndarray, shape (len(voxels), 3)
        The blob's voxel centres, in the order of ``voxels``.
    radius : float
        Points closer than this are of one piece, metres.
    min_voxels : int

    Returns
    -------
    list of ndarray, int64
        The parts' voxels, largest first; ``[voxels]`` when the points hold together.
    """
    voxels = np.asarray(voxels, dtype=np.int64)
    clusters = point_clusters(xyz, radius)
    if clusters.max(initial=0) == 0:
        return [voxels]
    # Each voxel's majority cluster.
    row = np.searchsorted(voxels, point_voxel)
    n_clusters = int(clusters.max()) + 1
    votes = np.zeros((len(voxels), n_clusters), dtype=np.int64)
    np.add.at(votes, (row, clusters), 1)
    owner = votes.argmax(axis=1)
    sizes = np.bincount(owner, minlength=n_clusters)
    large = sizes >= min_voxels
    if large.sum() <= 1:
        return [voxels]
    small = ~large[owner]
    if small.any():
        tree = cKDTree(centres[~small])
        owner[small] = owner[~small][tree.query(centres[small])[1]]
    parts = [voxels[owner == c] for c in np.flatnonzero(large)]
    parts.sort(key=len, reverse=True)
    return parts
