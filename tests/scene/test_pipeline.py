"""The scene-labelling pipeline on small scenes built with numpy: a floor, a box table, objects."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from conftest import tiny_hmp3d
from scipy.spatial.transform import Rotation

from scenelabel.errors import InvalidInputError
from scenelabel.geometry.windows import Box, voxelize_window
from scenelabel.learn.model import SceneModel
from scenelabel.learn.voxel_classifier import VoxelClassifier
from scenelabel.scene.blob_windows import BlobWindows
from scenelabel.scene.pipeline import combine_probabilities, label_scene
from scenelabel.types import LabelSet, PointCloud

LABELS = LabelSet.from_names(["can", "box", "chair", "table"])
GROUPS = {"can": "tabletop", "box": "tabletop", "chair": "furniture", "table": "furniture"}
SPACING = 0.012
TABLE_TOP = 0.72


def _box_surface(center, size, label, spacing=SPACING, bottom=False):
    """Points and outward normals on the faces of an axis-aligned box (no bottom face by default)."""
    center, size = np.asarray(center, float), np.asarray(size, float)
    xyz, normals = [], []
    for axis in range(3):
        for sign in (-1, 1):
            if axis == 2 and sign == -1 and not bottom:
                continue
            u, v = [a for a in range(3) if a != axis]
            nu, nv = max(2, int(size[u] / spacing)), max(2, int(size[v] / spacing))
            gu, gv = np.meshgrid(np.linspace(-0.5, 0.5, nu), np.linspace(-0.5, 0.5, nv), indexing="ij")
            face = np.zeros((gu.size, 3))
            face[:, u], face[:, v], face[:, axis] = gu.ravel() * size[u], gv.ravel() * size[v], sign * size[axis] / 2
            xyz.append(face + center)
            n = np.zeros_like(face)
            n[:, axis] = sign
            normals.append(n)
    xyz, normals = np.concatenate(xyz), np.concatenate(normals)
    return xyz, normals, np.full(len(xyz), LABELS.id_of(label) if label else 0)


def _cylinder(center_xy, z0, radius, height, label, spacing=SPACING):
    turns = max(8, int(2 * np.pi * radius / spacing))
    rows = max(2, int(height / spacing))
    a, h = np.meshgrid(np.linspace(0, 2 * np.pi, turns, endpoint=False), np.linspace(0, height, rows), indexing="ij")
    side = np.c_[radius * np.cos(a.ravel()), radius * np.sin(a.ravel()), z0 + h.ravel()]
    side_n = np.c_[np.cos(a.ravel()), np.sin(a.ravel()), np.zeros(a.size)]
    r, t = np.meshgrid(
        np.linspace(0, radius, max(2, int(radius / spacing))), np.linspace(0, 2 * np.pi, turns), indexing="ij"
    )
    top = np.c_[r.ravel() * np.cos(t.ravel()), r.ravel() * np.sin(t.ravel()), np.full(r.size, z0 + height)]
    xyz = np.concatenate([side, top]) + np.r_[center_xy, 0.0]
    normals = np.concatenate([side_n, np.tile([0.0, 0.0, 1.0], (len(top), 1))])
    return xyz, normals, np.full(len(xyz), LABELS.id_of(label))


def make_room(rng, *, floor=True, leg_gap=0.0):
    """A table with a can and a box on it, a chair-like box; a floor unless ``floor`` is False.

    ``leg_gap`` (metres) parts the table's legs from its top, as when a scan misses the top's underside.
    """
    parts = []
    shift = rng.uniform(-0.05, 0.05, 2)
    if floor:
        g = np.arange(-1.4, 1.4, SPACING * 1.5)
        gx, gy = np.meshgrid(g, g, indexing="ij")
        pts = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
        parts.append((pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), np.zeros(len(pts), int)))
        for lx in (-0.45, 0.45):
            for ly in (-0.25, 0.25):
                leg = TABLE_TOP - leg_gap
                parts.append(_box_surface((lx + shift[0], ly + shift[1], leg / 2), (0.04, 0.04, leg), "table"))
        parts.append(_box_surface((1.0, -0.8, 0.225), (0.4, 0.4, 0.45), "chair"))
        parts.append(_box_surface((1.0, -0.6, 0.65), (0.4, 0.04, 0.4), "chair"))
        top = _box_surface((shift[0], shift[1], TABLE_TOP - 0.02), (1.0, 0.6, 0.04), "table")
    else:
        g = np.arange(-0.5, 0.5, SPACING)
        gx, gy = np.meshgrid(g, g[: len(g) * 6 // 10], indexing="ij")
        pts = np.c_[gx.ravel(), gy.ravel() - 0.3, np.zeros(gx.size)]
        top = (pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), np.full(len(pts), LABELS.id_of("table")))
    parts.append(top)
    base = TABLE_TOP if floor else 0.0
    parts.append(_cylinder(shift + (0.2, 0.05), base, 0.033, 0.12, "can"))
    parts.append(_box_surface((shift[0] - 0.2, shift[1] - 0.05, base + 0.1), (0.12, 0.06, 0.2), "box"))
    xyz, normals, labels = (np.concatenate(p) for p in zip(*parts))
    xyz = xyz + rng.normal(0, 0.002, xyz.shape)
    return PointCloud(xyz.astype(np.float32), normals=normals, fields={"label": labels.astype(np.int32)})


def _windows(cloud, centre, size, n, rng, jitter):
    out = []
    for _ in range(n):
        offset = np.r_[rng.uniform(-jitter, jitter, 2) * size[0], 0.0]
        box = Box(np.asarray(centre) + offset, size, rng.uniform(0, 2 * np.pi))
        out.append(voxelize_window(cloud, box, resolution=16, attributes=("normal",)))
    return out


@pytest.fixture(scope="module")
def model():
    """A model whose classifiers learned the objects of rooms like the test's (tiny HMP3D)."""
    rng = np.random.default_rng(0)
    sizes = {
        "can": np.array([0.1, 0.1, 0.14]),
        "box": np.array([0.17, 0.17, 0.23]),
        "chair": np.array([0.6, 0.6, 0.9]),
        "table": np.array([1.2, 1.2, 0.8]),
    }
    rooms = [make_room(rng) for _ in range(2)]
    centres = {
        "can": (0.2, 0.05, TABLE_TOP + 0.06),
        "box": (-0.2, -0.05, TABLE_TOP + 0.1),
        "chair": (1.0, -0.75, 0.4),
        "table": (0.0, 0.0, 0.4),
    }
    grids, targets = {}, {}
    for name, size in sizes.items():
        pos = [g for room in rooms for g in _windows(room, centres[name], size, 6, rng, 0.05)]
        others = [c for c in centres if c != name and GROUPS[c] == GROUPS[name]]
        neg = [g for room in rooms for other in others for g in _windows(room, centres[other], size, 3, rng, 0.05)]
        neg += [g for room in rooms for g in _windows(room, centres[name], size, 3, rng, 0.9)]
        grids[name] = pos + neg
        targets[name] = np.r_[np.ones(len(pos)), np.zeros(len(neg))].astype(int)
    hmp = tiny_hmp3d()
    hmp.fit([g for name in grids for g in grids[name][::3]])
    classifiers = {n: VoxelClassifier(random_state=0).fit(hmp.transform(grids[n]), targets[n]) for n in sizes}
    return SceneModel(hmp, classifiers, LABELS, sizes, GROUPS, 16, ("normal",))


