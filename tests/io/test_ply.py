"""PLY clouds: ascii / binary LE / BE round trips with custom properties, labelled output, errors."""

from __future__ import annotations

import numpy as np
import plyfile
import pytest

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io.ply import read_ply, read_ply_label_set, write_ply
from scenelabel.types import LabelSet, PointCloud
from tests.conftest import data_path


def labelled_cloud(n: int = 50, seed: int = 0) -> PointCloud:
    rng = np.random.default_rng(seed)
    return PointCloud(
        xyz=rng.normal(size=(n, 3)).astype(np.float32),
        rgb=rng.integers(0, 256, size=(n, 3), dtype=np.uint8),
        normals=rng.normal(size=(n, 3)).astype(np.float32),
        fields={
            "label": rng.integers(0, 4, size=n).astype(np.int32),
            "segment": rng.integers(0, 1000, size=n).astype(np.uint32),
            "distance": rng.random(n),
        },
    )


@pytest.mark.parametrize("text, byte_order", [(True, "="), (False, "<"), (False, ">")])
def test_round_trip_every_encoding_with_custom_properties(tmp_path, text, byte_order):
    cloud = labelled_cloud()
    path = tmp_path / "c.ply"
    write_ply(path, cloud, binary=True)
    # re-encode the file in the wanted encoding with plyfile itself
    original = plyfile.PlyData.read(str(path))
    plyfile.PlyData(original.elements, text=text, byte_order=byte_order).write(str(tmp_path / "re.ply"))
    back = read_ply(tmp_path / "re.ply")
    np.testing.assert_array_equal(back.xyz, cloud.xyz)
    np.testing.assert_array_equal(back.rgb, cloud.rgb)
    np.testing.assert_array_equal(back.normals, cloud.normals)
    assert list(back.fields) == ["label", "segment", "distance"]
    for name, values in cloud.fields.items():
        assert back.fields[name].dtype == values.dtype
        np.testing.assert_array_equal(back.fields[name], values)


def test_ascii_write_round_trips(tmp_path):
    cloud = labelled_cloud(10)
    write_ply(tmp_path / "a.ply", cloud, binary=False)
    assert (tmp_path / "a.ply").read_bytes().startswith(b"ply\nformat ascii 1.0\n")
    back = read_ply(tmp_path / "a.ply")
    np.testing.assert_array_equal(back.fields["segment"], cloud.fields["segment"])
    np.testing.assert_allclose(back.fields["distance"], cloud.fields["distance"])


def test_labelled_ply_has_class_colours_and_keeps_scan_colours(tmp_path):
    cloud = labelled_cloud()
    cloud.fields["label"] = cloud.fields["label"].astype(np.uint8)
    labels = LabelSet.from_names(["wall", "floor", "table"])
    path = tmp_path / "labelled.ply"
    write_ply(path, cloud, labels=labels)
    vertex = plyfile.PlyData.read(str(path))["vertex"]
    names = [p.name for p in vertex.properties]
    assert names[:3] == ["x", "y", "z"] and {"red", "green", "blue", "scan_red", "label", "segment"} <= set(names)
    assert vertex.data.dtype["label"] == np.dtype("<i4")
    class_rgb = np.stack([vertex.data[c] for c in ("red", "green", "blue")], axis=1)
    np.testing.assert_array_equal(class_rgb, labels.colors_of(cloud.fields["label"]))
    back = read_ply(path)
    np.testing.assert_array_equal(back.rgb, cloud.rgb)  # the scan's own colours come back
    np.testing.assert_array_equal(back.fields["label"], cloud.fields["label"])

    assert read_ply_label_set(path) == labels  # names, colours and background from the header


def test_class_names_with_spaces_come_back_and_foreign_plys_name_none(tmp_path):
    labels = LabelSet.from_names(["coffee mug", "table"], background="other stuff")
    cloud = PointCloud(np.zeros((3, 3)), fields={"label": np.array([0, 1, 2])})
    write_ply(tmp_path / "a.ply", cloud, labels=labels, binary=False)
    assert read_ply_label_set(tmp_path / "a.ply") == labels
    write_ply(tmp_path / "b.ply", cloud)
    assert read_ply_label_set(tmp_path / "b.ply") is None
    text = (tmp_path / "a.ply").read_bytes().replace(b"comment class 2 ", b"comment klass 2 ")
    (tmp_path / "c.ply").write_bytes(text)
    with pytest.raises(FormatError, match="class comments"):
        read_ply_label_set(tmp_path / "c.ply")


