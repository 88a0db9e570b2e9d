"""File descriptions behind ``scenelabel info``, called as library functions."""

import numpy as np
import pytest
import trimesh

from scenelabel.errors import FormatError
from scenelabel.io.clouds import write_cloud
from scenelabel.io.info import cloud_info, file_info
from scenelabel.types import PointCloud


def test_cloud_info_describes_fields_bounds_and_label_histograms(tmp_path):
    xyz = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [np.nan, 0.0, 0.0]])
    cloud = PointCloud(xyz, fields={"label": np.array([1, 1, 2], dtype=np.int32)}, width=3, height=1)
    write_cloud(tmp_path / "c.pcd", cloud)
    info = cloud_info(str(tmp_path / "c.pcd"))
    assert info["kind"] == "point cloud" and info["points"] == 3 and info["nan_points"] == 1
    assert info["organized"] is None and [f["name"] for f in info["fields"]] == ["x", "y", "z", "label"]
    assert info["bounds"] == [[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]
    assert info["histograms"]["label"] == {"distinct": 2, "top": [[1, 2], [2, 1]], "more": 0}
    assert file_info(tmp_path / "c.pcd") == info


def test_file_info_of_a_mesh_and_of_an_unknown_suffix(tmp_path):
    trimesh.creation.box().export(tmp_path / "box.off")
    info = file_info(tmp_path / "box.off")
    assert info["kind"] == "mesh" and info["faces"] == 12 and info["watertight"]
    assert info["area"] == pytest.approx(6.0)
    with pytest.raises(FormatError, match="unknown suffix"):
        file_info(tmp_path / "notes.docx")