def _tilt(cloud, degrees, axis=(1.0, 0.3, 0.0), shift=(0.3, -0.2, 1.5)):
    rot = Rotation.from_rotvec(np.radians(degrees) * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()
    return PointCloud(
        cloud.xyz @ rot.T + np.asarray(shift), normals=cloud.normals @ rot.T, fields=dict(cloud.fields)
    ), rot


def test_tilted_room_is_levelled_segmented_and_labelled(model):
    room, rot = _tilt(make_room(np.random.default_rng(7)), 12.0)
    result = label_scene(room, model, voxel_size=0.03)
    up = result.transform[:3, :3] @ (rot @ np.array([0.0, 0.0, 1.0]))
    assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) < 1.0
    # The floor is at z = 0 after levelling.
    level = room.xyz.astype(np.float64) @ result.transform[:3, :3].T + result.transform[:3, 3]
    floor = room.fields["label"] == 0
    assert np.abs(np.median(level[floor, 2])) < 0.01
    furniture = [b for b in result.blobs if b.group == "furniture"]
    assert len(furniture) == 2  # the table (with its objects) and the chair
    assert result.labels.shape == (len(room),) and result.labels.dtype == np.int32
    assert result.energy_final <= result.energy_initial + 1e-6
    truth = room.fields["label"]
    table = LABELS.id_of("table")
    assert (result.labels[truth == table] == table).mean() > 0.5
    assert any(b.group == "tabletop" for b in result.blobs)  # objects were looked for on the table top
    assert set(result.timings) >= {"level", "normals", "voxelize", "segment", "classify", "mrf", "total"}
    json.dumps(result.summary())
    probs = result.probabilities
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-5)


