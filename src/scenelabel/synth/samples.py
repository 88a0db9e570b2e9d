"""Synthetic training windows for the per-class voxel classifiers (HMP3D section IV).

For each class, windows of one real-world size (estimated from the class's models) are cut
from captured virtual scenes of the class's kind and voxelised at a fixed number of voxels
along their longest side:

- positives: windows centred on objects of the class;
- negatives: windows centred on objects of other classes and on distractors, windows on an
  object of the class but "sufficiently off-center" (see :data:`OFF_CENTER_RANGE`), and
  windows on the empty support surface ("background").

They are written as ``.npz`` shards of sparse voxel grids (no pickle) with a ``manifest.json``;
a rerun skips the shards already complete, and the shards are made in parallel through
:func:`scenelabel.parallel.parallel_map` (joblib, or a Dask cluster given its address; the
workers then need to reach ``out_dir``).
"""

from __future__ import annotations

import json
import math
import time
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.geometry.normals import SCENE_NORMALS_K, SCENE_NORMALS_SPACING, estimate_normals
from scenelabel.geometry.windows import Box, under_something_taller, voxelize_window, window_shape
from scenelabel.io.atomic import atomic_path, write_text_atomic
from scenelabel.parallel import parallel_map
from scenelabel.synth.capture import DISTANCES, capture, draw_noise, without_floor
from scenelabel.synth.models import CLASSES, ModelLibrary
from scenelabel.synth.scenes import PlacedObject, VirtualScene, make_scene, scene_kind
from scenelabel.types import CameraIntrinsics, PointCloud, VoxelGrid

FORMAT = "scenelabel.samples"
# 2: estimated normals, as the labeller's; other-object negatives placed as its windows.
# 3: each capture's sensor noise drawn (Gaussian or Kinect with its artifacts), as the benchmark's.
# 4: the size of the object each window is centred on (the classes' smallest objects, for the labeller).
# 5: a share of the furniture scenes captured without their floor; no other-object negatives the
#    labeller would not count (the bottom of something taller).
FORMAT_VERSION = 5
ATTRIBUTES = ("gray", "rgb", "occupancy", "normal")  # section IV's voxel attributes

WINDOW_META = ("center", "yaw", "offset", "coverage", "instance", "object_size", "scene", "n_points")
"""What a shard records of each window besides its voxels, target and source (``SampleSet.meta``)."""

WINDOW_MARGIN = 0.15
"""Relative margin of a window over its class's typical yaw-invariant footprint and height."""

POSITIVE_JITTER = 0.1
"""Positives are centred within this fraction of the window's horizontal side of the object centre."""

OFF_CENTER_RANGE = (0.5, 0.8)
"""Off-centre negatives sit this many window sides (horizontally) from every object of the
class: beyond 0.5 the window centre lies outside the object's footprint circle (the window is
the footprint diagonal plus 15%), below 0.8 part of the object is still inside."""

OTHER_SHIFTED = 0.5
"""Share of the other-object negatives centred anywhere over the object instead of on its centre."""

NEGATIVE_MIX = {"other": 0.6, "off_center": 0.3, "background": 0.1}
"""Share of each kind of negative: other objects (classes and distractors), off-centre, empty support."""

FLOORLESS_SHARE = 0.3
"""Share of the furniture scenes whose floor is left out of the capture, as in the scans of
segmentation datasets and rooms cropped above the floor: with a floor under every training
window, the floor became part of what furniture looks like, and chairs scanned without one were
not recognised (docs/scene.md, the office benchmark)."""

MIN_VOXELS = 8  # a window with fewer occupied voxels (an object hidden from every view) is dropped
_MAX_SCENES_PER_WINDOW = 4  # give up a shard that needs more scenes than this per window asked


def window_size(class_name: str, library: ModelLibrary | None = None) -> np.ndarray:
    """Real-world window size (x, y, z), shape (3,), metres, for the voxel classifier of a class.

    The horizontal sides are the diagonal of the class's typical footprint (so the window holds
    the object at any yaw) and the height the typical height, both plus :data:`WINDOW_MARGIN`.
    A procedural coffee mug gives about 16 x 16 x 12 cm (the paper's 16.2 x 16.8 x 14.4 cm).
    """
    library = ModelLibrary.builtin() if library is None else library
    typical = library.typical_size(class_name)
    side = math.hypot(typical[0], typical[1]) * (1 + WINDOW_MARGIN)
    return np.array([side, side, typical[2] * (1 + WINDOW_MARGIN)])


