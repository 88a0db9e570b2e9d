"""The trained scene model: HMP3D dictionaries, one calibrated voxel classifier per class, and
everything the scene pipeline needs to use them (label set, window sizes, resolution, the MRF's
lambda).

Saved as one model folder (:mod:`scenelabel.io.modelfile`): its manifest holds the label set,
the class groups, the window sizes, the MRF's lambda and how it was chosen, the training
parameters and the classifiers' arrays; the HMP3D dictionaries sit in the sub-folder ``hmp3d/``
in their own model format. The whole folder is written atomically. Version 1 folders kept the
lambda among the training parameters (``params["mrf"]``); they load into the same field.
Version 3 adds the shape classifiers of a model that codes colour (:attr:`SceneModel.shape_classifiers`).
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.features.hmp import HMP3D, INTENSITY_ATTRIBUTES
from scenelabel.geometry.voxelize import ATTRIBUTES
from scenelabel.io.modelfile import load_model, save_model
from scenelabel.learn.voxel_classifier import VoxelClassifier
from scenelabel.schema import Int, List, MapOf, Null, Num, Obj, OneOf, Optional, Str
from scenelabel.types import LABEL_SET_SCHEMA, LabelSet, VoxelGrid

KIND = "SceneModel"
# Version 2 keeps the MRF's lambda in an entry of its own instead of the training parameters;
# version 3 may hold shape classifiers beside the classifiers.
KIND_VERSION = 3
HMP_FOLDER = "hmp3d"
DETECTORS_FOLDER = "image_detectors"

# HMP3D section V.A: furniture stands on the ground; tabletop objects lie on a table or coffee table.
GROUPS = ("furniture", "tabletop")
SUPPORT_CLASSES = ("table", "coffee_table")

# The MRF's lambda and the record of how it was chosen (free-form beyond the numbers).
_MRF_SCHEMA = Obj({}, optional={"lambda": Num(0.0, 1e6), "epsilon": Num(0.0, 1e6), "alpha": Num(0.0, 1.0)}, extra=True)

# The manifest's parameters, checked before a model is built from them. Cross-field rules (the
# same classes everywhere, one feature length) are checked by SceneModel itself and by load.
PARAMS_SCHEMA = Obj(
    {
        "label_set": LABEL_SET_SCHEMA,
        "window_sizes": MapOf(List(Num(1e-3, 100.0), 3, 3)),
        "groups": MapOf(Str(choices=GROUPS)),
        "resolution": Int(1, 4096),
        "voxel_attributes": List(Str(choices=tuple(ATTRIBUTES)), 1, len(ATTRIBUTES)),
        # Training provenance is free-form, but for where version 1 kept the MRF's lambda.
        "params": Obj({}, optional={"mrf": _MRF_SCHEMA}, extra=True),
        "classifier_params": MapOf(
            Obj(
                {
                    "C": Num(0.0),
                    "class_weight": OneOf((Str(choices=("balanced",)), MapOf(Num(0.0)), Null())),
                    "calibration_cv": Int(0, 1 << 20),
                    "max_iter": Int(1, 1 << 40),
                    "random_state": Optional(Int()),
                }
            )
        ),
        "hmp3d_folder": Str(min_len=1, max_len=255),
    },
    optional={
        "mrf": _MRF_SCHEMA,
        "image_detectors_folder": Str(min_len=1, max_len=255),
        "object_lengths": MapOf(Num(1e-4, 100.0)),
    },
)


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
    mrf_lambda : float, optional
        The MRF smoothness weight chosen for this model (the demo chooses it on validation
        scenes); :func:`~scenelabel.scene.pipeline.label_scene` uses it unless given another.
        None: the pipeline's default.
    mrf_alpha : float, optional
        The weight of the voxel classifiers against the image detectors in the MRF's data term
        (eq. 2), chosen like ``mrf_lambda``; None: the paper's 1/6.
    mrf_selection : dict
        How ``mrf_lambda`` and ``mrf_alpha`` were chosen (``epsilon``, ``chosen_on``, ``sweep``
        and ``alpha_sweep``: the macro precision and recall of each value tried), recorded in
        the model file.
    detectors : ImageDetectors, optional
        Sliding-window detectors over RGB-D frames (HMP3D section V.A.1), whose per-pixel
        distributions join the voxel classifiers' in the MRF's data term.
    object_lengths : dict of str -> float
        The longer horizontal side (metres) of each class's smaller training objects (see
        :func:`~scenelabel.scene.training.train_scene_model`): the labeller takes no blob much
        shorter for one of the class. Classes without an entry (models trained before it was
        recorded) have no such bound.
    shape_classifiers : dict of str -> VoxelClassifier
        For a model that codes the voxels' colour (``gray`` or ``rgb``) beside their shape: one
        classifier per class on the features of its shape attribute sets alone
        (:meth:`HMP3D.shape_sets`), trained on the same windows; :meth:`without_colour` labels
        clouds that have no colour with them. Empty otherwise.
    """

    hmp: HMP3D
    classifiers: dict[str, VoxelClassifier]
    label_set: LabelSet
    window_sizes: dict[str, np.ndarray]
    groups: dict[str, str]
    resolution: int
    voxel_attributes: tuple[str, ...]
    params: dict[str, Any] = field(default_factory=dict)
    mrf_lambda: float | None = None
    mrf_alpha: float | None = None
    mrf_selection: dict[str, Any] = field(default_factory=dict)
    detectors: Any = None
    object_lengths: dict[str, float] = field(default_factory=dict)
    shape_classifiers: dict[str, VoxelClassifier] = field(default_factory=dict)

    def __post_init__(self) -> None:
        classes = tuple(n for i, n in enumerate(self.label_set.names) if i != self.label_set.background)
        if (
            set(classes) != set(self.classifiers)
            or set(classes) != set(self.window_sizes)
            or set(classes) != set(self.groups)
        ):
            raise InvalidInputError(
                f"classifiers {sorted(self.classifiers)}, window sizes {sorted(self.window_sizes)} and groups "
                f"{sorted(self.groups)} must all cover the label set's classes {sorted(classes)}"
            )
        bad = {c: g for c, g in self.groups.items() if g not in GROUPS}
        if bad:
            raise InvalidInputError(f"unknown class groups {bad}; groups are {', '.join(GROUPS)}")
        # In label-set order whatever order they came in (a manifest's keys are sorted), so that a
        # loaded model iterates its classes as the model saved did (detector training draws per class).
        self.classifiers = {c: self.classifiers[c] for c in classes}
        self.groups = {c: self.groups[c] for c in classes}
        self.window_sizes = {c: np.asarray(self.window_sizes[c], dtype=np.float64).reshape(3) for c in classes}
        self.voxel_attributes = tuple(self.voxel_attributes)
        unknown = sorted(set(self.object_lengths) - set(classes))
        if unknown:
            raise InvalidInputError(f"object lengths of {unknown} are not classes of the model")
        self.object_lengths = {c: float(self.object_lengths[c]) for c in classes if c in self.object_lengths}
        if self.shape_classifiers:
            if set(self.shape_classifiers) != set(classes):
                raise InvalidInputError(
                    f"shape classifiers {sorted(self.shape_classifiers)} must cover the classes {sorted(classes)}"
                )
            self.shape_classifiers = {c: self.shape_classifiers[c] for c in classes}
        if self.detectors is not None and not set(self.detectors.classes) <= set(classes):
            raise InvalidInputError(
                f"image detectors of {sorted(set(self.detectors.classes) - set(classes))} are not classes of the model"
            )

    @property
    def classes(self) -> tuple[str, ...]:
        """The object classes in label-id order (background excluded)."""
        return tuple(n for i, n in enumerate(self.label_set.names) if i != self.label_set.background)

    @property
    def colour_attributes(self) -> tuple[str, ...]:
        """The colour attributes (``gray``, ``rgb``) the model's windows code, if any."""
        return tuple(name for name in self.voxel_attributes if name in INTENSITY_ATTRIBUTES)

    def without_colour(self) -> "SceneModel":
        """The model for clouds without colour: its HMP3D restricted to the shape attribute sets,
        with :attr:`shape_classifiers` as its classifiers (itself when it codes no colour).

        Raises
        ------
        InvalidInputError
            If the model codes colour and has no shape classifiers.
        """
        if not self.colour_attributes:
            return self
        if not self.shape_classifiers:
            raise InvalidInputError(
                f"the model codes the voxels' {' and '.join(self.colour_attributes)} and has no classifiers "
                "of shape alone, and this cloud has no colour; label it with a model of shape attributes "
                "(normal, occupancy: `scenelabel train --attributes`)"
            )
        hmp = self.hmp.restricted(self.hmp.shape_sets())
        return replace(
            self,
            hmp=hmp,
            classifiers=self.shape_classifiers,
            shape_classifiers={},
            voxel_attributes=tuple(dict.fromkeys(name for names in hmp.attributes for name in names)),
        )

    def for_scene_workers(self, n_jobs: int | None) -> "SceneModel":
        """The model to hand to ``n_jobs`` worker processes that each label a scene of their own:
        itself when the scenes are labelled inline (``n_jobs`` 1 or None), else a copy whose HMP3D
        codes in the worker's own process (the arrays shared, not copied)."""
        if n_jobs in (None, 1):
            return self
        hmp = copy.copy(self.hmp)
        hmp.set_params(n_jobs=1)
        return replace(self, hmp=hmp)

    def classes_of(self, group: str) -> tuple[str, ...]:
        """The classes of one group (``"furniture"`` or ``"tabletop"``), in label-id order."""
        return tuple(c for c in self.classes if self.groups[c] == group)

    def features(self, grids: Sequence[VoxelGrid]) -> np.ndarray:
        """HMP3D features, shape (n, d) float32, of window grids."""
        return np.asarray(self.hmp.transform(list(grids)), dtype=np.float32)

    def class_probability(
        self, name: str, grids: Sequence[VoxelGrid] | None = None, *, features: np.ndarray | None = None
    ) -> np.ndarray:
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
            **({"object_lengths": dict(self.object_lengths)} if self.object_lengths else {}),
            **({"mrf": self._mrf_entry()} if self.mrf_lambda is not None or self.mrf_alpha is not None else {}),
        }

    def _mrf_entry(self) -> dict[str, Any]:
        chosen = {"lambda": self.mrf_lambda, "alpha": self.mrf_alpha}
        return {**{k: float(v) for k, v in chosen.items() if v is not None}, **self.mrf_selection}

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model folder atomically (replacing ``path`` if it exists); the HMP3D part is a
        sub-model whose manifest the folder's checksums cover."""
        arrays: dict[str, np.ndarray] = {}
        for prefix, classifiers in (("classifier", self.classifiers), ("shape_classifier", self.shape_classifiers)):
            for i, name in enumerate(self.classes):
                if name in classifiers:
                    for key, value in classifiers[name].to_arrays().items():
                        arrays[f"{prefix}{i}.{key}"] = value
        manifest = {
            **self.to_dict(),
            "classifier_params": {c: clf.get_params() for c, clf in self.classifiers.items()},
            "hmp3d_folder": HMP_FOLDER,
        }
        parts = {HMP_FOLDER: self.hmp}
        if self.detectors is not None:
            manifest["image_detectors_folder"] = DETECTORS_FOLDER
            parts[DETECTORS_FOLDER] = self.detectors
        # A model without shape classifiers is what version 2 reads.
        version = KIND_VERSION if self.shape_classifiers else 2
        return save_model(path, kind=KIND, kind_version=version, params=manifest, arrays=arrays, parts=parts)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SceneModel":
        """Read a model folder written by :meth:`save`.

        Raises
        ------
        ModelFileError
            If the folder is not a scene model, is newer than this version reads, or is corrupt
            (checksums, a manifest that breaks :data:`PARAMS_SCHEMA`, missing pieces, arrays
            that are not finite or do not fit the label set or the HMP3D features).
        """
        data = load_model(path, kind=KIND, max_kind_version=KIND_VERSION, params_schema=PARAMS_SCHEMA)
        p = data.params
        try:
            label_set = LabelSet.from_dict(p["label_set"], "manifest.params.label_set")
        except InvalidInputError as exc:
            raise data.error(f"invalid label set ({exc})") from None
        classes = [n for i, n in enumerate(label_set.names) if i != label_set.background]
        missing = sorted(set(classes) - set(p["classifier_params"]))
        if missing:
            raise data.error(f"no classifier parameters for {', '.join(missing)}")
        hmp_dir = data.sub_folder(p["hmp3d_folder"])
        if not hmp_dir.is_dir():
            raise data.error(f"the HMP3D dictionaries ({p['hmp3d_folder']}/) are missing")
        hmp = HMP3D.load(hmp_dir)  # its errors name the sub-folder
        prefixes = ("classifier", "shape_classifier") if "shape_classifier0.coef" in data.arrays else ("classifier",)
        keys = ("coef", "intercept", "platt")
        expected = {f"{x}{i}.{key}" for x in prefixes for i in range(len(classes)) for key in keys}
        if set(data.arrays) != expected:
            raise data.error(f"arrays {sorted(set(data.arrays) ^ expected)[:5]} do not fit the {len(classes)} classes")
        widths = {"classifier": hmp.n_features_, "shape_classifier": len(hmp.set_columns(hmp.shape_sets()))}
        sets: dict[str, dict[str, VoxelClassifier]] = {"classifier": {}, "shape_classifier": {}}
        for prefix in prefixes:
            for i, name in enumerate(classes):
                part = {
                    "coef": data.array(f"{prefix}{i}.coef", (widths[prefix],), np.float32),
                    "intercept": data.array(f"{prefix}{i}.intercept", (1,), np.float64),
                    "platt": data.array(f"{prefix}{i}.platt", (2,), np.float64),
                }
                sets[prefix][name] = VoxelClassifier.from_arrays(part, p["classifier_params"][name])
        classifiers = sets["classifier"]
        params = dict(p["params"])
        mrf = dict(p.get("mrf") or params.pop("mrf", None) or {})  # version 1: among the training parameters
        detectors = None
        if "image_detectors_folder" in p:
            from scenelabel.learn.image_detectors import ImageDetectors

            folder = data.sub_folder(p["image_detectors_folder"])
            if not folder.is_dir():
                raise data.error(f"the image detectors ({p['image_detectors_folder']}/) are missing")
            detectors = ImageDetectors.load(folder)
        try:
            return cls(
                hmp,
                classifiers,
                label_set,
                p["window_sizes"],
                p["groups"],
                p["resolution"],
                tuple(p["voxel_attributes"]),
                params,
                mrf_lambda=mrf.pop("lambda", None),
                mrf_alpha=mrf.pop("alpha", None),
                mrf_selection=mrf,
                detectors=detectors,
                object_lengths=p.get("object_lengths", {}),
                shape_classifiers=sets["shape_classifier"],
            )
        except InvalidInputError as exc:
            raise data.error(f"inconsistent scene model ({exc})") from None
