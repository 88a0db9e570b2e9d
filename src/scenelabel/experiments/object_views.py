"""Table III of the HMP3D paper (000, V.C): HMP2D against HMP3D on single RGB-D views of objects.

Each view is an RGB-D crop around one object. HMP2D codes the crop resized to a fixed square
(grayscale, RGB, depth and surface-normal images); HMP3D codes the object's own pixels,
back-projected into a cube of voxels (normals, RGB, grayscale). Each attribute has its own
two-layer dictionaries, learned without labels, so a row's feature is the concatenation of its
attributes' features: RGB only is gray + rgb, depth only is depth + normals (normals alone for
HMP3D, whose voxels are the depth), RGB-D all of them. A linear SVM is trained on the views of
some instances of every category and tested on the views of held-out instances: each split
leaves one random instance per category out (the protocol of the RGB-D Object Dataset, whose
ten splits the paper uses), and accuracy is reported as mean +- standard deviation over splits.

- ``synth``: views of procedural CAD models (:mod:`scenelabel.synth.models`), each instance a
  distinct model captured alone on a table top from several viewpoints with Kinect depth noise;
  dictionaries are learned on extra instances of every category that are never evaluated.
- ``rgbd-object``: the RGB-D Object Dataset in its own layout (:mod:`scenelabel.io.rgbd_objects`);
  dictionaries are learned on a random sample of its views (labels unused).
"""

from __future__ import annotations

import os
import time
import zlib
from typing import Any, Sequence

import numpy as np
import trimesh

from scenelabel.errors import InvalidInputError
from scenelabel.eval.report import format_table
from scenelabel.experiments.shapes import cube_grid, gram_embedding
from scenelabel.features.hmp import HMP3D
from scenelabel.features.hmp2d import HMP2D, ImageStack, image_stack
from scenelabel.io.rgbd_objects import ObjectView, index_views, read_view
from scenelabel.parallel import parallel_map
from scenelabel.progress import progress
from scenelabel.synth.capture import capture
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.scenes import PlacedObject, VirtualScene
from scenelabel.types import CameraIntrinsics, LabelSet, PointCloud, VoxelGrid

__all__ = [
    "PAPER_TABLE_III",
    "ATTRIBUTES",
    "SIZES",
    "DATASETS",
    "synthetic_views",
    "view_inputs",
    "instance_splits",
    "run_object_views",
    "table3_text",
]

# Table III of the paper: category accuracy (%) on the RGB-D Object Dataset, mean and standard
# deviation over its ten instance splits.
PAPER_TABLE_III = {
    "HMP2D": {"rgb": (82.4, 3.1), "depth": (81.2, 2.3), "rgbd": (87.5, 2.9)},
    "HMP3D": {"rgb": (77.8, 2.5), "depth": (76.5, 2.2), "rgbd": (82.1, 3.5)},
}
MODALITIES = {"rgb": "RGB only", "depth": "Depth only", "rgbd": "RGB-D"}
# The attributes behind each row (the paper's caption); each has its own dictionaries.
ATTRIBUTES = {
    "HMP2D": {"rgb": ("gray", "rgb"), "depth": ("depth", "normal"), "rgbd": ("gray", "rgb", "depth", "normal")},
    "HMP3D": {"rgb": ("gray", "rgb"), "depth": ("normal",), "rgbd": ("gray", "rgb", "normal")},
}
DATASETS = ("synth", "rgbd-object")
SYNTH_CATEGORIES = (
    "bowl",
    "cap",
    "cereal_box",
    "coffee_mug",
    "soda_can",
    "books",
    "bottle",
    "box",
    "keyboard",
    "lamp",
    "monitor",
    "plant",
)

