"""Descriptions of point-cloud and mesh files: format, fields, counts, bounds and label
histograms, as plain JSON-ready dictionaries (what ``scenelabel info`` prints)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from scenelabel.errors import FormatError
from scenelabel.io.clouds import SUFFIXES, read_cloud
from scenelabel.io.mesh import MESH_SUFFIXES, load_mesh
from scenelabel.io.pcd import read_pcd_header
from scenelabel.io.ply import PLY_TYPES, read_ply_header
from scenelabel.types import PointCloud

__all__ = ["cloud_info", "file_info"]

_HISTOGRAM_FIELDS = ("label", "segment", "instance")
_HISTOGRAM_TOP = 20
_TYPE_CODES = {"i": "I", "u": "U", "f": "F", "b": "U"}


def _histogram(values: np.ndarray) -> dict:
    ids, counts = np.unique(values.reshape(-1), return_counts=True)
    order = np.argsort(-counts, kind="stable")[:_HISTOGRAM_TOP]
    return {
        "distinct": int(len(ids)),
        "top": [[ids[i].item(), int(counts[i])] for i in order],
        "more": int(max(0, len(ids) - _HISTOGRAM_TOP)),
    }


def _bounds(xyz: np.ndarray) -> list[list[float]] | None:
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.any():
        return None
    return [xyz[finite].min(axis=0).astype(float).tolist(), xyz[finite].max(axis=0).astype(float).tolist()]


def _file_fields(path: Path, cloud: PointCloud) -> tuple[str, list[dict]]:
    """The format line and the fields as the file declares them."""
    suffix = path.suffix.lower()
    if suffix == ".pcd":
        header = read_pcd_header(path)
        fields = [
            {"name": n, "type": f"{t}{s}", "count": c}
            for n, t, s, c in zip(header.fields, header.types, header.sizes, header.counts)
        ]
        return f"PCD (DATA {header.data}, VERSION {header.version})", fields
    if suffix == ".ply":  # the header only: read_cloud has read and checked the data
        header = read_ply_header(path)
        types = [
            (p.name, np.dtype(PLY_TYPES[p.type])) for p in header.element("vertex").properties if p.length_type is None
        ]
        fields = [{"name": n, "type": f"{_TYPE_CODES[t.kind]}{t.itemsize}", "count": 1} for n, t in types]
        return f"PLY ({header.format})", fields
    names = (
        ["x", "y", "z"]
        + (["intensity"] if "intensity" in cloud.fields else [])
        + (["r", "g", "b"] if cloud.rgb is not None else [])
    )
    return "text columns", [{"name": n, "type": "text", "count": 1} for n in names]


def cloud_info(path: str | os.PathLike) -> dict:
    """A JSON-ready description of a point-cloud file (what ``scenelabel info`` reports).

    Returns
    -------
    dict
        ``file``, ``kind``, ``format``, ``points``, ``organized`` ([width, height] or None),
        ``fields`` (name, type and count as the file declares them), ``nan_points``, ``bounds``
        of the finite points (or None), ``histograms`` of the integer ``label`` / ``segment`` /
        ``instance`` fields and, for a PLY with faces, ``mesh``.
    """
    path = Path(path)
    cloud = read_cloud(path)
    format_name, fields = _file_fields(path, cloud)
    info = {
        "file": str(path),
        "kind": "point cloud",
        "format": format_name,
        "points": len(cloud),
        "organized": [cloud.width, cloud.height] if cloud.is_organized else None,
        "fields": fields,
        "nan_points": int((~cloud.finite_mask()).sum()),
        "bounds": _bounds(cloud.xyz),
        "histograms": {
            n: _histogram(cloud.fields[n])
            for n in _HISTOGRAM_FIELDS
            if n in cloud.fields and cloud.fields[n].dtype.kind in "iu"
        },
    }
    if path.suffix.lower() == ".ply" and getattr(read_ply_header(path).element("face"), "count", 0):
        info["mesh"] = _mesh_summary(path)
    return info


def _mesh_summary(path: Path) -> dict:
    mesh = load_mesh(path)
    return {
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "area": float(mesh.area),
        "watertight": bool(mesh.is_watertight),
        "bounds": mesh.bounds.astype(float).tolist(),
    }


def file_info(path: str | os.PathLike) -> dict:
    """:func:`cloud_info` for a point-cloud file, vertices, faces, area and bounds for a mesh
    file, chosen by suffix; an unknown suffix raises FormatError."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in SUFFIXES:
        return cloud_info(path)
    if suffix in MESH_SUFFIXES:
        return {"file": str(path), "kind": "mesh", "format": suffix[1:].upper(), **_mesh_summary(path)}
    raise FormatError(
        path, f"unknown suffix {path.suffix or '(none)'!r}; expected one of {', '.join(SUFFIXES + MESH_SUFFIXES[:-1])}"
    )
