"""The scene model: save / load round trip, refusal of foreign and corrupt folders."""

from __future__ import annotations

import hashlib
import io
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import tiny_hmp3d
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scenelabel.cli import main
from scenelabel.errors import InvalidInputError, ModelFileError
from scenelabel.io import modelfile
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
    hmp = tiny_hmp3d(n_atoms=(6, 8), n_nonzero_coefs=(2, 2), n_patches=(1500, 300)).fit(grids)
    X = hmp.transform(grids)
    y = np.r_[np.ones(8), np.zeros(8)].astype(int)
    labels = LabelSet.from_names(["box", "slab"])
    classifiers = {
        "box": VoxelClassifier(random_state=0).fit(X, y),
        "slab": VoxelClassifier(random_state=0).fit(X, 1 - y),
    }
    sizes = {"box": [0.12, 0.12, 0.12], "slab": [0.5, 0.5, 0.1]}
    model = SceneModel(
        hmp,
        classifiers,
        labels,
        sizes,
        {"box": "tabletop", "slab": "furniture"},
        12,
        ("normal",),
        params={"note": "test"},
        object_lengths={"slab": 0.4},
    )
    return model, grids


def test_round_trip_gives_identical_predictions(model, tmp_path):
    scene_model, grids = model
    path = scene_model.save(tmp_path / "model")
    back = SceneModel.load(path)
    assert back.label_set == scene_model.label_set
    assert back.classes == ("box", "slab") and back.classes_of("tabletop") == ("box",)
    assert back.resolution == 12 and back.voxel_attributes == ("normal",) and back.params == {"note": "test"}
    np.testing.assert_array_equal(back.window_sizes["slab"], [0.5, 0.5, 0.1])
    assert back.object_lengths == {"slab": 0.4}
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
    with pytest.raises(ModelFileError, match="hmp3d"):
        SceneModel.load(no_hmp)

    bad_manifest = tmp_path / "bad_manifest"
    shutil.copytree(path, bad_manifest)
    manifest = json.loads((bad_manifest / "manifest.json").read_text())
    del manifest["params"]["window_sizes"]["slab"]
    (bad_manifest / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="manifest.json is corrupt"):
        SceneModel.load(bad_manifest)


def test_a_loaded_model_keeps_its_classes_in_label_set_order(model, tmp_path):
    # The manifest's keys are sorted; per-class training in dict order (the image detectors)
    # must see the classes of a loaded model as those of the model saved.
    scene_model, _ = model
    unsorted = SceneModel(
        scene_model.hmp,
        scene_model.classifiers,
        LabelSet.from_names(["slab", "box"]),
        scene_model.window_sizes,
        scene_model.groups,
        12,
        ("normal",),
    )
    back = SceneModel.load(unsorted.save(tmp_path / "model"))
    for loaded in (unsorted, back):
        assert list(loaded.window_sizes) == list(loaded.groups) == list(loaded.classifiers) == ["slab", "box"]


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
        SceneModel(
            scene_model.hmp,
            {"box": scene_model.classifiers["box"]},
            scene_model.label_set,
            scene_model.window_sizes,
            scene_model.groups,
            12,
            ("normal",),
        )
    with pytest.raises(InvalidInputError):
        SceneModel(
            scene_model.hmp,
            scene_model.classifiers,
            scene_model.label_set,
            scene_model.window_sizes,
            {"box": "tabletop", "slab": "ceiling"},
            12,
            ("normal",),
        )


# -- model folders checked field by field ------------------------------------------------------

REPRO = Path(__file__).parent / "model_repro"


def _manifest(folder: Path):
    return json.loads((folder / "manifest.json").read_text())


