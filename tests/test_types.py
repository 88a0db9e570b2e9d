import numpy as np
import pytest

from scenelabel import InvalidInputError, LabelSet, PointCloud, VoxelGrid, as_point_cloud


def test_pointcloud_validates_shapes_and_selects():
    cloud = PointCloud(np.zeros((4, 3)), rgb=np.full((4, 3), 7), fields={"label": np.arange(4)})
    assert cloud.rgb.dtype == np.uint8
    sub = cloud.select(np.array([True, False, True, False]))
    assert len(sub) == 2 and list(sub.fields["label"]) == [0, 2]
    cloud.metadata["source"] = "scan.pcd"
    for copy in (cloud.select([0, 1]), cloud.with_fields(score=np.ones(4))):
        assert copy.metadata == {"source": "scan.pcd"} and copy.metadata is not cloud.metadata
    assert PointCloud(np.zeros((1, 3))).metadata == {}
    with pytest.raises(InvalidInputError):
        PointCloud(np.zeros((4, 2)))
    with pytest.raises(InvalidInputError):
        PointCloud(np.zeros((4, 3)), fields={"label": np.arange(3)})
    with pytest.raises(InvalidInputError):
        PointCloud(np.zeros((4, 3)), width=3, height=2)


def test_labelset_round_trip_and_colours():
    labels = LabelSet.from_names(["bowl", "cap"])
    assert labels.names == ("background", "bowl", "cap") and labels.background == 0
    assert LabelSet.from_dict(labels.to_dict()) == labels
    assert LabelSet.from_dict({**labels.to_dict(), "background": 1}) != labels
    colours = labels.colors_of(np.array([1, 2, 99]))
    assert (colours[0] == labels.colors[1]).all() and (colours[2] == 128).all()
    with pytest.raises(InvalidInputError):
        labels.id_of("sofa")


def test_default_colours_of_nine_classes_have_distinct_hues():
    import colorsys

    labels = LabelSet.from_names([f"c{i}" for i in range(9)])
    hues = sorted(colorsys.rgb_to_hsv(*(np.asarray(c) / 255.0))[0] * 360 for c in labels.colors[1:])
    gaps = np.diff(hues + [hues[0] + 360])
    assert gaps.min() >= 25  # no two classes are shades of one hue (once: a navy table, a blue cereal box)
    assert len({tuple(c) for c in LabelSet.from_names([f"c{i}" for i in range(19)]).colors}) == 20


def test_voxelgrid_dense_matches_sparse():
    grid = VoxelGrid(np.zeros(3), 0.1, (2, 3, 4), np.array([[0, 0, 0], [1, 2, 3]]), {"count": np.array([2.0, 5.0])})
    dense = grid.dense("count")
    assert dense.shape == (2, 3, 4, 1) and dense[1, 2, 3, 0] == 5 and dense.sum() == 7
    np.testing.assert_allclose(grid.centers()[1], [0.15, 0.25, 0.35])


class _FakeOpen3D:
    """Looks like an open3d.geometry.PointCloud to as_point_cloud: points, colours in [0, 1], normals."""

    def __init__(self, points, colors=None, normals=None):
        self.points, self.colors, self.normals = points, colors, normals

    def has_colors(self):
        return self.colors is not None

    def has_normals(self):
        return self.normals is not None


def test_as_point_cloud_takes_arrays_clouds_and_open3d():
    xyz = np.arange(12, dtype=np.float64).reshape(4, 3)
    cloud = PointCloud(xyz)
    assert as_point_cloud(cloud) is cloud
    np.testing.assert_array_equal(as_point_cloud(xyz).xyz, xyz)
    rgb = np.array([[0, 128, 255]] * 4, dtype=np.float64)
    coloured = as_point_cloud(np.concatenate([xyz, rgb], axis=1))
    np.testing.assert_array_equal(coloured.rgb, rgb.astype(np.uint8))
    np.testing.assert_array_equal(coloured.to_array(), np.concatenate([xyz, rgb], axis=1))
    unit = as_point_cloud(np.concatenate([xyz, rgb / 255.0], axis=1))  # colours in [0, 1]
    np.testing.assert_array_equal(unit.rgb, coloured.rgb)
    fake = as_point_cloud(_FakeOpen3D(xyz, colors=rgb / 255.0, normals=np.tile([0.0, 0.0, 1.0], (4, 1))))
    np.testing.assert_array_equal(fake.rgb, coloured.rgb)
    assert fake.normals[0, 2] == 1.0
    for bad in (np.zeros((4, 4)), np.zeros(3), "scan.pcd", 7, np.full((2, 6), 300.0)):
        with pytest.raises(InvalidInputError):
            as_point_cloud(bad)


def test_to_open3d_round_trip():
    pytest.importorskip("open3d")
    cloud = PointCloud(np.random.default_rng(0).normal(size=(5, 3)), rgb=np.full((5, 3), 51))
    back = as_point_cloud(cloud.to_open3d())
    np.testing.assert_allclose(back.xyz, cloud.xyz)
    np.testing.assert_array_equal(back.rgb, cloud.rgb)
