"""Image evidence carried from RGB-D frames to the points, and its place in the MRF's data term."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.io.rgbd import frame_to_cloud
from scenelabel.learn.image_detectors import ImageDetectors
from scenelabel.learn.voxel_classifier import VoxelClassifier
from scenelabel.scene.fusion import image_evidence, organized_frame
from scenelabel.types import CameraIntrinsics, LabelSet, PointCloud, RGBDFrame

LABELS = LabelSet.from_names(["box", "ball"])
K = CameraIntrinsics(64, 48, 60.0, 58.0, 31.5, 23.5)


def _constant_detector(probability: float, n_features: int = 16) -> VoxelClassifier:
    """A detector whose calibrated probability is ``probability`` everywhere (zero weights)."""
    logit = np.log(probability / (1 - probability))
    arrays = {"coef": np.zeros(n_features, np.float32), "intercept": np.zeros(1), "platt": np.array([-1.0, -logit])}
    return VoxelClassifier.from_arrays(arrays)


def _detectors(p_box: float) -> ImageDetectors:
    clf = _constant_detector(p_box, n_features=4 * 4 * 18)  # the HOG map has 2 x 9 channels
    return ImageDetectors("hog", {"box": clf}, {"box": np.array([0.3, 0.3])})


def _wall_frame(depth: float = 1.0, pose: np.ndarray | None = None) -> RGBDFrame:
    rng = np.random.default_rng(0)
    color = (rng.random((K.height, K.width, 3)) * 255).astype(np.uint8)
    return RGBDFrame(np.full((K.height, K.width), depth, np.float32), K, color, np.eye(4) if pose is None else pose)


def test_an_organised_cloud_gives_back_its_camera():
    cloud = frame_to_cloud(_wall_frame(1.5))
    frame = organized_frame(cloud)
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(frame.intrinsics, name) == pytest.approx(getattr(K, name), rel=1e-3)
    np.testing.assert_allclose(frame.depth, 1.5, rtol=1e-5)


def test_points_seen_by_a_frame_take_its_pixels_and_hidden_points_stay_uniform():
    frame = _wall_frame(1.0)
    wall = frame_to_cloud(frame, organized=False)
    behind = PointCloud(wall.xyz[:10] * 2.0)  # the same rays, a metre behind the wall: hidden
    cloud = PointCloud(np.concatenate([wall.xyz, behind.xyz]))
    evidence = image_evidence(cloud, _detectors(0.8), LABELS, [frame])
    n = len(wall)
    assert evidence.seen[:n].all() and not evidence.seen[n:].any()
    p = np.exp(evidence.log_probabilities)
    odds = 0.8 / 0.2
    np.testing.assert_allclose(p[:n, LABELS.id_of("box")], odds / (odds + 2), rtol=1e-4)
    np.testing.assert_allclose(p[n:], 1.0 / len(LABELS), rtol=1e-5)
    assert evidence.summary()["frames"] == 1 and evidence.summary()["points_seen"] == n


def test_frames_are_averaged_in_log_space_and_poses_are_used():
    shift = np.eye(4)
    shift[0, 3] = 0.05  # the second camera 5 cm to the right sees the same wall
    frames = [_wall_frame(1.0), _wall_frame(1.0, shift)]
    cloud = frame_to_cloud(frames[0], organized=False)
    one = image_evidence(cloud, _detectors(0.8), LABELS, frames[:1]).log_probabilities
    both = image_evidence(cloud, _detectors(0.8), LABELS, frames)
    assert both.n_frames == 2
    np.testing.assert_allclose(both.log_probabilities, one, atol=1e-5)  # the same distribution from each frame


def test_an_organised_cloud_is_its_own_image():
    cloud = frame_to_cloud(_wall_frame(1.2))
    evidence = image_evidence(cloud, _detectors(0.9), LABELS)
    assert evidence.seen.all() and evidence.n_frames == 1
    box = np.exp(evidence.log_probabilities[:, LABELS.id_of("box")])
    np.testing.assert_allclose(box, 9.0 / 11.0, rtol=1e-4)


def test_bad_inputs_are_refused():
    with pytest.raises(InvalidInputError, match="organised"):
        image_evidence(PointCloud(np.zeros((5, 3), np.float32)), _detectors(0.5), LABELS)
    with pytest.raises(InvalidInputError, match="no frames"):
        image_evidence(PointCloud(np.zeros((5, 3), np.float32)), _detectors(0.5), LABELS, [])
    no_colour = frame_to_cloud(RGBDFrame(np.ones((4, 4), np.float32), CameraIntrinsics(4, 4, 4, 4, 1.5, 1.5)))
    with pytest.raises(InvalidInputError, match="colours"):
        organized_frame(no_colour)