def capture_stride(size: np.ndarray, resolution: int, kind: str, intrinsics: CameraIntrinsics | None = None) -> int:
    """Pixel stride of the training captures: about one ray per voxel at the typical distance.

    A window of ``resolution`` voxels along its longest side has voxels of ``max(size) /
    resolution`` metres; a pixel seen from the middle of the kind's camera distances covers
    ``distance / fx``. Casting finer than the voxels only averages more points into each.
    """
    intrinsics = CameraIntrinsics.kinect() if intrinsics is None else intrinsics
    voxel = float(np.max(size)) / resolution
    pixel = float(np.mean(DISTANCES[kind])) / intrinsics.fx
    return max(1, int(round(voxel / pixel)))


# --------------------------------------------------------------------------- planning


@dataclass(frozen=True)
class _ShardTask:
    class_name: str
    index: int
    positives: int
    negatives: dict
    resolution: int
    size: tuple
    stride: int
    seed: int
    capture_mode: str
    library: ModelLibrary = field(compare=False)
    path: str = field(compare=False)

    @property
    def spec(self) -> dict:
        """What the shard's content depends on; a shard on disk with another spec is remade."""
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "class": self.class_name,
            "index": self.index,
            "positives": self.positives,
            "negatives": self.negatives,
            "resolution": self.resolution,
            "window_size": list(self.size),
            "stride": self.stride,
            "seed": self.seed,
            "capture_mode": self.capture_mode,
            "attributes": list(ATTRIBUTES),
        }


