"""Class windows on a blob: where a classifier's window stands, slides and when it is not needed.

A blob (what :func:`~scenelabel.geometry.segment.blobs` cut from a scene) is looked at by each
class's classifier through windows of the class's size, voxelised as the training windows are
(:func:`~scenelabel.geometry.windows.voxelize_window`): one centred on the blob, turned along
its principal axis and across it (:meth:`BlobWindows.probabilities`), and, where the blob is
wider than one object of the class, a grid of windows slid over it as the paper's detectors
slide over images (:meth:`BlobWindows.slide`). Windows that cannot see an object of the class
(a blob far smaller than its objects, or the bottom of something much taller) count as 0 and are
never coded.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from scenelabel.geometry.voxelize import voxelize
from scenelabel.geometry.windows import ONE_OBJECT, Box, under_something_taller, voxelize_window
from scenelabel.learn.model import SUPPORT_CLASSES, SceneModel
from scenelabel.types import PointCloud

# A sliding window claims the voxels within its side over this: the half-diagonal of the
# class's footprint, which the window side exceeds by 15 % (synth.samples.WINDOW_MARGIN).
_CLAIM_DIVISOR = 2.3
# Sliding windows step by this share of their side: every voxel of a blob then lies within a
# claimed half-footprint of some window centre.
_SLIDE_STEP = 0.4
# A blob lower and narrower than this share of a class's window is no object of the class.
_SPECK = 0.2
# Nor is a blob on the ground shorter, along its longer side, than this share of its furniture
# class's smaller objects (the model's object_lengths): a cabinet or a floor plant for a sofa. A
# partial view keeps more of an object's length. Tables are exempt: a top hides its underside,
# so their legs and pedestals come apart from them, shorter than any table, and are labelled on
# their own; so are the tabletop classes, whose objects are cut apart by their points and may
# come as a box's face.
_SHORTER = 0.6
# Nor is a blob on the ground lower than this share of its furniture class's window (tables
# exempt, as above): the floor's noise in bumps a few centimetres high, a rug, which windows
# centred on them, seeing the chairs around them, would take for chairs.
_FLAT = 0.1


def blob_placement(xy: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """Window centre (x, y) and the yaws to try: the blob's principal axis and across it."""
    mean = xy.mean(axis=0)
    if len(xy) >= 3:
        _, vectors = np.linalg.eigh(np.cov((xy - mean).T))
        axis = vectors[:, -1]
    else:
        axis = np.array([1.0, 0.0])
    yaw = float(np.arctan2(axis[1], axis[0]))
    local = (xy - mean) @ np.array([[axis[0], -axis[1]], [axis[1], axis[0]]])
    mid = (local.min(axis=0) + local.max(axis=0)) / 2
    centre = mean + mid @ np.array([[axis[0], axis[1]], [-axis[1], axis[0]]])
    return centre, [yaw, yaw + np.pi / 2]


def _yaw_frame(yaw: float) -> np.ndarray:
    """The 2 x 2 matrix whose columns are the horizontal axes at ``yaw`` and across it
    (``xy @ frame`` gives coordinates along them)."""
    return np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])


def _principal_length(xy: np.ndarray, yaw: float) -> float:
    """The blob's length along the longer of its axes at ``yaw`` and across it, between its 1st
    and 99th percentiles (the noise and flying points at depth edges widen a blob's full extent
    by tens of centimetres)."""
    local = xy @ _yaw_frame(yaw)
    return float((np.percentile(local, 99, axis=0) - np.percentile(local, 1, axis=0)).max())


