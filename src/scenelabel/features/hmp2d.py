"""HMP2D: hierarchical matching pursuit over RGB-D images (paper 000, V.A.1 and V.C).

The image side of the first paper, after Bo, Ren and Fox's HMP for RGB-D images: every
``5 x 5`` patch of an attribute image (grayscale, RGB, depth, surface normals) is coded over a
K-SVD dictionary by batch OMP, with the same :class:`~scenelabel.features.codebook.Codebook` as
HMP3D. With one layer the per-pixel codes are the dense feature map the sliding-window
detectors pool (:meth:`HMP2D.code_map`). With two, layer-1 codes are max pooled over
``pool_size`` cells, layer-2 patches of ``layer2_patch x layer2_patch`` cells are coded over the
second dictionary, and both layers' codes are pooled over a spatial pyramid of the image plane
(1 + 4 + 9 cells) into one vector per image (:meth:`HMP2D.transform`), as HMP3D does in 3D.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Sequence

import cv2
import numpy as np
from sklearn.base import BaseEstimator

from scenelabel.errors import InvalidInputError
from scenelabel.features.codebook import Codebook, hmp_params_schema, open_hmp, save_hmp
from scenelabel.features.pooling import GridMaxPool, l2_normalize
from scenelabel.io.modelfile import json_params
from scenelabel.schema import list_of
from scenelabel.types import CameraIntrinsics

__all__ = ["HMP2D", "ImageStack", "IMAGE_CHANNELS", "image_stack"]

KIND = "HMP2D"
KIND_VERSION = 1

IMAGE_CHANNELS = {"gray": 1, "rgb": 3, "depth": 1, "normal": 3}
# Attributes whose patch mean is removed (over the patch's valid pixels): intensities, as HMP
# does, and depth, whose mean is the distance to the camera and says nothing of the shape.
_MEAN_REMOVED = frozenset({"gray", "rgb", "depth"})
# Regulariser of the layer-2 patch normalisation (as in HMP3D).
_PATCH_EPS = 1e-2
# Pixels of patches gathered per chunk of coding: bounds memory on large images.
_CHUNK = 1 << 16


@dataclass
class ImageStack:
    """Attribute images of one RGB-D view, the input of :class:`HMP2D`.

    Attributes
    ----------
    channels : dict of str -> ndarray, shape (H, W, C), float32
        ``gray`` and ``rgb`` in [0, 1], ``depth`` in metres, ``normal`` unit vectors in the camera
        frame; all zero where the pixel is invalid.
    valid : ndarray, shape (H, W), bool
        Pixels with a depth (and so a 3D point).
    """

    channels: dict[str, np.ndarray]
    valid: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.valid.shape)

    def crop(self, rows: slice, cols: slice, size: tuple[int, int] | None = None) -> "ImageStack":
        """The stack inside a pixel rectangle, resized to ``size`` (height, width) when given."""
        channels = {n: c[rows, cols] for n, c in self.channels.items()}
        valid = self.valid[rows, cols]
        if not valid.size:
            raise InvalidInputError(f"the crop rows {rows}, columns {cols} of a {self.shape} image stack is empty")
        if size is None:
            return ImageStack(channels, valid)
        if len(size) != 2 or min(int(s) for s in size) < 1:
            raise InvalidInputError(f"a resize needs a (height, width) size of positive pixels, got {size}")
        hw = (int(size[1]), int(size[0]))
        valid_out = cv2.resize(valid.astype(np.uint8), hw, interpolation=cv2.INTER_NEAREST).astype(bool)
        out = {}
        for name, image in channels.items():
            # Nearest for depth and normals: averaging across a depth edge invents surfaces.
            how = cv2.INTER_AREA if name in ("gray", "rgb") else cv2.INTER_NEAREST
            resized = cv2.resize(image, hw, interpolation=how).reshape(int(size[0]), int(size[1]), -1)
            resized[~valid_out] = 0.0
            out[name] = resized.astype(np.float32)
        return ImageStack(out, valid_out)


def image_stack(
    color: np.ndarray | None,
    depth: np.ndarray,
    intrinsics: CameraIntrinsics | None = None,
    names: Sequence[str] = tuple(IMAGE_CHANNELS),
) -> ImageStack:
    """The attribute images of an RGB-D view.

    Parameters
    ----------
    color : ndarray, shape (H, W, 3), uint8, optional
        Needed for ``gray`` and ``rgb``.
    depth : ndarray, shape (H, W)
        Metres; 0 or NaN where invalid.
    intrinsics : CameraIntrinsics, optional
        Needed for ``normal`` (the back-projection); the image may be a scaled view of it.
    names : sequence of str
        Which of :data:`IMAGE_CHANNELS` to make.
    """
    depth = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0)
    if depth.ndim != 2:
        raise InvalidInputError(f"depth must be an (H, W) image, got shape {depth.shape}")
    valid = depth > 0
    unknown = [n for n in names if n not in IMAGE_CHANNELS]
    if unknown:
        raise InvalidInputError(f"unknown image attributes {unknown}; HMP2D codes {', '.join(IMAGE_CHANNELS)}")
    channels: dict[str, np.ndarray] = {}
    if {"gray", "rgb"} & set(names):
        if color is None or np.asarray(color).shape != depth.shape + (3,):
            raise InvalidInputError(f"gray and rgb need an (H, W, 3) colour image of the depth's size {depth.shape}")
        rgb = np.asarray(color, dtype=np.float32) / 255.0
        if "rgb" in names:
            channels["rgb"] = rgb
        if "gray" in names:
            # Elementwise, not a matrix product: BLAS rounds pixels of one colour differently.
            gray = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
            channels["gray"] = gray.astype(np.float32)[..., None]
    if "depth" in names:
        channels["depth"] = depth[..., None]
    if "normal" in names:
        if intrinsics is None:
            raise InvalidInputError("normal images need the camera intrinsics")
        channels["normal"] = _normal_image(depth, valid, intrinsics)
    for name in channels:
        channels[name] = np.where(valid[..., None], channels[name], 0.0).astype(np.float32)
    return ImageStack(channels, valid)


def _normal_image(depth: np.ndarray, valid: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Unit normals from the cross product of the back-projected image's row and column slopes."""
    h, w = depth.shape
    sx, sy = w / intrinsics.width, h / intrinsics.height  # the image may be a scaled view
    u = (np.arange(w, dtype=np.float32) + 0.5) / sx - 0.5
    v = (np.arange(h, dtype=np.float32) + 0.5) / sy - 0.5
    x = (u[None, :] - intrinsics.cx) / intrinsics.fx * depth
    y = (v[:, None] - intrinsics.cy) / intrinsics.fy * depth
    xyz = np.stack([x, y, depth], axis=-1)
    n = np.cross(_slopes(xyz, valid, axis=1), _slopes(xyz, valid, axis=0))
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    n[n[..., 2] > 0] *= -1  # toward the camera
    n[~valid] = 0.0
    return n.astype(np.float32)


