"""HMP3D: two-layer hierarchical matching pursuit over voxel grids (paper 000, section III).

Layer 1 encodes every ``5 x 5 x 5`` patch of voxel attributes that touches an occupied voxel
with a K-SVD dictionary and batch OMP, max pools the codes over ``5 x 5 x 5`` cells, and the
layer-2 dictionary encodes ``4 x 4 x 4`` patches of those pooled cells (20 voxels across).
Each layer's codes are pooled over a 3D spatial pyramid (1 + 8 + 27 cells) and L2
normalised; the object's feature is the concatenation over layers and attribute sets.

The cost grows with the surface area of the object, not its volume: patches are gathered
only at positions whose footprint touches an occupied voxel (a box dilation of the
occupancy), a chunk at a time, and codes are pooled as they are produced, so neither the
dense patch matrix nor the dense ``(X, Y, Z, M)`` code volume is ever built.
"""

from __future__ import annotations

import math
import os
from typing import Any, Iterable, Sequence

import numpy as np
from numba import njit, prange
from sklearn.base import BaseEstimator, clone

from scenelabel.errors import InvalidInputError
from scenelabel.features.codebook import Codebook, hmp_params_schema, open_hmp, save_hmp
from scenelabel.features.pooling import GridMaxPool, PyramidMaxPool, l2_normalize
from scenelabel.parallel import parallel_map
from scenelabel.schema import Bool, Obj, Optional, Str, list_of
from scenelabel.types import VoxelGrid

__all__ = ["HMP3D", "ATTRIBUTE_CHANNELS", "INTENSITY_ATTRIBUTES"]

KIND = "HMP3D"
KIND_VERSION = 1

# Channels of each voxel attribute HMP3D can encode (see ``scenelabel.geometry.voxelize``).
ATTRIBUTE_CHANNELS = {"normal": 3, "rgb": 3, "gray": 1, "occupancy": 1}
# Intensities get their patch mean removed (DC removal, as HMP does for grey and colour).
INTENSITY_ATTRIBUTES = frozenset({"gray", "rgb"})

# Regulariser of the layer-2 patch normalisation x / sqrt(||x||^2 + eps): a patch that only
# grazes the object keeps a small norm instead of being blown up to unit length.
_PATCH_EPS = 1e-2
# Bytes of patch matrix gathered per chunk (bounds memory whatever the grid size).
_CHUNK_BYTES = 1 << 24


# The saved parameters: two layers, and HMP3D's own options.
PARAMS_SCHEMA = hmp_params_schema(
    tuple(ATTRIBUTE_CHANNELS), max_sets=16, layers=(2, 2), extra={"sign_split": Bool(), "scheduler": Optional(Str())}
)


@njit(parallel=True, cache=True)
def _gather_patches(volume, starts, size, out):  # pragma: no cover - compiled
    """out[p] = volume[starts[p] : starts[p] + size] flattened in (dx, dy, dz, channel) order."""
    n_channels = volume.shape[3]
    for p in prange(starts.shape[0]):
        x0 = starts[p, 0]
        y0 = starts[p, 1]
        z0 = starts[p, 2]
        j = 0
        for dx in range(size):
            for dy in range(size):
                for dz in range(size):
                    for c in range(n_channels):
                        out[p, j] = volume[x0 + dx, y0 + dy, z0 + dz, c]
                        j += 1


