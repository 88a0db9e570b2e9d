"""Segment datasets: labelled segments of scene clouds and their loaders.

A segment is the set of points of a labelled cloud that share a segment id; each segment gets
one class. Loaders here read any labelled segmented cloud (``load_generic``), the mOSD tabletop
scenes (``load_mosd``) and synthetic scenes with instance and class labels (``load_synthetic``);
the Cornell stitched clouds are in :mod:`scenelabel.io.cornell`. :func:`load_segment_dataset`
reads any of them by kind name. The cross-validation splits are in :mod:`scenelabel.eval.folds`.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.types import PointCloud

# Cloud files the loaders pick up in a folder.
CLOUD_SUFFIXES = (".pcd", ".ply")


@dataclass
class Segment:
    """One labelled segment.

    Attributes
    ----------
    points : ndarray, shape (n, 3), float64
        Coordinates in metres, in the scene's frame.
    rgb : ndarray, shape (n, 3), uint8
        Colours (zeros when the cloud has none).
    label : int
        Class id, an index into the dataset's ``class_names``.
    scene : str
        The scene the segment comes from.
    segment_id : int
        Its id within the scene (the file's segment or instance value).
    """

    points: np.ndarray
    rgb: np.ndarray
    label: int
    scene: str
    segment_id: int

    def __len__(self) -> int:
        return len(self.points)


@dataclass
class SegmentDataset:
    """Labelled segments of one or more scenes.

    Attributes
    ----------
    segments : list of Segment
    class_names : list of str
        Class id -> name.
    bounds : dict of str -> ndarray, shape (2, 3)
        Axis-aligned bounds of every scene's finite points (for the context features).
    name : str
        What the data is (``"cornell-office"``, ``"mosd"``, ...).
    background : int or None
        The "everything else" class id where the data has one (Cornell's 0).
    paper : str or None
        Key of the paper figures to print beside results (``"office"``, ``"home"``).
    """

    segments: list[Segment]
    class_names: list[str]
    bounds: dict[str, np.ndarray]
    name: str = ""
    background: int | None = None
    paper: str | None = None
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.segments)

    @property
    def labels(self) -> np.ndarray:
        """Class id of every segment, shape (S,), int64."""
        return np.array([s.label for s in self.segments], dtype=np.int64)

    @property
    def scenes(self) -> np.ndarray:
        """Scene of every segment, shape (S,), str."""
        return np.array([s.scene for s in self.segments])

    def class_counts(self) -> np.ndarray:
        """Segments per class, shape (C,)."""
        return np.bincount(self.labels, minlength=len(self.class_names))

    def subset(self, index: Sequence[int]) -> "SegmentDataset":
        """The segments at ``index`` (classes and scene bounds kept)."""
        return SegmentDataset(
            [self.segments[i] for i in index],
            list(self.class_names),
            dict(self.bounds),
            self.name,
            self.background,
            self.paper,
            dict(self.info),
        )

    def summary(self) -> str:
        """One line: segments, scenes and the segments per class."""
        counts = ", ".join(f"{c} {n}" for n, c in zip(self.class_names, self.class_counts()) if c)
        return f"{self.name or 'dataset'}: {len(self)} segments in {len(self.bounds)} scenes ({counts})"


def scene_bounds(xyz: np.ndarray) -> np.ndarray:
    """The axis-aligned bounds of a scene's finite points.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3)
        Scene points in metres (NaN rows are ignored).

    Returns
    -------
    ndarray, shape (2, 3), float64
        Minimum corner, then maximum corner.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.any():
        raise InvalidInputError("a scene needs at least one finite point for its bounds")
    return np.stack([xyz[finite].min(axis=0), xyz[finite].max(axis=0)])


def cloud_files(paths: str | os.PathLike | Iterable[str | os.PathLike], *, recursive: bool = True) -> list[Path]:
    """The cloud files named by ``paths``: files as given, folders searched for ``.pcd``/``.ply``.

    Raises
    ------
    InvalidInputError
        A path does not exist, or nothing readable was found.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    found: list[Path] = []
    for path in map(Path, paths):
        if path.is_dir():
            pattern = "**/*" if recursive else "*"
            found.extend(sorted(p for p in path.glob(pattern) if p.suffix.lower() in CLOUD_SUFFIXES and p.is_file()))
        elif path.is_file():
            found.append(path)
        else:
            raise InvalidInputError(f"{path}: no such file or folder")
    if not found:
        raise InvalidInputError(f"no .pcd or .ply clouds found in {', '.join(map(str, paths))}")
    return found


def _read(path: Path) -> PointCloud:
    from scenelabel.io.clouds import read_cloud

    return read_cloud(path, keep_nan=False)


def point_field(cloud: PointCloud, name: str, path: str | os.PathLike) -> np.ndarray:
    """A per-point integer field (first component), int64; FormatError naming the file if absent."""
    if name not in cloud.fields:
        have = ", ".join(cloud.fields) or "none"
        raise FormatError(path, f"has no per-point {name!r} field (fields: {have})")
    values = np.asarray(cloud.fields[name]).reshape(len(cloud), -1)[:, 0]
    if values.dtype.kind == "f":
        if not np.all(np.isfinite(values)) or not np.all(values == np.round(values)):
            raise FormatError(path, f"field {name!r} must hold integer ids")
    return values.astype(np.int64)


def segments_from_cloud(
    cloud: PointCloud,
    *,
    scene: str,
    segment_ids: np.ndarray,
    class_ids: np.ndarray,
    min_points: int = 10,
) -> list[Segment]:
    """Group a cloud's points into labelled segments.

    Parameters
    ----------
    cloud : PointCloud
        Finite points of one scene.
    scene : str
    segment_ids : ndarray, shape (N,), int
        Segment of every point; segments with a negative id are skipped.
    class_ids : ndarray, shape (N,), int
        Class of every point; a segment takes the class most of its points have, and a segment
        whose class is negative (unlabelled, ignored) is skipped.
    min_points : int, default 10
        Smaller segments are skipped (too few points for shape features).

    Returns
    -------
    list of Segment
        In increasing segment id.
    """
    keep = segment_ids >= 0
    order = np.argsort(segment_ids[keep], kind="stable")
    index = np.flatnonzero(keep)[order]
    ids = segment_ids[index]
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]]) if len(ids) else np.zeros(0, int)
    ends = np.r_[starts[1:], len(ids)]
    rgb = cloud.rgb if cloud.rgb is not None else np.zeros((len(cloud), 3), np.uint8)
    out = []
    for start, end in zip(starts, ends):
        if end - start < min_points:
            continue
        members = index[start:end]
        values, counts = np.unique(class_ids[members], return_counts=True)
        label = int(values[np.argmax(counts)])
        if label < 0:
            continue
        out.append(Segment(cloud.xyz[members].astype(np.float64), rgb[members].copy(), label, scene, int(ids[start])))
    return out


def _compact(datasets_labels: Sequence[int], names: Mapping[int, str] | None) -> tuple[dict[int, int], list[str]]:
    """Map the raw label values present to class ids 0..C-1 (in increasing value) with names."""
    values = sorted(set(int(v) for v in datasets_labels))
    names = names or {}
    return {v: i for i, v in enumerate(values)}, [names.get(v, f"label {v}") for v in values]


def _scene_name(path: Path, root: Path | None) -> str:
    if root is not None:
        try:
            return str(path.relative_to(root).with_suffix(""))
        except ValueError:
            pass
    return path.stem


def collect_segments(
    files: Sequence[Path],
    labeller: Callable[[PointCloud, Path], tuple[np.ndarray, np.ndarray]],
    *,
    root: Path | None = None,
    min_points: int = 10,
) -> tuple[list[Segment], dict[str, np.ndarray]]:
    """Read scene clouds and cut them into labelled segments.

    Parameters
    ----------
    files : sequence of Path
        One scene per file (NaN points dropped on reading).
    labeller : callable
        ``labeller(cloud, path) -> (segment_ids, class_ids)``, two (N,) int arrays; negative
        values mean "no segment" / "unlabelled, skip" (see :func:`segments_from_cloud`).
    root : Path, optional
        Scene names are the file paths relative to it (default: the file stems).
    min_points : int, default 10

    Returns
    -------
    segments : list of Segment
    bounds : dict of str -> ndarray, shape (2, 3)
        Every scene's bounds over all its finite points, labelled or not.
    """
    segments: list[Segment] = []
    bounds: dict[str, np.ndarray] = {}
    for path in files:
        cloud = _read(path)
        scene = _scene_name(path, root)
        segment_ids, class_ids = labeller(cloud, path)
        segments.extend(
            segments_from_cloud(cloud, scene=scene, segment_ids=segment_ids, class_ids=class_ids, min_points=min_points)
        )
        bounds[scene] = scene_bounds(cloud.xyz)
    return segments, bounds


def _load_labelled(
    files: Sequence[Path],
    *,
    segment_field: str,
    label_field: str,
    names: Mapping[int, str] | None,
    ignore_label: int | None,
    min_points: int,
    name: str,
    root: Path | None,
) -> SegmentDataset:
    def labeller(cloud: PointCloud, path: Path) -> tuple[np.ndarray, np.ndarray]:
        labels = point_field(cloud, label_field, path)
        if ignore_label is not None:
            labels = np.where(labels == ignore_label, -1, labels)
        return point_field(cloud, segment_field, path), np.where(labels < 0, -1, labels)

    segments, bounds = collect_segments(files, labeller, root=root, min_points=min_points)
    if not segments:
        raise InvalidInputError(f"no labelled segment of at least {min_points} points in {len(files)} cloud(s)")
    mapping, class_names = _compact([s.label for s in segments], names)
    for s in segments:
        s.label = mapping[s.label]
    return SegmentDataset(segments, class_names, bounds, name=name)


def common_root(paths) -> Path | None:
    """The folder scene names are relative to: ``paths`` itself when it is one folder."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    return paths[0] if len(paths) == 1 and paths[0].is_dir() else None


def load_generic(
    paths: str | os.PathLike | Iterable[str | os.PathLike],
    *,
    segment_field: str = "segment",
    label_field: str = "label",
    names: Mapping[int, str] | None = None,
    ignore_label: int | None = None,
    min_points: int = 10,
) -> SegmentDataset:
    """Segments of any labelled segmented PCD/PLY clouds.

    Parameters
    ----------
    paths : path-like or iterable of path-like
        Cloud files, or folders searched recursively for ``.pcd``/``.ply``. Each file is one
        scene. A folder of per-segment files (one segment per file) works too: give every file
        the same segment value and each file is one segment of its own scene.
    segment_field, label_field : str
        The per-point fields holding the segment id and the class label.
    names : mapping of int -> str, optional
        Names of the raw label values (default ``"label <value>"``).
    ignore_label : int, optional
        A label value meaning "unlabelled"; its segments are skipped. Negative labels always are.
    min_points : int, default 10

    Returns
    -------
    SegmentDataset
        Class ids are the raw label values present, renumbered 0..C-1 in increasing order.
    """
    files = cloud_files(paths)
    return _load_labelled(
        files,
        segment_field=segment_field,
        label_field=label_field,
        names=names,
        ignore_label=ignore_label,
        min_points=min_points,
        name="generic",
        root=common_root(paths),
    )


def _sidecar_names(files: Sequence[Path]) -> dict[int, str] | None:
    """Class names from the label set stored beside the clouds, if any.

    ``labels.json`` (a ``LabelSet.to_dict()``) or ``scene.json`` with it under ``"labels"`` (as
    ``scenelabel synth scenes`` writes), in the clouds' folders; the first found wins.
    """
    for folder in dict.fromkeys(p.parent for p in files):
        for name, key in (("labels.json", None), ("scene.json", "labels")):
            sidecar = folder / name
            if not sidecar.is_file():
                continue
            try:
                data = json.loads(sidecar.read_text(encoding="utf-8"))
                data = data[key] if key else data
                return {i: str(n) for i, n in enumerate(data["names"])}
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise FormatError(sidecar, f"holds no label set with a 'names' list ({exc})") from None
    return None


def load_synthetic(
    paths: str | os.PathLike | Iterable[str | os.PathLike],
    *,
    names: Mapping[int, str] | None = None,
    min_points: int = 10,
) -> SegmentDataset:
    """Segments of synthetic scenes: every object instance is a segment, its class the ``label``.

    Parameters
    ----------
    paths : path-like or iterable of path-like
        Labelled PLY/PCD scenes with per-point ``label`` (class id) and ``instance`` fields, or
        folders of them.
    names : mapping of int -> str, optional
        Class names by label id. By default they come from the label set beside the clouds
        (``labels.json``, or the ``"labels"`` of the ``scene.json`` that ``scenelabel synth
        scenes`` writes), else ``"label <id>"``.
    min_points : int, default 10
    """
    files = cloud_files(paths)
    names = names if names is not None else _sidecar_names(files)
    return _load_labelled(
        files,
        segment_field="instance",
        label_field="label",
        names=names,
        ignore_label=None,
        min_points=min_points,
        name="synthetic",
        root=common_root(paths),
    )


# mOSD sub-categories by scene number (its README): learn 0-16 boxes, 17-24 stacked boxes,
# 25-32 occluded objects, 33-44 cylindric objects; test 0-15 boxes, 16-23 stacked boxes,
# 24-30 occluded, 31-42 cylindric, 43-54 mixed, 55-65 complex.
MOSD_CATEGORIES: dict[str, list[tuple[int, int, str]]] = {
    "learn": [(0, 16, "boxes"), (17, 24, "stacked boxes"), (25, 32, "occluded objects"), (33, 44, "cylindric objects")],
    "test": [
        (0, 15, "boxes"),
        (16, 23, "stacked boxes"),
        (24, 30, "occluded objects"),
        (31, 42, "cylindric objects"),
        (43, 54, "mixed objects"),
        (55, 65, "complex scene"),
    ],
}

# What the objects of each sub-category are, for the shape task.
_MOSD_SHAPE = {"boxes": "box", "stacked boxes": "box", "cylindric objects": "cylinder"}

MOSD_TASKS = {"table-object": ["table", "object"], "shape": ["table", "box", "cylinder"]}


def mosd_category(path: str | os.PathLike) -> str | None:
    """The mOSD sub-category of a scene file named ``learnN.pcd`` or ``testN.pcd`` (None if unknown)."""
    match = re.fullmatch(r"(learn|test)(\d+)", Path(path).stem)
    if not match:
        return None
    number = int(match.group(2))
    return next((c for lo, hi, c in MOSD_CATEGORIES[match.group(1)] if lo <= number <= hi), None)


def load_mosd(root: str | os.PathLike, *, task: str = "table-object", min_points: int = 10) -> SegmentDataset:
    """Segments of the mOSD tabletop scenes (Kinect, per-point segment labels).

    Parameters
    ----------
    root : path-like
        The mOSD folder (``learn/`` and ``test/`` with ``learnN.pcd`` / ``testN.pcd``), a
        sub-folder, or one file.
    task : {"table-object", "shape"}, default "table-object"
        ``"table-object"``: every segment is "table" (labels 1-9) or "object" (20 and above).
        ``"shape"``: "table", "box" or "cylinder", the object class taken from the scene's
        sub-category (boxes and stacked boxes: box; cylindric objects: cylinder); objects of
        scenes whose sub-category names no shape (occluded, mixed, complex) are left out.
    min_points : int, default 10

    Notes
    -----
    Every mOSD label value is one segment: the table's parts 1..9 and each object part (20-29
    the first object, 30-39 the second, ...) separately, since disjoint parts are separate
    segments in the modified annotation. Label 0 marks invalid (NaN) points.
    """
    if task not in MOSD_TASKS:
        raise InvalidInputError(f"unknown mOSD task {task!r}; known: {', '.join(MOSD_TASKS)}")
    root = Path(root)
    files = cloud_files(root)
    base = root if root.is_dir() else None
    class_names = MOSD_TASKS[task]

    def labeller(cloud: PointCloud, path: Path) -> tuple[np.ndarray, np.ndarray]:
        raw = point_field(cloud, "label", path)
        if task == "table-object":
            object_class = 1
        else:
            shape = _MOSD_SHAPE.get(mosd_category(path))
            object_class = class_names.index(shape) if shape else -1
        classes = np.where(raw >= 20, object_class, np.where(raw >= 1, 0, -1))
        return np.where(raw > 0, raw, -1), classes

    segments, bounds = collect_segments(files, labeller, root=base, min_points=min_points)
    if not segments:
        raise InvalidInputError(f"{root}: no mOSD segment of at least {min_points} points")
    return SegmentDataset(
        segments,
        list(class_names),
        bounds,
        name=f"mosd ({task})",
        info={"categories": {_scene_name(p, base): mosd_category(p) for p in files}},
    )


def _load_cornell(paths, *, setting="office", labelmaps=None, min_points=1, **_):
    from scenelabel.io.cornell import load_cornell  # the Cornell reader builds on this module

    if labelmaps is None:
        raise InvalidInputError(
            "the Cornell data needs its label maps: give the folder with labels.txt and "
            "office_labelmap.txt / home_labelmap.txt (--labelmaps)"
        )
    return load_cornell(paths, labelmaps, setting, min_points=min_points)


def _load_mosd(paths, *, mosd_task="table-object", min_points=10, **_):
    if len(paths) != 1:
        raise InvalidInputError("the mOSD loader takes one folder or file")
    return load_mosd(paths[0], task=mosd_task, min_points=min_points)


def _load_generic(paths, *, segment_field="segment", label_field="label", min_points=10, **_):
    return load_generic(paths, segment_field=segment_field, label_field=label_field, min_points=min_points)


def _load_synthetic(paths, *, min_points=10, **_):
    return load_synthetic(paths, min_points=min_points)


# Segment datasets by kind; each takes the paths and the options that concern it.
DATASETS: dict[str, Callable[..., SegmentDataset]] = {
    "cornell": _load_cornell,
    "mosd": _load_mosd,
    "generic": _load_generic,
    "synthetic": _load_synthetic,
}


def load_segment_dataset(kind: str, paths: Sequence[str], **options) -> SegmentDataset:
    """Load a segment dataset of a kind in :data:`DATASETS` (options: ``setting``, ``labelmaps``,
    ``mosd_task``, ``segment_field``, ``label_field``, ``min_points``; each loader takes its own)."""
    if kind not in DATASETS:
        raise InvalidInputError(f"unknown dataset kind {kind!r}; known: {', '.join(DATASETS)}")
    options = {name: value for name, value in options.items() if value is not None}
    return DATASETS[kind](list(paths), **options)
