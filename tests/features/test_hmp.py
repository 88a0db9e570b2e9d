import json

import numpy as np
import pytest
from conftest import TINY_HMP3D
from sklearn.base import clone

from scenelabel.errors import InvalidInputError, ModelFileError
from scenelabel.features.hmp import HMP3D
from scenelabel.io.modelfile import save_model
from scenelabel.types import VoxelGrid

# The tests' tiny settings, with more patches and K-SVD iterations for steadier dictionaries.
TINY = {**TINY_HMP3D, "n_patches": (3000, 600), "ksvd_iter": (3, 3)}
SHAPE = (24, 24, 24)


def _shell(kind: str, size: int, offset=(4, 4, 4), shape=SHAPE, gray: float | None = None) -> VoxelGrid:
    """The surface voxels of a box or a ball, with outward normals."""
    idx = np.stack(np.meshgrid(*(np.arange(size),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    centre = (size - 1) / 2
    rel = idx - centre
    if kind == "box":
        keep = (idx == 0).any(axis=1) | (idx == size - 1).any(axis=1)
    else:
        radius = np.linalg.norm(rel, axis=1)
        keep = np.abs(radius - centre) < 0.75
    coords = idx[keep] + np.asarray(offset)
    normals = rel[keep] / np.linalg.norm(rel[keep], axis=1, keepdims=True)
    attributes = {"normal": normals.astype(np.float32)}
    if gray is not None:
        attributes["gray"] = np.full((len(coords), 1), gray, np.float32)
    return VoxelGrid(np.zeros(3), 0.01, shape, coords, attributes)


@pytest.fixture(scope="module")
def grids():
    return [
        _shell("box", 10),
        _shell("ball", 12, (6, 5, 4)),
        _shell("box", 8, (9, 9, 9)),
        _shell("ball", 14, (3, 3, 3)),
    ]


@pytest.fixture(scope="module")
def model(grids):
    return HMP3D(**TINY).fit(grids)


def _layers(model, features):
    cells = 1 + 8 + 27
    m1, m2 = (len(d) for d in model.dictionaries_[0])
    return features[..., : cells * m1], features[..., cells * m1 :]


def test_features_shape_and_normalisation(model, grids):
    features = model.transform(grids)
    assert features.shape == (4, model.n_features_) and features.dtype == np.float32
    assert model.n_features_ == 36 * (8 + 16)
    layer1, layer2 = _layers(model, features)
    np.testing.assert_allclose(np.linalg.norm(layer1, axis=1), 1.0, rtol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(layer2, axis=1), 1.0, rtol=1e-3)
    # a box and a ball are told apart
    assert np.linalg.norm(features[0] - features[1]) > 0.1
    for atoms in model.dictionaries_[0]:
        np.testing.assert_allclose(np.linalg.norm(atoms, axis=1), 1.0, rtol=1e-4)


def test_empty_patches_give_zero_codes(model):
    # An object in the low corner: the pyramid cells of the far corner see only empty patches.
    features = model.transform([_shell("box", 6, (1, 1, 1))])[0]
    layer1, _ = _layers(model, features)
    level3 = layer1[9 * 8 :].reshape(27, 8)
    assert np.abs(level3[0]).sum() > 0
    assert not level3[-1].any()
    empty = VoxelGrid(np.zeros(3), 0.01, SHAPE, np.zeros((0, 3)), {"normal": np.zeros((0, 3))})
    assert not model.transform([empty]).any()


def test_translation_changes_top_level_not_and_finer_levels_little(model):
    a = model.transform([_shell("ball", 12, (4, 4, 4))])[0]
    # shifts that are multiples of the pooling cell move both layers' codes exactly, others only layer 1's
    for shift, both_layers in (((3, 3, 0), True), ((2, 1, 5), False)):
        b = model.transform([_shell("ball", 12, np.add((4, 4, 4), shift))])[0]
        for layer, (pa, pb) in enumerate(zip(_layers(model, a), _layers(model, b))):
            m = 8 if layer == 0 else 16
            top_a, top_b = pa[:m] / np.linalg.norm(pa[:m]), pb[:m] / np.linalg.norm(pb[:m])
            if layer == 0 or both_layers:
                np.testing.assert_allclose(top_a, top_b, atol=1e-5)
        cosine = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
        assert cosine > 0.6, cosine


def test_save_load_round_trip(tmp_path, model, grids):
    model.save(tmp_path / "hmp")
    loaded = HMP3D.load(tmp_path / "hmp")
    assert loaded.get_params() == model.get_params()
    np.testing.assert_array_equal(loaded.transform(grids), model.transform(grids))
    manifest = json.loads((tmp_path / "hmp" / "manifest.json").read_text())
    assert manifest["kind"] == "HMP3D" and manifest["params"]["n_atoms"] == [8, 16]


def test_foreign_and_corrupt_model_files_are_refused(tmp_path, model):
    save_model(tmp_path / "other", kind="KMeans", kind_version=1, params={}, arrays={"c": np.ones(2)})
    with pytest.raises(ModelFileError, match="expected 'HMP3D'"):
        HMP3D.load(tmp_path / "other")
    model.save(tmp_path / "hmp")
    blob = bytearray((tmp_path / "hmp" / "arrays.npz").read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (tmp_path / "hmp" / "arrays.npz").write_bytes(bytes(blob))
    with pytest.raises(ModelFileError, match="corrupt"):
        HMP3D.load(tmp_path / "hmp")
    params = {k: (list(v) if isinstance(v, tuple) else v) for k, v in model.get_params().items()}
    params["attributes"] = [["normal"]]
    bad = {"set0_layer1": np.ones((8, 5), np.float32), "set0_layer2": np.ones((16, 64), np.float32)}
    save_model(tmp_path / "bad", kind="HMP3D", kind_version=1, params=params, arrays=bad)
    with pytest.raises(ModelFileError, match="set0_layer1"):
        HMP3D.load(tmp_path / "bad")
    with pytest.raises(ModelFileError):
        HMP3D.load(tmp_path / "missing")


def test_attribute_sets_are_concatenated(grids):
    with_gray = [_shell("box", 10, gray=0.2), _shell("ball", 12, (6, 5, 4), gray=0.7)]
    for g, shade in zip(with_gray, (0.2, 0.7)):  # a gradient, so DC removal leaves something
        g.attributes["gray"] = (shade + 0.03 * g.coords[:, :1]).astype(np.float32)
    model = HMP3D(**{**TINY, "attributes": (("normal",), ("gray", "occupancy"))}).fit(with_gray)
    features = model.transform(with_gray)
    assert features.shape == (2, 2 * 36 * (8 + 16)) == (2, model.n_features_)
    assert np.linalg.norm(features[:, 36 * 24 :], axis=1).min() > 1.0
    # Each set is one block of columns; the shape set alone is a model of its own.
    assert model.shape_sets() == [0]
    np.testing.assert_array_equal(model.set_columns([1]), np.arange(36 * 24, 2 * 36 * 24))
    normal = model.restricted([0])
    assert normal.attributes == (("normal",),) and normal.n_features_ == 36 * 24
    np.testing.assert_array_equal(normal.transform(with_gray), features[:, model.set_columns([0])])


def test_constant_intensity_has_nothing_to_learn_after_dc_removal():
    flat = [_shell("box", 10, gray=0.5), _shell("ball", 12, gray=0.5)]
    with pytest.raises(InvalidInputError, match="non-empty layer-1 patches"):
        HMP3D(**{**TINY, "attributes": (("gray",),)}).fit(flat)


def test_grid_too_small_for_layer2_gives_zero_layer2(model):
    small = _shell("box", 4, (0, 0, 0), shape=(4, 4, 4))  # 2 pooled cells per axis: one layer-2 patch
    tiny = _shell("box", 3, (0, 0, 0), shape=(3, 3, 3))  # one pooled cell: no 2^3 layer-2 patch
    features = model.transform([small, tiny])
    layer1, layer2 = _layers(model, features)
    assert layer1.any(axis=1).all()
    assert layer2[0].any() and not layer2[1].any()


def test_bad_input_is_refused(model):
    with pytest.raises(InvalidInputError, match="no 'rgb' attribute"):
        HMP3D(**{**TINY, "attributes": (("rgb",),)}).fit([_shell("box", 10)])
    with pytest.raises(InvalidInputError, match="unknown voxel attributes"):
        HMP3D(attributes=(("colour",),)).fit([_shell("box", 10)])
    with pytest.raises(InvalidInputError, match="not fitted"):
        HMP3D().transform([_shell("box", 10)])
    with pytest.raises(InvalidInputError, match="list of voxel grids"):
        model.transform(_shell("box", 10))
    with pytest.raises(InvalidInputError, match="n_atoms"):
        HMP3D(n_atoms=(8,)).fit([_shell("box", 10)])


# The names saved in every HMP3D manifest: model folders written before stay loadable.
SAVED_PARAMS = {
    "attributes",
    "n_atoms",
    "n_nonzero_coefs",
    "patch_size",
    "pool_size",
    "layer2_patch",
    "pyramid",
    "sign_split",
    "absolute",
    "n_patches",
    "ksvd_iter",
    "random_state",
    "n_jobs",
    "scheduler",
}


def test_params_are_the_saved_names_and_clone_keeps_them(tmp_path, model):
    assert set(HMP3D().get_params()) == SAVED_PARAMS
    copy = clone(model)
    assert copy.get_params() == model.get_params() and not hasattr(copy, "dictionaries_")
    assert copy.set_params(n_jobs=2) is copy and copy.n_jobs == 2
    with pytest.raises(ValueError, match="colour"):
        copy.set_params(colour=1)
    model.save(tmp_path / "hmp")
    assert set(json.loads((tmp_path / "hmp" / "manifest.json").read_text())["params"]) == SAVED_PARAMS


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"n_atoms": (8, 0)}, r"HMP3D.n_atoms\[1\]: expected an integer in \[1, \d+\], got 0"),
        ({"n_nonzero_coefs": (2, 3, 4)}, "n_nonzero_coefs: expected a list of 2 items"),
        ({"n_patches": 3000}, "n_patches"),
        ({"ksvd_iter": (True, 3)}, "ksvd_iter"),
        ({"patch_size": 0}, "patch_size: expected an integer in"),
        ({"pool_size": -3}, "pool_size"),
        ({"layer2_patch": 2.0}, "layer2_patch"),
        ({"pyramid": ()}, "pyramid: expected a list of 1 to"),
        ({"pyramid": (1, 0)}, "pyramid"),
        ({"n_atoms": ("8", 16)}, "n_atoms"),
        ({"patch_size": None}, "patch_size"),
        ({"attributes": "normal"}, "tuple of attribute-name tuples"),
    ],
)
def test_bad_parameters_are_refused_before_work(params, match):
    with pytest.raises(InvalidInputError, match=match):
        HMP3D(**{**TINY, **params}).fit([_shell("box", 10)])


def test_saved_parameters_of_the_wrong_type_are_a_model_file_error(tmp_path, model):
    model.save(tmp_path / "hmp")
    manifest = json.loads((tmp_path / "hmp" / "manifest.json").read_text())
    manifest["params"]["n_atoms"] = ["8", 16]
    save_model(
        tmp_path / "typed",
        kind="HMP3D",
        kind_version=1,
        params=manifest["params"],
        arrays={f"set0_layer{i}": d for i, d in enumerate(model.dictionaries_[0], 1)},
    )
    with pytest.raises(ModelFileError, match="n_atoms"):
        HMP3D.load(tmp_path / "typed")


def test_worker_processes_give_the_same_features(tmp_path, model, grids):
    model.save(tmp_path / "hmp")
    parallel = HMP3D.load(tmp_path / "hmp").set_params(n_jobs=2)
    np.testing.assert_allclose(parallel.transform(grids), model.transform(grids), atol=1e-6)
