"""The fresh-scene benchmark: scenes stripped to what a scan carries, and its three views of the result."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.experiments.synth_bench import (
    BENCH_SEED,
    BenchScene,
    CaptureSettings,
    draw_capture_settings,
    format_results,
    iter_bench_scenes,
    make_bench_scenes,
    object_recall,
    run_synth_benchmark,
    score_scenes,
)
from scenelabel.types import PointCloud

NAMES = ("background", "bowl", "table")
SETTINGS = CaptureSettings(3, "circle", 1, "gaussian", 0.002)


def test_capture_settings_cover_the_ranges_asked_for():
    drawn = [draw_capture_settings(np.random.default_rng(i)) for i in range(200)]
    assert {s.n_views for s in drawn} == set(range(3, 9))
    assert {s.trajectory for s in drawn} == {"circle", "random"}
    assert {s.stride for s in drawn} == {1, 2}
    assert {s.noise for s in drawn} == {"gaussian", "kinect"}
    assert all(0.001 <= s.noise_sigma <= 0.004 for s in drawn)


def test_bench_scenes_carry_positions_and_colours_only():
    scene = make_bench_scenes((1, 0), stride_factor=8)[0]
    assert scene.kind == "tabletop" and scene.name == "tabletop0"
    assert scene.cloud.normals is None and scene.cloud.fields == {}
    assert scene.cloud.rgb is not None
    assert len(scene.labels) == len(scene.instances) == len(scene.cloud)
    assert (scene.instances > 0).any() and set(np.unique(scene.labels)) > {0}
    # Scene i of a kind has its own stream: the same whatever the counts.
    again = make_bench_scenes((2, 0), stride_factor=8)[0]
    np.testing.assert_array_equal(again.cloud.xyz, scene.cloud.xyz)
    assert BENCH_SEED > 2_000_000  # apart from the demo's training, validation and test seeds


def test_scenes_one_at_a_time_are_the_same_scenes_and_frames_lose_their_truth():
    listed = make_bench_scenes((1, 1), stride_factor=8, with_frames=True)
    streamed = iter_bench_scenes((1, 1), stride_factor=8, with_frames=True)
    for a, b in zip(listed, streamed, strict=True):
        assert a.name == b.name and a.settings == b.settings
        np.testing.assert_array_equal(a.cloud.xyz, b.cloud.xyz)
        assert len(a.frames) == a.settings.n_views and all(f.fields == {} for f in a.frames)
        np.testing.assert_array_equal(a.frames[0].depth, b.frames[0].depth)


def test_sensor_artifacts_only_when_asked_and_only_with_kinect_noise():
    from scenelabel.synth.capture import DISPARITY_STEP

    plain = make_bench_scenes((2, 0), stride_factor=8, with_frames=True)
    sensed = make_bench_scenes((2, 0), stride_factor=8, with_frames=True, sensor_artifacts=True)
    assert [s.settings.noise for s in plain] == ["gaussian", "kinect"]  # one of each, or the test says nothing
    assert not any(s.settings.sensor_artifacts for s in plain)
    assert [s.settings.sensor_artifacts for s in sensed] == [False, True]
    np.testing.assert_array_equal(plain[0].cloud.xyz, sensed[0].cloud.xyz)
    assert len(sensed[1].cloud) < len(plain[1].cloud)
    depth = sensed[1].frames[0].depth
    levels = 1 / (depth[depth > 0].astype(np.float64) * DISPARITY_STEP)
    assert np.abs(levels - np.round(levels)).max() < 1e-3


def test_scenes_without_their_floor_are_the_same_scenes_less_the_floor():
    from dataclasses import replace

    plain = make_bench_scenes((1, 1), stride_factor=8)
    bare = make_bench_scenes((1, 1), stride_factor=8, floor=False)
    for a, b in zip(plain, bare, strict=True):
        assert b.settings == replace(a.settings, floor=False) and a.settings.floor
        kept = a.instances > 0
        assert 0.05 < 1 - kept.mean() < 0.95  # the floor was a real share of the scene
        np.testing.assert_array_equal(b.cloud.xyz, a.cloud.xyz[kept])
        np.testing.assert_array_equal(b.cloud.rgb, a.cloud.rgb[kept])
        np.testing.assert_array_equal(b.labels, a.labels[kept])
        assert (b.instances > 0).all()


def _scene(name, labels, instances):
    labels, instances = np.asarray(labels), np.asarray(instances)
    return BenchScene(name, "tabletop", PointCloud(np.zeros((len(labels), 3))), labels, instances, SETTINGS)


def test_objects_are_found_by_majority_and_distractors_left_out():
    labels = np.array([1, 1, 1, 2, 2, 0, 0])
    instances = np.array([5, 5, 5, 6, 6, 7, 0])  # instance 7 is a distractor (background class)
    found = object_recall(labels, instances, np.array([1, 1, 0, 0, 0, 0, 0]))
    assert [(o["instance"], o["class"]) for o in found] == [(5, 1), (6, 2), (7, 0)]
    np.testing.assert_allclose([o["share"] for o in found], [2 / 3, 0.0, 1.0])


def test_scores_report_the_worst_scene_beside_the_pooled_figures():
    good = _scene("good", [1, 1, 2, 2, 0], [1, 1, 2, 2, 0])
    bad = _scene("bad", [1, 1, 2, 2, 0], [1, 1, 2, 2, 0])
    predictions = {"hmp3d": [np.array([1, 1, 2, 2, 0]), np.array([0, 0, 2, 2, 0])]}
    result = score_scenes([good, bad], predictions, NAMES, 0)
    method = result["methods"]["hmp3d"]
    assert method["objects"]["total"] == 4 and method["objects"]["found"] == 3
    assert method["objects"]["by_class"]["bowl"] == {"objects": 2, "found": 1}
    assert method["worst_scene"]["scene"] == "bad" and method["worst_scene"]["worst_class"] == "bowl"
    assert method["worst_scene"]["worst_recall"] == 0.0
    assert method["scenes_with_a_class_below_half"] == 1
    assert method["points"]["per_class"]["recall"][1] == 0.5
    text = format_results(result, NAMES, ("bowl", "table", "background"))
    assert "worst scene bad (bowl 0.0 % recall); 1 of 2 scenes" in text
    assert "3 / 4 ( 75.0 %)" in text


@pytest.mark.parametrize("counts", [(0, 0), (-1, 2)])
def test_scene_counts_without_a_scene_are_refused_before_any_work(counts, tmp_path):
    with pytest.raises(InvalidInputError, match="at least one scene"):
        run_synth_benchmark(model=tmp_path / "no-model", counts=counts, out=tmp_path / "out.json")
    with pytest.raises(InvalidInputError, match="at least one scene"):
        next(iter_bench_scenes(counts))
    assert not (tmp_path / "out.json").exists()
