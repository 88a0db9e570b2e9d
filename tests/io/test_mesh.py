"""Mesh loading (OFF incl. the ModelNet header quirk, OBJ/STL/PLY/GLB) and surface sampling."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io.mesh import load_mesh, sample_surface
from tests.conftest import data_path

_SQUARE_OFF = "OFF\n4 1 0\n0 0 0\n2 0 0\n2 3 0\n0 3 0\n4 0 1 2 3\n"


def test_modelnet_one_line_header_quirk():
    path = data_path("modelnet40-samples", "zeaggler", "bathtub", "bathtub_0001.off")
    assert path.read_bytes().startswith(b"OFF3514 3546 0")
    mesh = load_mesh(path)
    assert mesh.vertices.shape == (3514, 3) and mesh.faces.shape == (3546, 3)


def test_every_modelnet_sample_loads(data_root):
    files = sorted((data_root / "modelnet40-samples").rglob("*.off"))
    assert len(files) == 11
    for path in files:
        header = path.read_text().split("\n", 2)
        counts = (header[0][3:] or header[1]).split()
        mesh = load_mesh(path)
        assert len(mesh.vertices) == int(counts[0]), path
        assert len(mesh.faces) >= int(counts[1]), path  # polygons become several triangles


def test_off_polygons_colours_and_comments(tmp_path):
    path = tmp_path / "q.off"
    path.write_text("OFF\n# a comment\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n4 0 1 2 3 255 0 0\n3 0 1 4 0 0 255\n")
    mesh = load_mesh(path)
    assert mesh.faces.shape == (3, 3)
    np.testing.assert_array_equal(mesh.visual.face_colors[:, :3], [[255, 0, 0], [255, 0, 0], [0, 0, 255]])


def test_sample_surface_honours_density_and_normals(tmp_path):
    path = tmp_path / "square.off"
    path.write_text(_SQUARE_OFF)
    mesh = load_mesh(path)
    assert mesh.area == pytest.approx(6.0)
    cloud = sample_surface(mesh, density=1000, random_state=0)
    assert len(cloud) == 6000
    assert np.allclose(cloud.xyz[:, 2], 0) and cloud.xyz[:, 0].min() >= 0 and cloud.xyz[:, 0].max() <= 2
    np.testing.assert_allclose(np.abs(cloud.normals[:, 2]), 1.0)
    # uniform: each half of the square holds about half the points
    assert abs((cloud.xyz[:, 0] < 1).mean() - 0.5) < 0.03
    again = sample_surface(mesh, density=1000, random_state=0)
    np.testing.assert_array_equal(again.xyz, cloud.xyz)
    assert len(sample_surface(mesh, n_points=17)) == 17


def test_sample_density_on_a_real_mesh():
    mesh = load_mesh(data_path("modelnet40-samples", "flux3d", "monitor", "test", "monitor_0466.off"))
    density = 2000 / mesh.area
    cloud = sample_surface(mesh, density=density, random_state=1)
    assert len(cloud) == 2000
    # points lie on the surface
    _, distance, _ = trimesh.proximity.closest_point(mesh, cloud.xyz[:200])
    assert distance.max() < 1e-6 * mesh.scale


def test_vertex_colours_are_interpolated():
    mesh = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], faces=[[0, 1, 2]], process=False)
    mesh.visual.vertex_colors = [[200, 0, 0, 255], [200, 0, 0, 255], [200, 0, 0, 255]]
    cloud = sample_surface(mesh, n_points=50, random_state=0)
    np.testing.assert_array_equal(cloud.rgb, np.tile([200, 0, 0], (50, 1)))


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".glb"])
def test_trimesh_formats_and_scene_merge(tmp_path, suffix):
    box = trimesh.creation.box(extents=(1, 2, 3))
    other = trimesh.creation.box(extents=(1, 1, 1))
    other.apply_translation((5, 0, 0))
    path = tmp_path / f"m{suffix}"
    scene = trimesh.Scene([box, other]) if suffix in (".glb", ".obj") else trimesh.util.concatenate([box, other])
    scene.export(str(path))
    mesh = load_mesh(path)
    assert mesh.area == pytest.approx(box.area + other.area)
    assert mesh.bounds[1, 0] == pytest.approx(5.5)


def test_up_axis_and_unit_scale(tmp_path):
    path = tmp_path / "tall.off"
    path.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 10 0\n3 0 1 2\n")
    mesh = load_mesh(path, up_axis="y", unit_scale=0.1)
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [0.1, 0, 1.0]], atol=1e-12)
    with pytest.raises(InvalidInputError):
        load_mesh(path, up_axis="x")


@pytest.mark.parametrize(
    "name, content, match",
    [
        ("t.off", "OFF\n4 1 0\n0 0 0\n1 0 0\n", "truncated"),
        ("e.off", "OFF\n0 0 0\n", "empty mesh"),
        ("h.off", "OFF\n", "lacks the vertex and face counts"),
        ("x.off", "PLY\n", "not an OFF file"),
        ("i.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "outside 0..2"),
        ("n.off", "OFF\n3 1 0\n0 0 0\n1 0 nan\n0 1 0\n3 0 1 2\n", "NaN or infinite"),
        ("v.off", "OFF\n3 1 0\n0 0 0\n1 0 a\n0 1 0\n3 0 1 2\n", "not a number"),
        ("b.obj", "garbage\n", "no triangle mesh"),
        ("b.stl", "garbage\n", "no triangle mesh|cannot read"),
        ("b.glb", "glTF\x02\x00\x00\x00", "cannot read mesh"),
        ("m.3ds", "x", "unknown mesh suffix"),
    ],
)
def test_broken_meshes_raise_format_error(tmp_path, name, content, match):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(FormatError, match=match) as info:
        load_mesh(path)
    assert name in str(info.value)


def test_missing_directory_and_bad_sampling(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        load_mesh(tmp_path / "none.obj")
    with pytest.raises(FormatError, match="directory"):
        load_mesh(tmp_path)
    (tmp_path / "sq.off").write_text(_SQUARE_OFF)
    mesh = load_mesh(tmp_path / "sq.off")
    for kwargs in ({}, {"density": 1, "n_points": 1}, {"density": -1.0}, {"density": 1e12}):
        with pytest.raises(InvalidInputError):
            sample_surface(mesh, **kwargs)
