import numpy as np
import pytest

from scenelabel import InvalidInputError, PointCloud
from scenelabel.geometry.planes import (
    NoPlaneFoundError,
    Plane,
    find_ground_plane,
    fit_plane_ransac,
    level_transform,
    transform_cloud,
)


def _plane_points(rng, normal, offset, n, half=1.0, noise=0.005):
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.cross(normal, [0.0, 1.0, 0.0] if abs(normal[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-half, half, (n, 2))
    return -offset * normal + uv[:, :1] * e1 + uv[:, 1:] * e2 + rng.normal(0, noise, (n, 1)) * normal


def _table_scene(rng):
    """A floor at z = -0.3 (tilted 5 degrees about x), a table top at z = 0.45, clutter."""
    tilt = np.radians(5)
    floor_normal = np.array([0.0, -np.sin(tilt), np.cos(tilt)])
    floor = _plane_points(rng, floor_normal, 0.3, 6000, half=2.0)
    table = _plane_points(rng, [0, 0, 1], -0.45, 4000, half=0.5)
    clutter = rng.uniform([-2, -2, -0.3], [2, 2, 1.5], (2000, 3))
    return np.concatenate([floor, table, clutter, [[np.nan, 0, 0]]]), floor_normal


def test_plane_distance_is_signed_and_normalised():
    plane = Plane([0, 0, 2.0], -1.0)
    np.testing.assert_allclose(plane.normal, [0, 0, 1])
    np.testing.assert_allclose(plane.distance([[0, 0, 1.5], [3, 4, 0]]), [1.0, -0.5])
    with pytest.raises(InvalidInputError):
        Plane([0, 0, 0], 1.0)


def test_ransac_finds_noisy_plane_among_outliers():
    rng = np.random.default_rng(0)
    normal = np.array([1.0, 2.0, 2.0]) / 3
    xyz = np.concatenate([_plane_points(rng, normal, -0.7, 3000), rng.uniform(-2, 2, (3000, 3))])
    plane, inliers = fit_plane_ransac(xyz, distance_threshold=0.02, random_state=1)
    assert abs(plane.normal @ normal) > np.cos(np.radians(1))
    assert plane.normal[2] >= 0
    assert abs(abs(plane.offset) - 0.7) < 0.01
    truth = np.arange(len(xyz)) < 3000
    assert (inliers & truth).sum() > 0.99 * 3000
    assert (inliers & ~truth).sum() < 0.03 * 3000  # uniform outliers that happen to be near it


def test_axis_constraint_skips_the_largest_plane():
    rng = np.random.default_rng(1)
    wall = _plane_points(rng, [1, 0, 0], 0.0, 5000)
    floor = _plane_points(rng, [0, 0, 1], 1.0, 2000)
    xyz = np.concatenate([wall, floor])
    plane, _ = fit_plane_ransac(xyz, random_state=0)
    assert abs(plane.normal[0]) > 0.99
    plane, inliers = fit_plane_ransac(xyz, axis=[0, 0, -1], max_angle_deg=15, random_state=0)
    assert plane.normal[2] < -0.99 and inliers[5000:].mean() > 0.99
    with pytest.raises(NoPlaneFoundError):
        fit_plane_ransac(xyz, axis=[0, 1, 0], max_angle_deg=5, min_inliers=500, random_state=0)


def test_ground_is_below_the_table_and_levelled_to_z0():
    rng = np.random.default_rng(2)
    xyz, floor_normal = _table_scene(rng)
    rgb = np.zeros((len(xyz), 3), np.uint8)
    ground, inliers = find_ground_plane(PointCloud(xyz, rgb=rgb), random_state=0)
    assert ground.normal @ floor_normal > np.cos(np.radians(1))
    assert inliers[:6000].mean() > 0.95 and inliers[6000:10000].mean() < 0.01
    transform = level_transform(ground)
    np.testing.assert_allclose(transform[:3, :3] @ ground.normal, [0, 0, 1], atol=1e-12)
    cloud = PointCloud(xyz, normals=np.tile(floor_normal, (len(xyz), 1)), viewpoint=np.array([0, 0, 2, 1, 0, 0, 0.0]))
    level = transform_cloud(cloud, transform)
    assert abs(np.median(level.xyz[:6000, 2])) < 0.003
    assert abs(np.median(level.xyz[6000:10000, 2]) - (0.45 + 0.3 / np.cos(np.radians(5)))) < 0.05
    np.testing.assert_allclose(level.normals[0], transform[:3, :3] @ floor_normal, atol=1e-6)
    assert level.normals[0, 2] > np.cos(np.radians(1))
    assert np.isnan(level.xyz[-1]).any()
    # The viewpoint's position moves with the points and its orientation with the rotation.
    np.testing.assert_allclose(level.viewpoint[:3], transform[:3, :3] @ [0, 0, 2] + transform[:3, 3])
    assert abs(np.linalg.norm(level.viewpoint[3:]) - 1) < 1e-12


def test_a_plane_with_much_under_it_is_not_the_ground():
    """Seats and a table top of a room scanned without its floor, their legs under them."""
    rng = np.random.default_rng(3)
    tops = _plane_points(rng, [0, 0, 1], -0.45, 4000, half=1.0)
    legs = np.c_[rng.uniform(-1, 1, (1500, 2)), rng.uniform(0.0, 0.4, 1500)]
    backs = np.c_[rng.uniform(-1, 1, (1500, 2)), rng.uniform(0.5, 0.9, 1500)]
    with pytest.raises(NoPlaneFoundError, match="under it"):
        find_ground_plane(np.concatenate([tops, legs, backs]), random_state=0)
    # With its floor in view the floor is the ground, the legs standing on it.
    floor = _plane_points(rng, [0, 0, 1], 0.0, 4000, half=1.5)
    ground, _ = find_ground_plane(np.concatenate([tops, legs, backs, floor]), random_state=0)
    assert abs(ground.offset) < 0.01


def test_a_table_top_on_its_legs_is_not_the_ground():
    """A table seen from above without the floor: its legs are too few points for max_below."""
    rng = np.random.default_rng(4)
    top = _plane_points(rng, [0, 0, 1], -0.72, 6000, half=0.6)
    legs = np.concatenate([np.c_[rng.normal(x, 0.01, (50, 2)), rng.uniform(0.0, 0.7, 50)] for x in (-0.55, 0.55)])
    xyz = np.concatenate([top, legs, legs * [-1, 1, 1]])
    assert len(legs) * 2 < 0.05 * len(xyz)
    with pytest.raises(NoPlaneFoundError, match="footprint"):
        find_ground_plane(xyz, random_state=0)
    # A floor with a few stray points under it (a reflection) is still the ground.
    floor = _plane_points(rng, [0, 0, 1], 0.0, 8000, half=1.5)
    stray = np.c_[rng.uniform(-1.5, 1.5, (40, 2)), rng.uniform(-0.5, -0.1, 40)]
    ground, _ = find_ground_plane(np.concatenate([xyz, floor, stray]), random_state=0)
    assert abs(ground.offset) < 0.01


def test_level_transform_flips_to_up_hint_and_handles_upside_down():
    transform = level_transform(Plane([0, 0, -1], 0.5))  # the plane z = 0.5, normal down
    np.testing.assert_allclose(transform[:3, :3], np.eye(3))
    np.testing.assert_allclose(transform @ [1, 2, 0.5, 1], [1, 2, 0, 1])
    down = level_transform(Plane([0, 0, -1], 0.5), up_hint=(0, 0, -1))
    np.testing.assert_allclose(down @ [1, 2, 0.5, 1], [1, -2, 0, 1], atol=1e-12)
    kinect = level_transform(Plane([0, -1, 0], 0.8), up_hint=(0, -1, 0))  # camera frame: y down
    np.testing.assert_allclose(kinect @ [0.3, 0.8, 2.0, 1], [0.3, 2.0, 0.0, 1], atol=1e-12)


def test_transform_cloud_refuses_bad_matrices():
    cloud = PointCloud(np.zeros((2, 3)))
    with pytest.raises(InvalidInputError):
        transform_cloud(cloud, np.eye(3))
    with pytest.raises(InvalidInputError):
        transform_cloud(cloud, np.diag([1, 1, 0, 1.0]))
