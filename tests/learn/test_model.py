"""The scene model: save / load round trip, refusal of foreign and corrupt folders."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError, ModelFileError
from scenelabel.features.hmp import HMP3D
from scenelabel.learn.model import SceneModel
from scenelabel.learn.voxel_classifier import VoxelClassifier
from scenelabel.types import LabelSet, VoxelGrid


def _grid(rng, kind: str) -> VoxelGrid:
    """A 12^3 window holding a noisy box shell or a flat slab, with normals."""
    idx = np.stack(np.meshgrid(*(np.arange(2, 10),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    if kind == "box":
        keep = ((idx == 2) | (idx == 9)).any(axis=1)
        normals = np.sign(idx - 5.5) * ((idx == 2) | (idx == 9))
    else:
        keep = idx[:, 2] == 3
        normals = np.tile([0, 0, 1.0], (len(idx), 1))
    coords, normals = idx[keep] + rng.integers(-1, 2, 3), normals[keep] + rng.normal(0, 0.1, (keep.sum(), 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return VoxelGrid(np.zeros(3), 0.01, (12, 12, 12), coords, {"normal": normals.astype(np.float32)})


@pytest.fixture(scope="module")
def model():
    rng = np.random.default_rng(0)
    grids = [_grid(rng, "box") for _ in range(8)] + [_grid(rng, "slab") for _ in range(8)]
    hmp = HMP3D(n_atoms=(6, 8), n_nonzero_coefs=(2, 2), patch_size=3, pool_size=3, layer2_patch=2,
                n_patches=(1500, 300), ksvd_iter=(2, 2), random_state=0).fit(grids)
    X = hmp.transform(grids)
    y = np.r_[np.ones(8), np.zeros(8)].astype(int)
    labels = LabelSet.from_names(["box", "slab"])
    classifiers = {"box": VoxelClassifier(random_state=0).fit(X, y), "slab": VoxelClassifier(random_state=0).fit(X, 1 - y)}
    sizes = {"box": [0.12, 0.12, 0.12], "slab": [0.5, 0.5, 0.1]}
    model = SceneModel(hmp, classifiers, labels, sizes, {"box": "tabletop", "slab": "furniture"}, 12, ("normal",),
                       params={"note": "test"})
    return model, grids


def test_round_trip_gives_identical_predictions(model, tmp_path):
    scene_model, grids = model
    path = scene_model.save(tmp_path / "model")
    back = SceneModel.load(path)
    assert back.label_set == scene_model.label_set
    assert back.classes == ("box", "slab") and back.classes_of("tabletop") == ("box",)
    assert back.resolution == 12 and back.voxel_attributes == ("normal",) and back.params == {"note": "test"}
    np.testing.assert_array_equal(back.window_sizes["slab"], [0.5, 0.5, 0.1])
    for name in scene_model.classes:
        np.testing.assert_array_equal(back.class_probability(name, grids), scene_model.class_probability(name, grids))
    # The classifiers tell the shapes apart (the model is not a constant).
    p = back.class_probability("box", grids)
    assert p[:8].mean() > p[8:].mean()


def test_foreign_and_corrupt_models_are_refused(model, tmp_path):
    scene_model, _ = model
    path = scene_model.save(tmp_path / "model")
    with pytest.raises(ModelFileError, match="HMP3D"):
        SceneModel.load(path / "hmp3d")  # an HMP3D model is not a scene model
    with pytest.raises(ModelFileError):
        SceneModel.load(tmp_path / "absent")

    corrupt = tmp_path / "corrupt"
    shutil.copytree(path, corrupt)
    blob = bytearray((corrupt / "arrays.npz").read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (corrupt / "arrays.npz").write_bytes(bytes(blob))
    with pytest.raises(ModelFileError, match="corrupt"):
        SceneModel.load(corrupt)

    no_hmp = tmp_path / "no_hmp"
    shutil.copytree(path, no_hmp)
    shutil.rmtree(no_hmp / "hmp3d")
    with pytest.raises(ModelFileError, match="HMP3D"):
        SceneModel.load(no_hmp)

    bad_manifest = tmp_path / "bad_manifest"
    shutil.copytree(path, bad_manifest)
    manifest = json.loads((bad_manifest / "manifest.json").read_text())
    del manifest["params"]["window_sizes"]["slab"]
    (bad_manifest / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="malformed|incomplete"):
        SceneModel.load(bad_manifest)


def test_save_replaces_atomically(model, tmp_path):
    scene_model, _ = model
    path = tmp_path / "model"
    scene_model.save(path)
    scene_model.save(path)  # overwrite in place
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]
    assert (path / "hmp3d" / "manifest.json").is_file()


def test_inconsistent_parts_are_refused(model):
    scene_model, _ = model
    with pytest.raises(InvalidInputError):
        SceneModel(scene_model.hmp, {"box": scene_model.classifiers["box"]}, scene_model.label_set,
                   scene_model.window_sizes, scene_model.groups, 12, ("normal",))
    with pytest.raises(InvalidInputError):
        SceneModel(scene_model.hmp, scene_model.classifiers, scene_model.label_set, scene_model.window_sizes,
                   {"box": "tabletop", "slab": "ceiling"}, 12, ("normal",))
