"""Saved models as data, never code: a folder with ``manifest.json`` and ``arrays.npz``.

The manifest records the format and its version, the model's kind and kind version, its
parameters (JSON values) and, for every array, its shape and dtype, plus a SHA-256 of the
``.npz``. Loading checks all of these and refuses a foreign, newer or corrupt model with a
:class:`~scenelabel.errors.ModelFileError`; arrays are read with ``allow_pickle=False``.

Notes
-----
The design guide puts the model store under ``learn``; it lives in ``io`` instead because
every layer (HMP3D dictionaries in ``features``, codebooks, classifiers) saves models, and a
module may only import from its left.
"""

from __future__ import annotations

import hashlib
import io as _bytesio
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from scenelabel.errors import ModelFileError
from scenelabel.io.atomic import atomic_path

FORMAT = "scenelabel-model"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
ARRAYS = "arrays.npz"


@dataclass
class ModelData:
    """The content of a model folder."""

    kind: str
    kind_version: int
    params: dict[str, Any]
    arrays: dict[str, np.ndarray]


def save_model(
    path: str | os.PathLike,
    *,
    kind: str,
    kind_version: int,
    params: Mapping[str, Any],
    arrays: Mapping[str, np.ndarray],
) -> Path:
    """Write a model folder atomically and return its path.

    Parameters
    ----------
    path : path-like
        The folder to create (replaced whole if it exists).
    kind : str
        What the model is, e.g. ``"HMP3D"``; checked on load.
    kind_version : int
        Version of that kind's layout; a loader refuses versions newer than it knows.
    params : mapping
        JSON-serialisable parameters and metadata.
    arrays : mapping of str -> ndarray
        Numeric arrays (no object dtype).
    """
    buffer = _bytesio.BytesIO()
    clean = {}
    for name, value in arrays.items():
        value = np.asarray(value)
        if value.dtype == object:
            raise ModelFileError(f"array {name!r} has object dtype; models hold numeric arrays only")
        clean[name] = value
    np.savez(buffer, **clean)
    blob = buffer.getvalue()
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "kind_version": int(kind_version),
        "params": params,
        "arrays": {name: {"shape": list(v.shape), "dtype": v.dtype.str} for name, v in clean.items()},
        "sha256": hashlib.sha256(blob).hexdigest(),
    }
    text = json.dumps(manifest, indent=2, sort_keys=True, default=_json_default)
    with atomic_path(path, directory=True) as tmp:
        (tmp / ARRAYS).write_bytes(blob)
        (tmp / MANIFEST).write_text(text, encoding="utf-8")
    return Path(path)


def load_model(path: str | os.PathLike, *, kind: str, max_kind_version: int) -> ModelData:
    """Read and check a model folder written by :func:`save_model`.

    Raises
    ------
    ModelFileError
        If the folder is missing, not a scenelabel model, of another kind, of a newer version,
        or if its arrays do not match the manifest.
    """
    path = Path(path)
    manifest_path = path / MANIFEST
    if not manifest_path.is_file():
        raise ModelFileError(f"{path}: not a scenelabel model folder (no {MANIFEST})")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{manifest_path}: unreadable manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ModelFileError(f"{path}: not a scenelabel model (format is {manifest.get('format')!r})")
    if manifest.get("format_version", 0) > FORMAT_VERSION:
        raise ModelFileError(f"{path}: model format {manifest['format_version']} is newer than this scenelabel reads")
    if manifest.get("kind") != kind:
        raise ModelFileError(f"{path}: holds a {manifest.get('kind')!r} model, expected {kind!r}")
    if int(manifest.get("kind_version", 0)) > max_kind_version:
        raise ModelFileError(f"{path}: {kind} model version {manifest['kind_version']} is newer than this scenelabel reads")
    try:
        blob = (path / ARRAYS).read_bytes()
    except OSError as exc:
        raise ModelFileError(f"{path}: missing arrays ({exc.strerror})") from None
    if hashlib.sha256(blob).hexdigest() != manifest.get("sha256"):
        raise ModelFileError(f"{path}: {ARRAYS} is corrupt (checksum does not match the manifest)")
    try:
        with np.load(_bytesio.BytesIO(blob), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except Exception as exc:  # noqa: BLE001 - any failure to parse means a corrupt file
        raise ModelFileError(f"{path}: {ARRAYS} is unreadable ({exc})") from None
    expected = manifest.get("arrays", {})
    if set(expected) != set(arrays):
        raise ModelFileError(f"{path}: arrays {sorted(arrays)} do not match the manifest {sorted(expected)}")
    for name, spec in expected.items():
        if list(arrays[name].shape) != spec["shape"] or arrays[name].dtype.str != spec["dtype"]:
            raise ModelFileError(f"{path}: array {name!r} does not match its manifest entry")
    return ModelData(kind, int(manifest["kind_version"]), manifest.get("params", {}), arrays)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