def test_without_mrf_the_labels_are_the_classifiers(model):
    room = make_room(np.random.default_rng(3))
    result = label_scene(room, model, voxel_size=0.03, use_mrf=False, ground="min-z")
    np.testing.assert_array_equal(result.labels, result.labels_unary)
    assert result.energy_initial is None and "mrf" not in result.timings
    np.testing.assert_allclose(result.transform, np.eye(4), atol=0.01)


def test_a_plain_array_is_labelled_as_its_point_cloud(model):
    room = make_room(np.random.default_rng(3))
    array = np.concatenate([room.xyz, np.full((len(room), 3), 200.0)], axis=1)  # x y z r g b
    from_array = label_scene(array, model, voxel_size=0.03, use_mrf=False, ground="min-z")
    from_cloud = label_scene(
        PointCloud(room.xyz, rgb=array[:, 3:]), model, voxel_size=0.03, use_mrf=False, ground="min-z"
    )
    np.testing.assert_array_equal(from_array.labels, from_cloud.labels)


def test_tabletop_mode_labels_the_support_as_table(model):
    # A camera-frame view: the table plane faces the sensor at the origin, up is about -y.
    top, _ = _tilt(make_room(np.random.default_rng(5), floor=False), 120.0, axis=(1.0, 0.0, 0.0), shift=(0.0, 0.3, 1.0))
    cloud = PointCloud(top.xyz, fields=top.fields, viewpoint=np.array([0, 0, 0, 1, 0, 0, 0.0]))
    nan_rows = np.full((50, 3), np.nan, dtype=np.float32)
    cloud = PointCloud(
        np.concatenate([cloud.xyz, nan_rows]),
        viewpoint=cloud.viewpoint,
        fields={"label": np.r_[cloud.fields["label"], np.zeros(50, np.int32)]},
    )
    result = label_scene(cloud, model, mode="tabletop")
    truth = cloud.fields["label"]
    table = LABELS.id_of("table")
    assert (result.labels[truth == table] == table).mean() > 0.9
    assert (result.labels[-50:] == LABELS.background).all() and (result.point_voxel[-50:] == -1).all()
    summary = result.summary()  # the invalid points are counted apart, not as background
    assert summary["n_invalid_points"] == 50 and sum(summary["points_per_class"].values()) == len(cloud) - 50
    objects = [b for b in result.blobs if b.group == "tabletop"]
    assert len(objects) == 2
    # The objects stand above the support in the levelled frame.
    level = cloud.xyz[:-50].astype(np.float64) @ result.transform[:3, :3].T + result.transform[:3, 3]
    assert np.median(level[truth[:-50] != table, 2]) > 0.03


