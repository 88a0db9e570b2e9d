"""The office real-data check: the named segments, the truth built from them, and a scored run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import data_path, tiny_hmp3d

from scenelabel.errors import InvalidInputError
from scenelabel.experiments.office import OFFICE_TRUTH, office_truth, run_office_benchmark
from scenelabel.types import LabelSet

LABELS = LabelSet.from_names(["chair", "table"])


def test_the_truth_gives_the_named_segments_their_class_and_the_rest_background():
    segments = np.array([0, 6, 6, 16, 5, 8])
    truth = office_truth("room", segments, {"chair": (6, 8), "table": (16,)}, LABELS)
    assert truth.name == "room"
    chair, table, background = LABELS.id_of("chair"), LABELS.id_of("table"), LABELS.background
    np.testing.assert_array_equal(truth.labels, [background, chair, chair, table, background, chair])
    np.testing.assert_array_equal(truth.instances, [0, 6, 6, 16, 0, 8])  # one object per named segment
    with pytest.raises(InvalidInputError, match="'sofa'"):
        office_truth("room", segments, {"sofa": (4,)}, LABELS)


def test_missing_scans_are_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="none of the office scans"):
        run_office_benchmark(tmp_path, model=tmp_path, out=tmp_path / "out.json", log=None)


@pytest.fixture(scope="module")
def root():
    return data_path("bobkov-office-segmentation")  # skips when the data is absent, before any training


@pytest.fixture(scope="module")
def scan(root):
    """The scored scan, read once."""
    from scenelabel.io.pcd import read_pcd

    return read_pcd(root / "room2_gt_coarse.pcd")


def test_the_named_segments_are_chairs_around_a_table(scan):
    """The naming of :data:`OFFICE_TRUTH` holds for the file at hand: sizes and places."""
    segments = scan.fields["label"].astype(np.int64)
    floor = float(np.percentile(scan.xyz[:, 2], 0.5))
    table = scan.xyz[np.isin(segments, OFFICE_TRUTH["room2_gt_coarse.pcd"]["table"])]
    lo, hi = table[:, :2].min(axis=0), table[:, :2].max(axis=0)
    assert sorted(np.round(hi - lo, 1)) == [1.5, 2.6]
    for chair in OFFICE_TRUTH["room2_gt_coarse.pcd"]["chair"]:
        xyz = scan.xyz[segments == chair]
        width = xyz[:, :2].max(axis=0) - xyz[:, :2].min(axis=0)
        assert 0.55 <= width.min() and width.max() <= 0.75
        assert 0.85 <= xyz[:, 2].max() - floor <= 1.0  # a chair's back
        centre = np.median(xyz[:, :2], axis=0)
        assert (centre >= lo - 0.6).all() and (centre <= hi + 0.6).all()  # at the table


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    """A tiny scene model of the two classes, trained on synthetic windows only, saved."""
    from scenelabel.scene.training import train_scene_model
    from scenelabel.synth.models import ModelLibrary
    from scenelabel.synth.samples import generate_samples

    folder = tmp_path_factory.mktemp("office")
    generate_samples(["chair", "table"], 4, folder / "samples", library=ModelLibrary.builtin(0), resolution=16)
    train_scene_model(folder / "samples", hmp=tiny_hmp3d()).save(folder / "model")
    return folder / "model"


def test_the_office_scan_is_labelled_and_scored_per_point_and_per_object(root, scan, model_dir, tmp_path):
    out = tmp_path / "office.json"
    said = []
    result = run_office_benchmark(root, model=model_dir, out=out, log=said.append)
    mrf = result["methods"]["hmp3d_mrf"]
    support = dict(zip(mrf["points"]["names"], mrf["points"]["per_class"]["support"]))
    segments = scan.fields["label"]
    for name, ids in OFFICE_TRUTH["room2_gt_coarse.pcd"].items():
        assert support[name] == np.isin(segments, ids).sum()
    assert support["background"] == len(segments) - support["chair"] - support["table"]
    assert mrf["objects"]["by_class"]["chair"]["objects"] == 8 and mrf["objects"]["by_class"]["table"]["objects"] == 1
    assert mrf["worst_scene"]["scene"] == "room2_gt_coarse"
    assert "Objects given their own class" in result["table"] and "chair" in result["table"]
    assert json.loads(out.read_text())["truth"] == {
        "room2_gt_coarse.pcd": {c: list(ids) for c, ids in OFFICE_TRUTH["room2_gt_coarse.pcd"].items()}
    }
    assert any(line.startswith("  room2_gt_coarse: 123692 points") for line in said)