def _touching(mask: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """Positions v whose window ``[v - lo, v + hi]`` (per axis) holds a True of ``mask``."""
    out = mask
    for axis in range(3):
        acc = np.zeros_like(out)
        n = out.shape[axis]
        for d in range(-lo, hi + 1):
            if abs(d) >= n:
                continue
            dst = [slice(None)] * 3
            src = [slice(None)] * 3
            dst[axis] = slice(max(0, -d), n - max(0, d))
            src[axis] = slice(max(0, d), n - max(0, -d))
            acc[tuple(dst)] |= out[tuple(src)]
        out = acc
    return out


def _chunks(n: int, row_bytes: int) -> Iterable[slice]:
    step = max(64, _CHUNK_BYTES // max(row_bytes, 1))
    for start in range(0, n, step):
        yield slice(start, min(n, start + step))


class _SetEncoder:
    """Everything needed to encode one attribute set of one grid (picklable, no estimator logic)."""

    def __init__(self, names, patch_size, pool_size, layer2_patch, pyramid):
        self.names = tuple(names)
        self.patch_size = int(patch_size)
        self.pool_size = int(pool_size)
        self.layer2_patch = int(layer2_patch)
        self.pyramid = tuple(pyramid)
        self.n_channels = sum(ATTRIBUTE_CHANNELS[n] for n in self.names)
        offsets = np.cumsum([0] + [ATTRIBUTE_CHANNELS[n] for n in self.names])
        self.dc_channels = np.concatenate(
            [np.arange(offsets[i], offsets[i + 1]) for i, n in enumerate(self.names) if n in INTENSITY_ATTRIBUTES]
            or [np.zeros(0, dtype=np.int64)]
        ).astype(np.int64)
        self.layers: list[Codebook] = []

    @property
    def code_widths(self) -> tuple[int, ...]:
        return tuple(book.width for book in self.layers)

    # -- layer 1 ---------------------------------------------------------------------------
    def layer1_positions(self, grid: VoxelGrid) -> np.ndarray:
        """Positions (P, 3) whose centred patch touches an occupied voxel."""
        lo = (self.patch_size - 1) // 2
        return np.argwhere(_touching(grid.occupancy(), lo, self.patch_size - 1 - lo))

    def padded_volume(self, grid: VoxelGrid) -> np.ndarray:
        lo = (self.patch_size - 1) // 2
        hi = self.patch_size - 1 - lo
        channels = self.n_channels + (1 if len(self.dc_channels) else 0)
        volume = np.zeros(tuple(s + lo + hi for s in grid.shape) + (channels,), dtype=np.float32)
        c = grid.coords + lo
        at = 0
        for name in self.names:
            values = _attribute(grid, name)
            volume[c[:, 0], c[:, 1], c[:, 2], at : at + values.shape[1]] = values
            at += values.shape[1]
        if len(self.dc_channels):
            volume[c[:, 0], c[:, 1], c[:, 2], -1] = 1.0  # occupancy, for the DC removal
        return volume

    def layer1_patches(self, volume: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """Patch vectors (P, patch_size^3 * channels) centred at ``positions``, DC removed."""
        n_vox = self.patch_size**3
        out = np.empty((len(positions), n_vox * volume.shape[3]), dtype=np.float32)
        _gather_patches(volume, np.ascontiguousarray(positions, dtype=np.int64), self.patch_size, out)
        if not len(self.dc_channels):
            return out
        out = out.reshape(len(positions), n_vox, volume.shape[3])
        occupied = out[:, :, -1:]
        values = out[:, :, self.dc_channels]
        mean = (values * occupied).sum(axis=1, keepdims=True) / np.maximum(occupied.sum(axis=1, keepdims=True), 1.0)
        out[:, :, self.dc_channels] = values - mean * occupied  # empty voxels stay zero
        return np.ascontiguousarray(out[:, :, :-1]).reshape(len(positions), -1)

    def set_layer(self, layer: int, codebook: Codebook) -> None:
        """Use ``codebook`` for ``layer`` (and forget the layers above it)."""
        del self.layers[layer:]
        self.layers.append(codebook)

    def _encode(self, layer: int, patches: np.ndarray) -> np.ndarray:
        return self.layers[layer].encode(patches)

    def layer1(self, grid: VoxelGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Layer-1 pyramid vector (unnormalised), pooled cells (gx, gy, gz, M1') and their code counts."""
        width = self.code_widths[0]
        positions = self.layer1_positions(grid)
        volume = self.padded_volume(grid)
        pyramid = PyramidMaxPool(grid.shape, self.pyramid, n_features=width)
        cells = GridMaxPool.cells_of(grid.shape, self.pool_size, width)
        for part in _chunks(len(positions), 4 * self.patch_size**3 * volume.shape[3]):
            codes = self._encode(0, self.layer1_patches(volume, positions[part]))
            pyramid.add(positions[part], codes)
            cells.add(positions[part], codes)
        return pyramid.pooled(), cells.pooled(), cells.state()[1]

    # -- layer 2 ---------------------------------------------------------------------------
    def layer2_positions(self, counts: np.ndarray) -> np.ndarray:
        """Corners (P, 3) of the layer-2 patches that touch a cell with layer-1 codes."""
        q = self.layer2_patch
        if min(counts.shape) < q:
            return np.zeros((0, 3), dtype=np.int64)
        touching = _touching(counts > 0, 0, q - 1)
        return np.argwhere(touching[tuple(slice(0, s - q + 1) for s in counts.shape)])

    def layer2_patches(self, pooled: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """Magnitude-normalised patches (P, layer2_patch^3 * M1') of pooled cells at ``positions``."""
        out = np.empty((len(positions), self.layer2_patch**3 * pooled.shape[3]), dtype=np.float32)
        _gather_patches(pooled, np.ascontiguousarray(positions, dtype=np.int64), self.layer2_patch, out)
        return l2_normalize(out, _PATCH_EPS)

    def features(self, grid: VoxelGrid) -> np.ndarray:
        """The set's HMP3D feature: L2-normalised layer-1 and layer-2 pyramids, concatenated."""
        level1, pooled, counts = self.layer1(grid)
        width2 = self.code_widths[1]
        q = self.layer2_patch
        pyramid = PyramidMaxPool(tuple(max(s - q + 1, 1) for s in pooled.shape[:3]), self.pyramid, n_features=width2)
        positions = self.layer2_positions(counts)
        pooled = np.ascontiguousarray(pooled)
        for part in _chunks(len(positions), 4 * q**3 * pooled.shape[3]):
            pyramid.add(positions[part], self._encode(1, self.layer2_patches(pooled, positions[part])))
        level2 = pyramid.pooled() if len(positions) else np.zeros(pyramid.length, dtype=np.float32)
        return np.concatenate([l2_normalize(level1), l2_normalize(level2)])


def _attribute(grid: VoxelGrid, name: str) -> np.ndarray:
    if name == "occupancy" and name not in grid.attributes:
        return np.ones((len(grid.coords), 1), dtype=np.float32)  # implied by the coordinates
    try:
        values = grid.attributes[name]
    except KeyError:
        raise InvalidInputError(
            f"voxel grid has no {name!r} attribute (it has {', '.join(sorted(grid.attributes)) or 'none'}); "
            f"voxelise with attributes including {name!r}"
        ) from None
    if values.shape[1] != ATTRIBUTE_CHANNELS[name]:
        raise InvalidInputError(
            f"attribute {name!r} has {values.shape[1]} channels, expected {ATTRIBUTE_CHANNELS[name]}"
        )
    return values


def _sample_rows(n: int, quota: int, seed: int) -> np.ndarray:
    if n <= quota:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=quota, replace=False))


def _layer1_sample(item: tuple) -> np.ndarray:
    encoder, grid, quota, seed = item
    positions = encoder.layer1_positions(grid)
    chosen = positions[_sample_rows(len(positions), quota, seed)]
    return encoder.layer1_patches(encoder.padded_volume(grid), chosen)


def _layer2_sample(item: tuple) -> np.ndarray:
    encoder, grid, quota, seed = item
    _, pooled, counts = encoder.layer1(grid)
    positions = encoder.layer2_positions(counts)
    chosen = positions[_sample_rows(len(positions), quota, seed)]
    return encoder.layer2_patches(np.ascontiguousarray(pooled), chosen)


def _transform_batch(item: tuple) -> np.ndarray:
    encoders, grids = item
    return np.stack([np.concatenate([e.features(g) for e in encoders]) for g in grids]).astype(np.float32)


class HMP3D(BaseEstimator):
    """Hierarchical matching pursuit features of voxel grids (HMP3D, paper 000, section III).

    Parameters
    ----------
    attributes : tuple of tuple of str, default (("normal",),)
        Attribute sets; each is a tuple of :class:`~scenelabel.types.VoxelGrid` attribute names
        (``normal``, ``rgb``, ``gray``, ``occupancy``) whose channels are stacked into one patch.
        Each set gets its own pair of dictionaries and the features are concatenated.
    n_atoms : (int, int), default M1 = 150, M2 = 1000
        Dictionary sizes M1, M2 (paper, V.A; its PSB run used 144 and 2000).
    n_nonzero_coefs : (int, int), default T1 = 5, T2 = 10
        OMP sparsity T1, T2.
    patch_size : int, default 5
        Layer-1 patch edge in voxels (5 x 5 x 5 x 3 = 375 dimensions for normals).
    pool_size : int, default 5
        Edge of the cells, in voxels, over which layer-1 codes are max pooled.
    layer2_patch : int, default 4
        Layer-2 patch edge in pooled cells (4 x 5 = 20 voxels across).
    pyramid : tuple of int, default (1, 2, 3)
        Spatial pyramid levels (1 + 8 + 27 cells).
    sign_split : bool, default False
        Pool the positive and negative parts of each code separately (codes of length 2 M).
    absolute : bool, default False
        Pool absolute values of the codes (ignored with ``sign_split``).
    n_patches : (int, int), default 100,000 and 50,000
        Training patches sampled for each layer's dictionary (at most; each grid gives up to
        ``ceil(n / n_grids)`` drawn uniformly from its candidate positions).
    ksvd_iter : (int, int), default (10, 10)
        K-SVD iterations per layer.
    random_state : int, optional
        Seeds patch sampling and K-SVD.
    n_jobs : int, default 1
        Worker processes over grids (joblib convention).
    scheduler : str, optional
        Address of a ``dask.distributed`` scheduler to run the per-grid work on.

    Attributes
    ----------
    dictionaries_ : list of (ndarray, ndarray)
        Per attribute set, the layer-1 dictionary (M1, patch_size^3 * channels) and the layer-2
        dictionary (M2, layer2_patch^3 * M1'), atoms in rows with unit norm.

    Notes
    -----
    Layer-1 patches are centred on their voxel (zero padding outside the grid), so layer-1 codes
    live on the voxel grid itself and a translated object has translated codes. Layer-2 patches
    are placed inside the pooled grid (no padding), so a grid with fewer than ``layer2_patch``
    pooled cells along some axis (fewer than 16 voxels with the defaults) has no layer-2 patch and
    gets zero layer-2 features; voxelise into a cubic grid to avoid it. DC removal subtracts the
    mean over the *occupied* voxels of a patch from those voxels only: the paper's images have no
    empty pixels, and subtracting a mean from empty voxels would make emptiness look like colour.
    The paper reports 403,776 dimensions for M1 = 144, M2 = 2000, which is 36 x (64 x 144) +
    36 x 2000: its layer-1 part pooled the 4 x 4 x 4 x M1 layer-2 input patches. Here the layer-1
    pyramid pools the M1 codes themselves (36 x M1), as the text of section III-B describes.
    """

    # The sizes are checked before any work, with the rules of the saved parameters, so that
    # fit refuses what load would; ``attributes`` by _attribute_sets, which names the unknown
    # attributes; random_state, n_jobs and scheduler by numpy and parallel_map.
    _constraints = Obj(
        {
            name: PARAMS_SCHEMA.required[name]
            for name in (
                "n_atoms",
                "n_nonzero_coefs",
                "patch_size",
                "pool_size",
                "layer2_patch",
                "pyramid",
                "n_patches",
                "ksvd_iter",
            )
        },
        extra=True,
    )

    def __init__(
        self,
        *,
        attributes: Sequence[Sequence[str]] = (("normal",),),
        n_atoms: tuple[int, int] = (150, 1000),
        n_nonzero_coefs: tuple[int, int] = (5, 10),
        patch_size: int = 5,
        pool_size: int = 5,
        layer2_patch: int = 4,
        pyramid: tuple[int, ...] = (1, 2, 3),
        sign_split: bool = False,
        absolute: bool = False,
        n_patches: tuple[int, int] = (100_000, 50_000),
        ksvd_iter: tuple[int, int] = (10, 10),
        random_state: int | None = None,
        n_jobs: int | None = 1,
        scheduler: str | None = None,
    ):
        self.attributes = attributes
        self.n_atoms = n_atoms
        self.n_nonzero_coefs = n_nonzero_coefs
        self.patch_size = patch_size
        self.pool_size = pool_size
        self.layer2_patch = layer2_patch
        self.pyramid = pyramid
        self.sign_split = sign_split
        self.absolute = absolute
        self.n_patches = n_patches
        self.ksvd_iter = ksvd_iter
        self.random_state = random_state
        self.n_jobs = n_jobs
        self.scheduler = scheduler

    # -- parameters ------------------------------------------------------------------------
    def _attribute_sets(self) -> tuple[tuple[str, ...], ...]:
        sets = self.attributes
        if isinstance(sets, str) or not sets or any(isinstance(s, str) or not s for s in sets):
            raise InvalidInputError(
                f"attributes must be a tuple of attribute-name tuples, e.g. (('normal',),), got {sets!r}"
            )
        sets = tuple(tuple(s) for s in sets)
        for names in sets:
            unknown = [n for n in names if n not in ATTRIBUTE_CHANNELS]
            if unknown:
                raise InvalidInputError(
                    f"unknown voxel attributes {unknown}; HMP3D encodes {', '.join(ATTRIBUTE_CHANNELS)}"
                )
        return sets

    def _new_encoders(self) -> list[_SetEncoder]:
        self._constraints.check(self.get_params(deep=False), "HMP3D")
        return [
            _SetEncoder(names, self.patch_size, self.pool_size, self.layer2_patch, self.pyramid)
            for names in self._attribute_sets()
        ]

    def _map(self, func, items: list, desc: str) -> list:
        return parallel_map(func, items, n_jobs=self.n_jobs, scheduler=self.scheduler, desc=desc)

    # -- learning --------------------------------------------------------------------------
    def fit(self, grids: Sequence[VoxelGrid], y: Any = None) -> "HMP3D":
        """Learn both layers' dictionaries per attribute set from patches of ``grids``.

        Layer 1 is learned on patches sampled from the grids; layer 2 on patches of the
        grids' pooled layer-1 codes, computed with the new layer-1 dictionary.
        """
        grids = list_of(grids, VoxelGrid, "voxel grids")
        encoders = self._new_encoders()
        rng = np.random.default_rng(self.random_state)
        for encoder in encoders:
            for layer, sample in enumerate((_layer1_sample, _layer2_sample)):
                quota = math.ceil(int(self.n_patches[layer]) / len(grids))
                seeds = rng.integers(0, 2**63 - 1, size=len(grids))
                parts = self._map(
                    sample, [(encoder, g, quota, int(s)) for g, s in zip(grids, seeds)], f"layer-{layer + 1} patches"
                )
                patches = np.concatenate(parts) if parts else np.zeros((0, 1), np.float32)
                # The per-grid parts would double the patch matrix K-SVD runs on (layer 2 at the
                # paper's settings: 50,000 x 9,600 float32, 1.9 GB).
                del parts
                encoder.set_layer(
                    layer,
                    Codebook.learn(
                        patches,
                        int(self.n_atoms[layer]),
                        int(self.n_nonzero_coefs[layer]),
                        max_iter=int(self.ksvd_iter[layer]),
                        random_state=int(rng.integers(0, 2**31 - 1)),
                        # n_jobs counts processes over grids here, K-SVD's counts threads: 1 leaves them free.
                        n_jobs=None if self.n_jobs in (None, 1) else self.n_jobs,
                        what=f"layer-{layer + 1} patches in {len(grids)} grids ({'|'.join(encoder.names)})",
                        sign_split=self.sign_split,
                        absolute=self.absolute,
                    ),
                )
                del patches
        self._encoders = encoders
        self.dictionaries_ = [(e.layers[0].atoms, e.layers[1].atoms) for e in encoders]
        return self

    def _fitted_encoders(self) -> list[_SetEncoder]:
        if not hasattr(self, "dictionaries_"):
            raise InvalidInputError("this HMP3D is not fitted yet; call fit(grids) or HMP3D.load(path)")
        return self._encoders

    @property
    def n_features_(self) -> int:
        """Length of the feature vector: per attribute set, ``sum(l^3) * (M1' + M2')``."""
        return int(sum(self._set_widths()))

    def _set_widths(self) -> list[int]:
        cells = sum(level**3 for level in self.pyramid)
        return [cells * sum(e.code_widths) for e in self._fitted_encoders()]

    def shape_sets(self) -> list[int]:
        """Indices of the attribute sets without an intensity (``gray``, ``rgb``): those a cloud
        without colour can still be coded with."""
        return [i for i, names in enumerate(self._attribute_sets()) if not INTENSITY_ATTRIBUTES & set(names)]

    def set_columns(self, sets: Sequence[int]) -> np.ndarray:
        """The feature columns of the attribute sets ``sets`` (each set's features are one block)."""
        starts = np.cumsum([0] + self._set_widths())
        return np.concatenate([np.arange(starts[i], starts[i + 1]) for i in sets] or [np.zeros(0, np.int64)])

    def restricted(self, sets: Sequence[int]) -> "HMP3D":
        """A fitted copy coding only the attribute sets ``sets``: its features are those sets'
        columns of this model's (:meth:`set_columns`), with the same dictionaries."""
        encoders = self._fitted_encoders()
        names = self._attribute_sets()
        part = clone(self).set_params(attributes=tuple(names[i] for i in sets))
        part._encoders = [encoders[i] for i in sets]
        part.dictionaries_ = [self.dictionaries_[i] for i in sets]
        return part

    def transform(self, grids: Sequence[VoxelGrid]) -> np.ndarray:
        """HMP3D features, shape (n_grids, n_features_), float32 (each layer's part has unit norm)."""
        encoders = self._fitted_encoders()
        grids = list_of(grids, VoxelGrid, "voxel grids")
        if self.scheduler is None and self.n_jobs in (None, 1):
            batch = 1
        else:
            workers = (os.cpu_count() or 1) if self.scheduler or self.n_jobs in (None, -1) else int(self.n_jobs)
            batch = max(1, math.ceil(len(grids) / (4 * max(workers, 1))))
        items = [(encoders, grids[i : i + batch]) for i in range(0, len(grids), batch)]
        return np.concatenate(self._map(_transform_batch, items, "HMP3D features"))

    def fit_transform(self, grids: Sequence[VoxelGrid], y: Any = None) -> np.ndarray:
        """``fit(grids).transform(grids)``."""
        return self.fit(grids).transform(grids)

    # -- persistence -----------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write the fitted model as a scenelabel model folder (JSON manifest + ``.npz``)."""
        encoders = self._fitted_encoders()
        save_hmp(self, path, kind=KIND, version=KIND_VERSION, codebooks=[e.layers for e in encoders])

    @classmethod
    def load(cls, path: str | os.PathLike) -> "HMP3D":
        """Read a model written by :meth:`save`; a foreign or corrupt folder raises ModelFileError."""
        model, encoders, data = open_hmp(
            cls, path, kind=KIND, version=KIND_VERSION, schema=PARAMS_SCHEMA, new_sets=lambda m: m._new_encoders()
        )
        params = model.get_params(deep=False)
        for i, encoder in enumerate(encoders):
            for layer in range(2):
                width = (
                    encoder.patch_size**3 * encoder.n_channels
                    if layer == 0
                    else encoder.layer2_patch**3 * encoder.code_widths[0]
                )
                dictionary = data.array(f"set{i}_layer{layer + 1}", (params["n_atoms"][layer], width), np.float32)
                encoder.set_layer(
                    layer,
                    Codebook(
                        dictionary,
                        params["n_nonzero_coefs"][layer],
                        sign_split=model.sign_split,
                        absolute=model.absolute,
                    ),
                )
        if len(data.arrays) != 2 * len(encoders):
            raise data.error(f"{len(data.arrays)} dictionaries for {len(encoders)} attribute sets")
        model._encoders = encoders
        model.dictionaries_ = [(e.layers[0].atoms, e.layers[1].atoms) for e in encoders]
        return model