# Run sizes. ``paper`` has the paper's dictionaries (M1 = 150, M2 = 1000); ``default`` keeps its
# patch sizes and pyramid with smaller dictionaries so that it runs in minutes on two cores.
_HMP2D_COMMON = dict(patch_size=5, pool_size=4, layer2_patch=4, pyramid=(1, 2, 3))
_HMP3D_COMMON = dict(patch_size=5, pool_size=4, layer2_patch=4, pyramid=(1, 2, 3), absolute=True)
_QUICK_HMP = dict(
    n_atoms=(8, 16),
    n_nonzero_coefs=(2, 3),
    patch_size=3,
    pool_size=3,
    layer2_patch=2,
    pyramid=(1, 2),
    n_patches=(2000, 300),
    ksvd_iter=(2, 2),
)
_DEFAULT_SIZE = dict(
    categories=SYNTH_CATEGORIES,
    instances=5,
    dictionary_instances=1,
    views=5,
    image_size=64,
    resolution=32,
    splits=10,
    hmp2d=dict(**_HMP2D_COMMON, n_atoms=(64, 256), n_nonzero_coefs=(4, 8), n_patches=(20_000, 5000), ksvd_iter=(5, 3)),
    hmp3d=dict(**_HMP3D_COMMON, n_atoms=(64, 256), n_nonzero_coefs=(4, 8), n_patches=(20_000, 3000), ksvd_iter=(5, 3)),
)
SIZES: dict[str, dict[str, Any]] = {
    "quick": dict(
        _DEFAULT_SIZE,
        categories=SYNTH_CATEGORIES[:3],
        instances=3,
        views=2,
        image_size=24,
        resolution=16,
        splits=2,
        hmp2d=_QUICK_HMP,
        hmp3d=dict(_QUICK_HMP, absolute=True),
    ),
    "default": _DEFAULT_SIZE,
    # The paper's M1 = 150, M2 = 1000 and sparsities for both: HMP3D's defaults.
    "paper": dict(
        _DEFAULT_SIZE,
        instances=6,
        views=6,
        hmp2d=dict(
            **_HMP2D_COMMON,
            n_atoms=HMP3D().n_atoms,
            n_nonzero_coefs=HMP3D().n_nonzero_coefs,
            n_patches=(50_000, 20_000),
            ksvd_iter=(10, 5),
        ),
        hmp3d=dict(**_HMP3D_COMMON, n_patches=(50_000, 20_000), ksvd_iter=(10, 5)),
    ),
}

_TABLE_HEIGHT = 0.75  # metres: objects stand on a table top, as on the dataset's turntable
_CAMERA_DISTANCE = (0.7, 1.2)  # metres, about the dataset's distance to the turntable
_CROP_MARGIN = 0.1  # of the mask's bounding box on each side, so the silhouette has background around it
_MIN_OBJECT_PIXELS = 30  # a view that shows less of the object is dropped
_TABLE_COLORS = np.array([[150, 110, 70], [190, 160, 120], [128, 128, 125], [200, 200, 195], [90, 70, 60]])


# --------------------------------------------------------------------------- synthetic views


def synthetic_views(
    categories: Sequence[str],
    n_instances: int,
    n_views: int,
    *,
    seed: int = 0,
    first_instance: int = 1,
) -> list[ObjectView]:
    """Single-object RGB-D crops of procedural CAD models.

    Parameters
    ----------
    categories : sequence of str
        Classes of :class:`~scenelabel.synth.models.ModelLibrary.builtin`.
    n_instances : int
        Distinct models per category, named ``<category>_<k>`` from ``first_instance``.
    n_views : int
        Viewpoints per instance (random bearing, height and distance around the object).
    seed : int, default 0
        With the category and instance number, fixes the model, its table and its views.
    first_instance : int, default 1
        Number of the first instance (the dictionary instances follow the evaluated ones).

    Returns
    -------
    list of ObjectView
        Crops around the object's pixels (the ``instance`` field of the capture), with margin.
    """
    library = ModelLibrary.builtin(seed)
    unknown = [c for c in categories if c not in library.classes]
    if unknown:
        raise InvalidInputError(f"unknown categories {unknown}; the CAD library has {', '.join(library.classes)}")
    labels = LabelSet.from_names(categories)
    views = []
    for category in categories:
        for k in range(first_instance, first_instance + n_instances):
            # Keyed by the name, so an instance is the same model whatever the other categories.
            rng = np.random.default_rng([seed, zlib.crc32(category.encode()), k])
            model = library.sample(category, rng)
            yaw = rng.uniform(0, 2 * np.pi)
            pose = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
            pose[2, 3] = _TABLE_HEIGHT
            obj = PlacedObject(model, category, 1, pose)
            scene = VirtualScene("tabletop", [obj], labels, [_table_top(rng)])
            lo, hi = np.asarray(obj.world_mesh().bounds)
            shot = capture(
                scene,
                n_views=n_views,
                distance=_CAMERA_DISTANCE,
                target=obj.center,
                region=np.array([lo - 0.1, hi + 0.1]),
                depth_noise=True,
                return_frames=True,
                random_state=rng,
            )
            for f, frame in enumerate(shot.frames):
                view = _crop_view(frame.color, frame.depth, frame.fields["instance"] == 1, frame.intrinsics)
                if view is not None:
                    views.append(ObjectView(category, f"{category}_{k}", 1, f + 1, *view))
    return views


