"""Voxelisation of point clouds into attributed sparse grids."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.types import PointCloud, VoxelGrid

ATTRIBUTES = ("occupancy", "rgb", "gray", "normal", "count")
# Voxel indices stay far inside int64 and grids inside memory: 2^20 voxels along an axis is a
# 20 km room at 2 cm.
MAX_VOXELS_PER_AXIS = 1 << 20

# ITU-R BT.601 luma weights, the grayscale HMP uses for intensity.
_GRAY_WEIGHTS = np.array([0.299, 0.587, 0.114], dtype=np.float32)


def voxelize(
    cloud: PointCloud,
    *,
    voxel_size: float | None = None,
    resolution: int | None = None,
    origin: Sequence[float] | None = None,
    shape: Sequence[int] | None = None,
    attributes: Sequence[str] = ATTRIBUTES,
) -> VoxelGrid:
    """Discretise a cloud into a regular grid and average point attributes per voxel.

    Give exactly one of ``voxel_size`` (metres) or ``resolution`` (voxels along the longest
    side of the cloud's bounding box, as HMP3D's "80 voxels").

    Parameters
    ----------
    cloud : PointCloud
        Points with non-finite coordinates are ignored (their ``point_voxel`` is -1).
    voxel_size : float, optional
        Voxel edge in metres.
    resolution : int, optional
        Number of voxels along the longest bounding-box side.
    origin : sequence of 3 float, optional
        Minimum corner of the grid; defaults to the cloud's minimum.
    shape : sequence of 3 int, optional
        Grid size in voxels; points outside are dropped. Defaults to what covers the cloud.
    attributes : sequence of str
        Any of ``occupancy``, ``rgb``, ``gray``, ``normal``, ``count``. Colour attributes need
        ``cloud.rgb`` and ``normal`` needs ``cloud.normals``; missing ones are skipped.

    Returns
    -------
    VoxelGrid
        Colours in [0, 1]; normals are the renormalised mean of the points' normals.
    """
    if (voxel_size is None) == (resolution is None):
        raise InvalidInputError("give exactly one of voxel_size or resolution")
    unknown = set(attributes) - set(ATTRIBUTES)
    if unknown:
        raise InvalidInputError(f"unknown voxel attributes {sorted(unknown)}; known: {', '.join(ATTRIBUTES)}")
    finite = cloud.finite_mask()
    if not finite.any():
        raise InvalidInputError("cannot voxelise a cloud with no finite points")
    xyz = cloud.xyz.astype(np.float64)
    lo = xyz[finite].min(axis=0) if origin is None else np.asarray(origin, dtype=np.float64)
    if voxel_size is None:
        if resolution <= 0:
            raise InvalidInputError(f"resolution must be positive, got {resolution}")
        extent = float((xyz[finite].max(axis=0) - lo).max())
        voxel_size = extent / resolution if extent > 0 else 1.0
    if not (voxel_size > 0 and np.isfinite(voxel_size)):
        raise InvalidInputError(f"voxel_size must be positive metres, got {voxel_size}")
    if shape is None:
        cells = float((xyz[finite].max(axis=0) - lo).max()) / voxel_size
        if not cells < MAX_VOXELS_PER_AXIS:
            raise InvalidInputError(
                f"a voxel size of {voxel_size:.3g} m makes {cells:.3g} voxels along the cloud's longest "
                f"side, more than {MAX_VOXELS_PER_AXIS}; is the cloud in metres?"
            )
    with np.errstate(invalid="ignore"):
        ijk = np.floor((xyz - lo) / voxel_size)
    if shape is None:
        grid_shape = np.maximum(ijk[finite].max(axis=0).astype(np.int64) + 1, 1)
        if resolution is not None:
            # The point on the far face lands exactly on index `resolution`: keep it inside.
            grid_shape = np.minimum(grid_shape, resolution)
            ijk = np.minimum(ijk, grid_shape - 1)
    else:
        grid_shape = np.asarray(shape, dtype=np.int64)
    inside = finite & (ijk >= 0).all(axis=1) & (ijk < grid_shape).all(axis=1)
    ijk = ijk[inside].astype(np.int64)
    linear = np.ravel_multi_index(ijk.T, tuple(grid_shape))
    unique, inverse, counts = np.unique(linear, return_inverse=True, return_counts=True)
    coords = np.stack(np.unravel_index(unique, tuple(grid_shape)), axis=1).astype(np.int32)
    point_voxel = np.full(len(cloud), -1, dtype=np.int64)
    point_voxel[inside] = inverse

    def mean_of(values: np.ndarray) -> np.ndarray:
        # One bincount per column: several times faster than np.add.at.
        sums = np.stack([np.bincount(inverse, weights=column, minlength=len(unique)) for column in values.T], axis=1)
        return (sums / counts[:, None]).astype(np.float32)

    attrs: dict[str, np.ndarray] = {}
    if "occupancy" in attributes:
        attrs["occupancy"] = np.ones((len(unique), 1), dtype=np.float32)
    if "count" in attributes:
        attrs["count"] = counts.astype(np.float32)[:, None]
    if cloud.rgb is not None and ("rgb" in attributes or "gray" in attributes):
        rgb = mean_of(cloud.rgb[inside].astype(np.float32) / 255.0)
        if "rgb" in attributes:
            attrs["rgb"] = rgb
        if "gray" in attributes:
            attrs["gray"] = (rgb @ _GRAY_WEIGHTS)[:, None]
    if cloud.normals is not None and "normal" in attributes:
        normal = mean_of(np.nan_to_num(cloud.normals[inside].astype(np.float64)))
        norm = np.linalg.norm(normal, axis=1, keepdims=True)
        attrs["normal"] = np.divide(normal, norm, out=np.zeros_like(normal), where=norm > 0)
    return VoxelGrid(lo, float(voxel_size), tuple(int(s) for s in grid_shape), coords, attrs, point_voxel)


def voxel_cloud(
    cloud: PointCloud, *, voxel_size: float | None = None, resolution: int | None = None
) -> tuple[PointCloud, dict]:
    """The occupied voxel centres of ``cloud`` as a cloud with the voxel attributes, and a summary.

    Parameters
    ----------
    cloud : PointCloud
    voxel_size, resolution : optional
        As :func:`voxelize` (exactly one).

    Returns
    -------
    voxels : PointCloud
        One point per occupied voxel: its centre, the mean colour (0-255) and normal, and the
        other attributes (``occupancy``, ``gray``, ``count``) plus ``ijk``, the grid index, as fields.
    summary : dict
        ``points``, ``points_used`` (finite), ``voxels``, ``voxel_size``, ``shape``, ``origin``
        and ``attributes``.
    """
    grid = voxelize(cloud, voxel_size=voxel_size, resolution=resolution)
    attributes = dict(grid.attributes)
    rgb = attributes.pop("rgb", None)
    normals = attributes.pop("normal", None)
    fields = {name: values[:, 0] if values.shape[1] == 1 else values for name, values in attributes.items()}
    fields["ijk"] = grid.coords
    out = PointCloud(
        xyz=grid.centers(),
        rgb=None if rgb is None else np.rint(rgb * 255.0),
        normals=normals,
        fields=fields,
    )
    summary = {
        "points": len(cloud),
        "points_used": int((grid.point_voxel >= 0).sum()),
        "voxels": len(grid),
        "voxel_size": grid.voxel_size,
        "shape": list(grid.shape),
        "origin": grid.origin.tolist(),
        "attributes": list(grid.attributes),
    }
    return out, summary