def _slopes(xyz: np.ndarray, valid: np.ndarray, axis: int) -> np.ndarray:
    """Point differences along an image axis between valid pixels only (zero where there is none).

    Central where both neighbours have a depth, one-sided where one has: an invalid pixel
    back-projects to the camera centre, and a difference to it would tilt the normal.
    """

    def part(start, stop) -> tuple[slice, ...]:
        return tuple(slice(start, stop) if k == axis else slice(None) for k in range(2))

    ok = valid[part(1, None)] & valid[part(None, -1)]
    step = np.where(ok[..., None], xyz[part(1, None)] - xyz[part(None, -1)], 0.0)
    forward, backward = np.zeros_like(xyz), np.zeros_like(xyz)
    has_forward, has_backward = np.zeros(valid.shape, bool), np.zeros(valid.shape, bool)
    forward[part(None, -1)], has_forward[part(None, -1)] = step, ok
    backward[part(1, None)], has_backward[part(1, None)] = step, ok
    both = (has_forward & has_backward)[..., None]
    return np.where(both, (forward + backward) / 2, forward + backward)


# The saved parameters: one or two layers.
PARAMS_SCHEMA = hmp_params_schema(tuple(IMAGE_CHANNELS), max_sets=8, layers=(1, 2), extra={})


class _AttributeSet:
    """The codebooks of one attribute set and the patch geometry they code."""

    def __init__(self, names: Sequence[str], patch_size: int, pool_size: int, layer2_patch: int):
        self.names = tuple(names)
        self.patch_size = int(patch_size)
        self.pool_size = int(pool_size)
        self.layer2_patch = int(layer2_patch)
        self.n_channels = sum(IMAGE_CHANNELS[n] for n in self.names)
        self.codebooks: list[Codebook] = []

    def patches(self, stack: ImageStack, positions: np.ndarray | None = None) -> np.ndarray:
        """Patch vectors (P, patch^2 * C) centred on ``positions`` (P, 2) rows/cols, all pixels if None."""
        p = self.patch_size
        lo = (p - 1) // 2
        pad = ((lo, p - 1 - lo), (lo, p - 1 - lo), (0, 0))
        parts = []
        for name in self.names:
            image = _channel(stack, name)
            values = np.pad(image, pad)
            if name in _MEAN_REMOVED:
                values = np.concatenate([values, np.pad(stack.valid[..., None].astype(np.float32), pad)], axis=2)
            windows = np.lib.stride_tricks.sliding_window_view(values, (p, p), axis=(0, 1))  # (H, W, C, p, p)
            windows = (
                windows.reshape(-1, *windows.shape[2:])
                if positions is None
                else windows[positions[:, 0], positions[:, 1]]
            )
            windows = np.ascontiguousarray(windows.transpose(0, 2, 3, 1), dtype=np.float32)  # (P, p, p, C)
            if name in _MEAN_REMOVED:
                # float64, so that a constant patch loses its mean exactly and codes to zero.
                inside = windows[..., -1:].astype(np.float64)
                values = windows[..., :-1].astype(np.float64)
                mean = (values * inside).sum(axis=(1, 2), keepdims=True) / np.maximum(
                    inside.sum(axis=(1, 2), keepdims=True), 1.0
                )
                windows = (values - mean * inside).astype(np.float32)  # invalid pixels stay zero
            parts.append(windows.reshape(len(windows), -1))
        return np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]

    def code_map(self, stack: ImageStack) -> np.ndarray:
        """Layer-1 codes of every pixel, shape (H, W, M'), float32 (zero at invalid pixels)."""
        h, w = stack.shape
        book = self.codebooks[0]
        out = np.zeros((h * w, book.width), dtype=np.float32)
        flat_valid = stack.valid.reshape(-1)
        rows = np.argwhere(stack.valid)
        index = np.flatnonzero(flat_valid)
        for start in range(0, len(rows), _CHUNK):
            part = rows[start : start + _CHUNK]
            out[index[start : start + _CHUNK]] = book.encode(self.patches(stack, part))
        return out.reshape(h, w, -1)

    def features(self, stack: ImageStack, pyramid: Sequence[int]) -> np.ndarray:
        """L2-normalised pyramid vectors of each layer's codes, concatenated."""
        codes = self.code_map(stack)
        parts = [l2_normalize(_pyramid_pool(codes, pyramid))]
        if len(self.codebooks) > 1:
            parts.append(l2_normalize(_pyramid_pool(self.layer2_codes(codes), pyramid)))
        return np.concatenate(parts)

    def pooled_cells(self, codes: np.ndarray) -> np.ndarray:
        """Layer-1 codes max pooled over ``pool_size`` cells, shape (gh, gw, M')."""
        h, w, m = codes.shape
        pool = GridMaxPool.cells_of((h, w, 1), self.pool_size, m)
        pool.add(_positions(h, w), codes.reshape(-1, m))
        return pool.pooled()[:, :, 0]

    def layer2_patches(self, cells: np.ndarray) -> np.ndarray:
        """Magnitude-normalised ``layer2_patch``-square patches of pooled cells, (gh', gw', q^2 M')."""
        q = self.layer2_patch
        gh, gw, m = cells.shape
        if gh < q or gw < q:
            return np.zeros((0, 0, q * q * m), dtype=np.float32)
        windows = np.lib.stride_tricks.sliding_window_view(cells, (q, q), axis=(0, 1))  # (gh', gw', M', q, q)
        windows = np.ascontiguousarray(windows.transpose(0, 1, 3, 4, 2)).reshape(gh - q + 1, gw - q + 1, -1)
        return l2_normalize(windows, _PATCH_EPS)

    def layer2_codes(self, codes: np.ndarray) -> np.ndarray:
        patches = self.layer2_patches(self.pooled_cells(codes))
        gh, gw, d = patches.shape
        if not gh * gw:
            return np.zeros((1, 1, self.codebooks[1].width), dtype=np.float32)
        return self.codebooks[1].encode(patches.reshape(-1, d)).reshape(gh, gw, -1)