def _table_top(rng: np.random.Generator) -> trimesh.Trimesh:
    top = trimesh.creation.box(extents=(2.0, 2.0, 0.03))
    top.apply_translation((0.0, 0.0, _TABLE_HEIGHT - 0.015))
    color = np.clip(_TABLE_COLORS[rng.integers(len(_TABLE_COLORS))] + rng.normal(0, 8, 3), 0, 255)
    top.visual.face_colors = np.append(color, 255).astype(np.uint8)
    return top


def _crop_view(color: np.ndarray, depth: np.ndarray, mask: np.ndarray, intrinsics: CameraIntrinsics):
    """(colour, depth, mask, intrinsics) of the crop around ``mask``, or None if it shows too little."""
    if mask.sum() < _MIN_OBJECT_PIXELS:
        return None
    rows, cols = np.nonzero(mask)
    h, w = mask.shape
    pad_r = int(np.ceil(_CROP_MARGIN * (rows.max() - rows.min() + 1)))
    pad_c = int(np.ceil(_CROP_MARGIN * (cols.max() - cols.min() + 1)))
    r0, r1 = max(rows.min() - pad_r, 0), min(rows.max() + 1 + pad_r, h)
    c0, c1 = max(cols.min() - pad_c, 0), min(cols.max() + 1 + pad_c, w)
    crop = CameraIntrinsics(
        int(c1 - c0), int(r1 - r0), intrinsics.fx, intrinsics.fy, intrinsics.cx - c0, intrinsics.cy - r0
    )
    return color[r0:r1, c0:c1].copy(), depth[r0:r1, c0:c1].copy(), mask[r0:r1, c0:c1].copy(), crop


# --------------------------------------------------------------------------- feature inputs


def view_inputs(view: ObjectView, image_size: int, resolution: int) -> tuple[ImageStack, VoxelGrid]:
    """HMP2D's and HMP3D's input of one view.

    Returns
    -------
    ImageStack
        All four attribute images of the whole crop, resized to ``image_size`` squared (the
        normals are computed at the crop's own resolution first).
    VoxelGrid
        The object's pixels with depth, back-projected in the camera frame and voxelised into a
        cube of ``resolution`` voxels per side (``normal``, ``rgb``, ``gray``); empty when the
        object has no depth.
    """
    stack = image_stack(view.color, view.depth, view.intrinsics)
    h, w = stack.shape
    small = stack.crop(slice(0, h), slice(0, w), size=(image_size, image_size))
    normals = stack.channels["normal"]
    keep = view.mask & stack.valid & (np.abs(normals).sum(axis=2) > 0)
    if keep.sum() < 2:
        empty = {name: np.zeros((0, c), np.float32) for name, c in (("normal", 3), ("rgb", 3), ("gray", 1))}
        return small, VoxelGrid(np.zeros(3), 1.0, (resolution,) * 3, np.zeros((0, 3), np.int32), empty)
    rows, cols = np.nonzero(keep)
    z = view.depth[rows, cols].astype(np.float64)
    intr = view.intrinsics
    xyz = np.stack([(cols - intr.cx) / intr.fx * z, (rows - intr.cy) / intr.fy * z, z], axis=1)
    cloud = PointCloud(xyz.astype(np.float32), rgb=view.color[rows, cols], normals=normals[rows, cols])
    return small, cube_grid(cloud, resolution, ("normal", "rgb", "gray"))


