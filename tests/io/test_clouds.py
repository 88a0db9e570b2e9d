"""read_cloud / write_cloud: suffix dispatch, text clouds, errors."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io.clouds import SUFFIXES, read_cloud, write_cloud
from scenelabel.types import PointCloud


def small_cloud() -> PointCloud:
    rng = np.random.default_rng(1)
    return PointCloud(
        xyz=rng.normal(size=(20, 3)).astype(np.float32),
        rgb=rng.integers(0, 256, size=(20, 3), dtype=np.uint8),
        fields={"label": rng.integers(0, 5, size=20).astype(np.uint32)},
    )


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_every_suffix_round_trips_coordinates_and_colour(tmp_path, suffix):
    cloud = small_cloud()
    path = tmp_path / f"c{suffix.upper() if suffix == '.ply' else suffix}"
    write_cloud(path, cloud)
    back = read_cloud(path)
    np.testing.assert_array_equal(back.xyz.astype(np.float32), cloud.xyz)
    np.testing.assert_array_equal(back.rgb, cloud.rgb)
    if suffix in (".pcd", ".ply"):
        np.testing.assert_array_equal(back.fields["label"], cloud.fields["label"])


def test_text_layouts_and_pts_count_line(tmp_path):
    (tmp_path / "a.pts").write_text("2\n0 0 0 0.5 10 20 30\n1 1 1 0.25 40 50 60\n")
    cloud = read_cloud(tmp_path / "a.pts")
    np.testing.assert_array_equal(cloud.rgb, [[10, 20, 30], [40, 50, 60]])
    np.testing.assert_array_equal(cloud.fields["intensity"], [0.5, 0.25])
    (tmp_path / "b.xyz").write_text("# comment\n1 2 3\n4 5 6\n")
    assert len(read_cloud(tmp_path / "b.xyz")) == 2


def test_drop_nan_through_front_door(tmp_path):
    xyz = np.zeros((4, 3), dtype=np.float32)
    xyz[1] = np.nan
    write_cloud(tmp_path / "o.pcd", PointCloud(xyz, width=2, height=2), data="ascii")
    assert len(read_cloud(tmp_path / "o.pcd")) == 4
    assert len(read_cloud(tmp_path / "o.pcd", keep_nan=False)) == 3
    with pytest.raises(InvalidInputError, match="NaN"):
        write_cloud(tmp_path / "o.ply", read_cloud(tmp_path / "o.pcd"))
    assert not (tmp_path / "o.ply").exists()


@pytest.mark.parametrize(
    "name, content, match",
    [
        ("c.las", b"x", "unknown point-cloud suffix '.las'"),
        ("noext", b"x", "unknown point-cloud suffix"),
        ("missing.pcd", None, "no such file"),
        ("e.xyz", b"\n# nothing\n", "empty cloud"),
        ("w.xyz", b"1 2 3 4 5\n", "hold 5 values"),
        ("r.txt", b"1 2 3\n4 5\n", "do not all hold 3"),
        ("n.txt", b"1 2 3\n4 5 nan\n", "NaN or infinite"),
        ("c.xyz", b"1 2 3 300 0 0\n", "0..255"),
        ("t.txt", b"1 2 three\n", "not a number"),
        ("b.txt", b"\xff\xfe\x00", "non-text"),
    ],
)
def test_bad_inputs_raise_format_error(tmp_path, name, content, match):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(FormatError, match=match) as info:
        read_cloud(path)
    assert name in str(info.value)


def test_directory_and_bad_write_targets(tmp_path):
    (tmp_path / "d.pcd").mkdir()
    with pytest.raises(FormatError, match="directory"):
        read_cloud(tmp_path / "d.pcd")
    with pytest.raises(FormatError, match="directory"):
        write_cloud(tmp_path / "d.pcd", small_cloud())
    with pytest.raises(FormatError, match="suffix"):
        write_cloud(tmp_path / "out.obj", small_cloud())
    with pytest.raises(InvalidInputError, match="empty"):
        write_cloud(tmp_path / "out.xyz", PointCloud(np.zeros((0, 3))))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.pcd"]


def test_a_folder_s_text_files_with_words_are_no_clouds(tmp_path):
    from scenelabel.io.clouds import holds_points

    files = {
        "README.txt": "Kinect scans of the lab\n1 2 3\n",
        "scan.txt": "# x y z\n0.1 0.2 0.3\n",
        "scan.pts": "2\n0 0 0 1\n1 1 1 1\n",
        "empty.xyz": "",
        "mesh.off": "OFF\n",
    }
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    write_cloud(tmp_path / "scan.ply", PointCloud(np.zeros((3, 3))))
    held = {name: holds_points(tmp_path / name) for name in [*files, "scan.ply"]}
    assert held == {
        "README.txt": False,
        "scan.txt": True,
        "scan.pts": True,
        "empty.xyz": True,
        "mesh.off": False,
        "scan.ply": True,
    }
