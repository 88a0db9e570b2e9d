import json

import numpy as np
import pytest
from conftest import data_path

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.eval.folds import scene_folds, segment_folds
from scenelabel.io.clouds import write_cloud
from scenelabel.io.segments import (
    Segment,
    SegmentDataset,
    load_generic,
    load_mosd,
    load_segment_dataset,
    load_synthetic,
    mosd_category,
    segments_from_cloud,
)
from scenelabel.types import PointCloud


def _scene(seed, n_segments=6, per=30, field="segment"):
    rng = np.random.default_rng(seed)
    ids = np.repeat(np.arange(n_segments), per)
    xyz = rng.uniform(0, 1, (len(ids), 3)) + ids[:, None]
    labels = ids % 3
    rgb = rng.integers(0, 256, (len(ids), 3)).astype(np.uint8)
    return PointCloud(xyz, rgb=rgb, fields={field: ids.astype(np.int32), "label": labels.astype(np.int32)})


def test_segments_from_cloud_majority_label_and_skips():
    cloud = _scene(0)
    ids = cloud.fields["segment"].astype(np.int64)
    classes = cloud.fields["label"].astype(np.int64).copy()
    classes[:5] = 2  # a minority of segment 0's points disagree
    classes[ids == 4] = -1  # unlabelled
    ids = ids.copy()
    ids[ids == 5] = -1  # no segment
    segs = segments_from_cloud(cloud, scene="s", segment_ids=ids, class_ids=classes, min_points=10)
    assert [s.segment_id for s in segs] == [0, 1, 2, 3]
    assert [s.label for s in segs] == [0, 1, 2, 0]
    assert all(len(s) == 30 for s in segs)
    assert segments_from_cloud(cloud, scene="s", segment_ids=ids, class_ids=classes, min_points=31) == []


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
def test_generic_loader_reads_labelled_clouds(tmp_path, suffix):
    for seed in range(2):
        write_cloud(tmp_path / f"scene{seed}{suffix}", _scene(seed))
    data = load_generic(tmp_path, names={0: "chair", 1: "table", 2: "wall"})
    assert len(data) == 12 and data.class_names == ["chair", "table", "wall"]
    np.testing.assert_array_equal(data.class_counts(), [4, 4, 4])
    assert set(data.scenes.tolist()) == {"scene0", "scene1"}
    with pytest.raises(FormatError, match="instance"):
        load_generic(tmp_path, segment_field="instance")
    with pytest.raises(InvalidInputError):
        load_generic(tmp_path / "nothing-here")


def test_dataset_kinds_pass_each_loader_its_own_options(tmp_path):
    write_cloud(tmp_path / "scene0.pcd", _scene(0, field="part"))
    data = load_segment_dataset("generic", [tmp_path], segment_field="part", mosd_task=None, min_points=None)
    assert len(data) == 6 and data.class_names == ["label 0", "label 1", "label 2"]
    with pytest.raises(InvalidInputError, match="unknown dataset kind"):
        load_segment_dataset("kitti", [tmp_path])
    with pytest.raises(InvalidInputError, match="one folder"):
        load_segment_dataset("mosd", [tmp_path, tmp_path])
    with pytest.raises(InvalidInputError, match="label maps"):
        load_segment_dataset("cornell", [tmp_path])


def test_synthetic_loader_instances_are_segments_and_names_from_sidecar(tmp_path):
    cloud = _scene(3, field="instance")
    write_cloud(tmp_path / "scene.ply", cloud)
    data = load_synthetic(tmp_path)
    assert data.class_names == ["label 0", "label 1", "label 2"] and len(data) == 6
    (tmp_path / "labels.json").write_text(
        json.dumps({"names": ["background", "mug", "bowl"], "colors": [], "background": 0})
    )
    data = load_synthetic(tmp_path)
    assert data.class_names == ["background", "mug", "bowl"]
    assert [s.label for s in data.segments] == [0, 1, 2, 0, 1, 2]


def test_segment_folds_are_disjoint_and_stratified():
    rng = np.random.default_rng(0)
    segs = [
        Segment(np.zeros((3, 3)), np.zeros((3, 3), np.uint8), int(label), f"scene{i % 5}", i)
        for i, label in enumerate(rng.integers(0, 3, 60))
    ]
    data = SegmentDataset(segs, ["a", "b", "c"], {f"scene{i}": np.zeros((2, 3)) for i in range(5)})
    for split in (segment_folds, scene_folds):
        folds = split(data, 4, random_state=0)
        assert len(folds) == 4
        tests = np.concatenate([test for _, test in folds])
        assert sorted(tests.tolist()) == list(range(60))  # every segment tested exactly once
        for train, test in folds:
            assert not set(train) & set(test) and len(train) + len(test) == 60
            if split is scene_folds:
                assert not set(data.scenes[train]) & set(data.scenes[test])
    with pytest.raises(InvalidInputError):
        scene_folds(data, 6)


def test_mosd_categories_from_file_names():
    assert mosd_category("test0.pcd") == "boxes" and mosd_category("learn17.pcd") == "stacked boxes"
    assert mosd_category("test31.pcd") == "cylindric objects" and mosd_category("other.pcd") is None


def test_mosd_loads_table_and_object_segments():
    root = data_path("pcl-mosd", "test")
    data = load_mosd(root / "test0.pcd")
    assert data.class_names == ["table", "object"]
    assert [(s.segment_id, data.class_names[s.label], len(s)) for s in data.segments] == [
        (1, "table", 162732),
        (20, "object", 16630),
        (30, "object", 9836),
    ]
    shapes = load_mosd(root / "test31.pcd", task="shape")
    assert [shapes.class_names[s.label] for s in shapes.segments] == ["table", "cylinder", "cylinder", "cylinder"]
    mixed = load_mosd(root / "test43.pcd", task="shape")  # mixed objects: only the table has a shape class
    assert {mixed.class_names[s.label] for s in mixed.segments} == {"table"}


def test_synthetic_names_from_scene_json_of_synth_scenes(tmp_path):
    folder = tmp_path / "tabletop_000"
    folder.mkdir()
    write_cloud(folder / "cloud.ply", _scene(4, field="instance"))
    (folder / "scene.json").write_text(
        json.dumps({"kind": "tabletop", "labels": {"names": ["background", "bowl", "cap"]}})
    )
    data = load_synthetic(tmp_path)
    assert data.class_names == ["background", "bowl", "cap"]
    assert set(data.scenes.tolist()) == {"tabletop_000/cloud"}