def test_other_objects_are_labelled_object_instead_of_background(model):
    room = make_room(np.random.default_rng(4))
    # A thing no class knows: a wide flat slab on the floor, away from the rest.
    slab_xyz, slab_normals, _ = _box_surface((-1.0, 1.0, 0.05), (0.5, 0.5, 0.1), None)
    room = PointCloud(
        np.r_[room.xyz, slab_xyz].astype(np.float32),
        normals=np.r_[room.normals, slab_normals],
        fields={"label": np.r_[room.fields["label"], np.zeros(len(slab_xyz), np.int32)]},
    )
    plain = label_scene(room, model, ground="min-z", use_mrf=False, other_objects=False)
    other = label_scene(room, model, ground="min-z", use_mrf=False)
    assert other.label_set.names == plain.label_set.names + ("object",)
    object_id = other.label_set.id_of("object")
    # Standing things no class took become "object"; the ground stays background, and what a
    # class took keeps its class.
    rejected = plain.labels == LABELS.background
    slab = np.arange(len(room)) >= len(room) - len(slab_xyz)
    assert (plain.labels[slab] == LABELS.background).all()
    assert (other.labels[slab & (room.xyz[:, 2] > 0.03)] == object_id).mean() > 0.9
    assert set(np.unique(other.labels[rejected])) <= {LABELS.background, object_id}
    np.testing.assert_array_equal(other.labels[~rejected], plain.labels[~rejected])
    assert other.labels.max() == object_id


def test_pictures_frame_what_stands_on_the_floor_and_the_page_keeps_scan_colours(model, tmp_path):
    room = make_room(np.random.default_rng(3))
    rgb = np.random.default_rng(0).integers(0, 256, (len(room), 3)).astype(np.uint8)
    cloud = PointCloud(room.xyz, rgb=rgb, normals=room.normals)
    result = label_scene(cloud, model, voxel_size=0.03, ground="min-z")
    view = result.framed(room.xyz)
    floor = room.fields["label"] == 0
    standing = room.xyz[~floor]
    assert np.isin(np.flatnonzero(~floor), view).all()  # everything standing is in the picture
    lo, hi = standing[:, :2].min(axis=0) - 0.5, standing[:, :2].max(axis=0) + 0.5
    outside = floor & ~((room.xyz[:, :2] >= lo) & (room.xyz[:, :2] <= hi)).all(axis=1)
    assert outside.sum() > 1000 and not np.isin(np.flatnonzero(outside), view).any()  # the far floor is not
    page = result.write(tmp_path, "room", cloud)["html"].read_text(encoding="utf-8")
    data = json.loads(re.search(r'id="scene-data">(.*?)</script>', page, re.S).group(1))
    assert data["rgb"] is not None  # the page can switch to the scan's colours
    assert data["focus"] is not None and data["focus"][1][0] - data["focus"][0][0] < 2.5  # starts on the frame


def test_combination_is_a_distribution_favouring_confident_classes():
    p = combine_probabilities({"can": 0.9, "box": 0.2}, LABELS)
    assert p.sum() == pytest.approx(1.0)
    assert p[LABELS.id_of("can")] > p[0] > p[LABELS.id_of("box")]
    assert p[LABELS.id_of("chair")] == 0.0
    assert np.argmax(combine_probabilities({"can": 0.1, "box": 0.2}, LABELS)) == 0


