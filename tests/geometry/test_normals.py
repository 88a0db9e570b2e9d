import numpy as np
import pytest

from scenelabel import InvalidInputError, PointCloud
from scenelabel.geometry.normals import estimate_normals, with_normals


def _angles_deg(a, b):
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def _sphere(n, radius=0.5, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def test_sphere_normals_point_outward_within_two_degrees():
    xyz = _sphere(20000)
    # Each point seen from outside, along its own radius: normals must face out.
    normals = estimate_normals(xyz, k=20, view_origins=3 * xyz)
    assert normals.dtype == np.float32
    assert np.percentile(_angles_deg(normals, xyz), 99) < 2.0


def test_sphere_normals_face_an_inside_viewpoint():
    xyz = _sphere(5000, seed=1)
    normals = estimate_normals(xyz, k=20, viewpoint=[0, 0, 0])
    assert np.percentile(_angles_deg(normals, -xyz), 99) < 2.0


def test_noisy_tilted_plane_and_orientation():
    rng = np.random.default_rng(2)
    uv = rng.uniform(-1, 1, (8000, 2))
    normal = np.array([0.3, -0.2, 0.9])
    normal /= np.linalg.norm(normal)
    e1 = np.cross(normal, [1, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    xyz = uv[:, :1] * e1 + uv[:, 1:] * e2 + rng.normal(0, 0.001, (8000, 1)) * normal
    up = estimate_normals(xyz, k=30)  # default: toward +z
    assert np.percentile(_angles_deg(up, np.tile(normal, (8000, 1))), 99) < 2.0
    below = estimate_normals(xyz, k=30, viewpoint=-5 * normal)
    assert np.percentile(_angles_deg(below, np.tile(-normal, (8000, 1))), 99) < 2.0
    hybrid = estimate_normals(xyz, k=30, radius=0.1, workers=1)
    assert np.percentile(_angles_deg(hybrid, np.tile(normal, (8000, 1))), 99) < 2.0


def test_nan_rows_and_isolated_points_get_nan():
    xyz = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [np.nan, 0, 0], [50, 50, 50]], dtype=float)
    normals = estimate_normals(xyz, k=4, radius=2.0)
    assert np.isnan(normals[4]).all() and np.isnan(normals[5]).all()
    np.testing.assert_allclose(normals[:4], np.tile([0, 0, 1], (4, 1)), atol=1e-6)


def test_with_normals_uses_cloud_viewpoint():
    xyz = _sphere(10000, seed=3)
    cloud = PointCloud(xyz, fields={"label": np.zeros(10000, int)}, viewpoint=np.array([0, 0, 0, 1, 0, 0, 0.0]))
    out = with_normals(cloud, k=20)
    assert out.fields["label"].shape == (10000,) and cloud.normals is None
    assert np.percentile(_angles_deg(out.normals, -xyz), 99) < 2.0


def test_bad_arguments():
    with pytest.raises(InvalidInputError):
        estimate_normals(np.zeros((5, 2)))
    with pytest.raises(InvalidInputError):
        estimate_normals(np.zeros((5, 3)), k=2)
    with pytest.raises(InvalidInputError):
        estimate_normals(np.zeros((5, 3)), viewpoint=[0, 0, 0], view_origins=np.zeros((5, 3)))


def _range_image(height=120, width=160, f=140.0):
    """A camera at the origin looking along +z at a ball (radius 0.3 m, 1.5 m away) before a tilted
    wall: the points, their row-major pixels, the true normals (facing the camera), the image shape."""
    v, u = np.mgrid[0:height, 0:width]
    rays = np.stack([(u - width / 2 + 0.5) / f, (v - height / 2 + 0.5) / f, np.ones(u.shape)], axis=-1).reshape(-1, 3)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    centre, radius = np.array([0.1, 0.0, 1.5]), 0.3
    b = rays @ centre
    disc = b**2 - (centre @ centre - radius**2)
    t_ball = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    wall_n = np.array([0.2, 0.1, -1.0]) / np.linalg.norm([0.2, 0.1, -1.0])  # faces the camera
    t_wall = (wall_n @ np.array([0, 0, 2.5])) / (rays @ wall_n)
    t = np.minimum(t_ball, t_wall)
    xyz = rays * t[:, None]
    truth = np.where((t_ball < t_wall)[:, None], (xyz - centre) / radius, wall_n)
    keep = np.flatnonzero(np.abs(rays[:, 0]) < 0.45)  # a band of invalid pixels at both sides
    return xyz[keep], keep, truth[keep], (height, width)


def test_organised_normals_match_the_truth_and_the_kd_tree_on_a_ball_before_a_wall():
    from scenelabel.geometry.normals import estimate_normals_organized, surface_normals

    xyz, pixels, truth, shape = _range_image()
    image = estimate_normals_organized(xyz, pixels, shape, k=20, viewpoint=np.zeros(3))
    knn = estimate_normals(xyz, k=20, viewpoint=np.zeros(3))
    assert image.dtype == np.float32 and np.isfinite(image).all()
    assert np.percentile(_angles_deg(image, truth), 99) < 3.0
    between = _angles_deg(image, knn)
    assert np.median(between) < 1.0 and np.percentile(between, 99) < 3.0
    np.testing.assert_array_equal(
        surface_normals(xyz, pixels=pixels, image_shape=shape, k=20, viewpoint=np.zeros(3)), image
    )  # the front door takes the image for an organised cloud
    np.testing.assert_array_equal(surface_normals(xyz, k=20, viewpoint=np.zeros(3)), knn)
    with pytest.raises(InvalidInputError, match="organised"):
        surface_normals(xyz, method="image")
    with pytest.raises(InvalidInputError, match="distinct"):
        estimate_normals_organized(xyz, np.zeros(len(xyz), int), shape)


def test_normals_on_a_grid_stay_accurate_on_dense_and_sparse_samplings():
    # A sphere sampled densely and sparsely: with a spacing, both take their neighbourhoods
    # among one point per cell, so dense sampling does not shrink the neighbourhood into noise.
    rng = np.random.default_rng(5)

    def sphere(n):
        v = rng.normal(size=(n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        return 0.1 * v + rng.normal(0, 0.001, (n, 3)), v

    for n in (20_000, 200_000):
        xyz, truth = sphere(n)
        normals = estimate_normals(xyz, k=20, spacing=0.005, viewpoint=np.zeros(3))
        cos = np.abs(np.einsum("ij,ij->i", normals, truth))
        assert np.median(cos) > np.cos(np.radians(8))
    with pytest.raises(InvalidInputError, match="spacing"):
        estimate_normals(xyz, spacing=0.0)
