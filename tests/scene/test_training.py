"""Training a scene model from a samples folder."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from conftest import tiny_hmp3d

from scenelabel.errors import InvalidInputError, ScenelabelError
from scenelabel.scene.training import train_scene_model
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.samples import generate_samples, load_samples, window_size

TINY = dict(hmp=tiny_hmp3d())


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    out = tmp_path_factory.mktemp("samples")
    generate_samples(["soda_can", "table"], 4, out, library=ModelLibrary.builtin(0), resolution=16, seed=0)
    return out


def test_model_records_label_set_windows_and_parameters(samples):
    lines = []
    model = train_scene_model(samples, dictionary_windows=6, random_state=0, log=lines.append, **TINY)
    assert model.label_set.names == ("background", "soda_can", "table")
    assert model.groups == {"soda_can": "tabletop", "table": "furniture"}
    assert model.resolution == 16
    library = ModelLibrary.builtin(0)
    np.testing.assert_allclose(model.window_sizes["soda_can"], window_size("soda_can", library))
    assert model.params["hmp3d"]["n_atoms"] == (8, 16)
    assert model.params["samples"]["windows"] == {"soda_can": 8, "table": 8}
    assert any("dictionaries" in line for line in lines)
    # The smaller objects' length: among the long sides of the objects the positives centred on.
    positives = load_samples(samples, "soda_can")
    sides = positives.meta["object_size"][positives.targets == 1, :2].max(axis=1)
    assert sides.min() <= model.object_lengths["soda_can"] <= np.median(sides)
    assert 0.05 < model.object_lengths["soda_can"] < 0.08 and 0.8 < model.object_lengths["table"] < 1.9
    # The built-in colours carry over for the built-in class names.
    from scenelabel.synth.scenes import LABELS

    np.testing.assert_array_equal(model.label_set.colors[1], LABELS.colors[LABELS.id_of("soda_can")])
    windows = load_samples(samples, "table")
    p = model.class_probability("table", windows.grids)
    assert np.all((p > 0) & (p < 1))


def test_samples_that_do_not_record_object_sizes_give_no_length(samples, tmp_path):
    # Shards written before the format recorded them (version 3) load with NaN sizes.
    old = tmp_path / "old"
    shutil.copytree(samples, old)
    for shard in (old / "table").glob("*.npz"):
        with np.load(shard) as data:
            arrays = {k: data[k] for k in data.files if k != "object_size"}
        np.savez(shard, **arrays)
    assert np.isnan(load_samples(old, "table").meta["object_size"]).all()
    model = train_scene_model(old, dictionary_windows=6, random_state=0, **TINY)
    assert set(model.object_lengths) == {"soda_can"}


def test_unknown_class_and_missing_folder_are_refused(samples, tmp_path):
    with pytest.raises(InvalidInputError, match="sofa"):
        train_scene_model(samples, classes=["sofa"], **TINY)
    with pytest.raises(ScenelabelError):
        train_scene_model(tmp_path / "nothing", **TINY)


def test_an_interrupted_feature_pass_resumes_at_the_chunk_it_was_computing(samples, tmp_path, monkeypatch):
    from scenelabel.io.checkpoints import CheckpointStore
    from scenelabel.scene.training import window_features

    grids = load_samples(samples, "table").grids  # 8 windows: chunks of 3, 3 and 2
    hmp = tiny_hmp3d().fit(grids)
    expected = hmp.transform(grids)
    store = CheckpointStore(tmp_path / "ck", {"run": 1}).open()
    calls, kill_at, real = [], [2], type(hmp).transform

    def transform(self, chunk):
        calls.append(len(chunk))
        if len(calls) in kill_at:
            raise KeyboardInterrupt  # killed while computing the second chunk
        return real(self, chunk)

    monkeypatch.setattr(type(hmp), "transform", transform)
    with pytest.raises(KeyboardInterrupt):
        window_features(hmp, grids, checkpoints=store, chunk=3)
    calls.clear()
    kill_at.clear()
    counted = []
    X = window_features(hmp, grids, checkpoints=store, chunk=3, done=counted.append)
    assert calls == [3, 2] and counted == [3, 3, 2]  # the first chunk is read back, the others computed
    np.testing.assert_array_equal(X, expected)
    calls.clear()
    np.testing.assert_array_equal(window_features(hmp, grids, checkpoints=store, chunk=3), expected)
    assert calls == []
    # Chunks kept for other dictionaries are computed again.
    other = tiny_hmp3d(random_state=1).fit(grids)
    window_features(other, grids, checkpoints=store, chunk=3)
    assert calls == [3, 3, 2]


def test_a_model_that_codes_colour_labels_a_colourless_cloud_as_its_shape_alone_would(samples, tmp_path):
    from scenelabel.learn.model import SceneModel
    from scenelabel.scene.pipeline import label_scene
    from scenelabel.synth.capture import capture
    from scenelabel.synth.scenes import make_scene
    from scenelabel.types import PointCloud

    shape = train_scene_model(samples, dictionary_windows=6, random_state=0, hmp=tiny_hmp3d(random_state=0))
    normal_and_gray = tiny_hmp3d(attributes=(("normal",), ("gray",)), random_state=0)
    coloured = train_scene_model(samples, dictionary_windows=6, random_state=0, hmp=normal_and_gray)
    assert shape.shape_classifiers == {} and set(coloured.shape_classifiers) == {"soda_can", "table"}
    assert coloured.colour_attributes == ("gray",) and shape.without_colour() is shape
    # The normal set's dictionaries come first from the same random stream, so its shape
    # classifiers are the shape-only model's.
    for name in shape.classes:
        np.testing.assert_array_equal(coloured.shape_classifiers[name].coef_, shape.classifiers[name].coef_)
    coloured.save(tmp_path / "coloured")
    loaded = SceneModel.load(tmp_path / "coloured")
    np.testing.assert_array_equal(loaded.shape_classifiers["table"].coef_, coloured.shape_classifiers["table"].coef_)

    scene = make_scene("tabletop", ModelLibrary.builtin(5), np.random.default_rng(11))
    captured = capture(scene, n_views=2, stride=8, random_state=1).cloud
    bare = PointCloud(captured.xyz)
    lines = []
    by_colour = label_scene(bare, loaded, mode="floor", log=lines.append)
    by_shape = label_scene(bare, shape, mode="floor")
    assert any("no colour" in line for line in lines)
    np.testing.assert_array_equal(by_colour.labels, by_shape.labels)
    np.testing.assert_array_equal(by_colour.voxel_probabilities, by_shape.voxel_probabilities)
    # With colour, the colour features take part.
    full = PointCloud(captured.xyz, rgb=captured.rgb)
    with_gray = label_scene(full, loaded, mode="floor").voxel_probabilities
    assert not np.allclose(with_gray, label_scene(full, shape, mode="floor").voxel_probabilities)


@pytest.mark.filterwarnings("ignore:held-out SVM scores")
def test_a_colour_model_without_shape_classifiers_says_what_a_colourless_cloud_needs(samples):
    from scenelabel.scene.pipeline import label_scene
    from scenelabel.types import PointCloud

    coloured = train_scene_model(samples, dictionary_windows=6, random_state=0, hmp=tiny_hmp3d(attributes=(("gray",),)))
    assert coloured.shape_classifiers == {}
    with pytest.raises(InvalidInputError, match="no colour"):
        label_scene(PointCloud(np.random.default_rng(0).random((500, 3))), coloured, mode="floor")
