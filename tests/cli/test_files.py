"""``scenelabel info / convert / voxelize``: output, round trips, and one-line errors with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from scenelabel.cli import main
from scenelabel.io.clouds import read_cloud, write_cloud
from scenelabel.io.pcd import read_pcd_header
from scenelabel.types import PointCloud
from tests.conftest import data_path


def labelled(n: int = 200, seed: int = 0) -> PointCloud:
    rng = np.random.default_rng(seed)
    return PointCloud(
        xyz=rng.random((n, 3)).astype(np.float32),
        rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8),
        fields={"label": rng.integers(0, 30, n).astype(np.uint32), "segment": np.arange(n, dtype=np.int32)},
    )


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenelabel.cli", *args], capture_output=True, text=True, timeout=60)


def test_info_says_a_frame_of_a_room_floor_is_labelled_in_floor_mode(capsys):
    path = data_path("pcl-data-tutorials", "region_growing_rgb_tutorial.pcd")
    assert main(["info", str(path)]) == 0
    assert "auto mode   floor (one frame, its largest plane 2.95 m across)" in capsys.readouterr().out


def test_info_on_mosd_scene(capsys):
    path = data_path("pcl-mosd", "test", "test0.pcd")
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "points      307200" in out
    assert "organised   640 x 480" in out
    assert "fields      label x y z rgba" in out
    assert "types       U4 F4 F4 F4 U4" in out
    assert "auto mode   tabletop (one frame, its largest plane 1.04 m across)" in out
    assert main(["info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["points"] == 307200 and info["organized"] == [640, 480]
    assert [f["name"] for f in info["fields"]] == ["label", "x", "y", "z", "rgba"]
    assert info["auto_mode"] == "tabletop" and 0.9 < info["largest_plane_span"] < 1.2
    assert 0 < info["nan_points"] < 307200
    hist = info["histograms"]["label"]
    assert sum(c for _, c in hist["top"]) + 0 == 307200 and hist["more"] == 0


def test_info_histogram_top_20_and_more(tmp_path, capsys):
    write_cloud(tmp_path / "c.pcd", labelled())
    assert main(["info", "--json", str(tmp_path / "c.pcd")]) == 0
    info = json.loads(capsys.readouterr().out)
    seg = info["histograms"]["segment"]
    assert len(seg["top"]) == 20 and seg["more"] == 180 and seg["distinct"] == 200
    assert info["histograms"]["label"]["distinct"] <= 30
    assert main(["info", str(tmp_path / "c.pcd")]) == 0
    assert "and 180 more" in capsys.readouterr().out


def test_info_on_mesh(capsys):
    path = data_path("modelnet40-samples", "zeaggler", "bathtub", "bathtub_0001.off")
    assert main(["info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "mesh" and info["vertices"] == 3514 and info["faces"] == 3546 and info["area"] > 0


def test_truncated_compressed_pcd_gives_one_line_and_exit_2(tmp_path):
    source = data_path("pcl-mosd", "test", "test0.pcd")
    blob = source.read_bytes()
    broken = tmp_path / "truncated.pcd"
    broken.write_bytes(blob[: len(blob) // 2])
    result = run_cli("info", str(broken))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert lines[0].startswith(f"scenelabel: error: {broken}: truncated")


def test_convert_round_trip_keeps_fields(tmp_path, capsys):
    cloud = labelled()
    write_cloud(tmp_path / "in.pcd", cloud)
    assert main(["convert", str(tmp_path / "in.pcd"), str(tmp_path / "out.ply")]) == 0
    assert main(["convert", str(tmp_path / "out.ply"), str(tmp_path / "back.pcd"), "--data", "ascii"]) == 0
    assert "wrote" in capsys.readouterr().out
    back = read_cloud(tmp_path / "back.pcd")
    assert read_pcd_header(tmp_path / "back.pcd").data == "ascii"
    np.testing.assert_array_equal(back.xyz, cloud.xyz)
    np.testing.assert_array_equal(back.rgb, cloud.rgb)
    for name in ("label", "segment"):
        np.testing.assert_array_equal(back.fields[name], cloud.fields[name])


def test_convert_drop_nan(tmp_path):
    xyz = np.zeros((4, 3), dtype=np.float32)
    xyz[0] = np.nan
    write_cloud(tmp_path / "o.pcd", PointCloud(xyz, width=2, height=2))
    assert main(["convert", str(tmp_path / "o.pcd"), str(tmp_path / "o.ply")]) == 2
    assert not (tmp_path / "o.ply").exists()
    assert main(["convert", "--drop-nan", str(tmp_path / "o.pcd"), str(tmp_path / "o.ply")]) == 0
    assert len(read_cloud(tmp_path / "o.ply")) == 3


@pytest.mark.parametrize(
    "setup, args, message",
    [
        ("dir", ["convert", "{d}/folder", "{d}/out.pcd"], "folder: is a directory"),
        ("none", ["convert", "{d}/missing.pcd", "{d}/out.pcd"], "missing.pcd: no such file"),
        ("bad", ["convert", "{d}/bad.pcd", "{d}/out.ply"], "bad.pcd: unknown DATA kind"),
        ("good", ["convert", "{d}/good.pcd", "{d}/out.las"], "out.las: unknown point-cloud suffix"),
        ("good", ["convert", "{d}/good.pcd", "{d}/out.ply", "--data", "ascii"], "--data applies to PCD output only"),
        ("dir", ["info", "{d}/folder"], "folder: is a directory"),
        ("none", ["info", "{d}/missing.pcd"], "missing.pcd: no such file"),
        ("good", ["info", "{d}/good.doc"], "unknown suffix"),
        ("empty", ["info", "{d}/empty.pcd"], "empty.pcd: empty cloud"),
        ("bad", ["voxelize", "{d}/bad.pcd", "--voxel-size", "0.1", "-o", "{d}/out.ply"], "bad.pcd: unknown DATA kind"),
        (
            "good",
            ["voxelize", "{d}/good.pcd", "--voxel-size", "-1", "-o", "{d}/out.ply"],
            "--voxel-size must be a positive",
        ),
        (
            "good",
            ["voxelize", "{d}/good.pcd", "--voxel-size", "1e-12", "-o", "{d}/out.ply"],
            "good.pcd: a voxel size of 1e-12 m",
        ),
        (
            "good",
            ["voxelize", "{d}/good.pcd", "--resolution", "1000000000", "-o", "{d}/out.ply"],
            "--resolution must lie in",
        ),
        (
            "good",
            ["voxelize", "{d}/good.pcd", "--resolution", "4", "-o", "{d}/good.pcd/out.ply"],
            "good.pcd: is a file, not a folder",
        ),
        ("good", ["convert", "{d}/good.pcd", "{d}/good.pcd/sub/out.ply"], "good.pcd: is a file, not a folder"),
        ("good", ["convert", "{d}/good.pcd", "{d}/folder"], "folder: is a folder, expected a file"),
        (
            "nan",
            ["voxelize", "{d}/nan.pcd", "--resolution", "10", "-o", "{d}/out.ply"],
            "nan.pcd: cannot voxelise a cloud with no finite points",
        ),
    ],
)
def test_user_mistakes_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, setup, args, message):
    (tmp_path / "folder").mkdir()
    if setup == "bad":
        (tmp_path / "bad.pcd").write_bytes(b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA zip\n")
    elif setup == "good":
        write_cloud(tmp_path / "good.pcd", labelled(5))
        (tmp_path / "good.doc").write_text("x")
    elif setup == "empty":
        (tmp_path / "empty.pcd").write_bytes(b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 0\nDATA ascii\n")
    elif setup == "nan":
        write_cloud(tmp_path / "nan.pcd", PointCloud(np.full((2, 3), np.nan, dtype=np.float32)))
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main([a.format(d=tmp_path) for a in args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("scenelabel: error: ") and message in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, no temporary left


def test_voxelize_writes_centres_with_attributes(tmp_path, capsys):
    xyz = np.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.3], [0.7, 0.1, 0.1], [0.9, 0.9, 0.9]], dtype=np.float32)
    rgb = np.array([[255, 0, 0], [0, 0, 255], [10, 10, 10], [0, 0, 0]], dtype=np.uint8)
    write_cloud(tmp_path / "in.pcd", PointCloud(xyz, rgb=rgb))
    assert main(["voxelize", str(tmp_path / "in.pcd"), "--voxel-size", "0.5", "-o", str(tmp_path / "v.pcd")]) == 0
    assert "3 occupied voxels" in capsys.readouterr().out
    grid = read_cloud(tmp_path / "v.pcd")
    order = np.lexsort(grid.fields["ijk"].T[::-1])
    np.testing.assert_allclose(grid.xyz[order], [[0.25, 0.25, 0.25], [0.75, 0.25, 0.25], [0.75, 0.75, 0.75]], atol=1e-6)
    np.testing.assert_array_equal(grid.fields["count"][order], [2, 1, 1])
    np.testing.assert_array_equal(grid.rgb[order][0], [128, 0, 128])  # mean of red and blue
    assert grid.fields["ijk"].shape == (3, 3) and set(grid.fields) >= {"occupancy", "gray", "count", "ijk"}
    assert main(["voxelize", str(tmp_path / "in.pcd"), "--resolution", "4", "-o", str(tmp_path / "v.ply")]) == 0
    assert read_cloud(tmp_path / "v.ply").fields["ijk_0"].max() == 3


def test_voxelize_needs_exactly_one_size(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["voxelize", "in.pcd", "-o", "out.pcd"])
    assert info.value.code == 2
    with pytest.raises(SystemExit):
        main(["voxelize", "in.pcd", "--voxel-size", "1", "--resolution", "2", "-o", "out.pcd"])
    capsys.readouterr()
