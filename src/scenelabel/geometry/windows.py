"""Rectangular-prism windows: containment, cropping and window voxelisation.

A :class:`Box` is the region a voxel classifier looks at (HMP3D section II: "a rectangular
prism shaped region around that voxel based on the expected true size of the object").
Boxes stand upright in a levelled scene: they may turn about +z (yaw) but not tilt.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.geometry.normals import orient_outward
from scenelabel.geometry.voxelize import ATTRIBUTES, voxelize
from scenelabel.types import PointCloud, VoxelGrid

# Relative slack on the box faces so that a point placed exactly on a face (then rotated,
# with its rounding error) still counts as inside.
_FACE_TOLERANCE = 1e-9

ONE_OBJECT = 1.15
"""A thing at most this many window sides wide and window heights high may still be one object
of the window's class: its noise and flying points reach a little past the window (a soda can's
blob 10 % wider than its window was lost whole to off-centre windows); two touching objects
reach 1.2 sides and more, and a bookshelf a little wider than a chair's window is much higher."""

TALLER_SHARE = 0.25
"""A window under which more than this share of the points rise above one object of its class
(:data:`ONE_OBJECT` window heights) sees only the bottom of something taller
(:func:`under_something_taller`)."""


def under_something_taller(heights: np.ndarray, window_height: float) -> bool:
    """Whether a window ``window_height`` high sees only the bottom of what stands under it.

    ``heights`` are the heights above the support of that thing's points under the window. A
    coffee table's window on a sofa sees a seat with the back and arms cut off above it, on a
    bookshelf its lowest shelves, and on a table with chairs pushed under it the legs and seats:
    what a laden coffee table looks like. The labeller does not count such a window's response,
    and the training windows leave such negatives out.
    """
    return len(heights) > 0 and float((heights > window_height * ONE_OBJECT).mean()) > TALLER_SHARE


@dataclass
class Box:
    """An upright rectangular prism.

    Parameters
    ----------
    center : ndarray, shape (3,)
        World position of the box centre, metres.
    size : ndarray, shape (3,)
        Edge lengths along the box's own x, y, z axes, metres; all positive.
    yaw : float, default 0.0
        Rotation of the box about +z, radians (counter-clockwise seen from above): the box's
        x axis points along ``(cos yaw, sin yaw, 0)`` in the world.
    """

    center: np.ndarray
    size: np.ndarray
    yaw: float = 0.0

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, dtype=np.float64).reshape(-1)
        self.size = np.asarray(self.size, dtype=np.float64).reshape(-1)
        if self.center.shape != (3,) or self.size.shape != (3,):
            raise InvalidInputError(
                f"a box needs a 3-vector centre and size, got {self.center.shape} and {self.size.shape}"
            )
        if not (np.isfinite(self.center).all() and np.isfinite(self.size).all() and (self.size > 0).all()):
            raise InvalidInputError(
                f"a box needs a finite centre and positive finite size, got size {self.size.tolist()}"
            )
        self.yaw = float(self.yaw)
        if not np.isfinite(self.yaw):
            raise InvalidInputError(f"box yaw must be finite, got {self.yaw}")

    @property
    def rotation(self) -> np.ndarray:
        """The 3 x 3 matrix whose columns are the box's axes in world coordinates."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_local(self, xyz: np.ndarray) -> np.ndarray:
        """World points, shape (N, 3), in the box frame: origin at the centre, axes the box's.

        Returns float64, shape (N, 3); the box spans ``[-size / 2, size / 2]`` there.
        """
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        return (xyz - self.center) @ self.rotation

    def to_world(self, local: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_local`."""
        local = np.asarray(local, dtype=np.float64).reshape(-1, 3)
        return local @ self.rotation.T + self.center

    def contains(self, xyz: np.ndarray) -> np.ndarray:
        """Boolean mask, shape (N,), of points inside the box or on its faces (NaN: outside)."""
        return self._inside_local(self.to_local(xyz))

    def _inside_local(self, local: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return (np.abs(local) <= self.size / 2 * (1 + _FACE_TOLERANCE)).all(axis=1)

    def corners(self) -> np.ndarray:
        """The 8 corners in world coordinates, shape (8, 3); bit k of the row index picks +/- along axis k."""
        signs = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)], dtype=np.float64) * 2 - 1
        return self.to_world(signs * self.size / 2)


def crop(cloud: PointCloud, box: Box) -> PointCloud:
    """The points of ``cloud`` inside ``box`` (world coordinates kept), all fields kept.

    The result is unorganised; its ``fields`` keep every per-point array of the input.
    """
    return cloud.select(box.contains(cloud.xyz))


