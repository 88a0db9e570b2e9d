"""Image evidence for the 3D points: the detectors' per-pixel distributions carried to the cloud.

HMP3D equation 2 averages, over a voxel's points, ``alpha ln p_vox + (1 - alpha) ln p_im``;
``p_im`` of a point comes from the pixels that saw it. With a posed RGB-D sequence, each point
is projected into every frame and takes the pixel's distribution where the frame's depth there
agrees with the point's (it is the surface the pixel saw, not something behind it); a point's
``ln p_im`` is the mean over the frames that saw it, and a point no frame saw gets the uniform
distribution. An organised cloud (a single Kinect frame such as mOSD's) is its own image: point
``i`` is pixel ``i``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.learn.image_detectors import ImageDetectors, frame_view
from scenelabel.types import CameraIntrinsics, LabelSet, PointCloud, RGBDFrame

__all__ = ["ImageEvidence", "image_evidence", "organized_frame"]

# A point is the surface a pixel saw when their depths differ by at most this (metres, plus
# the share of the depth): Kinect noise at 3 m is about 2 cm.
_DEPTH_AGREEMENT = (0.02, 0.01)


@dataclass
class ImageEvidence:
    """Per-point image log-probabilities and how they were made.

    Attributes
    ----------
    log_probabilities : ndarray, shape (N, L), float32
        ``ln p_im(y | x)`` per point of the cloud, in label-id order.
    seen : ndarray, shape (N,), bool
        Points some frame's pixel saw.
    n_frames : int
    seconds : float
        Detection and projection time.
    """

    log_probabilities: np.ndarray
    seen: np.ndarray
    n_frames: int
    seconds: float

    def summary(self) -> dict:
        return {
            "frames": self.n_frames,
            "points_seen": int(self.seen.sum()),
            "seconds": round(self.seconds, 3),
        }


def organized_frame(cloud: PointCloud) -> RGBDFrame:
    """The RGB-D frame an organised cloud in camera coordinates was made from.

    The intrinsics are fitted to the points (``u = fx x / z + cx`` per column, likewise per
    row, by least squares), so any organised Kinect cloud works without a calibration file.
    """
    if not cloud.is_organized:
        raise InvalidInputError("only an organised cloud (an image of points) is its own frame")
    if cloud.rgb is None:
        raise InvalidInputError("the image detectors need the cloud's colours (rgb)")
    h, w = cloud.height, cloud.width
    xyz = cloud.xyz.reshape(h, w, 3).astype(np.float64)
    z = xyz[..., 2]
    valid = np.isfinite(xyz).all(axis=2) & (z > 0)
    if valid.sum() < 10:
        raise InvalidInputError("the organised cloud has too few valid points to recover its camera")
    rows, cols = np.nonzero(valid)
    fx, cx = np.polyfit(xyz[rows, cols, 0] / z[rows, cols], cols, 1)
    fy, cy = np.polyfit(xyz[rows, cols, 1] / z[rows, cols], rows, 1)
    depth = np.where(valid, z, 0.0).astype(np.float32)
    color = np.asarray(cloud.rgb, np.uint8).reshape(h, w, 3)
    return RGBDFrame(depth, CameraIntrinsics(w, h, float(fx), float(fy), float(cx), float(cy)), color)


def image_evidence(
    cloud: PointCloud,
    detectors: ImageDetectors,
    label_set: LabelSet,
    frames: Sequence[RGBDFrame] | None = None,
) -> ImageEvidence:
    """``ln p_im`` of every point of ``cloud`` from ``frames`` (or from the organised cloud itself).

    Parameters
    ----------
    cloud : PointCloud
        In the frames' world coordinates (what fusing the frames gives).
    detectors : ImageDetectors
    label_set : LabelSet
        The labels of the output columns (the labelling's, ``object`` included).
    frames : sequence of RGBDFrame, optional
        Posed colour frames; without them the cloud must be organised.
    """
    start = time.perf_counter()
    n, n_labels = len(cloud), len(label_set)
    if frames is None:
        frame = organized_frame(cloud)
        view = frame_view(frame)
        p = detectors.probabilities(view, label_set)
        rows, cols = np.divmod(np.arange(n), cloud.width)
        seen = view.stack.valid[rows // view.factor, cols // view.factor] & cloud.finite_mask()
        log_p = np.full((n, n_labels), -np.log(n_labels), np.float32)
        log_p[seen] = np.log(p[rows[seen] // view.factor, cols[seen] // view.factor])
        return ImageEvidence(log_p, seen, 1, time.perf_counter() - start)
    frames = list(frames)
    if not frames:
        raise InvalidInputError("no frames given for the image evidence")
    xyz = cloud.xyz.astype(np.float64)
    finite = cloud.finite_mask()
    total = np.zeros((n, n_labels), np.float64)
    count = np.zeros(n, np.int64)
    for frame in frames:
        view = frame_view(frame)
        p = detectors.probabilities(view, label_set)
        hit, rows, cols = _project(xyz, finite, frame.pose, view)
        total[hit] += np.log(p[rows, cols])
        count[hit] += 1
    seen = count > 0
    log_p = np.full((n, n_labels), -np.log(n_labels), np.float32)
    log_p[seen] = (total[seen] / count[seen, None]).astype(np.float32)
    return ImageEvidence(log_p, seen, len(frames), time.perf_counter() - start)


def _project(xyz: np.ndarray, finite: np.ndarray, pose: np.ndarray, view) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points a view's pixels saw (indices) and their pixel rows and columns."""
    k = view.intrinsics
    points = np.flatnonzero(finite)
    cam = (xyz[points] - pose[:3, 3]) @ pose[:3, :3]
    z = cam[:, 2]
    ahead = z > 1e-6
    points, cam, z = points[ahead], cam[ahead], z[ahead]
    cols = np.rint(k.fx * cam[:, 0] / z + k.cx).astype(np.int64)
    rows = np.rint(k.fy * cam[:, 1] / z + k.cy).astype(np.int64)
    inside = (rows >= 0) & (rows < k.height) & (cols >= 0) & (cols < k.width)
    points, rows, cols, z = points[inside], rows[inside], cols[inside], z[inside]
    depth = view.depth[rows, cols]
    agree = (depth > 0) & (np.abs(depth - z) <= _DEPTH_AGREEMENT[0] + _DEPTH_AGREEMENT[1] * z)
    return points[agree], rows[agree], cols[agree]
