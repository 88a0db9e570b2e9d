"""The Cornell stitched indoor clouds of Koppula et al. (NIPS 2011) as segment datasets.

Each stitched scene is a PCD with the fields ``x y z rgb cameraIndex distance segment label``.
``label`` holds raw label ids: the 1-based line numbers of ``labels.txt`` (129 names), 0 for an
unlabelled segment. The authors' label maps (``office_labelmap.txt``, ``home_labelmap.txt``:
"raw_id class" lines) reduce them to 17 office or 17 home classes; like the segment paper we map
every other raw label to class 0, "everything else", and skip unlabelled segments.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io.segments import SegmentDataset, cloud_files, collect_segments, common_root, point_field

SETTINGS = ("office", "home")
EVERYTHING_ELSE = "everything else"


def _find(labelmap_dir: Path, name: str) -> Path:
    """A label-map file in the folder itself or in the layout of the authors' repository."""
    for candidate in (labelmap_dir / name, *labelmap_dir.glob(f"*/{name}")):
        if candidate.is_file():
            return candidate
    raise InvalidInputError(f"{labelmap_dir}: no {name} (expected the Cornell label-map folder)")


def read_raw_label_names(labelmap_dir: str | os.PathLike) -> dict[int, str]:
    """Raw label id -> name, from ``labels.txt`` (id = 1-based line number)."""
    path = _find(Path(labelmap_dir), "labels.txt")
    lines = [line.strip() for line in path.read_text(encoding="utf-8").splitlines()]
    if not any(lines):
        raise FormatError(path, "holds no label names")
    return {i + 1: name for i, name in enumerate(lines) if name}


def read_label_map(labelmap_dir: str | os.PathLike, setting: str = "office") -> tuple[dict[int, int], list[str]]:
    """The raw-label -> class map of one setting and the class names.

    Parameters
    ----------
    labelmap_dir : path-like
        The Cornell label-map folder (``labels.txt`` and ``<setting>_labelmap.txt``, directly or
        in sub-folders as in the authors' repository).
    setting : {"office", "home"}

    Returns
    -------
    mapping : dict of int -> int
        Raw label id -> class id in 1..17.
    names : list of str
        18 names: ``"everything else"`` (class 0), then each class named after the lowest raw
        label mapped to it (``wall`` for wall + window, ``book`` for book + books).
    """
    if setting not in SETTINGS:
        raise InvalidInputError(f"unknown Cornell setting {setting!r}; known: {', '.join(SETTINGS)}")
    raw_names = read_raw_label_names(labelmap_dir)
    path = _find(Path(labelmap_dir), f"{setting}_labelmap.txt")
    mapping: dict[int, int] = {}
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 2 or not all(p.isdigit() for p in parts):
            raise FormatError(path, f"line {number}: expected 'raw_label_id class_index', got {line!r}")
        raw, cls = int(parts[0]), int(parts[1])
        if raw not in raw_names:
            raise FormatError(path, f"line {number}: raw label {raw} is not in labels.txt")
        mapping[raw] = cls
    n_classes = max(mapping.values())
    if sorted(set(mapping.values())) != list(range(1, n_classes + 1)):
        raise FormatError(path, "class indices must run 1..K without gaps")
    names = [EVERYTHING_ELSE] + [
        raw_names[min(r for r, c in mapping.items() if c == k)] for k in range(1, n_classes + 1)
    ]
    return mapping, names


def load_cornell(
    paths: str | os.PathLike | Iterable[str | os.PathLike],
    labelmap_dir: str | os.PathLike,
    setting: str = "office",
    *,
    min_points: int = 1,
) -> SegmentDataset:
    """Labelled segments of Cornell stitched scenes, in the 17 + 1 classes of a setting.

    Parameters
    ----------
    paths : path-like or iterable of path-like
        Stitched-scene PCDs, or folders of them; each file is a scene.
    labelmap_dir : path-like
        See :func:`read_label_map`.
    setting : {"office", "home"}
        Which of the two data sets (and label maps); they are evaluated separately.
    min_points : int, default 1
        Smaller segments are skipped; the paper keeps every labelled segment.

    Returns
    -------
    SegmentDataset
        Classes ``"everything else"`` (0) and the setting's 17; segments whose raw label is 0
        (unlabelled, mostly segmentation noise per the paper) are left out.
    """
    mapping, names = read_label_map(labelmap_dir, setting)
    lookup = np.zeros(max(mapping) + 1, dtype=np.int64)
    for raw, cls in mapping.items():
        lookup[raw] = cls

    def labeller(cloud, path):
        raw = point_field(cloud, "label", path)
        if raw.min(initial=0) < 0:
            raise FormatError(path, "has negative raw label ids")
        classes = np.zeros_like(raw)  # every raw label outside the map: "everything else"
        known = raw < len(lookup)
        classes[known] = lookup[raw[known]]
        classes[raw == 0] = -1  # unlabelled segments are skipped
        return point_field(cloud, "segment", path), classes

    segments, bounds = collect_segments(cloud_files(paths), labeller, root=common_root(paths), min_points=min_points)
    if not segments:
        raise InvalidInputError(f"no labelled segment in the Cornell clouds {paths}")
    return SegmentDataset(segments, names, bounds, name=f"cornell-{setting}", background=0, paper=setting)