def test_an_alpha_of_zero_everywhere_is_written_opaque(tmp_path):
    rgb = np.full((4, 3), 200, dtype=np.uint8)
    for alpha, written in ((np.zeros(4, np.uint8), 255), (np.array([0, 10, 255, 0], np.uint8), None)):
        write_ply(tmp_path / "a.ply", PointCloud(np.zeros((4, 3)), rgb=rgb, fields={"alpha": alpha}))
        vertex = plyfile.PlyData.read(str(tmp_path / "a.ply"))["vertex"].data
        np.testing.assert_array_equal(vertex["alpha"], alpha if written is None else np.full(4, written))


def test_colour_aware_viewers_load_a_pcd_alpha_of_zero_as_opaque(tmp_path):
    pymeshlab = pytest.importorskip("pymeshlab", reason="pymeshlab (optional, test only) is not installed")
    cloud = PointCloud(
        np.random.default_rng(0).normal(size=(20, 3)),
        rgb=np.full((20, 3), 90, np.uint8),
        fields={"alpha": np.zeros(20, np.uint8), "label": np.zeros(20, np.int32)},
    )
    alphas = []
    for name, writer in (("ours.ply", write_ply), ("raw.ply", None)):
        if writer is None:  # what the writer did before: the PCD's alpha byte as it is
            record = np.array(
                [(*p, 90, 90, 90, 0) for p in cloud.xyz],
                dtype=[
                    ("x", "f4"),
                    ("y", "f4"),
                    ("z", "f4"),
                    ("red", "u1"),
                    ("green", "u1"),
                    ("blue", "u1"),
                    ("alpha", "u1"),
                ],
            )
            plyfile.PlyData([plyfile.PlyElement.describe(record, "vertex")]).write(str(tmp_path / name))
        else:
            writer(tmp_path / name, cloud, labels=LabelSet.from_names(["table"]))
        meshes = pymeshlab.MeshSet()
        meshes.load_new_mesh(str(tmp_path / name))
        alphas.append(meshes.current_mesh().vertex_color_matrix()[:, 3])
    assert (alphas[0] == 1.0).all() and (alphas[1] == 0.0).all()


def test_real_ply_files_read():
    cube = read_ply(data_path("pcl-test", "cube.ply"))
    assert len(cube) == 24 and cube.fields == {}
    bathtub = read_ply(data_path("open3d-testdata", "bathtub_0154.ply"))
    assert len(bathtub) == 1494 and bathtub.xyz.dtype == np.float32


def test_float_and_wide_colours_and_64_bit_fields(tmp_path):
    vertex = np.zeros(2, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("red", "f4"), ("green", "f4"), ("blue", "f4")])
    vertex["red"] = [1.0, 0.5]
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")]).write(str(tmp_path / "f.ply"))
    cloud = read_ply(tmp_path / "f.ply")
    assert cloud.xyz.dtype == np.float64
    np.testing.assert_array_equal(cloud.rgb[:, 0], [255, 128])
    wide = PointCloud(np.zeros((2, 3)), fields={"id": np.array([1, 2], dtype=np.int64)})
    write_ply(tmp_path / "w.ply", wide)
    assert read_ply(tmp_path / "w.ply").fields["id"].dtype == np.int32
    with pytest.raises(InvalidInputError, match="beyond 32 bits"):
        write_ply(tmp_path / "w2.ply", PointCloud(np.zeros((1, 3)), fields={"id": np.array([2**40])}))
    assert not (tmp_path / "w2.ply").exists()


_HEADER = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"


@pytest.mark.parametrize(
    "content, match",
    [
        (_HEADER + b"1 2 3\n", "truncated"),
        (_HEADER + b"1 2 3\n4 5 x\n", "malformed"),
        (_HEADER + b"1 2 3\n4 5 nan\n", "NaN or infinite"),
        (_HEADER.replace(b"vertex 2", b"vertex 0"), "empty cloud"),
        (_HEADER.replace(b"property float z\n", b"") + b"1 2\n3 4\n", "no x y z"),
        (_HEADER.replace(b"float x", b"floaty x"), "malformed"),
        (_HEADER.replace(b"vertex", b"point") + b"1 2 3\n4 5 6\n", "no vertex element"),
        (b"solid cube\nfacet normal 0 0 1\n", "malformed"),
    ],
)
def test_malformed_ply_raises_format_error(tmp_path, content, match):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(FormatError, match=match) as info:
        read_ply(path)
    assert "bad.ply" in str(info.value)


def test_truncated_binary_ply(tmp_path):
    write_ply(tmp_path / "c.ply", labelled_cloud())
    blob = (tmp_path / "c.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(blob[:-10])
    with pytest.raises(FormatError, match="t.ply.*truncated"):
        read_ply(tmp_path / "t.ply")


def test_missing_and_directory(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        read_ply(tmp_path / "none.ply")
    with pytest.raises(FormatError, match="directory"):
        read_ply(tmp_path)
