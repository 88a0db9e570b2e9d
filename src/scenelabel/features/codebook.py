"""A learned dictionary and the sparse coding over it, shared by HMP3D and HMP2D.

Both HMP variants learn each layer's dictionary with K-SVD and encode patches over it with
batch OMP at a fixed sparsity, then pool the codes: this module holds that pair, so that the
voxel and the image features code the same way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.features.ksvd import KSVD
from scenelabel.features.omp import batch_omp
from scenelabel.io.modelfile import ModelData, json_params, load_model, save_model
from scenelabel.schema import Bool, Int, List, Obj, Optional, Schema, Str

__all__ = ["Codebook", "MIN_TRAINING_NORM", "hmp_params_schema", "open_hmp", "save_hmp", "saved_hmp_params"]

# Patches whose norm is below this are left out of dictionary learning (nothing to learn).
MIN_TRAINING_NORM = 1e-6


class Codebook:
    """Unit-norm atoms in rows, the OMP sparsity and how codes are turned before pooling.

    Parameters
    ----------
    atoms : ndarray, shape (M, D)
    n_nonzero_coefs : int
        OMP sparsity (at most M).
    sign_split : bool, default False
        Codes become ``[max(c, 0), max(-c, 0)]`` (length 2 M), pooled separately.
    absolute : bool, default False
        Codes become ``|c|`` (ignored with ``sign_split``).
    """

    def __init__(self, atoms: np.ndarray, n_nonzero_coefs: int, *, sign_split: bool = False, absolute: bool = False):
        self.atoms = np.ascontiguousarray(atoms, dtype=np.float32)
        if self.atoms.ndim != 2 or not len(self.atoms):
            raise InvalidInputError(f"a dictionary needs atoms in rows, got shape {self.atoms.shape}")
        self.gram = self.atoms.astype(np.float64) @ self.atoms.T.astype(np.float64)  # batch_omp works in float64
        self.n_nonzero_coefs = min(int(n_nonzero_coefs), len(self.atoms))
        self.sign_split = bool(sign_split)
        self.absolute = bool(absolute)

    @classmethod
    def learn(
        cls,
        patches: np.ndarray,
        n_atoms: int,
        n_nonzero_coefs: int,
        *,
        max_iter: int,
        random_state: int,
        n_jobs: int | None = None,
        what: str = "patches",
        sign_split: bool = False,
        absolute: bool = False,
    ) -> "Codebook":
        """K-SVD on the non-empty rows of ``patches``; ``what`` names them in the error for too few."""
        patches = patches[np.linalg.norm(patches, axis=1) > MIN_TRAINING_NORM]
        if len(patches) < n_atoms:
            raise InvalidInputError(
                f"only {len(patches)} non-empty {what} for {n_atoms} atoms; give more or larger inputs or fewer atoms"
            )
        ksvd = KSVD(
            n_components=int(n_atoms),
            n_nonzero_coefs=int(n_nonzero_coefs),
            max_iter=int(max_iter),
            random_state=int(random_state),
            n_jobs=n_jobs,
        ).fit(patches)
        return cls(ksvd.components_, n_nonzero_coefs, sign_split=sign_split, absolute=absolute)

    def __len__(self) -> int:
        return len(self.atoms)

    @property
    def width(self) -> int:
        """Length of a turned code: M, or 2 M with ``sign_split``."""
        return 2 * len(self.atoms) if self.sign_split else len(self.atoms)

    def encode(self, patches: np.ndarray) -> np.ndarray:
        """Turned codes of ``patches`` (P, D), shape (P, width), float32."""
        codes = np.asarray(
            batch_omp(patches, self.atoms, n_nonzero_coefs=self.n_nonzero_coefs, gram=self.gram), dtype=np.float32
        )
        if self.sign_split:
            return np.concatenate([np.maximum(codes, 0.0), np.maximum(-codes, 0.0)], axis=1)
        if self.absolute:
            return np.abs(codes)
        return codes


def hmp_params_schema(
    attribute_names: tuple[str, ...], *, max_sets: int, layers: tuple[int, int], extra: dict[str, Schema]
) -> Obj:
    """The saved parameters of an HMP estimator, checked before a model is built from them.

    ``layers`` bounds the number of per-layer values; ``extra`` adds the estimator's own. The
    bounds are far beyond any useful setting and keep derived sizes (patch volume times channels,
    M1 times M2 ...) of sane magnitude.
    """

    def per_layer(hi: int) -> List:
        return List(Int(1, hi), *layers)

    return Obj(
        {
            "attributes": List(List(Str(choices=attribute_names), 1, len(attribute_names)), 1, max_sets),
            "n_atoms": per_layer(1 << 20),
            "n_nonzero_coefs": per_layer(1 << 12),
            "patch_size": Int(1, 64),
            "pool_size": Int(1, 64),
            "layer2_patch": Int(1, 64),
            "pyramid": List(Int(1, 16), 1, 8),
            "absolute": Bool(),
            "n_patches": per_layer(1 << 40),
            "ksvd_iter": per_layer(1 << 20),
            "random_state": Optional(Int()),
            "n_jobs": Optional(Int()),
            **extra,
        }
    )


def saved_hmp_params(saved: dict) -> dict:
    """The constructor arguments of a saved HMP estimator: its JSON lists back to tuples."""
    params = dict(saved)
    for name in ("n_atoms", "n_nonzero_coefs", "pyramid", "n_patches", "ksvd_iter"):
        params[name] = tuple(params[name])
    params["attributes"] = tuple(tuple(s) for s in params["attributes"])
    return params


def save_hmp(estimator, path, *, kind: str, version: int, codebooks: list[list[Codebook]]) -> None:
    """Write an HMP estimator's parameters and its attribute sets' dictionaries (``set<i>_layer<k>``)."""
    arrays = {f"set{i}_layer{k + 1}": b.atoms for i, books in enumerate(codebooks) for k, b in enumerate(books)}
    save_model(path, kind=kind, kind_version=version, params=json_params(estimator), arrays=arrays)


def open_hmp(cls, path, *, kind: str, version: int, schema: Obj, new_sets) -> tuple[Any, list, ModelData]:
    """The estimator a saved HMP folder describes, its empty attribute sets (``new_sets(model)``)
    and the folder's data, whose ``set<i>_layer<k>`` arrays the caller fills the sets from."""
    data = load_model(path, kind=kind, max_kind_version=version, params_schema=schema)
    model = cls(**saved_hmp_params(data.params))
    try:
        sets = new_sets(model)
    except InvalidInputError as exc:
        raise data.error(f"invalid {kind} parameters ({exc})") from None
    return model, sets, data