def _frame_of_a_plane(width: float, depth: float, below: float) -> PointCloud:
    """An organised 40 x 30 camera frame (y down, z forward) of a level plane ``below`` the
    camera, ``width`` across and ``depth`` deep from 0.6 m ahead, with a box standing on it."""
    x, z = np.meshgrid(np.linspace(-width / 2, width / 2, 40), np.linspace(0.6, 0.6 + depth, 30))
    xyz = np.column_stack([x.ravel(), np.full(x.size, below), z.ravel()])
    box = (np.abs(xyz[:, 0]) < 0.1) & (np.abs(xyz[:, 2] - 0.9) < 0.1)
    xyz[box, 1] -= 0.2
    return PointCloud(xyz, width=40, height=30)


def test_auto_mode_tells_a_table_frame_from_a_floor_frame_and_takes_the_camera_up():
    from scenelabel.scene.pipeline import resolve_mode

    table = _frame_of_a_plane(1.0, 0.8, 0.6)
    floor = _frame_of_a_plane(3.0, 3.0, 0.8)
    scan = PointCloud(table.xyz)
    assert resolve_mode(table) == ("tabletop", (0.0, -1.0, 0.0))
    # A frame whose support runs on past any table's top is a room's floor.
    assert resolve_mode(floor) == ("floor", (0.0, -1.0, 0.0))
    assert resolve_mode(scan) == ("floor", (0.0, 0.0, 1.0))
    assert resolve_mode(table, "floor") == ("floor", (0.0, -1.0, 0.0))
    assert resolve_mode(scan, "tabletop") == ("tabletop", (0.0, 0.0, 1.0))
    assert resolve_mode(table, "auto", (1, 0, 0)) == ("tabletop", (1, 0, 0))
    # A frame with no plane in it (all points at the camera) is taken as a table view.
    assert resolve_mode(PointCloud(np.zeros((6, 3)), width=3, height=2))[0] == "tabletop"
    with pytest.raises(InvalidInputError, match="modes are auto, floor, tabletop"):
        resolve_mode(scan, "outdoor")


def test_bad_inputs_are_refused(model):
    with pytest.raises(InvalidInputError):
        label_scene(PointCloud(np.zeros((0, 3))), model)
    with pytest.raises(InvalidInputError):
        label_scene(make_room(np.random.default_rng(1)), model, mode="outdoor")
    with pytest.raises(InvalidInputError):
        label_scene(make_room(np.random.default_rng(1)), model, ground="sideways")


def test_legs_parted_from_their_table_top_are_the_table(model):
    room = make_room(np.random.default_rng(7), leg_gap=0.15)
    result = label_scene(room, model, voxel_size=0.03, ground="min-z")
    truth, table = room.fields["label"], LABELS.id_of("table")
    legs = (truth == table) & (room.xyz[:, 2] < TABLE_TOP - 0.2)
    assert sum(b.group == "furniture" for b in result.blobs) == 6  # the top, four legs, the chair
    assert (result.labels[legs] == table).mean() > 0.9


def test_feet_of_the_objects_on_the_table_take_their_class(model):
    room = make_room(np.random.default_rng(3))
    result = label_scene(room, model, voxel_size=0.03, ground="min-z")
    truth, z = room.fields["label"], room.xyz[:, 2]
    for name in ("can", "box"):
        c = LABELS.id_of(name)
        assert (result.labels[truth == c] == c).mean() > 0.8
        # The lowest 2 cm lie in the table top's voxels; those clear of its noise go with the object.
        foot = (truth == c) & (z > TABLE_TOP + 0.008) & (z < TABLE_TOP + 0.02)
        assert foot.any() and (result.labels[foot] == c).mean() > 0.9


def test_what_stands_on_a_top_larger_than_any_tabletop_object_is_the_table(model):
    room = make_room(np.random.default_rng(3))
    hutch = _box_surface((0.0, 0.25, TABLE_TOP + 0.25), (0.9, 0.08, 0.5), "table")
    xyz, normals, labels = (
        np.concatenate([a, b]) for a, b in zip((room.xyz, room.normals, room.fields["label"]), hutch)
    )
    room = PointCloud(xyz.astype(np.float32), normals=normals, fields={"label": labels.astype(np.int32)})
    result = label_scene(room, model, voxel_size=0.03, ground="min-z")
    on_top = (labels == LABELS.id_of("table")) & (xyz[:, 2] > TABLE_TOP + 0.05)
    assert (result.labels[on_top] == LABELS.id_of("table")).mean() > 0.9
    can = LABELS.id_of("can")
    assert (result.labels[labels == can] == can).mean() > 0.8  # the objects beside it are still looked at


