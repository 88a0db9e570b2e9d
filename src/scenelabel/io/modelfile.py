"""Saved models as data, never code: a folder with ``manifest.json`` and ``arrays.npz``.

The manifest records the format and its version, the model's kind and kind version, its
parameters (JSON values) and, for every array, its shape and dtype; ``files`` holds the SHA-256
of ``arrays.npz`` and of any other file the model covers (a sub-model's manifest), and
``sha256`` is the SHA-256 of the manifest itself (its canonical JSON without that key), so no
byte of the folder can change unnoticed. Loading validates the manifest against a declared
schema (:mod:`scenelabel.schema`) before using any of it, checks every hash, reads the arrays
with ``allow_pickle=False`` and checks that they match their manifest entries and are finite.
A foreign, newer or corrupt model is refused with one :class:`~scenelabel.errors.ModelFileError`
line naming the folder.

Notes
-----
The design guide puts the model store under ``learn``; it lives in ``io`` instead because
every layer (HMP3D dictionaries in ``features``, codebooks, classifiers) saves models, and a
module may only import from its left.

Format 1 (before the manifest was hashed) had one ``sha256`` of ``arrays.npz``. Such models are
still read, with the same schema and array checks; only their manifest is not covered.
"""

from __future__ import annotations

import hashlib
import io as _bytesio
import json
import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from scenelabel.errors import ModelFileError
from scenelabel.io.atomic import atomic_path
from scenelabel.schema import Int, List, MapOf, Obj, Schema, SchemaError, Str

FORMAT = "scenelabel-model"
FORMAT_VERSION = 2
MANIFEST = "manifest.json"
ARRAYS = "arrays.npz"

# A manifest holds parameters, not data: anything larger is not ours (and is not read whole).
MAX_MANIFEST_BYTES = 16 << 20
# The numeric dtypes a model may hold (no objects, strings or structured records).
DTYPES = tuple(np.dtype(t).str for t in ("f4", "f8", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "b1"))
_HEX64 = "[0-9a-f]{64}"
_ARRAY_SPEC = Obj({"shape": List(Int(0, 1 << 40), 0, 8), "dtype": Str(choices=DTYPES)})


def _manifest_schema(params: Schema) -> Obj:
    """The schema of a whole manifest whose ``params`` follow ``params``."""
    return Obj(
        {
            "format": Str(choices=(FORMAT,)),
            "format_version": Int(1, FORMAT_VERSION),
            "kind": Str(min_len=1, max_len=100),
            "kind_version": Int(1),
            "params": params,
            "arrays": MapOf(_ARRAY_SPEC, keys=Str(pattern=r"[A-Za-z0-9_.]{1,100}")),
            "sha256": Str(pattern=_HEX64),
        },
        optional={"files": MapOf(Str(pattern=_HEX64), keys=Str(min_len=1, max_len=255), max_len=100)},
    )


@dataclass
class ModelData:
    """The checked content of a model folder.

    Attributes
    ----------
    path : Path
        The folder.
    kind, kind_version, params, arrays
        As saved; ``params`` has passed the loader's schema and every array is finite and of
        its manifest's shape and dtype.
    files : dict of str -> str
        The files the manifest's hashes cover (relative paths), empty for format 1.
    """

    path: Path
    kind: str
    kind_version: int
    params: dict[str, Any]
    arrays: dict[str, np.ndarray]
    files: dict[str, str]

    def error(self, problem: str) -> ModelFileError:
        """The error to raise for a problem of this model: one line naming the folder."""
        return ModelFileError(f"{self.path}: {problem}")

    def array(self, name: str, shape: Sequence[int | None], dtype: Any) -> np.ndarray:
        """Array ``name``, checked to have ``shape`` (None: any length on that axis) and ``dtype``."""
        if name not in self.arrays:
            raise self.error(f"array {name!r} is missing")
        value = self.arrays[name]
        want = np.dtype(dtype)
        if (
            value.dtype != want
            or value.ndim != len(shape)
            or any(s is not None and s != n for s, n in zip(shape, value.shape))
        ):
            expected = (
                "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
            )
            raise self.error(f"array {name!r} is {value.dtype} {value.shape}, expected {want} {expected}")
        return value

    def sub_folder(self, name: str) -> Path:
        """The sub-model folder ``name`` (a relative path inside this folder, covered by its hashes)."""
        folder = _inside(self.path, name)
        if self.files and f"{Path(name).as_posix()}/{MANIFEST}" not in self.files:
            raise self.error(f"sub-folder {name!r} is not covered by the manifest's checksums")
        return folder


