"""The trained scene model: HMP3D dictionaries, one calibrated voxel classifier per class, and
everything the scene pipeline needs to use them (label set, window sizes, resolution).

Saved as one model folder (:mod:`scenelabel.io.modelfile`): its manifest holds the label set,
the class groups, the window sizes, the training parameters and the classifiers' arrays; the
HMP3D dictionaries sit in the sub-folder ``hmp3d/`` in their own model format. The whole folder
is written atomically.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from scenelabel.errors import InvalidInputError, ModelFileError, ScenelabelError
from scenelabel.io.atomic import atomic_path
from scenelabel.io.modelfile import load_model, save_model
from scenelabel.learn.voxel_classifier import VoxelClassifier
from scenelabel.types import LabelSet, VoxelGrid

KIND = "SceneModel"
KIND_VERSION = 1
HMP_FOLDER = "hmp3d"

# HMP3D section V.A: furniture stands on the ground; tabletop objects lie on a table or coffee table.
GROUPS = ("furniture", "tabletop")
SUPPORT_CLASSES = ("table", "coffee_table")


@dataclass
class SceneModel:
    """Everything learned for labelling scenes.

    Parameters
    ----------
    hmp : HMP3D
        Fitted feature extractor shared by all classes (its pooled features have a fixed length
        whatever the window's grid shape).
    classifiers : dict of str -> VoxelClassifier
        One fitted classifier per class, on features of that class's windows.
    label_set : LabelSet
        Background (id 0) then the classes; the ids of the labelled output.
    window_sizes : dict of str -> ndarray, shape (3,)
        The window (x, y, z extent, metres) each class's classifier looks at.
    groups : dict of str -> str
        ``"furniture"`` (found on the ground) or ``"tabletop"`` (found on a table) per class.
    resolution : int
        Voxels along a window's longest side (the samples' resolution).
    voxel_attributes : tuple of str
        The voxel attributes the windows need (what HMP3D codes).
    params : dict
        Training parameters and provenance, recorded in the model file.
    """

    hmp: Any
    classifiers: dict[str, VoxelClassifier]
    label_set: LabelSet
    window_sizes: dict[str, np.ndarray]
    groups: dict[str, str]
    resolution: int
    voxel_attributes: tuple[str, ...]
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        classes = tuple(n for i, n in enumerate(self.label_set.names) if i != self.label_set.background)
        if set(classes) != set(self.classifiers) or set(classes) != set(self.window_sizes) or set(classes) != set(self.groups):
            raise InvalidInputError(
                f"classifiers {sorted(self.classifiers)}, window sizes {sorted(self.window_sizes)} and groups "
                f"{sorted(self.groups)} must all cover the label set's classes {sorted(classes)}"
            )
        bad = {c: g for c, g in self.groups.items() if g not in GROUPS}
        if bad:
            raise InvalidInputError(f"unknown class groups {bad}; groups are {', '.join(GROUPS)}")
        self.window_sizes = {c: np.asarray(s, dtype=np.float64).reshape(3) for c, s in self.window_sizes.items()}
        self.voxel_attributes = tuple(self.voxel_attributes)

    @property
    def classes(self) -> tuple[str, ...]:
        """The object classes in label-id order (background excluded)."""
        return tuple(n for i, n in enumerate(self.label_set.names) if i != self.label_set.background)

    def classes_of(self, group: str) -> tuple[str, ...]:
        """The classes of one group (``"furniture"`` or ``"tabletop"``), in label-id order."""
        return tuple(c for c in self.classes if self.groups[c] == group)

    def features(self, grids: Sequence[VoxelGrid]) -> np.ndarray:
        """HMP3D features, shape (n, d) float32, of window grids."""
        return np.asarray(self.hmp.transform(list(grids)), dtype=np.float32)

    def class_probability(self, name: str, grids: Sequence[VoxelGrid] | None = None, *, features: np.ndarray | None = None) -> np.ndarray:
        """``p_vox(name | window)``, shape (n,), for windows of class ``name``'s size.

        Give either the window grids or their precomputed features.
        """
        if name not in self.classifiers:
            raise InvalidInputError(f"unknown class {name!r}; the model knows {', '.join(self.classes)}")
        if features is None:
            features = self.features(grids)
        return self.classifiers[name].predict_proba(features)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description of the model (no arrays)."""
        return {
            "label_set": self.label_set.to_dict(),
            "window_sizes": {c: s.tolist() for c, s in self.window_sizes.items()},
            "groups": dict(self.groups),
            "resolution": int(self.resolution),
            "voxel_attributes": list(self.voxel_attributes),
            "params": self.params,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model folder atomically (replacing ``path`` if it exists)."""
        arrays: dict[str, np.ndarray] = {}
        for i, name in enumerate(self.classes):
            for key, value in self.classifiers[name].to_arrays().items():
                arrays[f"classifier{i}.{key}"] = value
        manifest = {
            **self.to_dict(),
            "classifier_params": {c: clf.get_params() for c, clf in self.classifiers.items()},
            "hmp3d_folder": HMP_FOLDER,
        }
        path = Path(path)
        with atomic_path(path, directory=True) as tmp:
            save_model(tmp, kind=KIND, kind_version=KIND_VERSION, params=manifest, arrays=arrays)
            self.hmp.save(tmp / HMP_FOLDER)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SceneModel":
        """Read a model folder written by :meth:`save`.

        Raises
        ------
        ModelFileError
            If the folder is not a scene model, is newer than this version reads, or is corrupt
            (checksums, missing pieces, classifiers that do not fit the label set or features).
        """
        from scenelabel.features.hmp import HMP3D

        path = Path(path)
        data = load_model(path, kind=KIND, max_kind_version=KIND_VERSION)
        p = data.params
        try:
            label_set = LabelSet.from_dict(p["label_set"])
            classes = [n for i, n in enumerate(label_set.names) if i != label_set.background]
            classifiers = {}
            for i, name in enumerate(classes):
                part = {key: data.arrays[f"classifier{i}.{key}"] for key in ("coef", "intercept", "platt")}
                classifiers[name] = VoxelClassifier.from_arrays(part, p["classifier_params"][name])
            window_sizes = {c: np.asarray(p["window_sizes"][c], dtype=np.float64) for c in classes}
            groups = {c: p["groups"][c] for c in classes}
            resolution = int(p["resolution"])
            attributes = tuple(p["voxel_attributes"])
            hmp_dir = path / p.get("hmp3d_folder", HMP_FOLDER)
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelFileError(f"{path}: scene model manifest is incomplete or malformed ({exc!r})") from None
        dims = {len(clf.coef_) for clf in classifiers.values()}
        if len(dims) != 1:
            raise ModelFileError(f"{path}: the classifiers disagree on the feature length ({sorted(dims)})")
        if not hmp_dir.is_dir():
            raise ModelFileError(f"{path}: the HMP3D dictionaries ({hmp_dir.name}/) are missing")
        try:
            hmp = HMP3D.load(hmp_dir)
        except ScenelabelError as exc:
            raise ModelFileError(f"{path}: its HMP3D part is unusable: {exc}") from None
        try:
            return cls(hmp, classifiers, label_set, window_sizes, groups, resolution, attributes, p.get("params", {}))
        except InvalidInputError as exc:
            raise ModelFileError(f"{path}: inconsistent scene model ({exc})") from None