def _write_manifest(folder: Path, manifest, *, resign: bool = True) -> None:
    """Write a tampered manifest; with ``resign``, recompute the checksums that cover it (in its
    folder and in the parent model), as a careful forger would, so the schema checks are reached."""
    if resign and isinstance(manifest, dict):
        manifest["sha256"] = modelfile._digest(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    parent = folder.parent
    if resign and (parent / "manifest.json").is_file():
        top = _manifest(parent)
        key = f"{folder.name}/manifest.json"
        if isinstance(top, dict) and key in top.get("files", {}):
            top["files"][key] = hashlib.sha256((folder / "manifest.json").read_bytes()).hexdigest()
            _write_manifest(parent, top)


def _resign_arrays(folder: Path, arrays: dict) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    (folder / "arrays.npz").write_bytes(buffer.getvalue())
    manifest = _manifest(folder)
    manifest["files"]["arrays.npz"] = hashlib.sha256(buffer.getvalue()).hexdigest()
    _write_manifest(folder, manifest)


def _refused(path: Path, match: str | None = None) -> str:
    with pytest.raises(ModelFileError, match=match) as info:
        SceneModel.load(path)
    message = str(info.value)
    assert len(message.splitlines()) == 1 and message.startswith(str(path)), message
    return message


@pytest.mark.parametrize("name", sorted(p.name for p in REPRO.iterdir()))
def test_fuzz_reproducers_are_refused_with_one_line(name, tmp_path, capsys):
    _refused(REPRO / name)
    cloud = tmp_path / "scene.xyz"
    cloud.write_text("0 0 0\n1 0 0\n0 1 0\n")
    assert main(["-q", "label", str(cloud), "--model", str(REPRO / name), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and name in err
    assert not (tmp_path / "out").exists()


def _tamper(folder: Path, case: str) -> None:
    top, hmp = _manifest(folder), _manifest(folder / "hmp3d")
    if case == "format_version_str":
        top["format_version"] = "2"
    elif case == "kind_version_str":
        top["kind_version"] = "one"
    elif case == "kind_version_missing":
        del top["kind_version"]
    elif case == "arrays_entry_int":
        top["arrays"]["classifier0.coef"] = 5
    elif case == "manifest_list":
        top = []
    elif case == "hmp_manifest_null":
        hmp = None
    elif case in ("n_atoms_int", "n_atoms_other"):
        hmp["params"]["n_atoms"] = 5 if case == "n_atoms_int" else [5, hmp["params"]["n_atoms"][1]]
    elif case == "nan_dictionary":
        with np.load(folder / "hmp3d" / "arrays.npz") as npz:
            arrays = dict(npz)
        arrays["set0_layer1"][0, 0] = np.nan
        _resign_arrays(folder / "hmp3d", arrays)
        return
    elif case == "coef_length":
        with np.load(folder / "arrays.npz") as npz:
            arrays = dict(npz)
        arrays["classifier0.coef"] = arrays["classifier0.coef"][:-1]
        top["arrays"]["classifier0.coef"]["shape"] = [len(arrays["classifier0.coef"])]
        _write_manifest(folder, top)
        _resign_arrays(folder, arrays)
        return
    elif case in ("absolute_hmp3d_folder", "escaping_hmp3d_folder"):
        elsewhere = folder.parent / "elsewhere"
        shutil.copytree(folder / "hmp3d", elsewhere)
        top["params"]["hmp3d_folder"] = str(elsewhere) if case.startswith("absolute") else "../elsewhere"
    elif case == "symlinked_hmp3d_folder":
        shutil.move(folder / "hmp3d", folder.parent / "elsewhere")
        (folder / "hmp3d").symlink_to(folder.parent / "elsewhere")
        return
    elif case == "lambda_str":
        top["params"]["params"]["mrf"] = {"lambda": "fifty"}
    elif case == "mrf_lambda_str":
        top["params"]["mrf"] = {"lambda": "fifty"}
    _write_manifest(folder, top)
    _write_manifest(folder / "hmp3d", hmp)  # after the top: re-signing it updates the top's hash


TAMPERINGS = [
    "format_version_str",
    "kind_version_str",
    "kind_version_missing",
    "arrays_entry_int",
    "manifest_list",
    "hmp_manifest_null",
    "n_atoms_int",
    "n_atoms_other",
    "nan_dictionary",
    "coef_length",
    "absolute_hmp3d_folder",
    "escaping_hmp3d_folder",
    "symlinked_hmp3d_folder",
    "lambda_str",
    "mrf_lambda_str",
]


@pytest.mark.parametrize("case", TAMPERINGS)
def test_tampered_models_are_refused_with_one_line(model, tmp_path, case):
    folder = model[0].save(tmp_path / "model")
    _tamper(folder, case)
    _refused(folder)


def test_unsigned_edits_fail_the_checksums(model, tmp_path):
    folder = model[0].save(tmp_path / "model")
    hmp = _manifest(folder / "hmp3d")
    hmp["params"]["random_state"] = 7  # valid, but not what was saved
    _write_manifest(folder / "hmp3d", hmp, resign=False)
    _refused(folder, "hmp3d.*corrupt")
    _write_manifest(folder / "hmp3d", hmp)  # its own checksum fixed: the parent's still differs
    top = _manifest(folder)
    top["files"]["hmp3d/manifest.json"] = "0" * 64
    _write_manifest(folder, top, resign=False)
    _refused(folder, "manifest.json is corrupt")


def test_the_mrf_lambda_is_saved_and_version_1_models_bring_theirs(model, tmp_path):
    scene_model, _ = model
    assert SceneModel.load(scene_model.save(tmp_path / "plain")).mrf_lambda is None
    chosen = replace(scene_model, mrf_lambda=1.5, mrf_selection={"chosen_on": "2 scenes", "sweep": {"1.5": {}}})
    back = SceneModel.load(chosen.save(tmp_path / "model"))
    assert back.mrf_lambda == 1.5 and back.mrf_selection == {"chosen_on": "2 scenes", "sweep": {"1.5": {}}}
    assert back.params == {"note": "test"}
    # Version 1 kept it among the training parameters.
    top = _manifest(tmp_path / "model")
    top["kind_version"] = 1
    top["params"]["params"]["mrf"] = {**top["params"].pop("mrf"), "lambda": 3.0, "epsilon": 0.25}
    _write_manifest(tmp_path / "model", top)
    old = SceneModel.load(tmp_path / "model")
    assert old.mrf_lambda == 3.0 and old.mrf_selection["epsilon"] == 0.25 and old.params == {"note": "test"}


def test_format_1_models_still_load(model, tmp_path):
    """Models saved before the manifest was hashed load, through the same schema and array checks."""
    scene_model, grids = model
    folder = scene_model.save(tmp_path / "model")
    for part in (folder / "hmp3d", folder):
        manifest = _manifest(part)
        manifest.update(format_version=1, sha256=manifest.pop("files")["arrays.npz"])
        (part / "manifest.json").write_text(json.dumps(manifest))
    back = SceneModel.load(folder)
    np.testing.assert_array_equal(back.class_probability("box", grids), scene_model.class_probability("box", grids))
    manifest["params"]["resolution"] = "12"
    (folder / "manifest.json").write_text(json.dumps(manifest))
    _refused(folder, r"params\.resolution")


def _json_values():
    scalars = st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=5)
    return st.recursive(
        scalars,
        lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=3),
        max_leaves=5,
    )


def _paths(value, prefix=()):
    yield prefix
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        yield from _paths(item, prefix + (key,))


@pytest.fixture(scope="module")
def saved_model(model, tmp_path_factory) -> Path:
    return model[0].save(tmp_path_factory.mktemp("saved") / "model")


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_models_load_or_are_refused(saved_model, tmp_path_factory, data):
    """Any mutation of a (re-signed) manifest either loads or gives ModelFileError, never another error."""
    root = tmp_path_factory.mktemp("mutated")
    folder = root / "model"
    shutil.copytree(saved_model, folder)
    part = folder / data.draw(st.sampled_from(["", "hmp3d"]), label="part")
    manifest = _manifest(part)
    path = data.draw(st.sampled_from(list(_paths(manifest))[1:]), label="path")
    parent = manifest
    for key in path[:-1]:
        parent = parent[key]
    if data.draw(st.booleans(), label="delete"):
        del parent[path[-1]]
    else:
        parent[path[-1]] = data.draw(_json_values(), label="value")
    _write_manifest(part, manifest)
    try:
        SceneModel.load(folder)
    except ModelFileError as exc:
        assert len(str(exc).splitlines()) == 1
    shutil.rmtree(root)