def _split(total: int, parts: int) -> list[int]:
    return [total // parts + (k < total % parts) for k in range(parts)]


def _negative_counts(n: int) -> dict:
    off = int(round(n * NEGATIVE_MIX["off_center"]))
    background = int(round(n * NEGATIVE_MIX["background"]))
    return {"other": n - off - background, "off_center": off, "background": background}


# --------------------------------------------------------------------------- one shard


def _random_offset(rng: np.random.Generator, radius: float) -> np.ndarray:
    angle, r = rng.uniform(0, 2 * np.pi), radius * math.sqrt(rng.random())
    return np.array([r * math.cos(angle), r * math.sin(angle)])


def _far_from(point: np.ndarray, centers: np.ndarray, distance: float) -> bool:
    return len(centers) == 0 or bool((np.linalg.norm(centers[:, :2] - point[:2], axis=1) >= distance).all())


def _plan_windows(scene: VirtualScene, task: _ShardTask, need: dict, rng: np.random.Generator) -> list[tuple]:
    """Windows (kind, centre, object or None, offset) to cut from one scene, within ``need``."""
    size = np.asarray(task.size)
    side = size[0]
    table = {o.instance_id for o in scene.objects if any(p.support == o.instance_id for p in scene.objects)}
    targets = [o for o in scene.objects if o.class_name == task.class_name]
    others = [o for o in scene.objects if o.class_name != task.class_name and o.instance_id not in table]
    target_centers = np.array([o.center for o in targets]).reshape(-1, 3)
    plan = []
    for obj in targets[: need["positive"]]:
        offset = _random_offset(rng, POSITIVE_JITTER * side)
        plan.append(("positive", obj.center + np.r_[offset, 0.0], obj, float(np.linalg.norm(offset)) / side))
    for obj in [others[i] for i in rng.permutation(len(others))][: need["other"]]:
        # As the labeller places its windows: standing on the object's support, and for half of
        # them anywhere over the object, since a window sliding over a blob meets parts of
        # larger objects (a mug's window on a cereal box's corner).
        center = np.r_[obj.center[:2], obj.pose[2, 3] + min(obj.size[2], size[2]) / 2]
        if rng.random() < OTHER_SHIFTED:
            center[:2] += _random_offset(rng, float(np.max(obj.size[:2])) / 2)
        plan.append(("other", center, obj, 0.0))
    for obj in [targets[i] for i in rng.permutation(len(targets))][: need["off_center"]]:
        for _ in range(20):
            distance = rng.uniform(*OFF_CENTER_RANGE) * side
            angle = rng.uniform(0, 2 * np.pi)
            center = obj.center + np.array([distance * math.cos(angle), distance * math.sin(angle), 0.0])
            if _far_from(center, target_centers, OFF_CENTER_RANGE[0] * side):
                plan.append(("off_center", center, obj, distance / side))
                break
    support_z = max((o.pose[2, 3] for o in scene.objects), default=0.0) if scene.kind == "tabletop" else 0.0
    for _ in range(need["background"]):
        for _ in range(20):
            center = np.r_[scene.focus[:2] + _random_offset(rng, scene.radius), support_z + size[2] / 2]
            if _far_from(center, np.array([o.center for o in scene.objects]), OFF_CENTER_RANGE[0] * side):
                plan.append(("background", center, None, 0.0))
                break
    return plan


def _reach(centers: np.ndarray, size: np.ndarray) -> np.ndarray:
    """World box (2, 3) holding every window centred at ``centers`` whatever its yaw."""
    reach = np.linalg.norm(size) / 2
    return np.array([centers.min(axis=0) - reach, centers.max(axis=0) + reach])


def _crop(cloud: PointCloud, region: np.ndarray) -> PointCloud:
    return cloud.select(((cloud.xyz >= region[0]) & (cloud.xyz <= region[1])).all(axis=1))


def _as_scanned(cloud: PointCloud, floor: bool = True) -> PointCloud:
    """The capture's exact face normals replaced by the labeller's estimate from the noisy points.

    ``floor=False`` leaves out the background's points first (a furniture scene's floor), so that
    the normals are estimated without it, as in a scan that has none.

    A real scan has no exact normals: the classifiers must learn the normals the labeller will
    compute (same estimator, neighbours and grid: :data:`~scenelabel.geometry.normals.SCENE_NORMALS_K`,
    :data:`~scenelabel.geometry.normals.SCENE_NORMALS_SPACING`).
    Their signs are set per window by :func:`~scenelabel.geometry.windows.voxelize_window`.
    """
    if not floor:
        cloud = without_floor(cloud)
    return replace(cloud, normals=estimate_normals(cloud.xyz, k=SCENE_NORMALS_K, spacing=SCENE_NORMALS_SPACING))


def _scene_clouds(
    scene: VirtualScene, plan: list[tuple], task: _ShardTask, rng: np.random.Generator, floor: bool = True
) -> list[PointCloud]:
    """The cloud each planned window is cut from: one capture per scene (``floor``: as :func:`_as_scanned`)."""
    region = _reach(np.array([p[1] for p in plan]), np.asarray(task.size))
    fused = capture(scene, stride=task.stride, random_state=rng, region=region, **draw_noise(rng)).cloud
    return [_as_scanned(_crop(fused, region), floor)] * len(plan)


def _window_clouds(
    scene: VirtualScene, plan: list[tuple], task: _ShardTask, rng: np.random.Generator, floor: bool = True
) -> list[PointCloud]:
    """The cloud each planned window is cut from: its own 3-8 views aimed at its centre (``floor``: as
    :func:`_as_scanned`)."""
    clouds = []
    for _, center, _, _ in plan:
        region = _reach(center[None], np.asarray(task.size))
        clouds.append(
            _as_scanned(
                _crop(
                    capture(
                        scene, stride=task.stride, random_state=rng, target=center, region=region, **draw_noise(rng)
                    ).cloud,
                    region,
                ),
                floor,
            )
        )
    return clouds


CAPTURE_MODES: dict[str, Callable[..., list[PointCloud]]] = {"scene": _scene_clouds, "window": _window_clouds}
"""How windows get their points: ``"scene"`` captures each scene once (3-8 views) and cuts
every window from that fused cloud; ``"window"`` captures 3-8 views per window aimed at it
(the paper's per-object sampling, several times slower)."""


def _make_shard(task: _ShardTask) -> dict:
    """Generate, voxelise and write one shard; a complete shard with the same spec is kept."""
    path = Path(task.path)
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as data:
                if json.loads(str(data["meta"]))["spec"] == task.spec:
                    return json.loads(str(data["meta"]))["summary"]
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            pass  # unreadable or foreign: made again
    start = time.perf_counter()
    rng = np.random.default_rng(task.seed)
    kind = scene_kind(task.class_name)
    size = np.asarray(task.size)
    need = {"positive": task.positives, **task.negatives}
    asked = sum(need.values())
    rows: dict[str, list] = {k: [] for k in ("kind", "source", *WINDOW_META)}
    grids: list[VoxelGrid] = []
    scenes = 0
    while sum(need.values()) > 0 and scenes < _MAX_SCENES_PER_WINDOW * asked + 2:
        include = [task.class_name] * int(rng.integers(1, 3))
        scene = make_scene(kind, task.library, rng, include=include)
        scenes += 1
        plan = _plan_windows(scene, task, need, rng)
        if not plan:
            continue
        floor = kind != "furniture" or rng.random() >= FLOORLESS_SHARE
        clouds = CAPTURE_MODES[task.capture_mode](scene, plan, task, rng, floor)
        for (what, center, obj, offset), cloud in zip(plan, clouds):
            box = Box(center, size, rng.uniform(0, 2 * np.pi))
            cloud = _crop(cloud, _reach(center[None], size))  # the exact box test then runs on few points
            if what == "other" and _sees_only_bottom(cloud, center, size, obj):
                continue  # the labeller never counts such a window: no lesson in it
            grid = voxelize_window(cloud, box, resolution=task.resolution, attributes=ATTRIBUTES)
            if len(grid) < MIN_VOXELS or need[what] == 0:
                continue
            inside = grid.point_voxel >= 0
            coverage = _coverage(cloud, inside, obj)
            if what == "positive" and coverage < 0.5:
                continue  # the object is mostly hidden behind others: not a usable positive
            need[what] -= 1
            grids.append(grid)
            rows["kind"].append(what)
            rows["source"].append(
                task.class_name if what == "positive" else (obj.class_name if what == "other" else what)
            )
            rows["center"].append(center)
            rows["yaw"].append(box.yaw)
            rows["offset"].append(offset)
            rows["coverage"].append(coverage)
            rows["instance"].append(0 if obj is None else obj.instance_id)
            rows["object_size"].append(np.full(3, np.nan) if obj is None else obj.size)
            rows["scene"].append(scenes - 1)
            rows["n_points"].append(int(inside.sum()))
    summary = _write_shard(path, task, grids, rows, scenes, time.perf_counter() - start)
    return summary


def _sees_only_bottom(cloud: PointCloud, center: np.ndarray, size: np.ndarray, obj: PlacedObject) -> bool:
    """Whether a window at ``center`` sees only the bottom of ``obj``, by the labeller's rule
    (:func:`~scenelabel.geometry.windows.under_something_taller` on the object's points within
    half a window side of the centre, heights above its support)."""
    mine = cloud.xyz[cloud.fields["instance"] == obj.instance_id]
    offsets = mine[:, :2] - center[:2]
    under = np.einsum("ij,ij->i", offsets, offsets) <= (float(size[0]) / 2) ** 2
    return under_something_taller(mine[under, 2] - obj.pose[2, 3], float(size[2]))


def _coverage(cloud: PointCloud, inside: np.ndarray, obj: PlacedObject | None) -> float:
    """Share of the object's captured points that fall inside the window (1 with no object)."""
    if obj is None:
        return 1.0
    mine = cloud.fields["instance"] == obj.instance_id
    return float((mine & inside).sum() / max(mine.sum(), 1))


def _write_shard(path: Path, task: _ShardTask, grids: list[VoxelGrid], rows: dict, scenes: int, seconds: float) -> dict:
    counts = [len(g) for g in grids]
    offsets = np.zeros(len(grids) + 1, np.int64)
    offsets[1:] = np.cumsum(counts)
    arrays = {
        "offsets": offsets,
        "coords": (np.concatenate([g.coords for g in grids]) if grids else np.zeros((0, 3))).astype(np.uint16),
        "target": np.array([k == "positive" for k in rows["kind"]], np.int8),
        "source_class": np.array(rows["source"], dtype="U32").reshape(-1),
        "center": np.array(rows["center"], np.float64).reshape(-1, 3),
        "yaw": np.array(rows["yaw"], np.float64),
        "offset": np.array(rows["offset"], np.float32),
        "coverage": np.array(rows["coverage"], np.float32),
        "instance": np.array(rows["instance"], np.int32),
        "object_size": np.array(rows["object_size"], np.float32).reshape(-1, 3),
        "scene": np.array(rows["scene"], np.int32),
        "n_points": np.array(rows["n_points"], np.int32),
    }
    for name in ATTRIBUTES:
        width = 3 if name in ("rgb", "normal") else 1
        values = [g.attributes[name] for g in grids if name in g.attributes]
        arrays[f"attr_{name}"] = (np.concatenate(values) if values else np.zeros((0, width))).astype(np.float16)
    kinds = rows["kind"]
    summary = {
        "file": f"{task.class_name}/{path.name}",
        "count": len(grids),
        "positives": kinds.count("positive"),
        "negatives": len(kinds) - kinds.count("positive"),
        "by_source": {s: rows["source"].count(s) for s in sorted(set(rows["source"]))},
        "scenes": scenes,
        "seconds": round(seconds, 3),
    }
    arrays["meta"] = np.array(json.dumps({"spec": task.spec, "summary": summary}))
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            np.savez(handle, **arrays)
    return summary


# --------------------------------------------------------------------------- front door


def generate_samples(
    classes: Sequence[str],
    per_class: int,
    out_dir,
    *,
    library: ModelLibrary | None = None,
    resolution: int = 80,
    negatives_per_positive: float = 1.0,
    seed: int = 0,
    n_jobs: int = 1,
    scheduler: str | None = None,
    shard_size: int = 64,
    capture_mode: str = "scene",
) -> dict:
    """Generate the training windows of each class and write them as shards with a manifest.

    Parameters
    ----------
    classes : sequence of str
        Classes of :data:`~scenelabel.synth.models.CLASSES`.
    per_class : int
        Positive windows per class.
    out_dir : path-like
        Receives ``<class>/shard-NNNNN.npz`` and ``manifest.json``.
    library : ModelLibrary, optional
        Default :meth:`ModelLibrary.builtin`.
    resolution : int, default 80
        Voxels along a window's longest side (section IV: 80 per unit length).
    negatives_per_positive : float, default 1.0
        Negatives per positive, mixed as :data:`NEGATIVE_MIX`.
    seed : int, default 0
        Every shard draws from its own stream of ``(seed, class, shard)``, so the output is the
        same whatever ``n_jobs`` or scheduler, and a resumed run continues it exactly.
    n_jobs, scheduler
        See :func:`scenelabel.parallel.parallel_map`; a scheduler's workers must see ``out_dir``.
    shard_size : int, default 64
        Windows per shard.
    capture_mode : {"scene", "window"}
        See :data:`CAPTURE_MODES`.

    Returns
    -------
    dict
        The manifest, also written to ``out_dir/manifest.json``.

    Notes
    -----
    Each window is seen from the 3-8 views of its scene's capture (``"scene"`` mode) rather
    than from views of its own: the same distribution of view counts, at a fraction of the
    casting. Captures cast every :func:`capture_stride`-th pixel, about one ray per voxel at
    the typical distance, so low resolutions cost little. Positives whose object is more than
    half hidden in the window are dropped; a window with fewer than :data:`MIN_VOXELS`
    occupied voxels too.
    """
    classes = list(dict.fromkeys(classes))
    if not classes:
        raise InvalidInputError("no classes to generate samples for")
    for name in classes:
        scene_kind(name)  # raises for a class without a scene kind
    if per_class < 1 or shard_size < 1 or negatives_per_positive < 0:
        raise InvalidInputError("per_class and shard_size must be >= 1 and negatives_per_positive >= 0")
    if capture_mode not in CAPTURE_MODES:
        raise InvalidInputError(f"unknown capture mode {capture_mode!r}; modes: {', '.join(CAPTURE_MODES)}")
    window_shape(Box(np.zeros(3), np.ones(3)), resolution)  # validates resolution
    library = ModelLibrary.builtin(seed) if library is None else library
    out_dir = Path(out_dir)
    start = time.perf_counter()
    tasks, per_class_info = [], {}
    for name in classes:
        size = window_size(name, library)
        kind = scene_kind(name)
        stride = capture_stride(size, resolution, kind)
        negatives = int(round(per_class * negatives_per_positive))
        n_shards = max(1, math.ceil((per_class + negatives) / shard_size))
        voxel_size, grid_shape = window_shape(Box(np.zeros(3), size), resolution)
        per_class_info[name] = {
            "kind": kind,
            "window_size": size.tolist(),
            "grid_shape": list(grid_shape),
            "voxel_size": voxel_size,
            "stride": stride,
        }
        class_index = CLASSES.index(name)
        for k, (pos, neg) in enumerate(zip(_split(per_class, n_shards), _split(negatives, n_shards))):
            entropy = np.random.SeedSequence([seed, class_index, k]).generate_state(1)[0]
            tasks.append(
                _ShardTask(
                    name,
                    k,
                    pos,
                    _negative_counts(neg),
                    resolution,
                    tuple(size.tolist()),
                    stride,
                    int(entropy),
                    capture_mode,
                    library,
                    str(out_dir / name / f"shard-{k:05d}.npz"),
                )
            )
    results = parallel_map(_make_shard, tasks, n_jobs=n_jobs, scheduler=scheduler, desc="training windows")
    for task, summary in zip(tasks, results):
        info = per_class_info[task.class_name]
        info.setdefault("shards", []).append(summary)
        for key in ("count", "positives", "negatives", "scenes"):
            info[key] = info.get(key, 0) + summary[key]
        by_source = info.setdefault("by_source", {})
        for source, n in summary["by_source"].items():
            by_source[source] = by_source.get(source, 0) + n
    manifest = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "resolution": resolution,
        "seed": seed,
        "negatives_per_positive": negatives_per_positive,
        "attributes": list(ATTRIBUTES),
        "capture_mode": capture_mode,
        "off_center_range": list(OFF_CENTER_RANGE),
        "positive_jitter": POSITIVE_JITTER,
        "negative_mix": NEGATIVE_MIX,
        "other_shifted": OTHER_SHIFTED,
        "classes": _merge_classes(out_dir, resolution, per_class_info),
        "seconds": round(time.perf_counter() - start, 3),
    }
    write_text_atomic(out_dir / "manifest.json", json.dumps(manifest, indent=1))
    return manifest


