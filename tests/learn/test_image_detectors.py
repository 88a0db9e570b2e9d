"""Sliding-window image detectors on small synthetic RGB-D frames."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError, ModelFileError
from scenelabel.features.hmp2d import HMP2D
from scenelabel.learn import image_detectors as detectors
from scenelabel.learn.image_detectors import ImageDetectors, frame_view, train_detectors
from scenelabel.synth.frames import annotated_frames
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.samples import window_size
from scenelabel.synth.scenes import LABELS
from scenelabel.types import CameraIntrinsics, RGBDFrame

CLASSES = ("cereal_box", "table")


@pytest.fixture(scope="module")
def frames():
    return annotated_frames((2, 1), library=ModelLibrary.builtin(seed=0), seed=1, views_per_scene=2, stride=4)


@pytest.fixture(scope="module")
def sizes():
    library = ModelLibrary.builtin(seed=0)
    return {c: window_size(c, library) for c in CLASSES}


@pytest.fixture(scope="module", params=["hmp2d", "hog"])
def trained(request, frames, sizes):
    hmp = HMP2D(n_atoms=(16,), n_nonzero_coefs=(2,), n_patches=(3000,), ksvd_iter=(2,), random_state=0)
    return train_detectors(frames, LABELS, sizes, kind=request.param, hmp=hmp, negatives_per_view=10)


def test_frames_carry_per_pixel_truth(frames):
    frame = frames[0]
    assert frame.depth.shape == (120, 160) and set(frame.fields) == {"label", "instance"}
    hit = frame.depth > 0
    assert (frame.fields["instance"][~hit] == 0).all() and (frame.fields["label"][hit] > 0).any()


def test_scores_by_template_correlation_equal_the_features_dot_product(trained, frames):
    view = frame_view(frames[0])
    maps = trained.cell_maps(view)
    for name, clf in trained.classifiers.items():
        windows = detectors._grid_windows(view, trained.sizes[name])
        assert len(windows.rows) > 0
        direct = clf.decision_function(detectors._window_features(maps, windows))
        np.testing.assert_allclose(detectors._window_scores(maps, windows, clf), direct, atol=1e-5)


def test_pixel_distributions_sum_to_one_and_invalid_pixels_are_uniform(trained, frames):
    view = frame_view(frames[1])
    p = trained.probabilities(view, LABELS)
    assert p.shape == view.stack.shape + (len(LABELS),)
    np.testing.assert_allclose(p.sum(axis=2), 1.0, rtol=1e-5)
    np.testing.assert_allclose(p[~view.stack.valid], 1.0 / len(LABELS), rtol=1e-5)
    # Labels without a detector share the weight of background.
    without = [LABELS.id_of(n) for n in LABELS.names if n not in trained.classes]
    np.testing.assert_allclose(p[..., without], p[..., [LABELS.background]].repeat(len(without), axis=2))


def test_detectors_respond_more_on_their_class_than_elsewhere(trained, frames):
    name = "cereal_box"
    inside, outside = [], []
    for frame in frames:
        view = frame_view(frame)
        response = trained.responses(view)[name]
        truth = view.fields["label"] == LABELS.id_of(name)
        if truth.any():
            inside.append(response[truth].mean())
            outside.append(response[view.stack.valid & ~truth].mean())
    assert inside and np.mean(inside) > np.mean(outside)


def test_save_load_round_trip(trained, frames, tmp_path):
    trained.save(tmp_path / "det")
    loaded = ImageDetectors.load(tmp_path / "det")
    view = frame_view(frames[0])
    np.testing.assert_allclose(loaded.probabilities(view, LABELS), trained.probabilities(view, LABELS), atol=1e-6)
    assert loaded.kind == trained.kind and loaded.classes == trained.classes


def test_a_foreign_folder_is_refused(tmp_path):
    hmp = HMP2D(
        attributes=(("gray",),), n_atoms=(4,), n_nonzero_coefs=(1,), n_patches=(500,), ksvd_iter=(1,), random_state=0
    )
    rng = np.random.default_rng(0)
    from scenelabel.features.hmp2d import image_stack

    hmp.fit([image_stack((rng.random((20, 20, 3)) * 255).astype(np.uint8), 1 + rng.random((20, 20)), names=("gray",))])
    hmp.save(tmp_path / "hmp")
    with pytest.raises(ModelFileError):
        ImageDetectors.load(tmp_path / "hmp")


def test_training_needs_annotated_colour_frames(sizes):
    frame = RGBDFrame(np.ones((8, 8), np.float32), CameraIntrinsics(8, 8, 10, 10, 4, 4), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(InvalidInputError, match="label and instance"):
        train_detectors([frame], LABELS, sizes, kind="hog")
    with pytest.raises(InvalidInputError, match="unknown detector features"):
        train_detectors([frame], LABELS, sizes, kind="sift")
    with pytest.raises(InvalidInputError, match="colour"):
        frame_view(RGBDFrame(np.ones((8, 8), np.float32), CameraIntrinsics(8, 8, 10, 10, 4, 4)))


def test_large_frames_are_looked_at_at_the_working_width():
    k = CameraIntrinsics.kinect()
    frame = RGBDFrame(np.ones((480, 640), np.float32), k, np.zeros((480, 640, 3), np.uint8))
    view = frame_view(frame)
    assert view.stack.shape == (240, 320) and view.factor == 2
    assert view.intrinsics.fx == pytest.approx(k.fx / 2) and view.intrinsics.width == 320


@pytest.mark.parametrize("reduce", ["max", "sum"])
def test_cell_maps_pool_power_of_two_cells_with_empty_cells_past_the_edge(reduce):
    rng = np.random.default_rng(0)
    base = rng.normal(size=(7, 5, 3)).astype(np.float32)
    maps = detectors._CellMaps(base, reduce)
    padded = np.zeros((8, 8, 3), np.float32)
    padded[:7, :5] = base
    blocks = padded.reshape(2, 4, 2, 4, 3)
    expected = blocks.max(axis=(1, 3)) if reduce == "max" else blocks.sum(axis=(1, 3))
    np.testing.assert_allclose(maps.get(2, 2), expected, rtol=1e-6)
    assert maps.get(0, 1).shape == (7, 3, 3) and maps.get(1, 0).shape == (4, 5, 3)
