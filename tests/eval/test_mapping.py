"""Id mappings between label schemes, and evaluate_clouds' alignment and id checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.eval.mapping import LabelMapping, evaluate_clouds
from scenelabel.types import PointCloud

NAMES = ["background", "bowl", "table"]


def _cloud(labels, nan=()):
    xyz = np.arange(3 * len(labels), dtype=np.float64).reshape(-1, 3)
    xyz[list(nan)] = np.nan
    return PointCloud(xyz, fields={"label": np.asarray(labels, dtype=np.int32)})


def test_parse_ranges_names_and_others():
    m = LabelMapping.parse("1-9=table, 20-=object, 5=odd, background=table, *=object")
    assert m.truth == ((1, 9, "table"), (20, None, "object"), (5, 5, "odd"))
    assert m.targets() == ["table", "object", "odd"]
    names = m.targets()
    np.testing.assert_array_equal(m.map_truth([0, 1, 5, 9, 10, 20, 99], names), [-1, 0, 0, 0, -1, 1, 1])
    assert m.target_of("background") == "table" and m.target_of("bowl") == "object"
    assert LabelMapping.from_pairs(m.to_pairs()) == m
    assert LabelMapping.parse("3=table").target_of("bowl") == "bowl"  # without * a class keeps its name
    for bad in ("1-9", "", "9-1=table", "=table"):
        with pytest.raises(InvalidInputError):
            LabelMapping.parse(bad)


def test_resolve_takes_a_preset_a_json_file_or_pairs(tmp_path):
    preset = LabelMapping.parse("1=a")
    assert LabelMapping.resolve("mine", {"mine": preset}) is preset
    path = tmp_path / "map.json"
    path.write_text(json.dumps({"1-9": "table", "*": "object"}))
    assert LabelMapping.resolve(str(path), {}) == LabelMapping.parse("1-9=table,*=object")
    assert LabelMapping.resolve("2=b", {}).truth == ((2, 2, "b"),)
    with pytest.raises(InvalidInputError, match="unknown mapping"):
        LabelMapping.resolve("mosdd", {"mosd": preset})
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(InvalidInputError, match="JSON object"):
        LabelMapping.load(tmp_path / "bad.json")


def test_mapped_evaluation_leaves_out_invalid_and_unmapped_points():
    # Truth in segment ids (0 invalid, 1 table, 20 object); prediction in class ids of NAMES.
    truth = _cloud([1, 1, 20, 20, 0, 1, 20], nan=[6])
    pred = _cloud([2, 1, 1, 0, 1, 2, 1], nan=[5])  # point 5: the prediction's own invalid point
    mapping = LabelMapping.parse("1-9=table,20-=object,background=table,*=object")
    report = evaluate_clouds(pred, truth, names=NAMES, mapping=mapping)
    assert report.names == ["table", "object"]
    assert report.extra["points"] == 4
    assert report.extra["left_out"] == {"invalid": 2, "unmapped_truth": 1}
    # Compared: truth table, table, object, object; predicted table, object, object, table.
    np.testing.assert_allclose(report.precision, [0.5, 0.5])
    np.testing.assert_allclose(report.recall, [0.5, 0.5])


def test_a_prediction_of_the_finite_points_lines_up_with_an_organised_truth():
    truth = _cloud([1, 0, 20, 1], nan=[1])
    pred = _cloud([2, 1, 2])  # the three finite points, in order
    report = evaluate_clouds(pred, truth, names=NAMES, mapping=LabelMapping.parse("1=table,20=bowl"))
    assert report.extra["points"] == 3 and report.accuracy == 1.0


def test_ids_of_another_scheme_and_disjoint_labels_are_refused():
    truth, pred = _cloud([1, 20, 30]), _cloud([0, 1, 2])
    with pytest.raises(InvalidInputError, match="another id scheme"):
        evaluate_clouds(pred, truth, names=NAMES, sources=("p.ply", "t.pcd"))
    with pytest.raises(InvalidInputError, match="no class in common"):
        evaluate_clouds(pred, truth, names=NAMES, mapping=LabelMapping.parse("1-=object"))
    with pytest.raises(InvalidInputError, match="class names"):
        evaluate_clouds(_cloud([0, 5, 2]), truth, names=NAMES, mapping=LabelMapping.parse("1-=table"))
    with pytest.raises(InvalidInputError, match="same points"):
        evaluate_clouds(_cloud([0, 1]), truth, names=NAMES)
    with pytest.raises(InvalidInputError, match="p.ply: no 'segment' field"):
        evaluate_clouds(pred, truth, field="segment", sources=("p.ply", "t.pcd"))


def test_evaluate_files_takes_the_class_names_a_labelled_ply_carries(tmp_path):
    from scenelabel.eval.mapping import evaluate_files
    from scenelabel.io.clouds import write_cloud
    from scenelabel.types import LabelSet

    write_cloud(tmp_path / "pred.ply", _cloud([0, 1, 2, 2]), labels=LabelSet.from_names(["bowl", "table"]))
    write_cloud(tmp_path / "pred.pcd", _cloud([0, 1, 2, 2]))
    write_cloud(tmp_path / "truth.pcd", _cloud([0, 1, 2, 1]))
    report = evaluate_files(tmp_path / "pred.ply", tmp_path / "truth.pcd", default_names=["x", "y", "z"])
    assert report.names == ["background", "bowl", "table"] and report.extra["points"] == 4
    assert evaluate_files(tmp_path / "pred.pcd", tmp_path / "truth.pcd", default_names=NAMES).names == NAMES
    assert evaluate_files(tmp_path / "pred.pcd", tmp_path / "truth.pcd").names == ["0", "1", "2"]
    write_cloud(tmp_path / "short.pcd", _cloud([0, 1]))
    with pytest.raises(InvalidInputError, match="pred.pcd has 4 points"):
        evaluate_files(tmp_path / "pred.pcd", tmp_path / "short.pcd")
