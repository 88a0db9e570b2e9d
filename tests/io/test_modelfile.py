import json

import numpy as np
import pytest

from scenelabel import ModelFileError
from scenelabel.io.modelfile import load_model, save_model


def test_round_trip(tmp_path):
    path = save_model(tmp_path / "m", kind="Test", kind_version=1, params={"a": 1}, arrays={"w": np.arange(6.0).reshape(2, 3)})
    model = load_model(path, kind="Test", max_kind_version=1)
    assert model.params == {"a": 1}
    np.testing.assert_array_equal(model.arrays["w"], np.arange(6.0).reshape(2, 3))


@pytest.mark.parametrize("damage", ["kind", "version", "corrupt", "foreign", "missing"])
def test_foreign_or_corrupt_models_are_refused(tmp_path, damage):
    path = save_model(tmp_path / "m", kind="Test", kind_version=1, params={}, arrays={"w": np.ones(3)})
    manifest = json.loads((path / "manifest.json").read_text())
    if damage == "kind":
        manifest["kind"] = "Other"
    elif damage == "version":
        manifest["kind_version"] = 9
    elif damage == "foreign":
        manifest = {"hello": "world"}
    elif damage == "corrupt":
        blob = bytearray((path / "arrays.npz").read_bytes())
        blob[-5] ^= 0xFF
        (path / "arrays.npz").write_bytes(bytes(blob))
    elif damage == "missing":
        (path / "arrays.npz").unlink()
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError):
        load_model(path, kind="Test", max_kind_version=1)


def test_failed_save_leaves_nothing(tmp_path):
    with pytest.raises(ModelFileError):
        save_model(tmp_path / "m", kind="Test", kind_version=1, params={}, arrays={"w": np.array([object()])})
    assert list(tmp_path.iterdir()) == []


def test_outputs_get_umask_permissions(tmp_path):
    import os

    from scenelabel.io.atomic import write_text_atomic

    mask = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "a.txt", "x")
        path = save_model(tmp_path / "m", kind="Test", kind_version=1, params={}, arrays={"w": np.ones(1)})
    finally:
        os.umask(mask)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644
    assert path.stat().st_mode & 0o777 == 0o755