def _merge_classes(out_dir: Path, resolution: int, classes: dict) -> dict:
    """This run's classes plus those of an earlier manifest in the folder at the same resolution."""
    try:
        old = _read_manifest(out_dir)
    except FormatError:
        return classes
    kept = old["classes"] if old.get("resolution") == resolution and old.get("attributes") == list(ATTRIBUTES) else {}
    return {**{k: v for k, v in kept.items() if k not in classes}, **classes}


def _read_manifest(out_dir: Path) -> dict:
    path = Path(out_dir) / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(path, "no sample manifest here; expected the output folder of generate_samples") from None
    except (OSError, ValueError) as exc:
        raise FormatError(path, f"unreadable sample manifest ({exc})") from None
    if (
        not isinstance(manifest, dict)
        or manifest.get("format") != FORMAT
        or manifest.get("version", 0) > FORMAT_VERSION
    ):
        raise FormatError(path, f"not a {FORMAT} manifest of version <= {FORMAT_VERSION}")
    return manifest


@dataclass
class SampleSet:
    """Training windows loaded from disk.

    Parameters
    ----------
    grids : list of VoxelGrid
        In the window frame (origin ``-window_size / 2``); attributes ``gray``, ``rgb``,
        ``occupancy``, ``normal`` (float32).
    classes : ndarray of str, shape (n,)
        The class whose window each sample is.
    targets : ndarray of int, shape (n,)
        1 for a positive, 0 for a negative.
    source_class : ndarray of str, shape (n,)
        The class of the object the window was centred on (a class, a distractor name),
        ``"off_center"`` or ``"background"``.
    window_sizes : dict of str -> ndarray, shape (3,)
    manifest : dict
    meta : dict of str -> ndarray
        Per window: ``center`` (3,), ``yaw``, ``offset`` (fraction of the side), ``coverage``,
        ``instance``, ``object_size`` (3,: the bounding-box extents of the object it is centred on,
        metres; NaN for none, and in shards of format version 3 and older), ``scene``, ``n_points``.
    """

    grids: list[VoxelGrid]
    classes: np.ndarray
    targets: np.ndarray
    source_class: np.ndarray
    window_sizes: dict[str, np.ndarray]
    manifest: dict
    meta: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.grids)

    @property
    def window_size(self) -> np.ndarray:
        """The window size, shape (3,), metres, of a set of one class."""
        if len(self.window_sizes) != 1:
            raise InvalidInputError(
                f"samples of {len(self.window_sizes)} classes have several window sizes; "
                "use window_sizes or load one class"
            )
        return next(iter(self.window_sizes.values())).copy()

    def select(self, index: np.ndarray) -> "SampleSet":
        """The samples at ``index`` (mask or integer indices)."""
        index = np.arange(len(self))[np.asarray(index)]
        names = set(self.classes[index].tolist())
        return SampleSet(
            [self.grids[i] for i in index],
            self.classes[index],
            self.targets[index],
            self.source_class[index],
            {k: v for k, v in self.window_sizes.items() if k in names},
            self.manifest,
            {k: v[index] for k, v in self.meta.items()},
        )


