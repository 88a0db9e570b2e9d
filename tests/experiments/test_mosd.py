"""The mOSD real-data check: label mapping, scores, and a run on one real scene."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path, tiny_hmp3d

from scenelabel.errors import InvalidInputError
from scenelabel.experiments.mosd import (
    IGNORED,
    OBJECT,
    TABLE,
    evaluate_mosd,
    mosd_scenes,
    predicted_sides,
    side_scores,
    truth_sides,
)
from scenelabel.types import LabelSet


def test_truth_sides_follow_the_mosd_readme():
    sides = truth_sides(np.array([0, 1, 9, 10, 19, 20, 29, 35, 120]))
    np.testing.assert_array_equal(sides, [IGNORED, TABLE, TABLE, IGNORED, IGNORED, OBJECT, OBJECT, OBJECT, OBJECT])


def test_predictions_map_support_and_background_to_table_and_the_rest_to_objects():
    labels = LabelSet.from_names(["bowl", "soda_can", "table", "coffee_table", "chair"])
    pred = predicted_sides(np.array([0, 1, 2, 3, 4, 5]), labels)
    np.testing.assert_array_equal(pred, [TABLE, OBJECT, OBJECT, TABLE, TABLE, OBJECT])


def test_side_scores_ignore_invalid_points():
    truth = np.array([TABLE, TABLE, OBJECT, OBJECT, IGNORED])
    pred = np.array([TABLE, OBJECT, OBJECT, OBJECT, OBJECT])
    s = side_scores(truth, pred)
    assert s["points"] == 4
    assert s["object"]["precision"] == pytest.approx(2 / 3) and s["object"]["recall"] == 1.0
    assert s["table"]["precision"] == 1.0 and s["table"]["recall"] == 0.5
    assert s["accuracy"] == pytest.approx(0.75)


def test_missing_dataset_is_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="no mOSD scenes"):
        mosd_scenes(tmp_path)


@pytest.fixture(scope="module")
def root():
    return data_path("pcl-mosd")  # skips when the data is absent, before any training


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A tiny scene model of two tabletop classes, trained on synthetic windows only."""
    from scenelabel.scene.training import train_scene_model
    from scenelabel.synth.models import ModelLibrary
    from scenelabel.synth.samples import generate_samples

    samples = tmp_path_factory.mktemp("mosd") / "samples"
    generate_samples(["soda_can", "cereal_box"], 4, samples, library=ModelLibrary.builtin(0), resolution=16)
    hmp = tiny_hmp3d()
    return train_scene_model(samples, hmp=hmp)


def test_one_real_scene_is_labelled_in_tabletop_mode(root, model, tmp_path):
    result = evaluate_mosd(model, root, splits=("test",), max_scenes=1, use_mrf=False, out_dir=tmp_path / "out")
    scene = result["scenes"][0]
    assert scene["scene"] == "test/test0"
    assert scene["ours"]["points"] == 307200 - 118002  # the valid points of test0 (mOSD README)
    # Geometry alone separates the objects standing on the table well on this simple scene.
    assert scene["geometry_only"]["object"]["recall"] > 0.8
    assert 0.0 <= result["overall"]["ours"]["accuracy"] <= 1.0
    # `scenelabel evaluate --map mosd` on the written labelling gives the benchmark's figures.
    from scenelabel.eval.mapping import evaluate_clouds
    from scenelabel.experiments.mosd import MOSD_MAPPING
    from scenelabel.io.clouds import read_cloud
    from scenelabel.io.ply import read_ply_label_set

    labelled = tmp_path / "out" / "test0.labelled.ply"
    report = evaluate_clouds(
        read_cloud(labelled),
        read_cloud(root / "test" / "test0.pcd"),
        names=read_ply_label_set(labelled).names,
        mapping=MOSD_MAPPING,
    )
    assert report.names == ["table", "object"] and report.extra["points"] == scene["ours"]["points"]
    for i, side in enumerate(report.names):
        for key in ("precision", "recall"):
            expected, got = scene["ours"][side][key], getattr(report, key)[i]
            assert (np.isnan(expected) and np.isnan(got)) or got == pytest.approx(expected)


def test_scenes_score_the_same_in_worker_processes(root, model):
    one, two = (evaluate_mosd(model, root, splits=("test",), max_scenes=3, use_mrf=False, n_jobs=n) for n in (1, 2))
    assert [s["scene"] for s in two["scenes"]] == [s["scene"] for s in one["scenes"]] and len(one["scenes"]) == 3
    strip = [{k: v for k, v in s.items() if k != "seconds"} for s in one["scenes"]]
    assert strip == [{k: v for k, v in s.items() if k != "seconds"} for s in two["scenes"]]
    assert one["overall"] == two["overall"]


def test_image_rows_cover_the_organised_frames_only(root, model, tmp_path):
    """A model with image detectors scores Table I's rows; an unorganised cloud has no image rows."""
    from dataclasses import replace

    from scenelabel.learn.image_detectors import ImageDetectors
    from scenelabel.learn.voxel_classifier import VoxelClassifier

    (tmp_path / "test").mkdir()
    for name in ("test0.pcd", "test43.pcd"):  # test43 is stored unorganised
        (tmp_path / "test" / name).symlink_to((root / "test" / name).resolve())
    zero = {"coef": np.zeros(4 * 4 * 18, np.float32), "intercept": np.zeros(1), "platt": np.array([-1.0, 0.0])}
    detectors = ImageDetectors("hog", {"soda_can": VoxelClassifier.from_arrays(zero)}, {"soda_can": [0.1, 0.15]})
    with_detectors = replace(model, detectors=detectors, mrf_alpha=0.5)
    result = evaluate_mosd(with_detectors, tmp_path, splits=("test",), use_mrf=False, baseline_detectors=detectors)
    overall = result["overall"]
    assert overall["ours"]["scenes"] == 2 and overall["geometry_only"]["scenes"] == 2
    for row in ("hmp3d", "hmp2d", "hmp2d3d", "det3dmrf"):
        assert overall[row]["scenes"] == 1 and overall[row]["points"] == result["scenes"][0]["ours"]["points"]
    assert result["scenes"][0]["image_evidence"]["frames"] == 1 and result["scenes"][1]["image_evidence"] is None
