"""One front door for point-cloud files: the reader or writer is chosen by the file suffix.

``.pcd`` (:mod:`scenelabel.io.pcd`), ``.ply`` (:mod:`scenelabel.io.ply`) and plain text
``.xyz`` / ``.txt`` / ``.pts``: whitespace-separated columns ``x y z``, ``x y z intensity``,
``x y z r g b`` or ``x y z intensity r g b`` (colours 0-255); a first line holding just the point
count (the Leica ``.pts`` form) is skipped.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Callable

import numpy as np

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io._limits import existing_file
from scenelabel.io.atomic import write_text_atomic
from scenelabel.io.pcd import read_pcd, write_pcd
from scenelabel.io.ply import read_ply, require_finite, write_ply
from scenelabel.types import PointCloud, as_point_cloud

_TEXT_SUFFIXES = (".xyz", ".txt", ".pts")


def _data_lines(text: str) -> list[str]:
    """The lines of a text point file that may hold values: not blank, not a ``#`` comment."""
    return [line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]


def _read_text(path: Path) -> PointCloud:
    try:
        text = path.read_text(encoding="ascii")
    except UnicodeDecodeError:
        raise FormatError(path, "not a text point file: it holds non-text bytes") from None
    lines = _data_lines(text)
    if lines and len(lines[0].split()) == 1 and lines[0].strip().isdigit():
        lines = lines[1:]  # Leica .pts: the first line is the point count
    if not lines:
        raise FormatError(path, "empty cloud: the file holds no points")
    width = len(lines[0].split())
    if width not in (3, 4, 6, 7):
        raise FormatError(path, f"rows hold {width} values; expected x y z [intensity] [r g b] (3, 4, 6 or 7)")
    try:
        values = np.array(" ".join(lines).split(), dtype=np.float64)
    except ValueError:
        raise FormatError(path, "a value is not a number") from None
    if values.size != len(lines) * width:
        raise FormatError(path, f"rows do not all hold {width} values")
    table = values.reshape(len(lines), width)
    xyz = table[:, :3]
    if not np.isfinite(xyz).all():
        raise FormatError(path, f"{int((~np.isfinite(xyz)).any(axis=1).sum())} points have NaN or infinite coordinates")
    fields = {"intensity": table[:, 3].astype(np.float32)} if width in (4, 7) else {}
    rgb = None
    if width >= 6:
        rgb = table[:, -3:]
        if not ((rgb >= 0) & (rgb <= 255)).all():
            raise FormatError(path, "colours must lie in 0..255")
    return PointCloud(xyz=xyz, rgb=rgb, fields=fields)


def _write_text(path: Path, cloud: PointCloud) -> None:
    if len(cloud) == 0:
        raise InvalidInputError("cannot write an empty cloud")
    require_finite(cloud, "text point")
    precision = "%.9g" if cloud.xyz.dtype == np.float32 else "%.17g"
    columns, formats = [cloud.xyz.astype(np.float64)], [precision] * 3
    if cloud.rgb is not None:
        columns.append(cloud.rgb.astype(np.float64))
        formats += ["%d"] * 3
    buffer = io.StringIO()
    np.savetxt(buffer, np.concatenate(columns, axis=1), fmt=formats)
    write_text_atomic(path, buffer.getvalue())


_READERS: dict[str, Callable[..., PointCloud]] = {".pcd": read_pcd, ".ply": read_ply}
_WRITERS: dict[str, Callable[..., None]] = {".pcd": write_pcd, ".ply": write_ply}
for _suffix in _TEXT_SUFFIXES:
    _READERS[_suffix] = _read_text
    _WRITERS[_suffix] = _write_text

SUFFIXES = tuple(_READERS)
# A text file is sniffed for points on this many of its first bytes.
_SNIFF_BYTES = 4096


def holds_points(path: str | os.PathLike) -> bool:
    """Whether a file of a cloud suffix, met in a folder, is meant as a cloud: every PCD and PLY
    is; a text file is unless its first data line holds words (a folder's ``README.txt`` or notes
    beside the scans). An empty one counts, for its reader to say what is wrong with it.
    """
    path = Path(path)
    if path.suffix.lower() not in _TEXT_SUFFIXES:
        return path.suffix.lower() in SUFFIXES
    with open(path, "rb") as handle:
        head = handle.read(_SNIFF_BYTES).decode("ascii", errors="replace")
    lines = _data_lines(head)
    if not lines:
        return True
    try:
        np.array(lines[0].split(), dtype=np.float64)
    except ValueError:
        return False
    return True


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in _READERS:
        raise FormatError(
            path, f"unknown point-cloud suffix {path.suffix or '(none)'!r}; expected one of {', '.join(SUFFIXES)}"
        )
    return suffix


def check_cloud_path(path: str | os.PathLike) -> Path:
    """``path`` as a Path when it names a file of a point-cloud suffix :func:`read_cloud` reads.

    Raises
    ------
    FormatError
        For a directory, an unknown suffix or a missing file: what can be told without reading.
    """
    path = Path(path)
    if not path.is_dir():  # a folder is told as one, whatever its name
        _suffix(path)
    return existing_file(path, "a point-cloud file")


def read_cloud(path: str | os.PathLike, *, keep_nan: bool = True, **kw) -> PointCloud:
    """Read a point cloud, choosing the reader by suffix (.pcd, .ply, .xyz, .txt, .pts).

    Parameters
    ----------
    path : path-like
    keep_nan : bool, default True
        Keep points with NaN coordinates (only PCD files may hold them).
    **kw
        Passed to the format's reader.

    Returns
    -------
    PointCloud
        ``.to_array()`` and ``.to_open3d()`` give it as a plain array or an Open3D cloud.

    Raises
    ------
    FormatError
        Unknown suffix, missing file, a directory, an empty cloud, or a malformed file.
    """
    path = check_cloud_path(path)
    suffix = path.suffix.lower()
    if suffix == ".pcd":
        return read_pcd(path, keep_nan=keep_nan, **kw)
    return _READERS[suffix](path, **kw)


def write_cloud(path: str | os.PathLike, cloud: PointCloud, **kw) -> None:
    """Write a point cloud atomically, choosing the writer by suffix.

    Parameters
    ----------
    path : path-like
    cloud : PointCloud, (N, 3) or (N, 6) array, or open3d.geometry.PointCloud
        See :func:`scenelabel.types.as_point_cloud`.
    **kw
        Passed to the writer: ``data=`` for PCD, ``labels=`` / ``binary=`` for PLY.
    """
    cloud = as_point_cloud(cloud)
    path = Path(path)
    if path.is_dir():
        raise FormatError(path, "is a directory, expected a file name to write")
    _WRITERS[_suffix(path)](path, cloud, **kw)
