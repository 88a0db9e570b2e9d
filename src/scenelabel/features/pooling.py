"""Max pooling of sparse codes over 3D grids: fixed cells and spatial pyramids.

Codes live at a subset of the positions of a 3D grid (HMP3D encodes only the patches that
touch an occupied voxel). Every function here treats a position without a code as a zero
code, exactly as if the whole ``(X, Y, Z, M)`` volume had been filled in, but never builds
that volume: codes are scattered into their cells by a numba kernel, and a cell that is not
fully covered by coded positions is floored at zero afterwards.

All pooling partitions here are *separable*: a position's cell is given by one lookup table
per axis. Cells of a fixed size (:func:`max_pool_cells`) and the levels of a spatial pyramid
(:func:`pyramid_max_pool`) are both of this form, and a pyramid is pooled in one pass over
the codes, into the common refinement of its levels.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numba import njit

from scenelabel.errors import InvalidInputError

__all__ = ["GridMaxPool", "PyramidMaxPool", "max_pool_cells", "pyramid_max_pool", "l2_normalize"]


@njit(cache=True)
def _scatter_max(cx, cy, cz, coords, values, out, counts):  # pragma: no cover - compiled
    """out[cell(p)] = max(out[cell(p)], values[p]); counts[cell(p)] += 1, in place."""
    n_features = values.shape[1]
    for p in range(coords.shape[0]):
        i = cx[coords[p, 0]]
        j = cy[coords[p, 1]]
        k = cz[coords[p, 2]]
        counts[i, j, k] += 1
        for m in range(n_features):
            v = values[p, m]
            if v > out[i, j, k, m]:
                out[i, j, k, m] = v


class GridMaxPool:
    """Streaming max pooling of sparse codes over a separable partition of a 3D grid.

    Parameters
    ----------
    maps : tuple of 3 int ndarrays
        ``maps[a][i]`` is the cell index, along axis ``a``, of grid position ``i``; their
        lengths are the grid shape and their values must cover ``0 .. n_cells_a - 1``.
    n_features : int
        Length M of a code.

    Notes
    -----
    Call :meth:`add` with chunks of ``(coords, values)`` (each position at most once over all
    chunks) and read :meth:`pooled`. Positions never added count as zero codes.
    """

    def __init__(self, maps: Sequence[np.ndarray], n_features: int):
        self.maps = tuple(np.ascontiguousarray(m, dtype=np.int64) for m in maps)
        if len(self.maps) != 3:
            raise InvalidInputError("a 3D partition needs one lookup table per axis")
        self.cells = tuple(int(m.max()) + 1 if len(m) else 0 for m in self.maps)
        self.volume = np.einsum(
            "i,j,k->ijk", *(np.bincount(m, minlength=n).astype(np.int64) for m, n in zip(self.maps, self.cells))
        )
        self._max = np.full(self.cells + (int(n_features),), -np.inf, dtype=np.float32)
        self._counts = np.zeros(self.cells, dtype=np.int64)

    @classmethod
    def cells_of(cls, shape: Sequence[int], cell: int, n_features: int) -> "GridMaxPool":
        """Non-overlapping cubic cells of ``cell`` positions; the last cell on an axis may be smaller."""
        if cell < 1:
            raise InvalidInputError(f"pooling cell size must be positive, got {cell}")
        return cls([np.arange(int(s)) // int(cell) for s in shape], n_features)

    def add(self, coords: np.ndarray, values: np.ndarray) -> None:
        """Pool codes ``values`` (P, M) at integer grid positions ``coords`` (P, 3)."""
        coords = np.ascontiguousarray(coords, dtype=np.int64).reshape(-1, 3)
        values = np.ascontiguousarray(values, dtype=np.float32)
        if values.shape != (len(coords), self._max.shape[-1]):
            raise InvalidInputError(
                f"codes of shape {values.shape} for {len(coords)} positions and M={self._max.shape[-1]}"
            )
        if len(coords) == 0:
            return
        shape = np.array([len(m) for m in self.maps])
        if coords.min() < 0 or (coords.max(axis=0) >= shape).any():
            raise InvalidInputError(f"positions fall outside the grid of shape {tuple(shape)}")
        _scatter_max(*self.maps, coords, values, self._max, self._counts)

    def pooled(self) -> np.ndarray:
        """The pooled cells, shape (cx, cy, cz, M), float32; absent positions count as zeros."""
        return _floor_uncovered(self._max, self._counts, self.volume)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Raw per-cell maxima (-inf where empty) and coded-position counts."""
        return self._max, self._counts