def test_a_chair_whose_seat_alone_reads_as_a_table_stays_a_chair(model, monkeypatch):
    # The look at a top with what stands on it taken away (``drop``) is made to call every
    # seat a table: it counts for the table, whose can and box stand on its top, but not for
    # the chair, whose back rises from the edge of its seat.
    looked = BlobWindows.probabilities

    def seats_are_tables(self, points, support_height, **kwargs):
        if kwargs.get("drop") is not None:
            return {c: 0.99 for c in kwargs["classes"]}
        return looked(self, points, support_height, **kwargs)

    monkeypatch.setattr(BlobWindows, "probabilities", seats_are_tables)
    room = make_room(np.random.default_rng(3))
    result = label_scene(room, model, voxel_size=0.03, ground="min-z")
    truth = room.fields["label"]
    for name in ("chair", "table"):
        c = LABELS.id_of(name)
        assert (result.labels[truth == c] == c).mean() > 0.8


def test_stages_level_the_scene_keep_given_normals_and_voxelize_above_the_ground():
    from scenelabel.scene.pipeline import level_scene, scene_normals, voxelize_scene

    room, rot = _tilt(make_room(np.random.default_rng(2)), 12.0)
    normals = room.normals.copy()
    normals[:100] = np.nan  # rows without a normal are estimated, the others are kept
    cloud = PointCloud(room.xyz, normals=normals, fields=dict(room.fields))
    scene = level_scene(cloud, "floor")
    floor = cloud.fields["label"] == 0
    assert scene.valid.all() and scene.viewpoint is None
    assert abs(np.median(scene.xyz[floor, 2])) < 0.01 and np.abs(scene.xyz[floor, 2]).max() < 0.03
    assert scene.xyz[~floor, 2].max() > 0.7
    levelled, estimated = scene_normals(scene, cloud)
    assert estimated and levelled.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(levelled, axis=1), 1.0, atol=1e-5)
    turned = room.normals[100:].astype(np.float64) @ scene.transform[:3, :3].T
    np.testing.assert_allclose(levelled[100:], turned, atol=1e-5)
    grid = voxelize_scene(scene, levelled, 0.03)
    assert len(grid.voxels.point_voxel) == len(cloud) and grid.cloud.normals is levelled
    standing = grid.standing[grid.voxels.point_voxel]
    assert standing[floor].mean() < 0.01 and standing[~floor].mean() > 0.9


def test_a_room_scanned_without_its_floor_stands_on_its_lowest_points():
    from scenelabel.scene.pipeline import level_scene

    room = make_room(np.random.default_rng(2))
    standing = room.select(np.flatnonzero(room.fields["label"] != 0))  # the floor left out
    said = []
    scene = level_scene(standing, "floor", log=said.append)
    # Not the table's top (its sides reach down under it): the lowest points, level with +z.
    assert any("no floor found" in line for line in said)
    np.testing.assert_allclose(scene.transform[:3, :3], np.eye(3))
    assert abs(np.percentile(scene.xyz[:, 2], 0.1)) < 1e-9 and scene.xyz[:, 2].max() > 0.7