# --------------------------------------------------------------------------- protocol


def instance_splits(instances: dict[str, str], n_splits: int, seed: int = 0) -> list[list[str]]:
    """Test instances of each split: one random instance of every category.

    Parameters
    ----------
    instances : dict of str -> str
        Instance name -> its category.
    n_splits : int
    seed : int, default 0

    Raises
    ------
    InvalidInputError
        A category has fewer than two instances (nothing would be left to train on).
    """
    if n_splits < 1:
        raise InvalidInputError(f"n_splits must be at least 1, got {n_splits}")
    by_category: dict[str, list[str]] = {}
    for name, category in sorted(instances.items()):
        by_category.setdefault(category, []).append(name)
    few = sorted(c for c, names in by_category.items() if len(names) < 2)
    if few:
        raise InvalidInputError(f"categories {few} have one instance; leaving one out needs at least two")
    rng = np.random.default_rng(seed)
    return [[names[int(rng.integers(len(names)))] for _, names in sorted(by_category.items())] for _ in range(n_splits)]


def _attribute_features(item: tuple) -> tuple[np.ndarray, float, float]:
    """Fit one attribute's dictionaries on the dictionary inputs and code every input with them."""
    kind, attribute, params, seed, dictionary_inputs, inputs = item
    estimator = HMP2D if kind == "HMP2D" else HMP3D
    t = time.perf_counter()
    model = estimator(attributes=((attribute,),), **params, random_state=seed).fit(dictionary_inputs)
    fitted = time.perf_counter()
    features = model.transform(inputs)
    return features.astype(np.float32), fitted - t, time.perf_counter() - fitted


def _classify(features: np.ndarray, categories: np.ndarray, train: np.ndarray, svm_c: float, seed: int) -> np.ndarray:
    from sklearn.svm import LinearSVC

    svm = LinearSVC(C=svm_c, dual=True, max_iter=20_000, random_state=seed)
    return svm.fit(features[train], categories[train]).predict(features[~train])


def _views_of(dataset: str, root, size: dict, seed: int, frame_step: int, dictionary_views: int):
    """(evaluated views, dictionary views, how the dictionary views were chosen)."""
    if dataset == "synth":
        views = synthetic_views(size["categories"], size["instances"], size["views"], seed=seed)
        extra = synthetic_views(
            size["categories"],
            size["dictionary_instances"],
            size["views"],
            seed=seed,
            first_instance=size["instances"] + 1,
        )
        return views, extra, f"{size['dictionary_instances']} extra instance(s) per category, never evaluated"
    if root is None:
        raise InvalidInputError("the rgbd-object dataset needs its folder (root)")
    files = index_views(root, frame_step=frame_step)
    views = [read_view(f) for f in progress(files, total=len(files), desc="reading views")]
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(len(views), size=min(dictionary_views, len(views)), replace=False))
    source = f"{len(chosen)} random views of the whole data set (labels unused)"
    return views, [views[i] for i in chosen], source


