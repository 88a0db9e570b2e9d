"""Virtual scenes: determinism, support, no interpenetration, labels."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.synth.models import DISTRACTOR_CLASSES, FURNITURE_CLASSES, TABLETOP_CLASSES, ModelLibrary
from scenelabel.synth.scenes import (
    CHAIRS_AT_TABLE,
    LABELS,
    PUSHED_UNDER,
    _inside_triangles,
    _top_triangles,
    make_furniture_scene,
    make_scene,
    make_tabletop_scene,
    rectangles_overlap,
)

LIB = ModelLibrary.builtin()


def _same_scene(a, b):
    ma, mb = a.mesh(), b.mesh()
    np.testing.assert_array_equal(ma.vertices, mb.vertices)
    np.testing.assert_array_equal(ma.faces, mb.faces)
    np.testing.assert_array_equal(ma.visual.face_colors, mb.visual.face_colors)
    for key in ("label", "instance"):
        np.testing.assert_array_equal(ma.face_attributes[key], mb.face_attributes[key])
    assert [o.class_name for o in a.objects] == [o.class_name for o in b.objects]
    for oa, ob in zip(a.objects, b.objects):
        np.testing.assert_array_equal(oa.pose, ob.pose)


@pytest.mark.parametrize("kind", ["tabletop", "furniture"])
def test_same_seed_same_scene_bit_for_bit(kind):
    _same_scene(make_scene(kind, LIB, np.random.default_rng(11)), make_scene(kind, LIB, np.random.default_rng(11)))
    other = make_scene(kind, LIB, np.random.default_rng(12))
    assert len(other.mesh().vertices) != len(
        make_scene(kind, LIB, np.random.default_rng(11)).mesh().vertices
    ) or not np.array_equal(other.objects[0].pose, make_scene(kind, LIB, np.random.default_rng(11)).objects[0].pose)


def test_tabletop_objects_rest_on_the_table_without_interpenetrating():
    for seed in range(8):
        scene = make_tabletop_scene(LIB, np.random.default_rng(seed))
        table, items = scene.objects[0], scene.objects[1:]
        assert table.class_name in ("table", "coffee_table") and table.support == 0
        assert table.world_mesh().bounds[0, 2] == pytest.approx(0.0, abs=1e-9)
        triangles, top = _top_triangles(table.world_mesh())
        on_table = [o for o in items if o.class_name in TABLETOP_CLASSES]
        assert 3 <= len(on_table) <= 5
        assert len({o.class_name for o in on_table}) == len(on_table)  # distinct classes for up to five
        for obj in items:
            assert obj.support == 1
            assert obj.class_name in TABLETOP_CLASSES or obj.class_name in DISTRACTOR_CLASSES
            assert obj.world_mesh().bounds[0, 2] == pytest.approx(top, abs=1e-9)  # rests on the top
            assert _inside_triangles(obj.footprint(), triangles).all()  # fully over the top
            assert 0.85 - 1e-9 <= obj.scale <= 1.0 + 1e-9
        for a, b in itertools.combinations(items, 2):
            assert not rectangles_overlap(a.footprint(), b.footprint()), (seed, a.class_name, b.class_name)
        # close together: the cluster is small compared with the table
        centers = np.array([o.center[:2] for o in items])
        assert np.linalg.norm(centers - centers.mean(axis=0), axis=1).max() < 0.9


def test_furniture_stands_on_the_floor_apart():
    for seed in range(6):
        scene = make_furniture_scene(LIB, np.random.default_rng(seed), set_table=False)
        furniture = [o for o in scene.objects if o.class_name in FURNITURE_CLASSES]
        assert 1 <= len(furniture) <= 4
        for obj in scene.objects:
            assert obj.support == 0
            assert obj.world_mesh().bounds[0, 2] == pytest.approx(0.0, abs=1e-9)
            assert obj.class_name in FURNITURE_CLASSES or obj.class_name in DISTRACTOR_CLASSES
        for a, b in itertools.combinations(scene.objects, 2):
            assert not rectangles_overlap(a.footprint(), b.footprint())


def test_chairs_drawn_up_to_a_set_table_face_it_from_its_edge():
    drawn = 0
    for seed in range(5):
        scene = make_furniture_scene(LIB, np.random.default_rng(seed), set_table=True)
        table = scene.objects[0]
        assert table.class_name == "table"
        half = table.size[:2] / 2
        yaw = table.yaw
        to_table = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])  # world -> table frame
        at_table = []
        for obj in scene.objects[1:]:
            local = to_table @ (obj.center[:2] - table.center[:2])
            front = to_table @ (obj.pose[:2, :2] @ np.array([0.0, 1.0]) / obj.scale)  # the chair's +y
            if obj.class_name != "chair" or np.abs(local).max() > half.max() + 0.5:
                continue
            across = int(np.argmax(np.abs(local) - half))  # the side it stands at
            out = np.sign(local[across])
            assert front[across] == pytest.approx(-out, abs=1e-9)  # facing the table
            edge = out * local[across] - half[across] - obj.size[1] / 2  # its front from the top's edge
            assert PUSHED_UNDER[0] - 1e-9 <= edge <= PUSHED_UNDER[1] + 1e-9
            at_table.append(obj)
        assert CHAIRS_AT_TABLE[0] <= len(at_table) <= CHAIRS_AT_TABLE[1]
        for a, b in itertools.combinations(at_table, 2):
            assert not rectangles_overlap(a.footprint(), b.footprint())
        drawn += len(at_table)
    assert drawn > 10


def test_footprint_is_the_yawed_scaled_rectangle_and_overlap_test_works():
    scene = make_tabletop_scene(LIB, np.random.default_rng(4))
    obj = scene.objects[1]
    mesh = obj.world_mesh()
    corners = obj.footprint()
    # every vertex lies within the footprint rectangle (in the object's own frame)
    local = (mesh.vertices[:, :2] - obj.pose[:2, 3]) @ obj.pose[:2, :2] / obj.scale**2
    half = obj.model.size[:2] / 2
    assert (np.abs(local) <= half + 1e-9).all()
    assert np.isclose(np.linalg.norm(corners[1] - corners[0]), obj.size[0])
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert rectangles_overlap(square, square + 0.5)
    assert not rectangles_overlap(square, square + [1.5, 0])
    diamond = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]], float) * 0.7 + [1.95, 1.95]
    assert not rectangles_overlap(square, diamond)  # bounding boxes overlap, shapes do not


def test_labels_and_instances_of_the_scene_mesh():
    with_distractors = 0
    for seed in range(4):
        scene = make_tabletop_scene(LIB, np.random.default_rng(seed), n_distractors=(2, 2))
        mesh = scene.mesh()
        labels, instances = mesh.face_attributes["label"], mesh.face_attributes["instance"]
        assert len(labels) == len(instances) == len(mesh.faces)
        for obj in scene.objects:
            mine = instances == obj.instance_id
            assert mine.sum() == len(obj.model.mesh.faces)
            expected = LABELS.id_of(obj.class_name) if obj.class_name in LABELS.names else LABELS.background
            assert (labels[mine] == expected).all()
        with_distractors += any(o.class_name in DISTRACTOR_CLASSES for o in scene.objects)
        assert (labels[instances == 0] == LABELS.background).all()  # the floor
    assert with_distractors >= 2  # a crowded top may leave a distractor out, not most of them
    assert LABELS.names[0] == "background" and LABELS.names[1:] == TABLETOP_CLASSES + FURNITURE_CLASSES


def test_include_and_bad_arguments():
    scene = make_tabletop_scene(LIB, np.random.default_rng(0), include=["cap", "cap"], table_class="coffee_table")
    assert scene.objects[0].class_name == "coffee_table"
    assert sum(o.class_name == "cap" for o in scene.objects) >= 2
    scene = make_furniture_scene(LIB, np.random.default_rng(0), include=["sofa"])
    assert any(o.class_name == "sofa" for o in scene.objects)
    with pytest.raises(InvalidInputError, match="sofa"):
        make_tabletop_scene(LIB, np.random.default_rng(0), include=["sofa"])
    with pytest.raises(InvalidInputError, match="kind"):
        make_scene("garden", LIB, np.random.default_rng(0))
    with pytest.raises(InvalidInputError, match="table_class"):
        make_tabletop_scene(LIB, np.random.default_rng(0), table_class="sofa")
