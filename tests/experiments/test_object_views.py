"""The Table III experiment: synthetic object views, their HMP2D / HMP3D inputs, splits, the run."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.experiments.object_views import (
    PAPER_TABLE_III,
    instance_splits,
    run_object_views,
    synthetic_views,
    table3_text,
    view_inputs,
)
from scenelabel.io.rgbd_objects import ObjectView
from scenelabel.types import CameraIntrinsics
from tests.io.test_rgbd_objects import write_fake_dataset


@pytest.fixture(scope="module")
def views():
    return synthetic_views(["soda_can", "cereal_box"], 2, 2, seed=3)


def test_synthetic_views_are_object_crops(views):
    assert len(views) == 2 * 2 * 2
    assert sorted({v.instance for v in views}) == ["cereal_box_1", "cereal_box_2", "soda_can_1", "soda_can_2"]
    for v in views:
        h, w = v.mask.shape
        assert v.color.shape == (h, w, 3) and v.depth.shape == (h, w)
        assert (v.intrinsics.width, v.intrinsics.height) == (w, h)
        assert v.mask.sum() > 30 and (v.depth[v.mask] > 0).all()
        assert not v.mask[0].any() and not v.mask[:, 0].any()  # a margin of background around the object
        assert 0.3 < np.median(v.depth[v.mask]) < 1.5
    again = synthetic_views(["cereal_box"], 1, 2, seed=3)
    for a, b in zip(again, views[4:6]):  # the seed and the name fix models and views
        np.testing.assert_array_equal(a.depth, b.depth)
    extra = synthetic_views(["cereal_box"], 1, 2, seed=3, first_instance=3)[0]
    assert extra.instance == "cereal_box_3" and extra.depth.shape != again[0].depth.shape


def test_view_inputs(views):
    stack, grid = view_inputs(views[0], 20, 12)
    assert stack.shape == (20, 20) and set(stack.channels) == {"gray", "rgb", "depth", "normal"}
    assert grid.shape == (12, 12, 12) and len(grid) > 10
    assert set(grid.attributes) >= {"normal", "rgb", "gray"}
    assert grid.coords.max() < 12
    np.testing.assert_allclose(np.linalg.norm(grid.attributes["normal"], axis=1), 1.0, atol=1e-4)


def test_a_view_without_object_depth_gives_an_empty_grid():
    view = ObjectView(
        "cup",
        "cup_1",
        1,
        1,
        np.full((10, 10, 3), 100, np.uint8),
        np.zeros((10, 10), np.float32),
        np.ones((10, 10), bool),
        CameraIntrinsics(10, 10, 500.0, 500.0, 5.0, 5.0),
    )
    stack, grid = view_inputs(view, 8, 6)
    assert stack.shape == (8, 8) and not stack.valid.any()
    assert len(grid) == 0 and grid.shape == (6, 6, 6)


def test_instance_splits_leave_one_instance_per_category_out():
    instances = {f"{c}_{k}": c for c in ("a", "b", "c") for k in range(1, 4)}
    splits = instance_splits(instances, 5, seed=1)
    assert len(splits) == 5
    for held_out in splits:
        assert sorted(instances[name] for name in held_out) == ["a", "b", "c"]
    assert len({tuple(s) for s in splits}) > 1
    assert instance_splits(instances, 5, seed=1) == splits
    with pytest.raises(InvalidInputError, match="one instance"):
        instance_splits({"a_1": "a", "b_1": "b", "b_2": "b"}, 2)
    with pytest.raises(InvalidInputError, match="n_splits"):
        instance_splits(instances, 0)


@pytest.fixture(scope="module")
def quick():
    return run_object_views("synth", size="quick", n_splits=2)


def test_quick_synthetic_run(quick):
    assert quick["counts"]["categories"] == 3 and quick["counts"]["instances"] == 9
    assert quick["counts"]["test_views_per_split"] == [6, 6]
    for kind in ("HMP2D", "HMP3D"):
        for modality in ("rgb", "depth", "rgbd"):
            acc = quick["accuracy"][kind][modality]
            assert len(acc["splits"]) == 2 and 0 <= acc["mean"] <= 100
            assert set(acc["per_category"]) == set(quick["settings"]["categories"])
    # RGB-D concatenates the attributes of the two others (HMP3D's depth row is normals alone).
    n = quick["n_features"]
    assert n["HMP2D"]["rgbd"] == n["HMP2D"]["rgb"] + n["HMP2D"]["depth"]
    assert n["HMP3D"]["rgbd"] == n["HMP3D"]["rgb"] + n["HMP3D"]["depth"]
    assert quick["settings"]["hmp2d"]["n_atoms"] == [8, 16]
    assert set(quick["seconds"]["dictionaries"]) == {
        "HMP2D gray",
        "HMP2D rgb",
        "HMP2D depth",
        "HMP2D normal",
        "HMP3D gray",
        "HMP3D rgb",
        "HMP3D normal",
    }
    text = table3_text(quick)
    assert "HMP2D (paper)  82.4 ± 3.1" in text and "HMP3D (paper)  77.8 ± 2.5" in text
    mean = quick["accuracy"]["HMP3D"]["depth"]["mean"]
    assert f"{mean:.1f}" in text and "cereal_box" in text
    assert f"seconds: {quick['seconds']['total']:.0f} in all" in text
    assert quick["paper"]["accuracy"]["HMP2D"]["rgbd"] == {"mean": 87.5, "std": 2.9}
    assert PAPER_TABLE_III["HMP3D"]["rgbd"] == (82.1, 3.5)


def test_rgbd_object_layout_end_to_end(tmp_path):
    root = write_fake_dataset(tmp_path / "rgbd-dataset", videos=2, frames=3)
    result = run_object_views("rgbd-object", root, size="quick", n_splits=3, frame_step=1, dictionary_views=8)
    assert result["counts"] == {
        "categories": 2,
        "instances": 4,
        "views": 24,
        "dictionary_views": 8,
        "test_views_per_split": [12, 12, 12],
    }
    assert result["settings"]["frame_step"] == 1 and "random views" in result["settings"]["dictionaries_from"]
    # A red ball against a blue box: colour alone tells them apart.
    assert result["accuracy"]["HMP2D"]["rgb"]["mean"] == 100.0
    assert "RGB-D Object Dataset at" in table3_text(result)


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="unknown dataset"):
        run_object_views("nyu")
    with pytest.raises(InvalidInputError, match="unknown size"):
        run_object_views("synth", size="huge")
    with pytest.raises(InvalidInputError, match="needs its folder"):
        run_object_views("rgbd-object")
    with pytest.raises(InvalidInputError, match="unknown categories"):
        synthetic_views(["unicorn"], 1, 1)
    root = write_fake_dataset(tmp_path / "d", videos=1, frames=1)
    for extra in (root / "ball" / "ball_2").iterdir():
        extra.unlink()
    (root / "ball" / "ball_2").rmdir()
    with pytest.raises(InvalidInputError, match="one instance"):
        run_object_views("rgbd-object", root, size="quick", frame_step=1)