def load_samples(out_dir, class_name: str | Iterable[str] | None = None) -> SampleSet:
    """Load the windows that :func:`generate_samples` wrote (all classes, or the named ones).

    Raises :class:`~scenelabel.errors.FormatError` naming the file when the manifest or a
    shard is missing, foreign or damaged.
    """
    out_dir = Path(out_dir)
    manifest = _read_manifest(out_dir)
    available = manifest["classes"]
    wanted = (
        list(available) if class_name is None else [class_name] if isinstance(class_name, str) else list(class_name)
    )
    missing = [c for c in wanted if c not in available]
    if missing:
        raise InvalidInputError(f"{out_dir}: no samples of {', '.join(missing)}; it has {', '.join(available)}")
    grids: list[VoxelGrid] = []
    columns: dict[str, list] = {k: [] for k in ("classes", "targets", "source_class", *WINDOW_META)}
    sizes = {}
    for name in wanted:
        info = available[name]
        size = np.asarray(info["window_size"], np.float64)
        sizes[name] = size
        origin, voxel_size, shape = -size / 2, float(info["voxel_size"]), tuple(info["grid_shape"])
        for shard in info["shards"]:
            path = out_dir / shard["file"]
            try:
                with np.load(path, allow_pickle=False) as data:
                    arrays = {k: data[k] for k in data.files}
            except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
                raise FormatError(path, f"unreadable sample shard ({exc})") from None
            if len(arrays.get("target", ())) != shard["count"] or "offsets" not in arrays:
                raise FormatError(
                    path, f"shard holds {len(arrays.get('target', ()))} windows, the manifest says {shard['count']}"
                )
            bounds = arrays["offsets"]
            coords = arrays["coords"].astype(np.int32)
            attrs = {a: arrays[f"attr_{a}"].astype(np.float32) for a in ATTRIBUTES if f"attr_{a}" in arrays}
            for i in range(len(bounds) - 1):
                s = slice(bounds[i], bounds[i + 1])
                grids.append(VoxelGrid(origin, voxel_size, shape, coords[s], {a: v[s] for a, v in attrs.items()}))
            n = len(bounds) - 1
            columns["classes"].append(np.full(n, name, dtype=object))
            columns["targets"].append(arrays["target"].astype(np.int64))
            columns["source_class"].append(arrays["source_class"].astype(object))
            for key in ("center", "yaw", "offset", "coverage", "instance", "scene", "n_points"):
                columns[key].append(arrays[key])
            columns["object_size"].append(arrays.get("object_size", np.full((n, 3), np.nan, np.float32)))
    joined = {k: np.concatenate(v) if v else np.zeros(0) for k, v in columns.items()}
    return SampleSet(
        grids,
        joined["classes"].astype(str),
        joined["targets"].astype(np.int64),
        joined["source_class"].astype(str),
        sizes,
        manifest,
        {k: joined[k] for k in WINDOW_META},
    )
