import json

import numpy as np
import pytest

from scenelabel import ModelFileError
from scenelabel.io.modelfile import load_model, save_model
from scenelabel.schema import Int, Obj

ANY = Obj({}, extra=True)


def test_round_trip(tmp_path):
    path = save_model(
        tmp_path / "m", kind="Test", kind_version=1, params={"a": 1}, arrays={"w": np.arange(6.0).reshape(2, 3)}
    )
    model = load_model(path, kind="Test", max_kind_version=1, params_schema=ANY)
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
        load_model(path, kind="Test", max_kind_version=1, params_schema=ANY)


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


def _resave(path, manifest, arrays=None):
    """Rewrite a model folder's files and re-sign its manifest (so the checks past the hash run)."""
    import hashlib
    import io

    from scenelabel.io.modelfile import _digest

    if arrays is not None:
        buffer = io.BytesIO()
        arrays(buffer)
        (path / "arrays.npz").write_bytes(buffer.getvalue())
        manifest["files"]["arrays.npz"] = hashlib.sha256(buffer.getvalue()).hexdigest()
    manifest["sha256"] = _digest(manifest)
    (path / "manifest.json").write_text(json.dumps(manifest))


@pytest.mark.parametrize("damage", ["params", "nan", "compressed", "oversized", "pickle", "unsigned"])
def test_checks_past_the_checksum(tmp_path, damage):
    path = save_model(tmp_path / "m", kind="Test", kind_version=1, params={"n": 3}, arrays={"w": np.ones(3)})
    manifest = json.loads((path / "manifest.json").read_text())
    schema = Obj({"n": Int(1, 10)})
    if damage == "params":
        manifest["params"]["n"] = 11
        _resave(path, manifest)
    elif damage == "nan":
        _resave(path, manifest, lambda f: np.savez(f, w=np.array([1.0, np.nan, 1.0])))
    elif damage == "compressed":
        _resave(path, manifest, lambda f: np.savez_compressed(f, w=np.ones(3)))
    elif damage == "oversized":
        manifest["arrays"]["w"]["shape"] = [1 << 40]
        _resave(path, manifest)
    elif damage == "pickle":
        manifest["arrays"]["w"]["dtype"] = "|O"
        _resave(path, manifest, lambda f: np.savez(f, w=np.array([{}, 1, 2], dtype=object)))
    elif damage == "unsigned":
        manifest["params"]["n"] = 4  # valid, but the manifest's own checksum no longer matches
        (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError) as info:
        load_model(path, kind="Test", max_kind_version=1, params_schema=schema)
    assert str(info.value).startswith(str(path)) and len(str(info.value).splitlines()) == 1


def test_save_refuses_non_finite_arrays(tmp_path):
    with pytest.raises(ModelFileError, match="NaN"):
        save_model(tmp_path / "m", kind="Test", kind_version=1, params={}, arrays={"w": np.array([np.inf])})
    assert list(tmp_path.iterdir()) == []