class BlobWindows:
    """Classifier windows of some classes cut from one scene (thinned once for all blobs)."""

    def __init__(self, model: SceneModel, scene: PointCloud, classes: Sequence[str]) -> None:
        self.model = model
        self.classes = tuple(classes)
        # Windows see at most a couple of points per window voxel: thinning the cloud to half
        # the finest window voxel of these classes changes little but the time spent cropping.
        pitch = min((float(model.window_sizes[c].max()) / model.resolution for c in self.classes), default=1.0) / 2
        self.cloud = scene.select(_thin(scene.xyz, pitch))
        self.xyz = self.cloud.xyz.astype(np.float64)
        self.reach = {c: float(np.linalg.norm(model.window_sizes[c][:2])) / 2 for c in self.classes}
        bounded = {c for c in self.classes if model.groups[c] == "furniture" and c not in SUPPORT_CLASSES}
        self.shortest = {c: _SHORTER * model.object_lengths.get(c, 0.0) if c in bounded else 0.0 for c in self.classes}
        self.lowest = {c: _FLAT * float(model.window_sizes[c][2]) if c in bounded else 0.0 for c in self.classes}

    def _standing_windows(
        self,
        nearby: PointCloud,
        xy: np.ndarray,
        height: float,
        support_height: float,
        size: np.ndarray,
        yaws: Sequence[float],
    ) -> list:
        """The voxelised windows of one class at ``xy``, one per yaw, standing on the support.

        As the training windows: centred at the object's mid-height (``height`` above the
        support, at most the window's), so the support's surface is inside the bottom margin.
        """
        centre = (xy[0], xy[1], support_height + min(height, size[2]) / 2)
        return [
            voxelize_window(
                nearby, Box(centre, size, yaw), resolution=self.model.resolution, attributes=self.model.voxel_attributes
            )
            for yaw in yaws
        ]

    def probabilities(
        self,
        points: np.ndarray,
        support_height: float,
        *,
        classes: Sequence[str] | None = None,
        drop: np.ndarray | None = None,
        placement: tuple[np.ndarray, list[float]] | None = None,
    ) -> dict[str, float]:
        """Best-yaw ``p_vox`` of each class for the blob of ``points`` (levelled, (M, 3)).

        The windows stand on ``support_height``; ``drop`` masks thinned points to leave out;
        ``placement`` is the blob's :func:`blob_placement` where the caller has it. A class gets 0
        without a window where the blob is far smaller than its objects, or much taller
        (:func:`~scenelabel.geometry.windows.under_something_taller`, as a sliding window under
        something taller).
        """
        classes = self.classes if classes is None else tuple(classes)
        if not classes:
            return {}
        centre, yaws = blob_placement(points[:, :2]) if placement is None else placement
        bounded = any(self.shortest[name] > 0 for name in classes)
        length = _principal_length(points[:, :2], yaws[0]) if bounded else np.inf
        heights = points[:, 2] - support_height
        height = float(heights.max())
        offsets = self.xyz[:, :2] - centre
        dist2 = np.einsum("ij,ij->i", offsets, offsets)
        keep = np.ones(len(dist2), dtype=bool) if drop is None else ~drop
        diagonal = float(np.linalg.norm(points[:, :2].max(axis=0) - points[:, :2].min(axis=0)))
        jobs, grids = [], []
        out = {}
        for name in classes:
            size = self.model.window_sizes[name]
            low = height < _SPECK * size[2]
            if length < self.shortest[name] or height < self.lowest[name] or (low and diagonal < _SPECK * size[0]):
                out[name] = 0.0  # far smaller or lower than the objects of the class: no window needed
                continue
            if under_something_taller(heights, float(size[2])):
                out[name] = 0.0  # the bottom of something much taller than the class
                continue
            nearby = self.cloud.select(np.flatnonzero(keep & (dist2 <= self.reach[name] ** 2 * (1 + 1e-9))))
            grids += self._standing_windows(nearby, centre, height, support_height, size, yaws)
            jobs += [name] * len(yaws)
        if grids:
            features = self.model.features(grids)
            jobs = np.asarray(jobs)
            out.update(
                {
                    name: float(self.model.class_probability(name, features=features[jobs == name]).max())
                    for name in classes
                    if name not in out
                }
            )
        return {name: out[name] for name in classes}

    def slide(
        self,
        points: np.ndarray,
        voxel_xy: np.ndarray,
        support_height: float,
        centred: dict[str, float],
        placement: tuple[np.ndarray, list[float]] | None = None,
    ) -> dict[str, np.ndarray]:
        """Per-voxel ``p_vox`` of each class whose object is smaller than the blob of ``points``.

        A blob wider than one object of a class (touching objects, an object against a larger
        one) may hold several things: that class's window slides over it on a grid of
        :data:`_SLIDE_STEP` of the window's side, along the blob's principal axes, at two yaws,
        standing on the support, as the paper's detectors slide over images. Each voxel of the
        blob takes the best response of the windows centred within an object's half-footprint
        of it (the window side over :data:`_CLAIM_DIVISOR`), or of the nearest window. A blob
        that may still be one object of the class (:data:`~scenelabel.geometry.windows.ONE_OBJECT`)
        counts the window centred on it among them (:meth:`probabilities`, its responses
        ``centred``). A window standing under something much taller than the class
        (:func:`~scenelabel.geometry.windows.under_something_taller`) counts as 0.
        ``placement`` is as in :meth:`probabilities`.

        Returns
        -------
        dict of str -> ndarray, shape (len(voxel_xy),)
            Only the classes that slid; the others keep the single centred window's response.
        """
        centre, yaws = blob_placement(points[:, :2]) if placement is None else placement
        frame = _yaw_frame(yaws[0])
        local = (points[:, :2] - centre) @ frame
        lo, hi = local.min(axis=0), local.max(axis=0)
        blob_height = float(points[:, 2].max()) - support_height
        jobs, grids, positions, headed, taller = [], [], {}, set(), {}
        for name in self.classes:
            size = self.model.window_sizes[name]
            side = float(size[0])
            if ((hi - lo) <= side).all() or blob_height < self.lowest[name]:
                continue
            step = side * _SLIDE_STEP
            u = np.arange(lo[0], hi[0] + step / 2, step)
            v = np.arange(lo[1], hi[1] + step / 2, step)
            grid_uv = np.stack(np.meshgrid(u, v, indexing="ij"), -1).reshape(-1, 2)
            # Keep positions with some of the blob under them (not the empty corners of a bend).
            near = ((grid_uv[:, None, :] - local[None, :: max(1, len(local) // 2000), :]) ** 2).sum(-1).min(axis=1)
            grid_uv = grid_uv[near <= step**2]
            world = centre + grid_uv @ frame.T
            # One object of the class, noise and all, is at most a little wider and higher.
            if ((hi - lo) <= side * ONE_OBJECT).all() and blob_height <= size[2] * ONE_OBJECT:
                headed.add(name)
            positions[name] = world
            reach = self.reach[name]
            # The scene's points that any of these windows can reach, gathered once.
            region = np.flatnonzero(
                ((self.xyz[:, :2] >= world.min(axis=0) - reach) & (self.xyz[:, :2] <= world.max(axis=0) + reach)).all(
                    axis=1
                )
            )
            region_xy = self.xyz[region, :2]
            covered = []
            for xy in world:
                under = np.einsum("ij,ij->i", points[:, :2] - xy, points[:, :2] - xy) <= (side / 2) ** 2
                z = points[under, 2] - support_height
                covered.append(under_something_taller(z, float(size[2])))
                if covered[-1]:
                    continue  # its response would not count: no window needed
                offsets = region_xy - xy
                nearby = self.cloud.select(region[np.einsum("ij,ij->i", offsets, offsets) <= reach**2])
                height = float(z.max()) if len(z) else float(size[2])
                grids += self._standing_windows(nearby, xy, height, support_height, size, yaws)
                jobs += [name] * len(yaws)
            taller[name] = np.array(covered, dtype=bool)
        if not positions:
            return {}
        features = self.model.features(grids) if grids else None
        jobs = np.asarray(jobs)
        out = {}
        for name, world in positions.items():
            p = np.zeros(len(world))
            if (~taller[name]).any():
                p[~taller[name]] = (
                    self.model.class_probability(name, features=features[jobs == name])
                    .reshape(-1, len(yaws))
                    .max(axis=1)
                )
            if name in headed:
                world, p = np.vstack([centre, world]), np.r_[centred[name], p]
            d2 = ((voxel_xy[:, None, :] - world[None, :, :]) ** 2).sum(-1)
            claim = d2 <= (float(self.model.window_sizes[name][0]) / _CLAIM_DIVISOR) ** 2
            best = np.where(claim, p[None, :], -1.0).max(axis=1)
            out[name] = np.where(best >= 0, best, p[np.argmin(d2, axis=1)])
        return out


def _thin(xyz: np.ndarray, pitch: float) -> np.ndarray:
    """Indices, ascending, of one point per occupied cell of a ``pitch``-metre grid."""
    grid = voxelize(PointCloud(xyz), voxel_size=pitch, attributes=())
    return np.sort(np.unique(grid.point_voxel, return_index=True)[1])
