import numpy as np
import pytest

from scenelabel import InvalidInputError, PointCloud
from scenelabel.geometry.windows import ONE_OBJECT, Box, crop, under_something_taller, voxelize_window, window_shape


def _rotz(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_local_frame_follows_yaw():
    box = Box(center=[1.0, 2.0, 0.5], size=[0.4, 0.2, 1.0], yaw=np.pi / 2)
    # The box x axis points along world +y after a quarter turn.
    np.testing.assert_allclose(box.to_local([[1.0, 2.1, 0.5]]), [[0.1, 0.0, 0.0]], atol=1e-12)
    pts = np.random.default_rng(0).normal(size=(20, 3))
    np.testing.assert_allclose(box.to_world(box.to_local(pts)), pts, atol=1e-12)


def test_contains_and_crop_after_yaw():
    box = Box(center=[0, 0, 0], size=[2.0, 0.5, 1.0], yaw=np.deg2rad(30))
    axis_x = _rotz(np.deg2rad(30))[:, 0]
    axis_y = _rotz(np.deg2rad(30))[:, 1]
    xyz = np.array([0.99 * axis_x, 1.01 * axis_x, 0.24 * axis_y, 0.26 * axis_y, [0, 0, 0.5], [np.nan, 0, 0]])
    assert box.contains(xyz).tolist() == [True, False, True, False, True, False]
    cloud = PointCloud(xyz, fields={"label": np.arange(6)})
    assert crop(cloud, box).fields["label"].tolist() == [0, 2, 4]
    corners = box.corners()
    assert box.contains(corners).all()
    np.testing.assert_allclose(np.sort(np.linalg.norm(corners, axis=1)), np.full(8, np.linalg.norm([1, 0.25, 0.5])))


def test_window_shape_is_fixed_by_box_size():
    voxel_size, shape = window_shape(Box([0, 0, 0], [0.3, 0.2, 0.1]), 30)
    assert voxel_size == pytest.approx(0.01)
    assert shape == (30, 20, 10)
    # Non-multiples round up.
    assert window_shape(Box([5, 5, 5], [1.0, 0.55, 0.25]), 10)[1] == (10, 6, 3)


def test_point_lands_in_expected_voxel_after_yaw():
    yaw = np.deg2rad(40)
    box = Box(center=[3.0, -1.0, 0.7], size=[0.8, 0.4, 0.2], yaw=yaw)
    local = np.array([[0.0, 0.0, 0.0], [-0.39, -0.19, -0.09], [0.4, 0.2, 0.1], [0.123, -0.047, 0.031], [0.5, 0, 0]])
    world = box.to_world(local)
    normals = np.tile(_rotz(yaw)[:, 0], (5, 1))  # the box's own x axis
    rgb = np.array([[255, 0, 0]] * 5)
    grid = voxelize_window(PointCloud(world, rgb=rgb, normals=normals), box, resolution=80)
    assert grid.voxel_size == pytest.approx(0.01)
    assert grid.shape == (80, 40, 20)
    np.testing.assert_allclose(grid.origin, [-0.4, -0.2, -0.1])
    expected = [[40, 20, 10], [1, 1, 1], [79, 39, 19], [52, 15, 13]]
    assert grid.point_voxel[4] == -1
    got = grid.coords[grid.point_voxel[:4]].tolist()
    assert got == expected
    # In the box frame, and turned away from the box's bottom centre: the second point lies on
    # the -x side of it, so its normal flips.
    np.testing.assert_allclose(
        grid.attributes["normal"][grid.point_voxel[:4]], [[1, 0, 0], [-1, 0, 0], [1, 0, 0], [1, 0, 0]], atol=1e-6
    )
    np.testing.assert_allclose(grid.attributes["rgb"][:, 0], 1.0)


def test_window_normals_get_their_signs_from_the_window_not_the_input():
    # A cylinder's side with normals of random sign, and its top facing down: the window turns
    # the side outward and the top up, so both signs of the input give the same voxels.
    rng = np.random.default_rng(3)
    angle = rng.uniform(0, 2 * np.pi, 500)
    side = np.c_[0.05 * np.cos(angle), 0.05 * np.sin(angle), rng.uniform(0.0, 0.1, 500)]
    outward = np.c_[np.cos(angle), np.sin(angle), np.zeros(500)]
    top = np.c_[rng.uniform(-0.03, 0.03, (200, 2)), np.full(200, 0.1)]
    xyz = np.r_[side, top]
    box = Box(center=[0, 0, 0.06], size=[0.14, 0.14, 0.12], yaw=0.7)
    signs = rng.choice([-1.0, 1.0], 700)[:, None]
    given = np.r_[outward, np.tile([0.0, 0.0, -1.0], (200, 1))]
    a = voxelize_window(PointCloud(xyz, normals=given), box, resolution=20)
    b = voxelize_window(PointCloud(xyz, normals=given * signs), box, resolution=20)
    np.testing.assert_allclose(a.attributes["normal"], b.attributes["normal"], atol=1e-6)
    top_voxels = np.unique(a.point_voxel[500:])
    side_only = np.setdiff1d(np.unique(a.point_voxel[:500]), top_voxels)
    assert (a.attributes["normal"][top_voxels, 2] > 0).all()
    local = box.to_local(xyz)
    for voxel in side_only:
        centre = local[a.point_voxel == voxel].mean(axis=0)
        assert a.attributes["normal"][voxel, :2] @ centre[:2] > 0


def test_same_class_windows_share_shape_and_empty_windows_work():
    rng = np.random.default_rng(1)
    size = [0.162, 0.168, 0.144]  # the paper's coffee-mug window
    shapes = set()
    for _ in range(3):
        box = Box(rng.uniform(-2, 2, 3), size, yaw=rng.uniform(0, 2 * np.pi))
        pts = box.to_world(rng.uniform(-0.07, 0.07, (200, 3)))
        grid = voxelize_window(PointCloud(pts), box)
        shapes.add(grid.shape)
        assert (grid.point_voxel >= 0).all()
    assert shapes == {(78, 80, 69)}
    empty = voxelize_window(PointCloud(np.full((3, 3), 100.0)), Box([0, 0, 0], size))
    assert len(empty) == 0 and empty.shape == (78, 80, 69) and empty.attributes["occupancy"].shape == (0, 1)


def test_bad_boxes_are_refused():
    with pytest.raises(InvalidInputError):
        Box([0, 0, 0], [1, 0, 1])
    with pytest.raises(InvalidInputError):
        Box([0, 0], [1, 1, 1])
    with pytest.raises(InvalidInputError):
        window_shape(Box([0, 0, 0], [1, 1, 1]), 0)


def test_a_window_under_something_taller_sees_only_its_bottom():
    window_height = 0.5
    low = np.linspace(0.0, window_height, 100)  # a coffee table's height: its own class
    assert not under_something_taller(low, window_height)
    table = np.r_[np.linspace(0.0, 0.7, 40), np.full(60, 0.75)]  # legs, and a top above the window
    assert under_something_taller(table, window_height)
    # More than a quarter of the points above one object's height, not merely some of them.
    edge = window_height * ONE_OBJECT + 0.01
    assert not under_something_taller(np.r_[np.zeros(75), np.full(25, edge)], window_height)
    assert under_something_taller(np.r_[np.zeros(74), np.full(26, edge)], window_height)
    assert not under_something_taller(np.zeros(0), window_height)