def save_model(
    path: str | os.PathLike,
    *,
    kind: str,
    kind_version: int,
    params: Mapping[str, Any],
    arrays: Mapping[str, np.ndarray],
    parts: Mapping[str, Any] | None = None,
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
        Finite numeric arrays (no object dtype).
    parts : mapping of str -> model, optional
        Sub-models saved in the named sub-folders (anything with ``save(path)`` that writes a
        model folder); the manifest's hashes cover their manifests.
    """
    clean = {}
    for name, value in arrays.items():
        value = np.asarray(value)
        if value.dtype.str not in DTYPES:
            raise ModelFileError(f"array {name!r} has dtype {value.dtype}; models hold numeric arrays only")
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            raise ModelFileError(f"array {name!r} holds NaN or infinite values; a model's arrays are finite")
        clean[name] = value
    buffer = _bytesio.BytesIO()
    np.savez(buffer, **clean)
    blob = buffer.getvalue()
    # Normalised through JSON, so the hash is taken of what a loader will parse.
    manifest = json.loads(
        json.dumps(
            {
                "format": FORMAT,
                "format_version": FORMAT_VERSION,
                "kind": kind,
                "kind_version": int(kind_version),
                "params": params,
                "arrays": {name: {"shape": list(v.shape), "dtype": v.dtype.str} for name, v in clean.items()},
            },
            default=_json_default,
        )
    )
    with atomic_path(path, directory=True) as tmp:
        files = {ARRAYS: _sha256(blob)}
        for name, part in (parts or {}).items():
            part.save(tmp / name)
            files[f"{Path(name).as_posix()}/{MANIFEST}"] = _sha256((tmp / name / MANIFEST).read_bytes())
        manifest["files"] = files
        manifest["sha256"] = _digest(manifest)
        (tmp / ARRAYS).write_bytes(blob)
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True), encoding="utf-8")
    return Path(path)


def load_model(path: str | os.PathLike, *, kind: str, max_kind_version: int, params_schema: Schema) -> ModelData:
    """Read and check a model folder written by :func:`save_model`.

    Parameters
    ----------
    path : path-like
        The model folder.
    kind : str
        The kind expected.
    max_kind_version : int
        The newest version of that kind this code reads.
    params_schema : Schema
        The declared shape of the kind's ``params``, checked before anything else uses them.

    Raises
    ------
    ModelFileError
        If the folder is missing, not a scenelabel model, of another kind, of a newer version,
        if its manifest breaks the schema, if a hash does not match, or if its arrays do not
        match the manifest or are not finite.
    """
    path = Path(path)
    manifest = _read_manifest(path)
    if not isinstance(manifest, dict):
        found = {type(None): "null", list: "an array", str: "a string", bool: "a boolean"}.get(
            type(manifest), "a number"
        )
        raise ModelFileError(f"{path}: not a scenelabel model ({MANIFEST} holds {found}, not an object)")
    if manifest.get("format") != FORMAT:
        raise ModelFileError(
            f"{path}: not a scenelabel model (format is {manifest.get('format')!r}, expected {FORMAT!r})"
        )
    try:
        Int(1).check(manifest.get("format_version"), "format_version")
        if manifest["format_version"] > FORMAT_VERSION:
            raise ModelFileError(
                f"{path}: model format {manifest['format_version']} is newer than this scenelabel reads "
                f"(format {FORMAT_VERSION}); upgrade scenelabel"
            )
        Str(min_len=1, max_len=100).check(manifest.get("kind"), "kind")
        if manifest["kind"] != kind:
            raise ModelFileError(f"{path}: holds a {manifest['kind']!r} model, expected {kind!r}")
        Int(1).check(manifest.get("kind_version"), "kind_version")
        if manifest["kind_version"] > max_kind_version:
            raise ModelFileError(
                f"{path}: {kind} model version {manifest['kind_version']} is newer than this scenelabel "
                f"reads ({max_kind_version}); upgrade scenelabel"
            )
        _manifest_schema(params_schema).check(manifest, "manifest")
    except SchemaError as exc:
        raise ModelFileError(f"{path}: {MANIFEST} is malformed ({exc})") from None
    blob, files = _checked_blob(path, manifest)
    arrays = _read_arrays(path, blob, manifest["arrays"])
    return ModelData(path, kind, manifest["kind_version"], manifest["params"], arrays, files)


def _read_manifest(path: Path) -> Any:
    manifest_path = path / MANIFEST
    if not manifest_path.is_file():
        raise ModelFileError(f"{path}: not a scenelabel model folder (no {MANIFEST})")
    try:
        size = manifest_path.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise ModelFileError(f"{manifest_path}: {size} bytes, more than a manifest's {MAX_MANIFEST_BYTES}")
        return json.loads(manifest_path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        problem = "nested too deeply" if isinstance(exc, RecursionError) else str(exc).splitlines()[0]
        raise ModelFileError(f"{manifest_path}: unreadable manifest ({problem})") from None


def _checked_blob(path: Path, manifest: dict) -> tuple[bytes, dict[str, str]]:
    """The bytes of ``arrays.npz`` once every hash of the manifest has matched."""
    files = manifest.get("files", {}) if manifest["format_version"] >= 2 else {}
    if manifest["format_version"] >= 2:
        if ARRAYS not in files:
            raise ModelFileError(f"{path}: {MANIFEST} is malformed (manifest.files has no {ARRAYS!r})")
        if _digest(manifest) != manifest["sha256"]:
            raise ModelFileError(f"{path}: {MANIFEST} is corrupt (its checksum does not match its content)")
    expected = {ARRAYS: manifest["sha256"]} if manifest["format_version"] == 1 else files
    blob = b""
    for name, digest in expected.items():
        file = _inside(path, name)
        try:
            data = file.read_bytes()
        except OSError as exc:
            raise ModelFileError(f"{path}: cannot read {name} ({exc.strerror or exc})") from None
        if _sha256(data) != digest:
            raise ModelFileError(f"{path}: {name} is corrupt (checksum does not match the manifest)")
        if name == ARRAYS:
            blob = data
    return blob, dict(files)


def _read_arrays(path: Path, blob: bytes, specs: dict[str, dict]) -> dict[str, np.ndarray]:
    # np.savez stores its members uncompressed, so the declared arrays fit in the file: checked
    # before reading, so no manifest (or member header) can make the reader allocate more.
    declared = sum(math.prod(s["shape"]) * np.dtype(s["dtype"]).itemsize for s in specs.values())
    if declared > len(blob):
        raise ModelFileError(f"{path}: the manifest declares {declared} bytes of arrays but {ARRAYS} holds {len(blob)}")
    try:
        with zipfile.ZipFile(_bytesio.BytesIO(blob)) as archive:
            members = archive.infolist()
        if any(m.compress_type != zipfile.ZIP_STORED for m in members):
            raise ValueError("compressed members; scenelabel stores arrays uncompressed")
        with np.load(_bytesio.BytesIO(blob), allow_pickle=False) as npz:
            if sorted(npz.files) != sorted(specs):
                raise ModelFileError(
                    f"{path}: arrays {sorted(npz.files)[:5]} do not match the manifest {sorted(specs)[:5]}"
                )
            arrays = {name: npz[name] for name in npz.files}
    except ModelFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure to parse means a corrupt file
        raise ModelFileError(
            f"{path}: {ARRAYS} is unreadable ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
        ) from None
    for name, spec in specs.items():
        value = arrays[name]
        if list(value.shape) != spec["shape"] or value.dtype.str != spec["dtype"]:
            raise ModelFileError(
                f"{path}: array {name!r} is {value.dtype.str} {value.shape}, the manifest says "
                f"{spec['dtype']} {tuple(spec['shape'])}"
            )
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            raise ModelFileError(f"{path}: array {name!r} holds NaN or infinite values")
    return arrays


def _inside(path: Path, name: str) -> Path:
    """``path / name``, refused unless it lies strictly inside ``path`` (after links)."""
    target = (path / name).resolve()
    if Path(name).is_absolute() or target == path.resolve() or not target.is_relative_to(path.resolve()):
        raise ModelFileError(f"{path}: {name!r} does not lie inside the model folder")
    return target


def _digest(manifest: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``manifest`` without its ``sha256`` key."""
    body = {k: v for k, v in manifest.items() if k != "sha256"}
    try:
        text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    except (ValueError, RecursionError):
        return ""  # cannot be what save_model hashed
    return _sha256(text.encode("ascii"))


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def json_params(estimator: Any) -> dict[str, Any]:
    """An estimator's ``get_params(deep=False)`` as JSON values: tuples as lists, numpy scalars as numbers."""

    def plain(value: Any) -> Any:
        if isinstance(value, (tuple, list)):
            return [plain(v) for v in value]
        if isinstance(value, np.generic):
            return value.item()
        return value

    return {name: plain(value) for name, value in estimator.get_params(deep=False).items()}


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
