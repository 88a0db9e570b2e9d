"""PLY point clouds (ascii, binary little and big endian) through ``plyfile``.

Vertex properties map onto :class:`~scenelabel.types.PointCloud` as MeshLab and CloudCompare
write them: ``x y z`` -> ``xyz``; ``red green blue`` -> ``rgb`` (``alpha`` -> ``fields["alpha"]``);
``nx ny nz`` (or ``normal_x ...``) -> ``normals``; every other scalar property (``label``,
``segment``, ``scalar_intensity`` ...) -> ``fields[name]`` with its dtype. Faces and other
elements are ignored: meshes are read by :mod:`scenelabel.io.mesh`.

The header is parsed and checked here first (:func:`read_ply_header`): every element count
against the bytes that follow and the ceilings of :mod:`scenelabel.io._limits`, so that no
declared size reaches ``plyfile`` or trimesh unchecked.

A labelled PLY (:func:`write_ply` with ``labels``) names its classes in header comments, one
line per class id, ``comment class <id> <r> <g> <b> <name>``, after
``comment classes <count> background <id>``; :func:`read_ply_label_set` reads them back.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plyfile

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io._limits import MAX_ROW_BYTES, check_count, library_errors
from scenelabel.io.atomic import atomic_path
from scenelabel.types import LabelSet, PointCloud

_RGB = ("red", "green", "blue")
_SCAN_RGB = ("scan_red", "scan_green", "scan_blue")
_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
# PLY has no 64-bit integers: those fields are narrowed to 32 bits when their values fit.
_NARROW = {np.dtype(np.int64): np.dtype(np.int32), np.dtype(np.uint64): np.dtype(np.uint32)}
# PLY type names (both spellings) -> numpy type codes.
PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
_MAX_HEADER = 1 << 20


@dataclass(frozen=True)
class PlyProperty:
    """One property of a PLY element: its name, value type and, for a list, the type of its length."""

    name: str
    type: str
    length_type: str | None = None


@dataclass(frozen=True)
class PlyElementHeader:
    """One element of a PLY header: its name, declared row count and properties."""

    name: str
    count: int
    properties: tuple[PlyProperty, ...]

    def min_row_bytes(self, fmt: str) -> int:
        """The fewest bytes one row can take: fixed sizes and list lengths in binary, a value and a space per
        property in ascii."""
        if fmt == "ascii":
            return 2 * len(self.properties)
        return sum(np.dtype(PLY_TYPES[p.length_type or p.type]).itemsize for p in self.properties)


@dataclass(frozen=True)
class PlyHeader:
    """A checked PLY header: ``format`` (one of :data:`PLY_FORMATS`) and its elements in file order."""

    format: str
    elements: tuple[PlyElementHeader, ...]

    def element(self, name: str) -> PlyElementHeader | None:
        """The element called ``name``, or None."""
        return next((e for e in self.elements if e.name == name), None)


def read_ply_header(path: str | os.PathLike) -> PlyHeader:
    """Read and check the header of a PLY file, without reading its data.

    Raises
    ------
    FormatError
        The file is missing, is not PLY, has an unknown format or type, an element with rows but
        no properties, or declares more rows than its data can hold (or than
        :data:`~scenelabel.io._limits.MAX_ELEMENTS`).
    """
    path = Path(path)
    if path.is_dir():
        raise FormatError(path, "is a directory, expected a PLY file")
    if not path.is_file():
        raise FormatError(path, "no such file")
    with open(path, "rb") as f:
        blob = f.read(_MAX_HEADER)
    end = blob.find(b"end_header")
    stop = blob.find(b"\n", end)
    if not blob.startswith(b"ply") or end < 0 or stop < 0:
        raise FormatError(path, "not a PLY file: expected 'ply' and a header ending in end_header")
    try:
        lines = [line.split() for line in blob[:end].decode("ascii").splitlines()]
    except UnicodeDecodeError:
        raise FormatError(path, "not a PLY file: the header holds non-text bytes") from None
    fmt, elements = _parse_header_lines(path, lines)
    available = path.stat().st_size - (stop + 1)
    for element in elements:
        row = element.min_row_bytes(fmt)
        if row > MAX_ROW_BYTES:
            raise FormatError(path, f"element {element.name!r} has rows of over {MAX_ROW_BYTES} bytes")
        # ascii: the last value of the file needs no separator after it
        check_count(
            path, f"{element.name!r} rows", element.count, available=available + (fmt == "ascii"), bytes_each=row
        )
        if element.count and not element.properties:  # rows of 0 bytes: plyfile would divide by zero
            raise FormatError(path, f"element {element.name!r} declares {element.count} rows but no properties")
        available -= element.count * row
    return PlyHeader(fmt, tuple(elements))


def _parse_header_lines(path: Path, lines: list[list[str]]) -> tuple[str, list[PlyElementHeader]]:
    fmt, elements, properties = None, [], []
    for words in lines[1:]:
        if not words or words[0] in ("comment", "obj_info"):
            continue
        key, args = words[0], words[1:]
        if key == "format" and len(args) == 2 and args[0] in PLY_FORMATS and fmt is None:
            fmt = args[0]
        elif key == "element" and len(args) == 2 and args[1].lstrip("-").isdigit():
            properties = []
            elements.append((args[0], int(args[1]), properties))
        elif key == "property" and elements and len(args) == 2 and args[0] in PLY_TYPES:
            properties.append(PlyProperty(args[1], args[0]))
        elif (
            key == "property"
            and elements
            and len(args) == 4
            and args[0] == "list"
            and args[1] in PLY_TYPES
            and args[2] in PLY_TYPES
        ):
            properties.append(PlyProperty(args[3], args[2], args[1]))
        else:
            raise FormatError(path, f"malformed PLY header line {' '.join(words)[:60]!r}")
    if fmt is None:
        raise FormatError(path, f"PLY header has no format line; expected one of {', '.join(PLY_FORMATS)}")
    return fmt, [PlyElementHeader(name, count, tuple(props)) for name, count, props in elements]


def _colour_to_uint8(values: np.ndarray) -> np.ndarray:
    """Colour channels of any PLY type as uint8: floats are taken in [0, 1], 16-bit ints shifted down."""
    if values.dtype == np.uint8:
        return values
    if values.dtype.kind == "f":
        return np.clip(np.rint(values * 255.0), 0, 255).astype(np.uint8)
    if values.dtype.itemsize >= 2 and values.max(initial=0) > 255:
        return (values.astype(np.int64) >> 8 * (values.dtype.itemsize - 1)).clip(0, 255).astype(np.uint8)
    return values.clip(0, 255).astype(np.uint8)


def read_ply(path: str | os.PathLike) -> PointCloud:
    """Read the vertices of a PLY file as a point cloud.

    Parameters
    ----------
    path : path-like
        ascii, binary_little_endian or binary_big_endian PLY with a ``vertex`` element.

    Returns
    -------
    PointCloud
        Coordinates with the file's float type. In a labelled PLY written by :func:`write_ply`
        (``scan_red scan_green scan_blue`` present) the scan colours become ``rgb`` and the class
        colours are dropped, since they follow from ``label``.

    Raises
    ------
    FormatError
        Missing file or directory, malformed header, truncated data, no vertices, no ``x y z``,
        or NaN/inf coordinates.
    """
    path = Path(path)
    if read_ply_header(path).element("vertex") is None:
        raise FormatError(path, "PLY file has no vertex element")
    with library_errors(path, "malformed PLY"):
        data = plyfile.PlyData.read(str(path), mmap="c")  # memory-mapped binary: 1000x faster than a stream
    vertices = data["vertex"].data
    if len(vertices) == 0:
        raise FormatError(path, "empty cloud: the PLY file holds no vertices")
    names = [n for n in vertices.dtype.names if vertices.dtype[n].kind != "O"]  # lists per vertex are skipped
    if not all(a in names for a in "xyz"):
        raise FormatError(path, "PLY vertices have no x y z properties")
    xyz = np.stack([vertices[a] for a in "xyz"], axis=1)
    if not np.isfinite(xyz).all():
        bad = int((~np.isfinite(xyz)).any(axis=1).sum())
        raise FormatError(path, f"{bad} vertices have NaN or infinite coordinates")
    used = set("xyz")
    rgb = None
    colour_names = _SCAN_RGB if all(c in names for c in _SCAN_RGB) else _RGB
    if all(c in names for c in colour_names):
        rgb = np.stack([_colour_to_uint8(vertices[c]) for c in colour_names], axis=1)
        used.update(_RGB + _SCAN_RGB)
    normals = None
    for triple in _NORMAL_NAMES:
        if all(a in names for a in triple):
            normals = np.stack([vertices[a] for a in triple], axis=1)
            used.update(triple)
            break
    fields = {n: np.array(vertices[n]).astype(vertices.dtype[n].newbyteorder("=")) for n in names if n not in used}
    return PointCloud(
        xyz=np.ascontiguousarray(xyz.astype(xyz.dtype.newbyteorder("="))), rgb=rgb, normals=normals, fields=fields
    )


def _vertex_columns(cloud: PointCloud, labels: LabelSet | None) -> list[tuple[str, np.ndarray]]:
    n = len(cloud)
    columns: list[tuple[str, np.ndarray]] = [(a, cloud.xyz[:, i]) for i, a in enumerate("xyz")]
    if cloud.normals is not None:
        columns += [(a, cloud.normals[:, i]) for i, a in enumerate(("nx", "ny", "nz"))]
    label = cloud.fields.get("label")
    if labels is not None and label is not None:
        class_rgb = labels.colors_of(np.asarray(label).astype(np.int64).reshape(n))
        columns += [(c, class_rgb[:, i]) for i, c in enumerate(_RGB)]
        if cloud.rgb is not None:
            columns += [(c, cloud.rgb[:, i]) for i, c in enumerate(_SCAN_RGB)]
    elif cloud.rgb is not None:
        columns += [(c, cloud.rgb[:, i]) for i, c in enumerate(_RGB)]
    taken = {name for name, _ in columns}
    for name, values in cloud.fields.items():
        values = np.asarray(values)
        if name in taken or not name or any(ch.isspace() for ch in name):
            raise InvalidInputError(f"field name {name!r} cannot be written as a PLY vertex property")
        if name == "label" and values.dtype.kind in "iub":
            values = values.astype(np.int32)
        if name == "alpha" and values.dtype == np.uint8 and len(values) and not values.any():
            # PCL leaves the alpha byte of packed rgba at 0 for opaque colour (mOSD's clouds do);
            # as a PLY alpha that makes MeshLab draw every point fully transparent.
            values = np.full_like(values, 255)
        if values.ndim == 2 and values.shape[1] == 1:
            values = values[:, 0]
        if values.ndim == 1:
            columns.append((name, _ply_compatible(name, values)))
        elif values.ndim == 2:  # one property per component: name_0, name_1, ...
            columns += [(f"{name}_{k}", _ply_compatible(name, values[:, k])) for k in range(values.shape[1])]
        else:
            raise InvalidInputError(f"field {name!r} has shape {values.shape}; PLY properties are (N,) or (N, k)")
    return columns


def _ply_compatible(name: str, values: np.ndarray) -> np.ndarray:
    if values.dtype == np.bool_:
        return values.astype(np.uint8)
    if values.dtype == np.float16:
        return values.astype(np.float32)
    if values.dtype in _NARROW:
        narrow = _NARROW[values.dtype]
        info = np.iinfo(narrow)
        if len(values) and (values.min() < info.min or values.max() > info.max):
            raise InvalidInputError(f"field {name!r} holds values beyond 32 bits, which PLY cannot store")
        return values.astype(narrow)
    if values.dtype.kind not in "iuf":
        raise InvalidInputError(f"field {name!r} has dtype {values.dtype}, which PLY cannot store")
    return values


def require_finite(cloud: PointCloud, kind: str) -> None:
    """Refuse a cloud with non-finite coordinates for a ``kind`` of file that cannot hold them.

    Raises
    ------
    InvalidInputError
        Naming how many points are bad and how to drop them.
    """
    bad = int((~cloud.finite_mask()).sum())
    if bad:
        raise InvalidInputError(
            f"{bad} points have NaN or infinite coordinates, which {kind} files cannot hold; "
            "drop them first (read_cloud(..., keep_nan=False), or convert --drop-nan)"
        )


def write_ply(
    path: str | os.PathLike, cloud: PointCloud, *, labels: LabelSet | None = None, binary: bool = True
) -> None:
    """Write a cloud as PLY vertices, atomically.

    Parameters
    ----------
    path : path-like
    cloud : PointCloud
    labels : LabelSet, optional
        With ``cloud.fields["label"]`` present, ``red green blue`` carry the class colours (so
        MeshLab and CloudCompare show the labelling) and the scan's own colours are kept as
        ``scan_red scan_green scan_blue``.
        The class names, colours and background id go into the header as comments (see the
        module notes), so that a reader knows what each label id means.
    binary : bool, default True
        binary_little_endian, or ascii when False.

    Notes
    -----
    Every field becomes a vertex property (``label`` as int32; an (N, k) field as ``name_0`` ...
    ``name_{k-1}``). PLY has no 64-bit integers, so int64/uint64 fields are written as 32 bits
    when their values fit and refused otherwise. A uint8 ``alpha`` field that is 0 on every
    point (PCL's unused alpha byte of packed rgba) is written as 255, opaque.
    """
    n = len(cloud)
    if n == 0:
        raise InvalidInputError("cannot write an empty cloud")
    require_finite(cloud, "PLY")
    columns = _vertex_columns(cloud, labels)
    record = np.empty(
        n,
        dtype=[
            (name, values.dtype.newbyteorder("<") if values.dtype.itemsize > 1 else values.dtype)
            for name, values in columns
        ],
    )
    for name, values in columns:
        record[name] = values
    element = plyfile.PlyElement.describe(record, "vertex")
    comments = ["written by scenelabel"] + ([] if labels is None else _label_set_comments(labels))
    document = plyfile.PlyData([element], text=not binary, byte_order="<", comments=comments)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as stream:
            document.write(stream)


def _label_set_comments(labels: LabelSet) -> list[str]:
    """Header comment lines naming the classes of ``labels`` (see the module notes)."""
    lines = [f"classes {len(labels)} background {labels.background}"]
    for i, (name, color) in enumerate(zip(labels.names, np.asarray(labels.colors))):
        if not name or name != name.strip() or any(ch in name for ch in "\r\n"):
            raise InvalidInputError(f"class name {name!r} cannot be written in a PLY header comment")
        lines.append(f"class {i} {int(color[0])} {int(color[1])} {int(color[2])} {name}")
    return lines


def read_ply_label_set(path: str | os.PathLike) -> LabelSet | None:
    """The classes a labelled PLY names in its header (written by :func:`write_ply` with ``labels``).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    LabelSet or None
        None when the header names no classes (a PLY from elsewhere).

    Raises
    ------
    FormatError
        The file is not a PLY, or its class comments are incomplete or malformed.
    """
    path = Path(path)
    try:
        with open(path, "rb") as stream:
            blob = stream.read(_MAX_HEADER)  # the header's bound, as read_ply_header
    except OSError as exc:
        raise FormatError(path, f"cannot read: {exc.strerror or exc}") from None
    end = blob.find(b"end_header")
    if not blob.startswith(b"ply") or end < 0:
        raise FormatError(path, "not a PLY file: expected 'ply' and a header ending in end_header")
    lines = blob[:end].decode("ascii", errors="replace").splitlines()
    comments = [line.strip()[len("comment ") :] for line in lines if line.strip().startswith("comment ")]
    head = [c.split() for c in comments if c.startswith("classes ")]
    if not head:
        return None
    try:
        _, count, word, background = head[0]
        if word != "background":
            raise ValueError(word)
        classes = {}
        for c in comments:
            if c.startswith("class "):
                _, i, r, g, b, name = c.split(" ", 5)
                classes[int(i)] = (name, (int(r), int(g), int(b)))
        names = [classes[i][0] for i in range(int(count))]
        colors = np.array([classes[i][1] for i in range(int(count))], dtype=np.uint8).reshape(-1, 3)
        background = int(background)
    except (ValueError, KeyError, OverflowError):
        raise FormatError(
            path,
            "malformed class comments in the PLY header "
            "(expected 'classes N background ID' and 'class ID R G B NAME' lines)",
        ) from None
    try:
        return LabelSet(tuple(names), colors, background)
    except InvalidInputError as exc:
        raise FormatError(path, f"class comments in the PLY header: {exc}") from None
