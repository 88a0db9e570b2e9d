"""``scenelabel info``, ``convert`` and ``voxelize``: look into, convert and voxelise 3D files."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.geometry.voxelize import MAX_VOXELS_PER_AXIS, voxel_cloud
from scenelabel.io.atomic import check_outputs
from scenelabel.io.clouds import SUFFIXES, read_cloud, write_cloud
from scenelabel.io.info import file_info
from scenelabel.io.mesh import MESH_SUFFIXES
from scenelabel.io.pcd import DATA_KINDS
from scenelabel.scene.pipeline import auto_mode
from scenelabel.types import PointCloud


def register(commands, group) -> None:
    p = commands.add_parser(
        "info",
        help="describe a point-cloud or mesh file",
        description="Format, fields and types, point count, organised size, bounds, NaN count and label/segment "
        f"histograms of a point cloud ({', '.join(SUFFIXES)}); vertices, faces, area and bounds of a mesh "
        f"({', '.join(MESH_SUFFIXES)}).",
    )
    p.add_argument("file", type=Path)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(handler=_info)

    p = commands.add_parser(
        "convert",
        help="convert a point cloud between PCD, PLY and text, keeping every field",
        description="Read IN and write OUT, the formats chosen by suffix; every per-point field is kept.",
    )
    p.add_argument("input", type=Path, metavar="IN")
    p.add_argument("output", type=Path, metavar="OUT")
    p.add_argument("--data", choices=DATA_KINDS, help="PCD DATA kind of OUT (default binary_compressed)")
    p.add_argument("--drop-nan", action="store_true", help="drop points with NaN coordinates (needed for PLY and text)")
    p.set_defaults(handler=_convert)

    p = commands.add_parser(
        "voxelize",
        help="voxelise a point cloud and write the occupied voxel centres with their attributes",
        description="Average the points into a regular grid and write one point per occupied voxel: its centre, "
        "mean colour and normal, and the fields occupancy, gray, count and ijk (grid index).",
    )
    p.add_argument("input", type=Path, metavar="IN")
    size = p.add_mutually_exclusive_group(required=True)
    size.add_argument("--voxel-size", type=float, metavar="S", help="voxel edge in metres")
    size.add_argument("--resolution", type=int, metavar="N", help="voxels along the longest side of the bounding box")
    p.add_argument(
        "-o", "--output", type=Path, required=True, metavar="OUT", help="output cloud (.pcd, .ply, .xyz ...)"
    )
    p.set_defaults(handler=_voxelize)


# -------------------------------------------------------------------------------------- info


def _type_label(field: dict) -> str:
    return field["type"] + (f"x{field['count']}" if field["count"] > 1 else "")


def _format_info(info: dict) -> str:
    def triple(values) -> str:
        return "(" + ", ".join(f"{v:.4g}" for v in values) + ")"

    lines = [f"{info['file']}: {info['kind']}, {info['format']}"]
    if info["kind"] == "mesh" or "mesh" in info:
        mesh = info.get("mesh", info)
        lines += [
            f"  vertices    {mesh['vertices']}",
            f"  faces       {mesh['faces']}",
            f"  area        {mesh['area']:.6g}" + ("  (watertight)" if mesh["watertight"] else ""),
            f"  bounds      {triple(mesh['bounds'][0])} .. {triple(mesh['bounds'][1])}",
        ]
        if info["kind"] == "mesh":
            return "\n".join(lines)
    organised = info["organized"]
    lines += [
        f"  points      {info['points']}",
        f"  organised   {f'{organised[0]} x {organised[1]}' if organised else 'no'}",
        f"  fields      {' '.join(f['name'] for f in info['fields'])}",
        f"  types       {' '.join(_type_label(f) for f in info['fields'])}",
        f"  NaN points  {info['nan_points']}",
        "  bounds      "
        + (
            triple(info["bounds"][0]) + " .. " + triple(info["bounds"][1])
            if info["bounds"]
            else "none (no finite point)"
        ),
    ]
    for name, hist in info["histograms"].items():
        top = ", ".join(f"{value}: {count}" for value, count in hist["top"])
        more = f", and {hist['more']} more" if hist["more"] else ""
        lines.append(f"  {name:<11} {hist['distinct']} distinct: {top}{more}")
    if "auto_mode" in info:
        span = info.get("largest_plane_span")
        why = "not one frame" if span is None else f"one frame, its largest plane {span:.2f} m across"
        lines.append(f"  auto mode   {info['auto_mode']} ({why})")
    return "\n".join(lines)


def _auto_mode(path: Path, info: dict) -> dict:
    """The labelling mode ``scenelabel label --mode auto`` takes for the cloud, and for one frame
    the span of its largest plane that decides it (:func:`~scenelabel.scene.pipeline.auto_mode`)."""
    if not info["bounds"]:
        return {}  # no finite point: nothing to label
    if not info["organized"]:
        return {"auto_mode": "floor"}  # as auto_mode says of a cloud of many views, without reading it
    mode, span = auto_mode(read_cloud(path))
    return {"auto_mode": mode, "largest_plane_span": round(span, 3)}


def _info(args: argparse.Namespace) -> int:
    path = args.file
    if path.is_dir():
        raise FormatError(path, "is a directory, expected a point-cloud or mesh file")
    if not path.exists():
        raise FormatError(path, "no such file")
    info = file_info(path)
    if info["kind"] == "point cloud":
        info.update(_auto_mode(path, info))
    print(json.dumps(info) if args.json else _format_info(info))
    return 0


# ----------------------------------------------------------------------------- convert / voxelize


def _write(path: Path, cloud: PointCloud, **kw) -> None:
    """write_cloud, with the output file named in the message of an in-memory refusal."""
    try:
        write_cloud(path, cloud, **kw)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{path}: {exc}") from None


def _convert(args: argparse.Namespace) -> int:
    kw = {}
    if args.data is not None:
        if args.output.suffix.lower() != ".pcd":
            raise InvalidInputError(f"{args.output}: --data applies to PCD output only")
        kw["data"] = args.data
    check_outputs([args.output])
    cloud = read_cloud(args.input, keep_nan=not args.drop_nan)
    _write(args.output, cloud, **kw)
    print(f"wrote {args.output}: {len(cloud)} points, fields {', '.join(_cloud_parts(cloud))}")
    return 0


def _cloud_parts(cloud: PointCloud) -> list[str]:
    parts = ["xyz"] + (["rgb"] if cloud.rgb is not None else []) + (["normals"] if cloud.normals is not None else [])
    return parts + list(cloud.fields)


def _voxelize(args: argparse.Namespace) -> int:
    # Checked before reading: a size no grid can have is refused at once.
    if args.voxel_size is not None and not (np.isfinite(args.voxel_size) and args.voxel_size > 0):
        raise InvalidInputError(f"--voxel-size must be a positive number of metres, got {args.voxel_size}")
    if args.resolution is not None and not 1 <= args.resolution <= MAX_VOXELS_PER_AXIS:
        raise InvalidInputError(f"--resolution must lie in 1..{MAX_VOXELS_PER_AXIS} voxels, got {args.resolution}")
    check_outputs([args.output])
    cloud = read_cloud(args.input)
    try:
        out, summary = voxel_cloud(cloud, voxel_size=args.voxel_size, resolution=args.resolution)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{args.input}: {exc}") from None
    _write(args.output, out)
    shape = " x ".join(str(s) for s in summary["shape"])
    print(
        f"{args.input}: {summary['points_used']} of {summary['points']} points -> {summary['voxels']} occupied voxels "
        f"of {summary['voxel_size']:.4g} m in a {shape} grid; wrote {args.output} "
        f"(attributes {', '.join(summary['attributes'])})"
    )
    return 0