def _channel(stack: ImageStack, name: str) -> np.ndarray:
    try:
        image = stack.channels[name]
    except KeyError:
        raise InvalidInputError(
            f"image stack has no {name!r} image (it has {', '.join(sorted(stack.channels)) or 'none'}); "
            f"make it with image_stack(..., names including {name!r})"
        ) from None
    if image.shape != stack.shape + (IMAGE_CHANNELS[name],):
        raise InvalidInputError(
            f"{name!r} image has shape {image.shape}, expected {stack.shape + (IMAGE_CHANNELS[name],)}"
        )
    return image


def _positions(h: int, w: int) -> np.ndarray:
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    return np.stack([rows.ravel(), cols.ravel(), np.zeros(h * w, np.int64)], axis=1)


def _pyramid_pool(codes: np.ndarray, levels: Sequence[int]) -> np.ndarray:
    """Spatial-pyramid max pooling over the image plane: level ``l`` has ``l x l`` cells."""
    h, w, m = codes.shape
    flat = codes.reshape(-1, m)
    positions = _positions(h, w)
    parts = []
    for level in levels:
        pool = GridMaxPool([np.arange(h) * level // h, np.arange(w) * level // w, np.zeros(1, np.int64)], m)
        pool.add(positions, flat)
        pooled = pool.pooled()
        full = np.zeros((level, level, m), dtype=np.float32)  # an image smaller than the level
        full[: pooled.shape[0], : pooled.shape[1]] = pooled[:, :, 0]
        parts.append(full.reshape(-1))
    return np.concatenate(parts)


class HMP2D(BaseEstimator):
    """Hierarchical matching pursuit features of RGB-D images (HMP2D).

    Parameters
    ----------
    attributes : tuple of tuple of str, default (("gray",), ("depth",))
        Attribute sets, each its own dictionaries; names of :data:`IMAGE_CHANNELS`.
    n_atoms : tuple of int, default (100,)
        Dictionary size per layer: one layer (the detectors' M = 100) or two (recognition,
        the paper's M1 = 150 and M2 = 1000).
    n_nonzero_coefs : tuple of int, default (4,)
        OMP sparsity per layer (the same length as ``n_atoms``).
    patch_size : int, default 5
        Layer-1 patch side in pixels.
    pool_size : int, default 4
        Side of the cells, in pixels, over which layer-1 codes are pooled for layer 2.
    layer2_patch : int, default 4
        Layer-2 patch side in pooled cells.
    pyramid : tuple of int, default (1, 2, 3)
        Levels of the image-plane pyramid of :meth:`transform`.
    absolute : bool, default True
        Code magnitudes are pooled (HMP's max of absolute values).
    n_patches : tuple of int, default (100_000,)
        Training patches per layer (at most), drawn evenly over the images.
    ksvd_iter : tuple of int, default (10,)
        K-SVD iterations per layer.
    random_state : int, optional
    n_jobs : int, optional
        Threads of K-SVD.
    """

    def __init__(
        self,
        *,
        attributes: Sequence[Sequence[str]] = (("gray",), ("depth",)),
        n_atoms: tuple[int, ...] = (100,),
        n_nonzero_coefs: tuple[int, ...] = (4,),
        patch_size: int = 5,
        pool_size: int = 4,
        layer2_patch: int = 4,
        pyramid: tuple[int, ...] = (1, 2, 3),
        absolute: bool = True,
        n_patches: tuple[int, ...] = (100_000,),
        ksvd_iter: tuple[int, ...] = (10,),
        random_state: int | None = None,
        n_jobs: int | None = None,
    ):
        self.attributes = attributes
        self.n_atoms = n_atoms
        self.n_nonzero_coefs = n_nonzero_coefs
        self.patch_size = patch_size
        self.pool_size = pool_size
        self.layer2_patch = layer2_patch
        self.pyramid = pyramid
        self.absolute = absolute
        self.n_patches = n_patches
        self.ksvd_iter = ksvd_iter
        self.random_state = random_state
        self.n_jobs = n_jobs

    def _new_sets(self) -> list[_AttributeSet]:
        params = json_params(self)
        PARAMS_SCHEMA.check(params, "HMP2D")
        lengths = {len(params[k]) for k in ("n_atoms", "n_nonzero_coefs", "n_patches", "ksvd_iter")}
        if len(lengths) != 1:
            raise InvalidInputError(
                "n_atoms, n_nonzero_coefs, n_patches and ksvd_iter need one value per layer each, got "
                f"{self.n_atoms}, {self.n_nonzero_coefs}, {self.n_patches}, {self.ksvd_iter}"
            )
        return [_AttributeSet(n, self.patch_size, self.pool_size, self.layer2_patch) for n in self.attributes]

    @property
    def n_layers(self) -> int:
        return len(self.n_atoms)

    def fit(self, stacks: Sequence[ImageStack], y: Any = None) -> "HMP2D":
        """Learn each attribute set's dictionaries from patches of ``stacks``."""
        stacks = list_of(stacks, ImageStack, "images")
        sets = self._new_sets()
        rng = np.random.default_rng(self.random_state)
        for aset in sets:
            for layer in range(self.n_layers):
                quota = math.ceil(int(self.n_patches[layer]) / len(stacks))
                parts = [_sample(aset, s, layer, quota, rng) for s in stacks]
                aset.codebooks.append(
                    Codebook.learn(
                        np.concatenate(parts),
                        int(self.n_atoms[layer]),
                        int(self.n_nonzero_coefs[layer]),
                        max_iter=int(self.ksvd_iter[layer]),
                        random_state=int(rng.integers(0, 2**31 - 1)),
                        n_jobs=self.n_jobs,
                        what=f"layer-{layer + 1} patches of {'|'.join(aset.names)} in {len(stacks)} images",
                        absolute=self.absolute,
                    )
                )
        self._sets = sets
        self.dictionaries_ = [[b.atoms for b in s.codebooks] for s in sets]
        return self

    def _fitted_sets(self) -> list[_AttributeSet]:
        if not hasattr(self, "dictionaries_"):
            raise InvalidInputError("this HMP2D is not fitted yet; call fit(stacks) or HMP2D.load(path)")
        return self._sets

    @property
    def map_width_(self) -> int:
        """Channels of :meth:`code_map`: the layer-1 code widths of all sets."""
        return sum(s.codebooks[0].width for s in self._fitted_sets())

    def code_map(self, stack: ImageStack) -> np.ndarray:
        """Layer-1 codes of every pixel, all sets side by side, shape (H, W, map_width_), float32."""
        return np.concatenate([s.code_map(stack) for s in self._fitted_sets()], axis=2)

    def transform(self, stacks: Sequence[ImageStack]) -> np.ndarray:
        """Pyramid features of whole images, shape (n, n_features), float32 (each layer's part unit norm)."""
        sets = self._fitted_sets()
        stacks = list_of(stacks, ImageStack, "images")
        return np.stack([np.concatenate([s.features(st, self.pyramid) for s in sets]) for st in stacks])

    def save(self, path: str | os.PathLike) -> None:
        """Write the fitted model as a scenelabel model folder (JSON manifest + ``.npz``)."""
        sets = self._fitted_sets()
        save_hmp(self, path, kind=KIND, version=KIND_VERSION, codebooks=[s.codebooks for s in sets])

    @classmethod
    def load(cls, path: str | os.PathLike) -> "HMP2D":
        """Read a model written by :meth:`save`; a foreign or corrupt folder raises ModelFileError."""
        model, sets, data = open_hmp(
            cls, path, kind=KIND, version=KIND_VERSION, schema=PARAMS_SCHEMA, new_sets=lambda m: m._new_sets()
        )
        params = model.get_params(deep=False)
        for i, aset in enumerate(sets):
            width = aset.patch_size**2 * aset.n_channels
            for layer in range(model.n_layers):
                shape = (params["n_atoms"][layer], width)
                atoms = data.array(f"set{i}_layer{layer + 1}", shape, np.float32)
                aset.codebooks.append(Codebook(atoms, params["n_nonzero_coefs"][layer], absolute=model.absolute))
                width = aset.layer2_patch**2 * aset.codebooks[0].width
        if len(data.arrays) != model.n_layers * len(sets):
            raise data.error(f"{len(data.arrays)} dictionaries for {len(sets)} attribute sets")
        model._sets = sets
        model.dictionaries_ = [[b.atoms for b in s.codebooks] for s in sets]
        return model


def _sample(aset: _AttributeSet, stack: ImageStack, layer: int, quota: int, rng: np.random.Generator) -> np.ndarray:
    """Up to ``quota`` training patches of one image for ``layer`` (the earlier layers are learned)."""
    if layer == 0:
        rows = np.argwhere(stack.valid)
        if len(rows) > quota:
            rows = rows[np.sort(rng.choice(len(rows), size=quota, replace=False))]
        return aset.patches(stack, rows)
    patches = aset.layer2_patches(aset.pooled_cells(aset.code_map(stack)))
    patches = patches.reshape(-1, patches.shape[-1])
    if len(patches) > quota:
        patches = patches[np.sort(rng.choice(len(patches), size=quota, replace=False))]
    return patches
