"""RGB-D frames: intrinsics JSON, .log trajectories, depth/colour images, back-projection, fusion."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io.rgbd import (
    frame_to_cloud,
    fuse_frames,
    read_color,
    read_depth,
    read_frame,
    read_intrinsics,
    read_sequence,
    read_trajectory,
    write_color,
    write_depth,
    write_intrinsics,
    write_trajectory,
)
from scenelabel.types import CameraIntrinsics, RGBDFrame
from tests.conftest import data_path


def test_primesense_intrinsics_and_round_trip(tmp_path):
    intrinsics = read_intrinsics(data_path("open3d-testdata", "camera_primesense.json"))
    assert intrinsics == CameraIntrinsics.kinect()
    other = CameraIntrinsics(320, 240, 300.0, 310.0, 160.5, 118.0)
    write_intrinsics(tmp_path / "cam.json", other)
    assert read_intrinsics(tmp_path / "cam.json") == other


def test_trajectory_written_and_read(tmp_path):
    rng = np.random.default_rng(0)
    poses = []
    for _ in range(3):
        pose = np.eye(4)
        pose[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        pose[:3, 3] = rng.normal(size=3)
        poses.append(pose)
    write_trajectory(tmp_path / "t.log", poses)
    lines = (tmp_path / "t.log").read_text().splitlines()
    assert len(lines) == 15 and lines[5] == "1 1 2"
    back = read_trajectory(tmp_path / "t.log")
    assert len(back) == 3
    for a, b in zip(poses, back):
        np.testing.assert_array_equal(a, b)


def test_real_trajectories():
    poses = read_trajectory(data_path("open3d-testdata", "RGBD", "trajectory.log"))
    assert len(poses) == 5
    for pose in poses:
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6)
        np.testing.assert_array_equal(pose[3], [0, 0, 0, 1])
    assert len(read_trajectory(data_path("open3d-testdata", "RGBD", "odometry.log"))) == 5  # tab separated


def test_back_project_real_frame():
    root = data_path("open3d-testdata")
    intrinsics = read_intrinsics(root / "camera_primesense.json")
    frame = read_frame(root / "RGBD" / "color" / "00000.jpg", root / "RGBD" / "depth" / "00000.png", intrinsics)
    raw = read_depth(root / "RGBD" / "depth" / "00000.png", depth_scale=1.0)
    assert frame.depth.dtype == np.float32 and frame.color.shape == (480, 640, 3)
    valid = raw > 0
    cloud = frame_to_cloud(frame)
    assert len(cloud) == 640 * 480 and (cloud.width, cloud.height) == (640, 480)
    assert cloud.finite_mask().sum() == valid.sum()
    z = cloud.xyz[cloud.finite_mask(), 2]
    assert z.min() == pytest.approx(raw[valid].min() / 1000, rel=1e-6)
    assert z.max() == pytest.approx(raw.max() / 1000, rel=1e-6) and 2.0 < z.max() < 3.0
    # one pixel by hand: (u, v) = (600, 100)
    d = raw[100, 600] / 1000
    expected = [(600 - 319.5) * d / 525, (100 - 239.5) * d / 525, d]
    np.testing.assert_allclose(cloud.xyz[100 * 640 + 600], expected, rtol=1e-5)
    np.testing.assert_array_equal(cloud.rgb[100 * 640 + 600], frame.color[100, 600])
    near = frame_to_cloud(frame, max_depth=1.0, organized=False)
    assert len(near) == ((raw > 0) & (raw <= 1000)).sum() and near.xyz[:, 2].max() <= 1.0


def test_pose_and_fusion():
    root = data_path("open3d-testdata")
    intrinsics = read_intrinsics(root / "camera_primesense.json")
    poses = read_trajectory(root / "RGBD" / "trajectory.log")
    frames = [
        read_frame(
            root / "RGBD" / "color" / f"0000{i}.jpg",
            root / "RGBD" / "depth" / f"0000{i}.png",
            intrinsics,
            pose=poses[i],
        )
        for i in range(2)
    ]
    camera = frame_to_cloud(RGBDFrame(frames[0].depth, intrinsics, frames[0].color), organized=False)
    world = frame_to_cloud(frames[0], organized=False)
    np.testing.assert_allclose(world.xyz, camera.xyz @ poses[0][:3, :3].T + poses[0][:3, 3], atol=1e-5)
    fused = fuse_frames(frames)
    assert len(fused) == sum(int((f.depth > 0).sum()) for f in frames)
    np.testing.assert_array_equal(np.bincount(fused.fields["frame"]), [(f.depth > 0).sum() for f in frames])
    thin = fuse_frames(frames, voxel_size=0.02)
    assert 0 < len(thin) < len(fused) / 4 and thin.rgb is not None
    # consecutive frames see the same room: thinning both is barely more than thinning one
    assert len(thin) < 1.5 * len(fuse_frames(frames[:1], voxel_size=0.02))


def test_tiff_depth_and_colour():
    root = data_path("pcl-test", "grabber_sequences", "tiff")
    depth = read_depth(root / "frame_20121214T142255.814212_depth.tiff")
    color = read_color(root / "frame_20121214T142255.814212_rgb.tiff")
    assert depth.shape == (480, 640) and color.shape == (480, 640, 3) and 1.0 < depth.max() < 2.0


def test_image_round_trips(tmp_path):
    depth = np.array([[0.0, 1.2345], [np.nan, 65.0]], dtype=np.float32)
    write_depth(tmp_path / "d.png", depth)
    back = read_depth(tmp_path / "d.png")
    np.testing.assert_allclose(back, [[0, 1.234], [0, 65.0]], atol=1e-3)
    tiff = tmp_path / "f.tiff"
    import cv2

    cv2.imwrite(str(tiff), np.full((2, 2), 1.5, dtype=np.float32))
    np.testing.assert_array_equal(read_depth(tiff), np.full((2, 2), 1.5))
    color = np.zeros((2, 3, 3), dtype=np.uint8)
    color[0, 0] = [255, 0, 0]
    write_color(tmp_path / "c.png", color)
    np.testing.assert_array_equal(read_color(tmp_path / "c.png"), color)
    with pytest.raises(InvalidInputError, match="16 bits"):
        write_depth(tmp_path / "far.png", np.full((2, 2), 70.0))
    assert not (tmp_path / "far.png").exists()


def test_errors(tmp_path):
    (tmp_path / "bad.json").write_text('{"width": 640}')
    with pytest.raises(FormatError, match="bad.json"):
        read_intrinsics(tmp_path / "bad.json")
    (tmp_path / "bad.log").write_text("0 0 1\n1 0 0 0\n0 1 0 0\n")
    with pytest.raises(FormatError, match="5 per frame"):
        read_trajectory(tmp_path / "bad.log")
    (tmp_path / "nan.log").write_text("0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 x\n0 0 0 1\n")
    with pytest.raises(FormatError, match="not a number"):
        read_trajectory(tmp_path / "nan.log")
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    with pytest.raises(FormatError, match="broken.png.*corrupt PNG"):
        read_depth(tmp_path / "broken.png")
    write_color(tmp_path / "rgb.png", np.zeros((4, 4, 3), dtype=np.uint8))
    (tmp_path / "cut.png").write_bytes((tmp_path / "rgb.png").read_bytes()[:40])
    with pytest.raises(FormatError, match="cut.png.*cannot decode"):
        read_color(tmp_path / "cut.png")
    with pytest.raises(FormatError, match="channels"):
        read_depth(tmp_path / "rgb.png")
    write_depth(tmp_path / "small.png", np.ones((4, 4)))
    with pytest.raises(FormatError, match="small.png.*intrinsics"):
        read_frame(None, tmp_path / "small.png", CameraIntrinsics.kinect())
    with pytest.raises(FormatError, match="no such file"):
        read_color(tmp_path / "none.png")
    with pytest.raises(FormatError, match="is a directory, expected a file"):
        read_intrinsics(tmp_path)
    with pytest.raises(InvalidInputError):
        fuse_frames([])


def test_sequence_folder_round_trip(tmp_path):
    k = CameraIntrinsics(8, 6, 7.0, 7.0, 3.5, 2.5)
    poses = [np.eye(4), np.eye(4)]
    poses[1][0, 3] = 0.25
    frames = [
        RGBDFrame(np.full((6, 8), 1.0 + i, np.float32), k, np.full((6, 8, 3), 40 * i, np.uint8), pose)
        for i, pose in enumerate(poses)
    ]
    for i, frame in enumerate(frames):
        write_color(tmp_path / "color" / f"{i:06d}.png", frame.color)
        write_depth(tmp_path / "depth" / f"{i:06d}.png", frame.depth)
    write_intrinsics(tmp_path / "intrinsics.json", k)
    write_trajectory(tmp_path / "trajectory.log", poses)
    read = read_sequence(tmp_path)
    assert len(read) == 2 and read[1].intrinsics == k
    np.testing.assert_allclose(read[1].depth, 2.0)
    np.testing.assert_allclose(read[1].pose, poses[1])
    assert (read[1].color == 40).all()


def test_sequence_folder_errors(tmp_path):
    with pytest.raises(FormatError, match="folder"):
        read_sequence(tmp_path / "missing")
    (tmp_path / "depth").mkdir()
    write_depth(tmp_path / "depth" / "0.png", np.ones((4, 4), np.float32))
    with pytest.raises(FormatError, match="colour images"):
        read_sequence(tmp_path)
    write_color(tmp_path / "color" / "0.png", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(FormatError, match="trajectory"):
        read_sequence(tmp_path)
    write_trajectory(tmp_path / "trajectory.log", [np.eye(4), np.eye(4)])
    with pytest.raises(FormatError, match="2 poses for 1 frames"):
        read_sequence(tmp_path, intrinsics=CameraIntrinsics(4, 4, 4.0, 4.0, 1.5, 1.5))
