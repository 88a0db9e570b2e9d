"""Procedural model families, the model library and user CAD folders."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.synth.models import (
    CLASSES,
    DISTRACTOR_CLASSES,
    FURNITURE_CLASSES,
    TABLETOP_CLASSES,
    ModelLibrary,
    ObjectModel,
    make_model,
)

# Real-world size ranges (metres) the families must respect: (axis, low, high); axis 2 is height.
SIZE_RANGES = {
    "coffee_mug": [(2, 0.08, 0.12)],
    "soda_can": [(2, 0.115, 0.125), (0, 0.06, 0.07)],
    "bowl": [(2, 0.05, 0.08), (0, 0.12, 0.20)],
    "cap": [(2, 0.07, 0.13), (1, 0.16, 0.22)],
    "cereal_box": [(2, 0.20, 0.33)],
    "coffee_table": [(2, 0.35, 0.50)],
    "table": [(2, 0.70, 0.78)],
    "chair": [(2, 0.79, 1.05)],  # a tilted back tops out a little under its height
    "sofa": [(2, 0.80, 0.90), (0, 1.50, 2.20)],
}


def test_class_lists():
    assert TABLETOP_CLASSES == ("bowl", "cap", "cereal_box", "coffee_mug", "soda_can")
    assert FURNITURE_CLASSES == ("chair", "coffee_table", "sofa", "table")
    assert CLASSES == TABLETOP_CLASSES + FURNITURE_CLASSES
    assert not set(CLASSES) & set(DISTRACTOR_CLASSES)
    assert {"books", "bottle", "box", "monitor", "keyboard", "lamp", "plant", "bin", "cabinet"} <= set(
        DISTRACTOR_CLASSES
    )


@pytest.mark.parametrize("name", CLASSES + DISTRACTOR_CLASSES)
def test_every_family_is_normalised_and_coloured(name):
    rng = np.random.default_rng(3)
    for _ in range(4):
        model = make_model(name, rng)
        lo, hi = model.mesh.bounds
        assert lo[2] == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)
        assert model.mesh.visual.kind == "face"
        assert model.mesh.visual.face_colors.shape == (len(model.mesh.faces), 4)
        assert model.source == f"procedural:{name}"
        np.testing.assert_allclose(model.size, hi - lo)
        assert 0.01 < model.size.max() < 2.5


@pytest.mark.parametrize("name", sorted(SIZE_RANGES))
def test_sizes_are_real_world(name):
    rng = np.random.default_rng(7)
    sizes = np.array([make_model(name, rng).size for _ in range(20)])
    for axis, lo, hi in SIZE_RANGES[name]:
        assert sizes[:, axis].min() >= lo - 1e-6 and sizes[:, axis].max() <= hi + 1e-6, (name, axis, sizes[:, axis])
    assert len(np.unique(sizes.round(4), axis=0)) > 10  # shapes really vary


def test_coffee_tables_are_lower_than_tables():
    lib = ModelLibrary.builtin()
    assert lib.typical_size("coffee_table")[2] + 0.15 < lib.typical_size("table")[2]


def test_colours_vary_within_a_model_and_between_models():
    rng = np.random.default_rng(0)
    box = make_model("cereal_box", rng)
    assert len(np.unique(box.mesh.visual.face_colors, axis=0)) >= 3  # panels, band, patch
    can = make_model("soda_can", rng)
    assert len(np.unique(can.mesh.visual.face_colors, axis=0)) >= 3  # metal ends and bands
    colours = {tuple(make_model("coffee_mug", rng).mesh.visual.face_colors[0]) for _ in range(8)}
    assert len(colours) > 3


def test_same_seed_same_model():
    a = make_model("chair", np.random.default_rng(5))
    b = make_model("chair", np.random.default_rng(5))
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
    np.testing.assert_array_equal(a.mesh.visual.face_colors, b.mesh.visual.face_colors)


def test_variant_fixes_parameters_and_refuses_unknown_ones():
    rng = np.random.default_rng(1)
    mug = make_model("coffee_mug", rng, variant={"handle": False, "height": 0.1, "diameter": 0.08})
    assert mug.size[2] == pytest.approx(0.1)
    assert mug.size[0] == pytest.approx(0.08, abs=1e-3)  # no handle sticking out
    with_handle = make_model("coffee_mug", rng, variant={"handle": True, "diameter": 0.08})
    assert with_handle.size[0] > 0.09
    with pytest.raises(InvalidInputError, match="handel"):
        make_model("coffee_mug", rng, variant={"handel": False})
    with pytest.raises(InvalidInputError, match="unicorn"):
        make_model("unicorn", rng)


def test_builtin_library():
    lib = ModelLibrary.builtin(seed=0)
    assert lib.classes[: len(CLASSES)] == CLASSES
    assert set(lib.distractors) == set(DISTRACTOR_CLASSES)
    assert lib.placement("coffee_mug") == "tabletop" and lib.placement("sofa") == "floor"
    assert lib.placement("books") == "tabletop" and lib.placement("cabinet") == "floor"
    a = lib.sample("bowl", np.random.default_rng(2))
    b = lib.sample("bowl", np.random.default_rng(2))
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    size = lib.typical_size("coffee_mug")
    assert size.shape == (3,) and 0.08 < size[2] < 0.12
    np.testing.assert_array_equal(size, ModelLibrary.builtin(seed=9).typical_size("coffee_mug"))
    with pytest.raises(InvalidInputError, match="no models of class"):
        lib.sample("unicorn", np.random.default_rng(0))


def _write_models(root):
    (root / "coffee_mug").mkdir(parents=True)
    (root / "vase").mkdir()
    cyl = trimesh.creation.cylinder(radius=4.0, height=10.0)  # centimetres
    cyl.export(root / "coffee_mug" / "a.obj")
    cyl.export(root / "coffee_mug" / "b.stl")
    box = trimesh.creation.box(extents=(10.0, 30.0, 10.0))  # y is up in this file
    box.export(root / "vase" / "tall.off")
    (root / "coffee_mug" / "broken.obj").write_text("v 1 2\nf 1 2 9\n")
    (root / "coffee_mug" / "notes.txt").write_text("not a model")


def test_user_cad_folder_loads_with_units_and_up_axis(tmp_path):
    _write_models(tmp_path)
    with pytest.warns(UserWarning, match="broken.obj"):
        lib = ModelLibrary.from_directory(tmp_path, unit_scale=0.01, up_axis="y", on_error="skip")
    assert lib.classes == ("coffee_mug", "vase")
    assert lib.distractors == ("vase",)
    assert sorted(m.source.split("/")[-1] for m in lib.files["coffee_mug"]) == ["a.obj", "b.stl"]
    vase = lib.sample("vase", np.random.default_rng(0))
    assert isinstance(vase, ObjectModel)
    np.testing.assert_allclose(vase.size, [0.1, 0.1, 0.3], atol=1e-9)  # y-up turned to z-up, cm to m
    assert vase.mesh.bounds[0, 2] == pytest.approx(0.0)
    assert lib.placement("vase") == "tabletop"
    assert vase.mesh.visual.face_colors.shape == (len(vase.mesh.faces), 4)


def test_broken_model_is_refused_by_name_when_asked(tmp_path):
    _write_models(tmp_path)
    with pytest.raises(FormatError, match="broken.obj"):
        ModelLibrary.from_directory(tmp_path, on_error="raise")
    with pytest.raises(InvalidInputError, match="on_error"):
        ModelLibrary.from_directory(tmp_path, on_error="ignore")
    with pytest.raises(InvalidInputError, match="no loadable"):
        ModelLibrary.from_directory(tmp_path / "vase")  # no class sub-folders


def test_merged_library_mixes_builtin_and_user_models(tmp_path):
    _write_models(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        user = ModelLibrary.from_directory(tmp_path, unit_scale=0.01)
    lib = ModelLibrary.builtin().merge(user)
    assert "vase" in lib.classes and "coffee_mug" in lib.classes
    rng = np.random.default_rng(0)
    sources = {lib.sample("coffee_mug", rng).source.split(":")[0] for _ in range(30)}
    assert "procedural" in sources and len(sources) > 1