def run_object_views(
    dataset: str = "synth",
    root: str | os.PathLike | None = None,
    *,
    size: str = "default",
    n_splits: int | None = None,
    frame_step: int = 5,
    dictionary_views: int = 500,
    svm_c: float = 1.0,
    seed: int = 0,
    n_jobs: int | None = 1,
) -> dict[str, Any]:
    """Run the Table III experiment and return settings, accuracies and timings.

    Parameters
    ----------
    dataset : {"synth", "rgbd-object"}
    root : path-like, optional
        The RGB-D Object Dataset's folder of category folders (``rgbd-object`` only).
    size : {"quick", "default", "paper"}
        Views, image and grid sizes and dictionary sizes (:data:`SIZES`); the synthetic
        categories, instances and views come from it too.
    n_splits : int, optional
        Random splits, each leaving one instance per category out; default the size's (10
        but for ``quick``).
    frame_step : int, default 5
        ``rgbd-object``: every ``frame_step``-th frame of each video (the dataset's usual
        subsampling).
    dictionary_views : int, default 500
        ``rgbd-object``: views the dictionaries are learned on.
    svm_c : float, default 1.0
        LinearSVC regularisation.
    seed : int, default 0
        Seeds the synthetic views, the dictionaries, the splits and the SVM.
    n_jobs : int, default 1
        Worker processes, one attribute's dictionaries and features each.

    Returns
    -------
    dict
        ``settings``, ``counts``, ``accuracy`` (per feature and modality: ``mean``, ``std``,
        ``splits`` and ``per_category``, in %), ``paper`` (Table III), ``n_features`` and
        ``seconds``.
    """
    if dataset not in DATASETS:
        raise InvalidInputError(f"unknown dataset {dataset!r}; choose one of {', '.join(DATASETS)}")
    if size not in SIZES:
        raise InvalidInputError(f"unknown size {size!r}; choose one of {', '.join(SIZES)}")
    spec = SIZES[size]
    n_splits = spec["splits"] if n_splits is None else int(n_splits)
    seconds: dict[str, Any] = {}
    started = time.perf_counter()

    views, dictionary_source_views, dictionary_source = _views_of(
        dataset, root, spec, seed, frame_step, dictionary_views
    )
    instances = {v.instance: v.category for v in views}
    splits = instance_splits(instances, n_splits, seed)  # before any feature work: refuses one-instance categories
    seconds["views"] = time.perf_counter() - started

    t = time.perf_counter()
    inputs = [view_inputs(v, spec["image_size"], spec["resolution"]) for v in views]
    dictionary_inputs = [view_inputs(v, spec["image_size"], spec["resolution"]) for v in dictionary_source_views]
    seconds["inputs"] = time.perf_counter() - t

    params = {"HMP2D": spec["hmp2d"], "HMP3D": spec["hmp3d"]}
    work = []
    for kind, which in (("HMP2D", 0), ("HMP3D", 1)):
        for attribute in dict.fromkeys(a for names in ATTRIBUTES[kind].values() for a in names):
            work.append(
                (
                    kind,
                    attribute,
                    params[kind],
                    seed,
                    [x[which] for x in dictionary_inputs],
                    [x[which] for x in inputs],
                )
            )
    t = time.perf_counter()
    results = parallel_map(_attribute_features, work, n_jobs=n_jobs, desc="dictionaries and features")
    seconds["features_wall"] = time.perf_counter() - t
    features = {(item[0], item[1]): result[0] for item, result in zip(work, results)}
    seconds["dictionaries"] = {f"{item[0]} {item[1]}": result[1] for item, result in zip(work, results)}
    seconds["features"] = {f"{item[0]} {item[1]}": result[2] for item, result in zip(work, results)}

    t = time.perf_counter()
    categories = np.array([v.category for v in views])
    names = np.array([v.instance for v in views])
    accuracy: dict[str, dict[str, Any]] = {}
    n_features: dict[str, dict[str, int]] = {}
    for kind in ATTRIBUTES:
        accuracy[kind], n_features[kind] = {}, {}
        for modality, attributes in ATTRIBUTES[kind].items():
            x = np.concatenate([features[(kind, a)] for a in attributes], axis=1)
            n_features[kind][modality] = int(x.shape[1])
            x = gram_embedding(x)  # the same SVM as on x, at the cost of the number of views
            per_split, per_category = [], {c: [] for c in sorted(set(categories))}
            for held_out in splits:
                test = np.isin(names, held_out)
                predicted = _classify(x, categories, ~test, svm_c, seed)
                truth = categories[test]
                per_split.append(100.0 * float(np.mean(predicted == truth)))
                for c in per_category:
                    per_category[c].append(100.0 * float(np.mean(predicted[truth == c] == c)))
            accuracy[kind][modality] = {
                "mean": float(np.mean(per_split)),
                "std": float(np.std(per_split)),
                "splits": per_split,
                "per_category": {c: float(np.mean(v)) for c, v in per_category.items()},
            }
    seconds["classification"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - started
    counts = {
        "categories": len(set(categories)),
        "instances": len(instances),
        "views": len(views),
        "dictionary_views": len(dictionary_source_views),
        "test_views_per_split": [int(np.isin(names, held_out).sum()) for held_out in splits],
    }
    settings = {
        "dataset": dataset,
        "root": None if root is None else str(root),
        "size": size,
        "image_size": spec["image_size"],
        "resolution": spec["resolution"],
        "hmp2d": _jsonable(spec["hmp2d"]),
        "hmp3d": _jsonable(spec["hmp3d"]),
        "attributes": {k: {m: list(a) for m, a in v.items()} for k, v in ATTRIBUTES.items()},
        "dictionaries_from": dictionary_source,
        "protocol": f"{n_splits} random splits, each testing on one held-out instance per category",
        "n_splits": n_splits,
        "svm": f"LinearSVC(C={svm_c})",
        "seed": seed,
        "n_jobs": n_jobs,
    }
    if dataset == "synth":
        settings.update(
            categories=list(spec["categories"]),
            instances_per_category=spec["instances"],
            views_per_instance=spec["views"],
        )
    else:
        settings.update(frame_step=frame_step, dictionary_views=dictionary_views)
    return {
        "settings": settings,
        "counts": counts,
        "accuracy": accuracy,
        "paper": {
            "source": "Table III of the HMP3D paper, on the real RGB-D Object Dataset with its ten instance splits",
            "accuracy": {k: {m: {"mean": a, "std": s} for m, (a, s) in v.items()} for k, v in PAPER_TABLE_III.items()},
        },
        "n_features": n_features,
        "seconds": seconds,
    }


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    return value


# --------------------------------------------------------------------------- report


def table3_text(result: dict[str, Any]) -> str:
    """Our Table III beside the paper's, then our per-category accuracy, as plain text."""

    def cell(mean: float, std: float) -> str:
        return f"{mean:.1f} ± {std:.1f}"

    header = ["feature", *MODALITIES.values()]
    rows = []
    for kind, by_modality in result["accuracy"].items():
        rows.append([f"{kind} (ours)", *(cell(by_modality[m]["mean"], by_modality[m]["std"]) for m in MODALITIES)])
    for kind, by_modality in result["paper"]["accuracy"].items():
        rows.append([f"{kind} (paper)", *(cell(by_modality[m]["mean"], by_modality[m]["std"]) for m in MODALITIES)])
    s, counts, t = result["settings"], result["counts"], result["seconds"]
    where = "synthetic CAD views" if s["dataset"] == "synth" else f"RGB-D Object Dataset at {s['root']}"
    note = (
        f"ours: {where}; {counts['categories']} categories, {counts['instances']} instances, {counts['views']} views; "
        f"{s['protocol']}; accuracy % (mean ± std over splits).\n"
        f"HMP2D {s['image_size']}x{s['image_size']} px, M={_pair(s['hmp2d']['n_atoms'])}; "
        f"HMP3D {s['resolution']}^3 voxels, M={_pair(s['hmp3d']['n_atoms'])}; "
        f"dictionaries from {s['dictionaries_from']}; {s['svm']}.\n"
        f"paper: {result['paper']['source']} (M=150,1000).\n"
        f"seconds: {t['total']:.0f} in all: views {t['views']:.0f}, inputs {t['inputs']:.0f}, dictionaries and "
        f"features {t['features_wall']:.0f} ({s['n_jobs']} worker(s)), SVMs {t['classification']:.0f}."
    )
    columns = [(k, m) for k in result["accuracy"] for m in MODALITIES]
    names = sorted(next(iter(next(iter(result["accuracy"].values())).values()))["per_category"])
    per_category = [[c, *(result["accuracy"][k][m]["per_category"][c] for k, m in columns)] for c in names]
    short = {"rgb": "RGB", "depth": "D", "rgbd": "RGB-D"}
    per_header = ["category", *(f"{k[3:]} {short[m]}" for k, m in columns)]
    return "\n".join(
        [
            format_table(rows, header),
            note,
            "",
            "per-category accuracy %, mean over splits:",
            format_table(per_category, per_header, decimals=1),
        ]
    )


def _pair(values: Sequence[int]) -> str:
    return ",".join(str(v) for v in values)
