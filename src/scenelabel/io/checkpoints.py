"""Checkpoints of a long run: what each finished step computed, kept so that a rerun resumes there.

A :class:`CheckpointStore` is a folder of checkpoints, each a scenelabel model folder
(:mod:`scenelabel.io.modelfile`: a JSON manifest and an ``.npz``, written atomically, read
without pickle, every byte covered by a checksum) holding arrays, and optionally a saved model
(anything with ``save(path)``) in its sub-folder ``part/``. Every checkpoint records the digest
of the run's fingerprint (what its results depend on: settings, seed, code and format versions),
and the store's ``run.json`` holds the fingerprint itself. A store refuses a folder that another
run's fingerprint owns, with an error that says what differs, rather than ignoring it: that
folder holds hours of someone's work and, beside it, that run's report, which this run would
overwrite.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any, Callable, Mapping, TypeVar

import numpy as np

from scenelabel.errors import InvalidInputError, ModelFileError
from scenelabel.io.atomic import write_text_atomic
from scenelabel.io.modelfile import ModelData, load_model, save_model
from scenelabel.schema import Obj, Str

__all__ = ["CheckpointStore", "PART"]

T = TypeVar("T")

KIND = "Checkpoint"
KIND_VERSION = 1
RUN_FILE = "run.json"
PART = "part"
_PARAMS_SCHEMA = Obj({"fingerprint": Str(pattern="[0-9a-f]{64}"), "name": Str(min_len=1, max_len=255)}, extra=True)


class CheckpointStore:
    """The checkpoints of one run in ``folder``.

    Parameters
    ----------
    folder : path-like
        Where the checkpoints live (made on the first write).
    fingerprint : mapping
        JSON values that identify the run: a checkpoint is reused only by a run of the same
        fingerprint.
    log : callable, optional
        Receives a line for each checkpoint found unusable (and then done again).
    """

    def __init__(
        self, folder: str | os.PathLike, fingerprint: Mapping[str, Any], *, log: Callable[[str], None] | None = None
    ):
        self.folder = Path(folder)
        self.fingerprint = json.loads(json.dumps(fingerprint))  # tuples as lists, as run.json reads back
        text = json.dumps(self.fingerprint, sort_keys=True, separators=(",", ":"))
        self.digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
        self._say = log or (lambda message: None)

    def open(self) -> "CheckpointStore":
        """Claim the folder for this run: record the fingerprint, or check the one recorded there.

        Raises
        ------
        InvalidInputError
            If the folder belongs to a run with another fingerprint (the message names what
            differs), or its ``run.json`` is unreadable.
        """
        path = self.folder / RUN_FILE
        if not path.exists():
            write_text_atomic(path, json.dumps({"fingerprint": self.fingerprint, "sha256": self.digest}, indent=1))
            return self
        try:
            recorded = json.loads(path.read_text(encoding="utf-8"))["fingerprint"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InvalidInputError(f"{path}: unreadable ({exc}); {self._remedy()}") from None
        if recorded != self.fingerprint:
            raise self._foreign(f"holds the checkpoints of another run ({_differences(recorded, self.fingerprint)})")
        return self

    def sub(self, name: str) -> "CheckpointStore":
        """The store of the sub-folder ``name``: the same run, for the steps of one larger step."""
        return CheckpointStore(self.folder / name, self.fingerprint, log=self._say)

    def path(self, name: str) -> Path:
        """The folder of checkpoint ``name``."""
        return self.folder / name

    def save(
        self,
        name: str,
        *,
        arrays: Mapping[str, np.ndarray] | None = None,
        part: Any = None,
        **info: Any,
    ) -> None:
        """Write checkpoint ``name`` atomically (replacing an older one).

        Parameters
        ----------
        name : str
        arrays : mapping of str -> ndarray, optional
            Finite numeric arrays.
        part : object with ``save(path)``, optional
            A model saved in the checkpoint's sub-folder ``part/``.
        **info
            JSON values kept in the manifest beside the fingerprint.
        """
        save_model(
            self.path(name),
            kind=KIND,
            kind_version=KIND_VERSION,
            params={**info, "fingerprint": self.digest, "name": name},
            arrays=arrays or {},
            parts=None if part is None else {PART: part},
        )

    def load(self, name: str, read: Callable[[ModelData], T | None]) -> T | None:
        """What ``read`` makes of checkpoint ``name``, or None when there is none to use.

        A checkpoint that is missing gives None; one that is corrupt or that ``read`` refuses
        with :class:`~scenelabel.errors.ModelFileError` is logged and gives None too, so the
        step is done again. ``read`` may itself return None for a checkpoint that does not fit.

        Raises
        ------
        InvalidInputError
            If the checkpoint was written by a run with another fingerprint.
        """
        path = self.path(name)
        if not path.exists():
            return None
        try:
            data = load_model(path, kind=KIND, max_kind_version=KIND_VERSION, params_schema=_PARAMS_SCHEMA)
            if data.params["fingerprint"] != self.digest:
                raise self._foreign(f"{name}/ was written by another run")
            return read(data)
        except ModelFileError as exc:
            self._say(f"  unusable checkpoint, done again: {exc}")
            return None

    def load_part(self, name: str, loader: Callable[[Path], T]) -> T | None:
        """The model kept in checkpoint ``name`` (``loader(folder)``, e.g. ``SceneModel.load``), or None."""
        return self.load(name, lambda data: loader(data.sub_folder(PART)))

    def discard(self, name: str) -> None:
        """Remove checkpoint (or sub-store) ``name``; a partly removed one is refused by its checksums."""
        shutil.rmtree(self.path(name), ignore_errors=True)

    def _foreign(self, problem: str) -> InvalidInputError:
        return InvalidInputError(f"{self.folder}: {problem}; {self._remedy()}")

    def _remedy(self) -> str:
        return (
            "rerun with that run's settings to resume it, or remove the folder (or write to another output "
            "folder) to start over"
        )


def _differences(before: Any, now: Any, prefix: str = "") -> str:
    """The leaves of two JSON values that differ, as ``key: before there, now here``."""
    if isinstance(before, dict) and isinstance(now, dict):
        parts = [
            _differences(before.get(key), now.get(key), f"{prefix}{key}.")
            for key in sorted(set(before) | set(now))
            if before.get(key) != now.get(key)
        ]
        return "; ".join(parts)
    return f"{prefix.rstrip('.')}: {json.dumps(before)} there, {json.dumps(now)} here"
