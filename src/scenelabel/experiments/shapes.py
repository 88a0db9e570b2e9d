"""Shape recognition with HMP3D features: the Princeton Shape Benchmark and ModelNet (paper 000, V.B).

Per mesh: load it, rescale it so that the longest bounding-box edge has unit length, sample
surface points at a constant density, orient their normals outward, and voxelise them into a
cubic grid of ``resolution`` voxels per side with the surface normal as the attribute. HMP3D
dictionaries are learned (unsupervised) on the training meshes; features are computed for
the evaluation meshes and classified with a linear SVM and a 1-nearest-neighbour rule.

- ``psb``: base classes from ``benchmark/classification/v1/base/{train,test}.cla``; only the
  models present on disk are used. Leave-one-out over the test models present, as the paper.
- ``modelnet``: class folders with the official ``train`` / ``test`` split; train -> test.

Voxel grids, the learned model and every mesh's features are cached on disk, keyed by a hash
of the file and the settings, so a second run with the same settings resumes.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.features.hmp import HMP3D
from scenelabel.geometry.voxelize import voxelize
from scenelabel.io.atomic import atomic_path
from scenelabel.io.mesh import load_mesh, sample_surface
from scenelabel.parallel import parallel_map
from scenelabel.progress import progress
from scenelabel.types import PointCloud, VoxelGrid

__all__ = [
    "run_shape_benchmark",
    "ShapeItem",
    "DATASETS",
    "ANCHORS",
    "PAPER_TABLE_II",
    "read_cla",
    "mesh_to_grid",
    "cube_grid",
    "gram_embedding",
]

# Table II of the paper (PSB base test classification, full 907-model test set): NN, SVM in %.
PAPER_TABLE_II = {"SHD": (55.6, 55.4), "HSH": (59.8, 68.4), "HSH+SHD": (63.5, 72.9), "HMP3D": (65.4, 71.0)}
# Published figures that belong to each data set (none known for ModelNet in the two papers).
ANCHORS: dict[str, dict[str, tuple[float, float]]] = {"psb": PAPER_TABLE_II, "modelnet": {}}
# The complete test sets (models, classes): PSB base test; ModelNet10's test split.
FULL_TEST_SETS = {"psb": (907, 92), "modelnet": (908, 10)}

# Bumped whenever the mesh -> grid pipeline changes, so stale caches are not reused.
_PIPELINE_VERSION = 1
# Sample count bounds: tiny meshes still fill their voxels, huge ones stay affordable.
_MIN_POINTS, _MAX_POINTS = 2_000, 600_000
# Meshes whose features are computed (and written to the cache) per round.
_FEATURE_BATCH = 16


@dataclass(frozen=True)
class ShapeItem:
    """One mesh of a benchmark: its file, class name and split (``train`` or ``test``)."""

    path: Path
    label: str
    split: str


def read_cla(path: str | os.PathLike) -> dict[int, str]:
    """Model id -> class name from a PSB ``.cla`` classification file.

    The format is ``PSB 1``, then ``n_classes n_models``, then per class a line
    ``name parent n`` followed by ``n`` model ids.
    """
    path = Path(path)
    try:
        tokens = path.read_text(encoding="ascii").split("\n")
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(path, f"cannot read the classification file ({exc})") from None
    lines = [line.split() for line in tokens if line.strip()]
    if not lines or lines[0][:1] != ["PSB"] or len(lines) < 2 or len(lines[1]) != 2:
        raise FormatError(path, "not a PSB .cla file (expected 'PSB 1' and 'n_classes n_models')")
    labels: dict[int, str] = {}
    i = 2
    try:
        while i < len(lines):
            name, _parent, count = lines[i][0], lines[i][1], int(lines[i][2])
            for j in range(count):
                labels[int(lines[i + 1 + j][0])] = name
            i += 1 + count
    except (IndexError, ValueError):
        raise FormatError(
            path, f"malformed class entry near line {' '.join(lines[min(i, len(lines) - 1)])!r}"
        ) from None
    return labels


def _psb_items(root: Path) -> list[ShapeItem]:
    cla = root / "benchmark" / "classification" / "v1" / "base"
    items = []
    for split in ("train", "test"):
        cla_file = cla / f"{split}.cla"
        if not cla_file.is_file():
            raise InvalidInputError(f"{root}: not a PSB folder (no {cla_file.relative_to(root)})")
        for model_id, label in sorted(read_cla(cla_file).items()):
            path = root / "benchmark" / "db" / str(model_id // 100) / f"m{model_id}" / f"m{model_id}.off"
            if path.is_file():
                items.append(ShapeItem(path, label, split))
    return items


def _modelnet_items(root: Path) -> list[ShapeItem]:
    items = []
    for class_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        for split in ("train", "test"):
            items += [ShapeItem(f, class_dir.name, split) for f in sorted((class_dir / split).glob("*.off"))]
    if not items:
        raise InvalidInputError(f"{root}: not a ModelNet folder (no <class>/train|test/*.off files)")
    return items


# Name -> lister of a benchmark's meshes, and whether it is evaluated by leave-one-out over test.
DATASETS: dict[str, tuple[Callable[[Path], list[ShapeItem]], bool]] = {
    "psb": (_psb_items, True),
    "modelnet": (_modelnet_items, False),
}


def mesh_to_grid(
    path: str | os.PathLike, *, resolution: int = 80, density: float | None = None, random_state: int = 0
) -> VoxelGrid:
    """A mesh as a cubic voxel grid of outward surface normals (HMP3D's PSB pipeline).

    Parameters
    ----------
    path : path-like
        A mesh file ``scenelabel.io.mesh.load_mesh`` reads.
    resolution : int, default 80
        Voxels along each side of the cube; the longest bounding-box edge spans all of them.
    density : float, optional
        Surface samples per unit area after rescaling to unit size; default ``4 * resolution^2``
        (about four points per voxel face). Clipped to 2,000 - 600,000 points per mesh.
    random_state : int, default 0
        Seeds the surface sampling.

    Returns
    -------
    VoxelGrid
        Shape ``(resolution,) * 3``, the mesh centred, with the ``normal`` attribute.

    Notes
    -----
    Normals are the sampled faces' normals, flipped to point away from the bounding-box
    centre: web meshes such as PSB's have inconsistent face winding, and a fixed outward rule
    gives the same surface the same normal whatever its winding (a concave part can get an
    inward normal, consistently). The grid is a cube rather than the bounding box so that the
    pyramid cells keep the object's aspect ratio and flat objects still get layer-2 patches.
    """
    mesh = load_mesh(path)
    lo, hi = mesh.bounds
    extent = float((hi - lo).max())
    if not np.isfinite(extent) or extent <= 0:
        raise FormatError(path, "mesh has no extent (all vertices coincide)")
    mesh.apply_translation(-(lo + hi) / 2)
    mesh.apply_scale(1.0 / extent)
    if density is None:
        density = 4.0 * resolution**2
    n_points = int(np.clip(mesh.area * density, _MIN_POINTS, _MAX_POINTS))
    cloud = sample_surface(mesh, n_points=n_points, random_state=random_state)
    normals = np.asarray(cloud.normals, dtype=np.float32)
    flip = np.einsum("ij,ij->i", normals, cloud.xyz.astype(np.float32)) < 0
    normals[flip] *= -1
    cloud = PointCloud(cloud.xyz, normals=normals)
    return cube_grid(cloud, resolution, ("normal",), center=np.zeros(3), extent=1.0)


def cube_grid(
    cloud: PointCloud,
    resolution: int,
    attributes: Sequence[str],
    *,
    center: np.ndarray | None = None,
    extent: float | None = None,
) -> VoxelGrid:
    """Points in a cube of ``resolution`` voxels per side whose side spans their longest extent.

    Parameters
    ----------
    cloud : PointCloud
    resolution : int
        Voxels along each side.
    attributes : sequence of str
        Voxel attributes (see :func:`~scenelabel.geometry.voxelize.voxelize`).
    center, extent : optional
        Centre and side (metres) of the cube; default the centre and the longest edge of the
        points' bounding box.
    """
    if center is None or extent is None:
        lo, hi = cloud.xyz.min(axis=0).astype(np.float64), cloud.xyz.max(axis=0).astype(np.float64)
        center = (lo + hi) / 2 if center is None else center
        extent = float((hi - lo).max()) if extent is None else extent
    if not extent > 0:
        raise InvalidInputError(f"cannot fit {len(cloud)} points without extent into a voxel cube")
    # A hair over extent/resolution per voxel, so the farthest points fall inside the cube.
    voxel_size = extent * (1.0 + 1e-6) / resolution
    origin = np.asarray(center, dtype=np.float64) - 0.5 * voxel_size * resolution
    return voxelize(cloud, voxel_size=voxel_size, origin=origin, shape=(resolution,) * 3, attributes=attributes)


def _hash(*parts: Any) -> str:
    digest = hashlib.sha256()
    for part in parts:
        digest.update(json.dumps(part, sort_keys=True, default=str).encode())
        digest.update(b"\0")
    return digest.hexdigest()[:24]


def _file_hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _save_npz(path: Path, **arrays: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def _load_npz(path: Path) -> dict[str, np.ndarray] | None:
    """The arrays of a cache file, or None when it is absent or unreadable (then it is redone)."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except (OSError, ValueError, EOFError):
        return None


def _cached_grid(task: tuple[Path, str, dict, Path]) -> VoxelGrid:
    """The mesh's grid from the cache, or computed and written there."""
    path, key, settings, cache = task
    file = cache / "grids" / f"{key}.npz"
    data = _load_npz(file)
    if data is None:
        grid = mesh_to_grid(path, **settings)
        _save_npz(
            file,
            origin=grid.origin,
            voxel_size=np.float64(grid.voxel_size),
            shape=np.array(grid.shape),
            coords=grid.coords,
            normal=grid.attributes["normal"],
        )
        return grid
    return VoxelGrid(
        data["origin"], float(data["voxel_size"]), tuple(data["shape"]), data["coords"], {"normal": data["normal"]}
    )


def _linear_svc(c: float, random_state: int):
    from sklearn.svm import LinearSVC

    return LinearSVC(C=c, dual=True, max_iter=20_000, random_state=random_state)


def gram_embedding(features: np.ndarray) -> np.ndarray:
    """Rows with the same inner products as ``features`` in ``rank`` dimensions (U S of the SVD).

    A linear SVM's dual, its solution's span and its decisions depend only on inner products,
    so fitting it on these rows equals fitting it on the features themselves, at the cost of
    the number of samples rather than the (tens of thousands of) feature dimensions.
    """
    u, s, _ = np.linalg.svd(features.astype(np.float64), full_matrices=False)
    keep = s > s.max(initial=0.0) * 1e-10
    return u[:, keep] * s[keep]


def _nearest(train: np.ndarray, query: np.ndarray, exclude_self: bool) -> np.ndarray:
    d2 = (query**2).sum(1)[:, None] + (train**2).sum(1)[None, :] - 2 * query @ train.T
    if exclude_self:
        np.fill_diagonal(d2, np.inf)
    return d2.argmin(axis=1)


def _loo_fold(i: int, z: np.ndarray, y: np.ndarray, c: float, random_state: int) -> str:
    train = np.arange(len(y)) != i
    return _linear_svc(c, random_state).fit(z[train], y[train]).predict(z[i : i + 1])[0]


def _evaluate(
    features: dict[str, np.ndarray],
    labels: dict[str, np.ndarray],
    loo: bool,
    c: float,
    random_state: int,
    n_jobs: int | None,
    scheduler: str | None,
) -> dict[str, Any]:
    if loo:
        x, y = features["test"], labels["test"]
        nn = y[_nearest(x, x, exclude_self=True)]
        z = gram_embedding(x)
        svm = np.array(
            parallel_map(
                partial(_loo_fold, z=z, y=y, c=c, random_state=random_state),
                range(len(y)),
                n_jobs=n_jobs,
                scheduler=scheduler,
                desc="leave-one-out SVM",
            )
        )
        return {
            "nn": 100.0 * float(np.mean(nn == y)),
            "svm": 100.0 * float(np.mean(svm == y)),
            "protocol": "leave-one-out over test",
        }
    xtr, ytr, xte, yte = features["train"], labels["train"], features["test"], labels["test"]
    nn = ytr[_nearest(xtr, xte, exclude_self=False)]
    z = gram_embedding(np.concatenate([xtr, xte]))
    svm = _linear_svc(c, random_state).fit(z[: len(ytr)], ytr).predict(z[len(ytr) :])
    return {
        "nn": 100.0 * float(np.mean(nn == yte)),
        "svm": 100.0 * float(np.mean(svm == yte)),
        "protocol": "train -> test",
    }


def run_shape_benchmark(
    dataset: str,
    root: str | os.PathLike,
    *,
    resolution: int = 80,
    n_atoms: tuple[int, int] | None = None,
    n_nonzero_coefs: tuple[int, int] | None = None,
    n_patches: tuple[int, int] = (100_000, 20_000),
    ksvd_iter: tuple[int, int] = (10, 5),
    density: float | None = None,
    svm_c: float = 1.0,
    cache_dir: str | os.PathLike | None = None,
    n_jobs: int | None = 1,
    scheduler: str | None = None,
    random_state: int = 0,
    hmp_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run the HMP3D shape-recognition benchmark and return every setting, accuracy and timing.

    Parameters
    ----------
    dataset : {"psb", "modelnet"}
    root : path-like
        The dataset folder (PSB: holds ``benchmark/``; ModelNet: holds the class folders).
    resolution : int, default 80
        Voxels along the longest side (paper).
    n_atoms : (int, int), optional
        Dictionary sizes; default HMP3D's (paper, V.A; its PSB run used (144, 2000), also accepted).
    n_nonzero_coefs : (int, int), optional
        OMP sparsity per layer; default HMP3D's.
    n_patches : (int, int), default (100_000, 20_000)
        Training patches per layer. Layer 2 uses fewer than HMP3D's 50,000 so that its
        9600-dimensional K-SVD fits in a few minutes and under 1 GiB on two cores.
    ksvd_iter : (int, int), default (10, 5)
        K-SVD iterations per layer (layer 2 cut from 10 for the same reason).
    density : float, optional
        Surface samples per unit area (see :func:`mesh_to_grid`).
    svm_c : float, default 1.0
        LinearSVC regularisation.
    cache_dir : path-like, optional
        Where grids, the model and features are cached; default ``.scenelabel-cache/shapes``
        in the current folder.
    n_jobs : int, default 1
        Worker processes over meshes (joblib).
    scheduler : str, optional
        A ``dask.distributed`` scheduler address; the per-mesh work runs there.
    random_state : int, default 0
        Seeds sampling, K-SVD and the SVM.
    hmp_options : dict, optional
        Further :class:`~scenelabel.features.hmp.HMP3D` parameters (``sign_split``, ...).

    Returns
    -------
    dict
        ``settings``, ``counts`` (models and classes per split), ``accuracy`` (``nn`` and
        ``svm`` in %), ``anchors`` (published figures for this data set, :data:`ANCHORS`),
        ``full_test_set`` (models and classes of the complete test set), ``cache`` (features
        computed / read) and ``seconds``.
    """
    if dataset not in DATASETS:
        raise InvalidInputError(f"unknown shape dataset {dataset!r}; choose one of {', '.join(DATASETS)}")
    root = Path(root)
    if not root.is_dir():
        raise InvalidInputError(f"{root}: dataset folder not found")
    lister, loo = DATASETS[dataset]
    items = lister(root)
    splits = {s: [it for it in items if it.split == s] for s in ("train", "test")}
    if len(splits["train"]) < 1 or len(splits["test"]) < 2:
        raise InvalidInputError(
            f"{root}: {len(splits['train'])} training and {len(splits['test'])} test meshes; need more"
        )
    cache = Path(cache_dir) if cache_dir is not None else Path(".scenelabel-cache") / "shapes"
    grid_settings = {"resolution": int(resolution), "density": density, "random_state": int(random_state)}
    unknown = set(hmp_options or {}) - set(HMP3D().get_params()) | ({"n_jobs", "scheduler"} & set(hmp_options or {}))
    if unknown:
        raise InvalidInputError(f"hmp_options {sorted(unknown)} are not HMP3D parameters this benchmark passes on")
    # HMP3D fills in the sizes left out; the pooling options are always spelled out, so the API
    # and the CLI share cache keys.
    given = {"n_atoms": n_atoms, "n_nonzero_coefs": n_nonzero_coefs}
    sizes = HMP3D(**{name: value for name, value in given.items() if value is not None}).get_params()
    hmp_params = {
        "n_atoms": tuple(sizes["n_atoms"]),
        "n_nonzero_coefs": tuple(sizes["n_nonzero_coefs"]),
        "n_patches": tuple(n_patches),
        "ksvd_iter": tuple(ksvd_iter),
        "random_state": int(random_state),
        "sign_split": False,
        "absolute": False,
        **(hmp_options or {}),
    }
    settings = {
        "dataset": dataset,
        "root": str(root),
        **grid_settings,
        **hmp_params,
        "svm_c": float(svm_c),
        "n_jobs": n_jobs,
        "scheduler": scheduler,
        "cache_dir": str(cache),
        "pipeline_version": _PIPELINE_VERSION,
    }
    seconds: dict[str, float] = {}
    started = time.perf_counter()

    grid_keys = {it.path: _hash("grid", _PIPELINE_VERSION, _file_hash(it.path), grid_settings) for it in items}

    def grids_of(subset: Sequence[ShapeItem], desc: str) -> list[VoxelGrid]:
        tasks = [(it.path, grid_keys[it.path], grid_settings, cache) for it in subset]
        return parallel_map(_cached_grid, tasks, n_jobs=n_jobs, scheduler=scheduler, desc=desc)

    # Dictionaries: learned on the training meshes only (unsupervised), cached as a model folder.
    model_key = _hash("model", sorted(grid_keys[it.path] for it in splits["train"]), hmp_params)
    model_dir = cache / "models" / model_key
    t = time.perf_counter()
    if (model_dir / "manifest.json").is_file():
        model = HMP3D.load(model_dir)
        model.set_params(n_jobs=n_jobs, scheduler=scheduler)
        model_cached = True
    else:
        train_grids = grids_of(splits["train"], "voxelising training meshes")
        model = HMP3D(**hmp_params, n_jobs=n_jobs, scheduler=scheduler).fit(train_grids)
        model.save(model_dir)
        del train_grids
        model_cached = False
    seconds["dictionaries"] = time.perf_counter() - t

    # Features of every mesh the protocol classifies, a batch at a time so a run can resume.
    evaluated = splits["test"] if loo else splits["train"] + splits["test"]
    feature_file = {
        it.path: cache / "features" / f"{_hash('features', model_key, grid_keys[it.path])}.npz" for it in evaluated
    }
    features: dict[Path, np.ndarray] = {}
    for it in evaluated:
        data = _load_npz(feature_file[it.path])
        if data is not None and data.get("feature", np.zeros(0)).shape == (model.n_features_,):
            features[it.path] = data["feature"]
    todo = [it for it in evaluated if it.path not in features]
    t = time.perf_counter()
    for start in progress(
        range(0, len(todo), _FEATURE_BATCH), total=-(-len(todo) // _FEATURE_BATCH), desc="HMP3D features"
    ):
        batch = todo[start : start + _FEATURE_BATCH]
        for it, feature in zip(batch, model.transform(grids_of(batch, None))):
            _save_npz(feature_file[it.path], feature=feature)
            features[it.path] = feature
    seconds["features"] = time.perf_counter() - t

    t = time.perf_counter()
    split_features = {
        s: np.stack([features[it.path] for it in splits[s]]) for s in ("train", "test") if not (loo and s == "train")
    }
    split_labels = {s: np.array([it.label for it in splits[s]]) for s in ("train", "test")}
    accuracy = _evaluate(split_features, split_labels, loo, svm_c, random_state, n_jobs, scheduler)
    seconds["classification"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - started
    return {
        "settings": settings,
        "counts": {s: {"models": len(splits[s]), "classes": len(set(split_labels[s]))} for s in ("train", "test")},
        "n_features": int(model.n_features_),
        "accuracy": accuracy,
        "anchors": {name: {"nn": nn, "svm": svm} for name, (nn, svm) in ANCHORS[dataset].items()},
        "full_test_set": dict(zip(("models", "classes"), FULL_TEST_SETS[dataset])),
        "cache": {
            "model_cached": model_cached,
            "features_computed": len(todo),
            "features_cached": len(evaluated) - len(todo),
        },
        "seconds": seconds,
        "seconds_per_feature": seconds["features"] / len(todo) if todo else None,
    }