def _floor_uncovered(maxima: np.ndarray, counts: np.ndarray, volume: np.ndarray) -> np.ndarray:
    # A cell with any uncoded position also holds a zero code, so its max is at least 0.
    # A cell with no position at all (a pyramid finer than the grid) pools to zero too.
    uncovered = (counts < volume) | (counts == 0)
    out = maxima.copy()
    out[uncovered] = np.maximum(out[uncovered], 0.0)
    return out


def _pyramid_maps(size: int, levels: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Common refinement of the pyramid levels along one axis.

    Returns the fine cell of each position, shape (size,), and for each fine cell its cell in
    every level, shape (n_fine, n_levels).
    """
    idx = np.arange(size)
    keys = np.stack([idx * level // size for level in levels], axis=1)
    fine_keys, fine = np.unique(keys, axis=0, return_inverse=True)
    return fine.reshape(-1), fine_keys


class PyramidMaxPool:
    """Streaming 3D spatial-pyramid max pooling of sparse codes.

    Level ``l`` partitions the grid evenly into ``l^3`` cells; position ``pos`` falls in cell
    ``floor(pos * l / shape)`` along each axis. Codes are pooled once into the common refinement
    of all levels, which are then read off it.

    Parameters
    ----------
    grid_shape : tuple of 3 int
        Extent of the grid the positions index.
    levels : sequence of int, default (1, 2, 3)
        Pyramid levels (HMP3D, Fig. 4: 1 + 8 + 27 cells).
    n_features : int
        Code length M.
    """

    def __init__(self, grid_shape: Sequence[int], levels: Sequence[int] = (1, 2, 3), *, n_features: int):
        self.grid_shape = tuple(int(s) for s in grid_shape)
        self.levels = tuple(int(level) for level in levels)
        if not self.levels or min(self.levels) < 1:
            raise InvalidInputError(f"pyramid levels must be positive integers, got {levels}")
        if min(self.grid_shape) < 1:
            raise InvalidInputError(f"grid shape must be positive, got {self.grid_shape}")
        per_axis = [_pyramid_maps(s, self.levels) for s in self.grid_shape]
        self._fine_to_level = [keys for _, keys in per_axis]
        self._fine = GridMaxPool([fine for fine, _ in per_axis], n_features)
        self.n_features = int(n_features)

    @property
    def length(self) -> int:
        """Length of the pooled vector, ``sum(l^3) * M``."""
        return sum(level**3 for level in self.levels) * self.n_features

    def add(self, coords: np.ndarray, values: np.ndarray) -> None:
        """Pool codes ``values`` (P, M) at integer positions ``coords`` (P, 3)."""
        self._fine.add(coords, values)

    def pooled(self) -> np.ndarray:
        """The pyramid vector, shape (sum(l^3) * M,), float32: level by level, cells in C order."""
        maxima, counts = self._fine.state()
        parts = []
        for li in range(len(self.levels)):
            level_max, level_counts, level_volume = maxima, counts, self._fine.volume
            for axis, keys in enumerate(self._fine_to_level):
                # Every level has level^3 cells, even along an axis shorter than the level.
                groups = [np.flatnonzero(keys[:, li] == c) for c in range(self.levels[li])]
                level_max = np.stack(
                    [level_max.take(g, axis=axis).max(axis=axis, initial=-np.inf) for g in groups], axis=axis
                )
                level_counts = np.stack([level_counts.take(g, axis=axis).sum(axis=axis) for g in groups], axis=axis)
                level_volume = np.stack([level_volume.take(g, axis=axis).sum(axis=axis) for g in groups], axis=axis)
            parts.append(_floor_uncovered(level_max, level_counts, level_volume).reshape(-1))
        return np.concatenate(parts).astype(np.float32, copy=False)


def max_pool_cells(
    values: np.ndarray,
    cell: int,
    *,
    coords: np.ndarray | None = None,
    shape: Sequence[int] | None = None,
) -> np.ndarray:
    """Max pool codes over non-overlapping ``cell^3`` cells of a 3D grid.

    Parameters
    ----------
    values : ndarray
        Either a dense volume of codes, shape (X, Y, Z, M), or, with ``coords`` and ``shape``,
        sparse codes, shape (P, M), at the positions ``coords``.
    cell : int
        Cell edge in grid positions (HMP3D pools layer-1 codes over 5 x 5 x 5 cells).
    coords : ndarray, shape (P, 3), int, optional
        Positions of the sparse codes; positions not listed hold zero codes.
    shape : tuple of 3 int, optional
        Grid shape (X, Y, Z) of the sparse form.

    Returns
    -------
    ndarray, shape (ceil(X / cell), ceil(Y / cell), ceil(Z / cell), M), float32
        The component-wise maximum over each cell; a cell at the far edge may be smaller.
    """
    values = np.asarray(values, dtype=np.float32)
    if coords is None:
        if values.ndim != 4:
            raise InvalidInputError(f"dense codes must have shape (X, Y, Z, M), got {values.shape}")
        shape = values.shape[:3]
        coords = np.argwhere(np.ones(shape, dtype=bool))
        values = values.reshape(-1, values.shape[-1])
    elif shape is None or values.ndim != 2:
        raise InvalidInputError("sparse codes need values of shape (P, M), coords (P, 3) and the grid shape")
    pool = GridMaxPool.cells_of(shape, cell, values.shape[1])
    pool.add(coords, values)
    return pool.pooled()


def pyramid_max_pool(
    coords: np.ndarray,
    codes: np.ndarray,
    grid_shape: Sequence[int],
    levels: Sequence[int] = (1, 2, 3),
) -> np.ndarray:
    """3D spatial-pyramid max pooling of sparse codes (HMP3D, Fig. 4).

    Parameters
    ----------
    coords : ndarray, shape (P, 3), int
        Grid positions of the codes; every other position holds a zero code.
    codes : ndarray, shape (P, M)
    grid_shape : tuple of 3 int
        Extent (X, Y, Z) of the grid.
    levels : sequence of int, default (1, 2, 3)
        Level ``l`` splits the grid evenly into ``l^3`` cells; a position falls in cell
        ``floor(pos * l / shape)`` along each axis.

    Returns
    -------
    ndarray, shape (sum(l^3) * M,), float32
        The cells' component-wise maxima, level by level, cells in C order (x slowest).
    """
    codes = np.asarray(codes, dtype=np.float32)
    if codes.ndim != 2:
        raise InvalidInputError(f"codes must have shape (P, M), got {codes.shape}")
    pool = PyramidMaxPool(grid_shape, levels, n_features=codes.shape[1])
    pool.add(coords, codes)
    return pool.pooled()


def l2_normalize(v: np.ndarray, eps: float = 1e-8, *, axis: int = -1) -> np.ndarray:
    """Contrast normalisation ``v / sqrt(||v||^2 + eps)`` along ``axis``, float32.

    A zero vector stays zero; ``eps`` keeps near-empty vectors from being blown up.
    """
    v = np.asarray(v, dtype=np.float32)
    moved = np.moveaxis(v, axis, -1)
    squares = np.einsum("...i,...i->...", moved, moved, dtype=np.float64)  # no squared temporary
    scale = (1.0 / np.sqrt(squares + eps)).astype(np.float32)
    return np.moveaxis(moved * scale[..., None], -1, axis)
