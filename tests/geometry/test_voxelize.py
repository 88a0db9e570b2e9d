import numpy as np
import pytest

from scenelabel import InvalidInputError, PointCloud
from scenelabel.geometry.voxelize import voxelize


def test_attributes_are_hand_computed_means():
    xyz = np.array([[0.01, 0.01, 0.01], [0.09, 0.05, 0.02], [0.15, 0.01, 0.01], [np.nan, 0, 0]])
    rgb = np.array([[255, 0, 0], [0, 0, 255], [0, 255, 0], [1, 1, 1]])
    normals = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]], dtype=np.float32)
    grid = voxelize(PointCloud(xyz, rgb=rgb, normals=normals), voxel_size=0.1)
    assert grid.shape == (2, 1, 1)
    assert grid.coords.tolist() == [[0, 0, 0], [1, 0, 0]]
    assert grid.point_voxel.tolist() == [0, 0, 1, -1]
    np.testing.assert_allclose(grid.attributes["count"][:, 0], [2, 1])
    np.testing.assert_allclose(grid.attributes["rgb"][0], [0.5, 0.0, 0.5])
    np.testing.assert_allclose(grid.attributes["gray"][0, 0], 0.5 * 0.299 + 0.5 * 0.114, rtol=1e-6)
    np.testing.assert_allclose(grid.attributes["normal"][0], [2**-0.5, 2**-0.5, 0], rtol=1e-6)


def test_resolution_puts_longest_side_in_n_voxels():
    xyz = np.random.default_rng(0).uniform(0, [2.0, 1.0, 0.5], size=(500, 3))
    xyz[0] = [2.0, 1.0, 0.5]
    grid = voxelize(PointCloud(xyz), resolution=80)
    assert grid.shape[0] == 80 and grid.point_voxel.min() >= 0


def test_bad_arguments_are_refused():
    cloud = PointCloud(np.zeros((3, 3)))
    with pytest.raises(InvalidInputError):
        voxelize(cloud)
    with pytest.raises(InvalidInputError):
        voxelize(PointCloud(np.full((2, 3), np.nan)), voxel_size=0.1)


def test_given_origin_and_shape_drop_outside_points_and_dense_views_agree():
    xyz = np.array([[0.05, 0.05, 0.05], [0.25, 0.05, 0.05], [-0.05, 0.0, 0.0], [0.35, 0.0, 0.0]])
    grid = voxelize(PointCloud(xyz), voxel_size=0.1, origin=[0, 0, 0], shape=[3, 1, 1])
    assert grid.shape == (3, 1, 1)
    assert grid.point_voxel.tolist() == [0, 1, -1, -1]
    assert grid.coords.tolist() == [[0, 0, 0], [2, 0, 0]]
    assert grid.occupancy()[:, 0, 0].tolist() == [True, False, True]
    np.testing.assert_allclose(grid.dense("count")[:, 0, 0, 0], [1, 0, 1])
    np.testing.assert_allclose(grid.centers(), [[0.05, 0.05, 0.05], [0.25, 0.05, 0.05]])


def test_voxel_cloud_has_one_point_per_voxel_with_its_attributes():
    from scenelabel.geometry.voxelize import voxel_cloud

    xyz = np.array([[0.01, 0.01, 0.01], [0.09, 0.05, 0.02], [0.15, 0.01, 0.01], [np.nan, 0, 0]])
    rgb = np.array([[255, 0, 0], [0, 0, 255], [0, 255, 0], [1, 1, 1]])
    voxels, summary = voxel_cloud(PointCloud(xyz, rgb=rgb), voxel_size=0.1)
    assert len(voxels) == 2 and voxels.fields["ijk"].tolist() == [[0, 0, 0], [1, 0, 0]]
    np.testing.assert_allclose(voxels.xyz, voxelize(PointCloud(xyz), voxel_size=0.1).centers())
    np.testing.assert_array_equal(voxels.rgb[0], [128, 0, 128])
    assert voxels.fields["count"].tolist() == [2, 1] and voxels.normals is None
    assert summary["points"] == 4 and summary["points_used"] == 3 and summary["voxels"] == 2