def test_data_term_is_the_log_of_the_voxel_distribution_without_image_evidence():
    from scenelabel.scene.pipeline import voxel_data_term

    probs = np.array([[0.7, 0.2, 0.1], [0.1, 0.1, 0.8]])
    point_voxel, valid = np.array([0, 1, 1]), np.array([True, False, True, True])
    unary, image_part = voxel_data_term(probs, point_voxel, valid)
    np.testing.assert_allclose(unary, -np.log(probs))
    assert image_part is None
    uniform = np.log(np.full((4, 3), 1 / 3))
    with_images, image_part = voxel_data_term(probs, point_voxel, valid, uniform, alpha=0.5)
    np.testing.assert_allclose(with_images, -(0.5 * np.log(probs) + 0.5 * np.log(1 / 3)))
    np.testing.assert_allclose(image_part, -np.log(1 / 3) * np.ones((2, 3)))
    with pytest.raises(InvalidInputError, match=r"shape \(4, 3\)"):
        voxel_data_term(probs, point_voxel, valid, uniform[:3])


def _seen_from(cloud, eye, intrinsics):
    """A colour frame of ``cloud``'s points seen from ``eye`` (a z-buffer of the projected points)."""
    from scenelabel.synth.capture import look_at
    from scenelabel.types import RGBDFrame

    pose = look_at(np.asarray(eye, float), np.zeros(3))
    cam = (cloud.xyz.astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]
    u = np.rint(intrinsics.fx * cam[:, 0] / cam[:, 2] + intrinsics.cx).astype(int)
    v = np.rint(intrinsics.fy * cam[:, 1] / cam[:, 2] + intrinsics.cy).astype(int)
    inside = (cam[:, 2] > 0) & (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    depth = np.full((intrinsics.height, intrinsics.width), np.inf)
    np.minimum.at(depth, (v[inside], u[inside]), cam[inside, 2])
    depth[np.isinf(depth)] = 0.0
    color = np.full(depth.shape + (3,), 128, np.uint8)
    return RGBDFrame(depth.astype(np.float32), intrinsics, color, pose)


def test_image_evidence_from_frames_joins_the_data_term(model):
    from dataclasses import replace

    from scenelabel.learn.image_detectors import ImageDetectors
    from scenelabel.types import CameraIntrinsics

    room = make_room(np.random.default_rng(3))
    frame = _seen_from(room, (0.5, -2.5, 1.6), CameraIntrinsics(160, 120, 150.0, 150.0, 79.5, 59.5))
    coef = np.zeros(4 * 4 * 18, np.float32)  # a HOG detector that says "can" with p = 0.9 everywhere
    can = VoxelClassifier.from_arrays({"coef": coef, "intercept": np.zeros(1), "platt": np.array([-1.0, -np.log(9.0)])})
    detectors = ImageDetectors("hog", {"can": can}, {"can": np.array([0.1, 0.14])})
    with_detectors = replace(model, detectors=detectors, mrf_alpha=0.5)
    fused = label_scene(room, with_detectors, voxel_size=0.03, ground="min-z", frames=[frame])
    plain = label_scene(room, model, voxel_size=0.03, ground="min-z")
    summary = fused.summary()
    assert summary["image_evidence"]["frames"] == 1 and summary["image_evidence"]["alpha"] == 0.5
    assert summary["image_evidence"]["points_seen"] > 0 and "image detectors" in summary["seconds"]
    # alpha = 1 gives back the voxel classifiers' labelling; alpha = 0 the image's (can wherever seen).
    np.testing.assert_array_equal(fused.with_image_weight(1.0).labels, plain.labels)
    image_only = fused.with_image_weight(0.0, use_mrf=False).labels_unary
    seen = fused.point_voxel >= 0
    assert (image_only[seen] == LABELS.id_of("can")).mean() > 0.2
    assert plain.summary()["image_evidence"] is None
    ignored = label_scene(room, with_detectors, voxel_size=0.03, ground="min-z", frames=[frame], use_images=False)
    np.testing.assert_array_equal(ignored.labels, plain.labels)
    said = []
    without = label_scene(room, model, voxel_size=0.03, ground="min-z", frames=[frame], log=said.append)
    assert without.image is None and any("no image detectors" in line for line in said)