def window_shape(box: Box, resolution: int) -> tuple[float, tuple[int, int, int]]:
    """Voxel size (metres) and grid shape that :func:`voxelize_window` uses for ``box``.

    The longest side gets exactly ``resolution`` voxels; the others ``ceil(size / voxel_size)``.
    """
    if int(resolution) != resolution or resolution <= 0:
        raise InvalidInputError(f"window resolution must be a positive integer, got {resolution}")
    voxel_size = float(box.size.max()) / int(resolution)
    # The relative slack keeps 0.3 / 0.1 from becoming 4 voxels through rounding.
    shape = np.maximum(np.ceil(box.size / voxel_size * (1 - 1e-9)), 1).astype(int)
    return voxel_size, (int(shape[0]), int(shape[1]), int(shape[2]))


def _empty_attributes(cloud: PointCloud, attributes: Sequence[str]) -> dict[str, np.ndarray]:
    """Zero-row arrays for the attributes voxelize would have made from ``cloud``."""
    unknown = set(attributes) - set(ATTRIBUTES)
    if unknown:
        raise InvalidInputError(f"unknown voxel attributes {sorted(unknown)}; known: {', '.join(ATTRIBUTES)}")
    widths = {"occupancy": 1, "count": 1}
    if cloud.rgb is not None:
        widths.update(rgb=3, gray=1)
    if cloud.normals is not None:
        widths["normal"] = 3
    return {name: np.zeros((0, widths[name]), np.float32) for name in attributes if name in widths}


def voxelize_window(
    cloud: PointCloud,
    box: Box,
    *,
    resolution: int = 80,
    attributes: Sequence[str] = ATTRIBUTES,
) -> VoxelGrid:
    """Voxelise the points inside a window in the window's own frame.

    The grid's origin is the box's minimum corner in the box frame (``-size / 2``), its voxel
    size ``max(size) / resolution``, and its shape ``ceil(size / voxel_size)``, so every window
    of one size has the same grid shape whatever its contents or position. A point at local
    position ``p`` (see :meth:`Box.to_local`) lands in voxel ``floor((p + size / 2) / voxel_size)``,
    clipped into the grid for points on the far faces.

    Parameters
    ----------
    cloud : PointCloud
        World-coordinate points; normals, when present, are rotated into the box frame and
        turned away from the box's bottom centre (:func:`~scenelabel.geometry.normals.orient_outward`).
    box : Box
        The window.
    resolution : int, default 80
        Voxels along the box's longest side: HMP3D's "80 voxels per unit length" with objects
        scaled to unit size (paper section IV).
    attributes : sequence of str
        Voxel attributes, as in :func:`~scenelabel.geometry.voxelize.voxelize`.

    Returns
    -------
    VoxelGrid
        In the box frame (``origin = -size / 2``). ``point_voxel`` has one entry per point of
        the input ``cloud`` (-1 for points outside the box). May hold zero voxels when the box
        is empty.
    """
    voxel_size, shape = window_shape(box, resolution)
    local = box.to_local(cloud.xyz)
    inside = np.flatnonzero(box._inside_local(local))
    local = local[inside]
    origin = -box.size / 2
    ijk = np.clip(np.floor((local - origin) / voxel_size), 0, np.asarray(shape) - 1)
    point_voxel = np.full(len(cloud), -1, dtype=np.int64)
    if len(inside) == 0:
        return VoxelGrid(
            origin, voxel_size, shape, np.zeros((0, 3), np.int32), _empty_attributes(cloud, attributes), point_voxel
        )
    normals = None
    if cloud.normals is not None:
        # Signs from the window's own geometry (see orient_outward), not from whatever sensor
        # or estimator made the normals, so that training and scene windows agree.
        bottom_centre = np.array([0.0, 0.0, -box.size[2] / 2])
        normals = orient_outward(local, cloud.normals[inside] @ box.rotation.astype(np.float32), bottom_centre)
    # Hand voxelize the voxel centres: its attribute averaging is reused while the voxel of
    # each point is decided here, exactly, including points on the far faces.
    snapped = PointCloud(
        origin + (ijk + 0.5) * voxel_size,
        rgb=None if cloud.rgb is None else cloud.rgb[inside],
        normals=normals,
    )
    grid = voxelize(snapped, voxel_size=voxel_size, origin=origin, shape=shape, attributes=attributes)
    point_voxel[inside] = grid.point_voxel
    grid.point_voxel = point_voxel
    return grid
