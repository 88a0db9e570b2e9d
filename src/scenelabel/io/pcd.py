"""PCD (Point Cloud Library) files: reader and writer for every DATA kind and field type.

The reader maps a PCD file onto :class:`~scenelabel.types.PointCloud`:

- ``x y z`` -> ``xyz`` (float32 stays float32); a file without them (an image-only cloud such as
  PCL's ``stereo_left.pcd``) gets all-NaN coordinates;
- packed ``rgb`` / ``rgba`` (float- or uint-packed, PCL's ``0xAARRGGBB``) -> ``rgb`` uint8; the alpha
  byte of ``rgba`` is kept as ``fields["alpha"]``;
- ``normal_x normal_y normal_z`` -> ``normals``;
- every other field -> ``fields[name]`` with the file's dtype, shape (N,) or (N, COUNT);
- ``_`` padding fields are skipped.

The header a cloud was read with rides along on the cloud, so ``write_pcd(path, read_pcd(f))``
writes the same field names, order and types back (see :func:`write_pcd`).
"""

from __future__ import annotations

import io
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import lzf
import numpy as np

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io._limits import MAX_ELEMENTS, MAX_ROW_BYTES, existing_file
from scenelabel.io.atomic import write_bytes_atomic
from scenelabel.types import PointCloud

DATA_KINDS = ("ascii", "binary", "binary_compressed")

_DTYPES = {
    ("I", 1): "i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
    ("U", 1): "u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
    ("F", 4): "<f4",
    ("F", 8): "<f8",
}
_KINDS = {"i": "I", "u": "U", "f": "F", "b": "U"}
_DEFAULT_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
_NORMALS = ("normal_x", "normal_y", "normal_z")
_COLOURS = ("rgb", "rgba")
# The key of PointCloud.metadata under which a cloud keeps the header of the file it came from,
# so that writing it back restores the file's layout.
HEADER_KEY = "pcd_header"
_MAX_HEADER = 1 << 20
# LZF writes at most 264 bytes for a 3-byte back-reference, so no block expands more than 88-fold.
_LZF_EXPANSION = 88


@dataclass(frozen=True)
class PCDHeader:
    """The header of a PCD file.

    Attributes
    ----------
    version : str
        ``VERSION`` as written (``.5``, ``.6``, ``0.7`` ...); ``0.7`` when absent.
    fields, sizes, types, counts : tuple
        One entry per field: name, bytes per value (1/2/4/8), ``I``/``U``/``F``, values per point.
    width, height : int
        Organised size; ``height == 1`` for an unorganised cloud.
    viewpoint : tuple of 7 float
        Sensor pose ``tx ty tz qw qx qy qz``.
    points : int
        Number of points.
    data : str
        ``ascii``, ``binary`` or ``binary_compressed``.
    """

    version: str
    fields: tuple[str, ...]
    sizes: tuple[int, ...]
    types: tuple[str, ...]
    counts: tuple[int, ...]
    width: int
    height: int
    viewpoint: tuple[float, ...]
    points: int
    data: str

    @property
    def dtypes(self) -> tuple[np.dtype, ...]:
        """The numpy dtype of each field's values."""
        return tuple(np.dtype(_DTYPES[t, s]) for t, s in zip(self.types, self.sizes))

    @property
    def point_size(self) -> int:
        """Bytes per point in the binary layouts."""
        return sum(s * c for s, c in zip(self.sizes, self.counts))

    def to_text(self) -> str:
        """The header as written in a file, ending with the ``DATA`` line."""

        def join(values) -> str:
            return " ".join(str(v) for v in values)

        return (
            "# .PCD v0.7 - Point Cloud Data file format\n"
            f"VERSION {self.version}\nFIELDS {join(self.fields)}\nSIZE {join(self.sizes)}\n"
            f"TYPE {join(self.types)}\nCOUNT {join(self.counts)}\nWIDTH {self.width}\n"
            f"HEIGHT {self.height}\nVIEWPOINT {join(_format_number(v) for v in self.viewpoint)}\n"
            f"POINTS {self.points}\nDATA {self.data}\n"
        )


def _format_number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


# ---------------------------------------------------------------------------------------- header


def _parse_header(path: Path, blob: bytes) -> tuple[PCDHeader, int]:
    """Parse the header at the start of ``blob``; returns it and the offset of the data."""
    entries: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = blob.find(b"\n", pos)
        if end < 0:
            raise FormatError(path, "not a PCD file: no DATA line ends the header")
        raw = blob[pos:end]
        pos = end + 1
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise FormatError(path, "not a PCD file: the header holds non-text bytes before the DATA line") from None
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        key = key.upper()
        if key == "COLUMNS":  # the PCD v.5 name of FIELDS
            key = "FIELDS"
        if key not in ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA"):
            raise FormatError(path, f"not a PCD file: unexpected header line {line[:60]!r}")
        if key in entries:
            raise FormatError(path, f"header line {key} appears twice")
        entries[key] = values
        if key == "DATA":
            break
    return _header_from_entries(path, entries), pos


def _header_from_entries(path: Path, entries: dict[str, list[str]]) -> PCDHeader:
    for key in ("FIELDS", "SIZE", "TYPE"):
        if not entries.get(key):
            raise FormatError(path, f"PCD header has no {key} line")
    fields = tuple(entries["FIELDS"])
    n_fields = len(fields)

    def integers(key: str, default: list[str] | None = None) -> tuple[int, ...]:
        values = entries.get(key, default)
        try:
            numbers = tuple(int(v) for v in values)
        except ValueError:
            raise FormatError(path, f"{key} must hold integers, got {' '.join(values)!r}") from None
        if any(v < 0 for v in numbers):
            raise FormatError(path, f"{key} must not be negative, got {' '.join(values)!r}")
        return numbers

    sizes = integers("SIZE")
    types = tuple(t.upper() for t in entries["TYPE"])
    counts = integers("COUNT", ["1"] * n_fields)
    for key, values in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(values) != n_fields:
            raise FormatError(path, f"{key} has {len(values)} entries for {n_fields} FIELDS")
    for name, t, s, c in zip(fields, types, sizes, counts):
        if (t, s) not in _DTYPES:
            raise FormatError(
                path, f"field {name!r} has unsupported TYPE {t} with SIZE {s} (expected I/U 1,2,4,8 or F 4,8)"
            )
        if c < 1:
            raise FormatError(path, f"field {name!r} has COUNT {c}; expected at least 1")
    if sum(s * c for s, c in zip(sizes, counts)) > MAX_ROW_BYTES:
        raise FormatError(path, f"SIZE x COUNT make points of over {MAX_ROW_BYTES} bytes; expected fewer")
    named = [f for f in fields if f != "_"]
    if len(set(named)) != len(named):
        raise FormatError(path, f"FIELDS repeat a name: {' '.join(fields)}")
    (data,) = entries["DATA"][:1] or [""]
    data = data.lower()
    if data not in DATA_KINDS:
        raise FormatError(path, f"unknown DATA kind {data!r}; expected one of {', '.join(DATA_KINDS)}")
    if "WIDTH" not in entries and "POINTS" not in entries:
        raise FormatError(path, "PCD header has neither WIDTH nor POINTS")
    height = _single(path, "HEIGHT", integers("HEIGHT", ["1"]))
    width = _single(path, "WIDTH", integers("WIDTH")) if "WIDTH" in entries else None
    points = _single(path, "POINTS", integers("POINTS")) if "POINTS" in entries else width * height
    if width is None:
        width, height = points, 1
    if max(points, width * height) > MAX_ELEMENTS:
        raise FormatError(
            path, f"POINTS {points} / WIDTH x HEIGHT {width} x {height} exceed the limit of {MAX_ELEMENTS} points"
        )
    viewpoint = entries.get("VIEWPOINT", [str(v) for v in _DEFAULT_VIEWPOINT])
    try:
        viewpoint = tuple(float(v) for v in viewpoint)
    except ValueError:
        viewpoint = ()
    if len(viewpoint) != 7 or not np.isfinite(viewpoint).all():
        raise FormatError(path, "VIEWPOINT must hold 7 finite numbers (tx ty tz qw qx qy qz)")
    version = (entries.get("VERSION") or ["0.7"])[0]
    return PCDHeader(version, fields, sizes, types, counts, width, height, viewpoint, points, data)


def _single(path: Path, key: str, values: tuple[int, ...]) -> int:
    if len(values) != 1:
        raise FormatError(path, f"{key} must hold one integer")
    return values[0]


def read_pcd_header(path: str | os.PathLike) -> PCDHeader:
    """Read only the header of a PCD file.

    Raises
    ------
    FormatError
        The file is missing, not a PCD file, or its header is malformed.
    """
    path = existing_file(path, "a PCD file")
    with open(path, "rb") as f:
        blob = f.read(_MAX_HEADER)
    return _parse_header(path, blob)[0]


# ------------------------------------------------------------------------------------------ body


def _choose_count(path: Path, header: PCDHeader, available: int, exact: bool) -> int:
    """How many points to read, given that the data holds ``available`` whole points.

    ``exact`` says whether the data ends on a point boundary. Header counts that disagree with
    each other or with the data are resolved in favour of what the data supports, with a warning;
    data too short for any header count is a truncated file.
    """
    candidates = [header.points, header.width * header.height]
    if exact and available in candidates:
        if candidates[0] != candidates[1]:
            warnings.warn(
                f"{path}: POINTS {header.points} and WIDTH x HEIGHT {header.width} x {header.height} disagree; "
                f"the data holds {available} points and those are read",
                stacklevel=4,
            )
        return available
    fewest = min(candidates)
    if available < fewest:
        raise FormatError(path, f"truncated: the header promises {header.points} points, the data holds {available}")
    if exact:
        warnings.warn(
            f"{path}: the header promises {header.points} points but the data holds {available}; all are read",
            stacklevel=4,
        )
        return available
    return header.points if available >= header.points else fewest


def _check_trailing(path: Path, rest: memoryview) -> None:
    """Warn about bytes after the data, unless they are the zero padding (and newline) PCL adds up to a page
    boundary."""
    if bytes(rest).strip(b"\x00\r\n\t "):
        warnings.warn(f"{path}: ignoring {len(rest)} bytes after the point data", stacklevel=4)


def _read_binary(path: Path, header: PCDHeader, body: memoryview) -> list[np.ndarray]:
    point_size = header.point_size
    n = _choose_count(path, header, len(body) // point_size, len(body) % point_size == 0)
    _check_trailing(path, body[n * point_size :])
    record = np.dtype(
        {
            "names": [f"f{i}" for i in range(len(header.fields))],
            "formats": [(dt, (c,)) if c > 1 else dt for dt, c in zip(header.dtypes, header.counts)],
            "offsets": list(np.cumsum([0] + [s * c for s, c in zip(header.sizes, header.counts)])[:-1]),
            "itemsize": point_size,
        }
    )
    rows = np.frombuffer(body, dtype=record, count=n)
    return [rows[f"f{i}"] for i in range(len(header.fields))]


def _read_compressed(path: Path, header: PCDHeader, body: memoryview) -> list[np.ndarray]:
    if len(body) < 8:
        raise FormatError(path, "truncated: binary_compressed data lacks its 8-byte size prefix")
    compressed_size, raw_size = (int(v) for v in np.frombuffer(body, dtype="<u4", count=2))
    if len(body) - 8 < compressed_size:
        raise FormatError(
            path, f"truncated: the compressed block should hold {compressed_size} bytes, the file has {len(body) - 8}"
        )
    _check_trailing(path, body[8 + compressed_size :])
    point_size = header.point_size
    if raw_size % point_size:
        raise FormatError(path, f"uncompressed size {raw_size} is not a whole number of {point_size}-byte points")
    # Checked before lzf allocates raw_size bytes: neither the header nor LZF can account for more.
    promised = max(header.points, header.width * header.height) * point_size
    if raw_size > promised or raw_size > _LZF_EXPANSION * compressed_size:
        raise FormatError(
            path,
            f"corrupt binary_compressed data: it claims {raw_size} uncompressed bytes, the header promises {promised} "
            f"and {compressed_size} compressed bytes hold at most {_LZF_EXPANSION * compressed_size}",
        )
    n = _choose_count(path, header, raw_size // point_size, True)
    try:
        raw = lzf.decompress(bytes(body[8 : 8 + compressed_size]), raw_size) if raw_size else b""
    except ValueError:
        raw = None
    if raw is None or len(raw) != raw_size:
        raise FormatError(path, "corrupt or truncated binary_compressed data: LZF decompression failed")
    columns, offset = [], 0
    for dtype, count in zip(header.dtypes, header.counts):
        values = np.frombuffer(raw, dtype=dtype, count=n * count, offset=offset)
        columns.append(values.reshape(n, count) if count > 1 else values)
        offset += n * count * dtype.itemsize
    return columns


def _read_ascii(path: Path, header: PCDHeader, body: memoryview) -> list[np.ndarray]:
    try:
        text = bytes(body).decode("ascii")
    except UnicodeDecodeError:
        raise FormatError(path, "ascii data holds non-text bytes") from None
    width = sum(header.counts)
    rows = sum(1 for line in text.splitlines() if line.strip())
    try:
        values = np.fromstring(text, dtype=np.float64, sep=" ") if text.strip() else np.empty(0)
    except ValueError:
        raise FormatError(path, "ascii data holds a value that is not a number") from None
    if values.size != rows * width:
        raise FormatError(path, f"ascii rows do not all hold {width} values (one per FIELDS entry and COUNT)")
    n = _choose_count(path, header, rows, True)
    table = values.reshape(rows, width)[:n]
    exact_ints = any(d.kind in "iu" and d.itemsize == 8 for d in header.dtypes)
    # A list of str, not a numpy string array, whose width would be that of the longest token.
    tokens = text.split() if exact_ints else None
    columns, start = [], 0
    for name, dtype, count in zip(header.fields, header.dtypes, header.counts):
        block = table[:, start : start + count]
        if dtype.kind in "iu":
            if tokens is not None and dtype.itemsize == 8:  # float64 cannot hold every 64-bit integer
                block = _exact_integers(path, name, dtype, tokens, width, start, count, n)
            else:
                info = np.iinfo(dtype)
                if not np.all((block == np.round(block)) & (block >= info.min) & (block <= info.max)):
                    raise FormatError(path, f"field {name!r} holds a value that is not a {dtype.name}")
                block = block.astype(dtype)
        elif name in _COLOURS and dtype.itemsize == 4:
            block = _ascii_packed_colour(block)
        else:
            block = block.astype(dtype)
        columns.append(block if count > 1 else block[:, 0])
        start += count
    return columns


def _exact_integers(
    path: Path, name: str, dtype: np.dtype, tokens: list[str], width: int, start: int, count: int, n: int
) -> np.ndarray:
    """The (n, count) block of a 64-bit integer field, parsed from its text tokens."""
    info = np.iinfo(dtype)
    block = np.empty((n, count), dtype=dtype)
    for k in range(count):
        try:
            values = [int(t) for t in tokens[start + k : n * width : width]]
        except ValueError:
            values = None
        if values is None or not all(info.min <= v <= info.max for v in values):
            raise FormatError(path, f"field {name!r} holds a value that is not a {dtype.name}")
        block[:, k] = values
    return block


def _ascii_packed_colour(block: np.ndarray) -> np.ndarray:
    """Float-packed colours in ascii: PCL writes them as the uint32 of their bits, older PCL as a float."""
    as_bits = (block == np.round(block)) & (block >= 0) & (block < 2**32)
    bits = np.where(as_bits, block, 0).astype(np.uint32)
    bits[~as_bits] = block[~as_bits].astype(np.float32).view(np.uint32)
    return bits.view(np.float32)


_READERS = {"ascii": _read_ascii, "binary": _read_binary, "binary_compressed": _read_compressed}


def read_pcd(path: str | os.PathLike, *, keep_nan: bool = True) -> PointCloud:
    """Read a PCD file (VERSION .5/.6/.7; DATA ascii, binary or binary_compressed).

    Parameters
    ----------
    path : path-like
    keep_nan : bool, default True
        Keep points with NaN coordinates (the invalid pixels of an organised cloud). With False
        they are dropped and the cloud is no longer organised.

    Returns
    -------
    PointCloud
        Coordinates in the file's units (metres for sensor data), organised ``width`` x ``height``
        when the file is; ``metadata["pcd_header"]`` holds the file's :class:`PCDHeader`.

    Raises
    ------
    FormatError
        The file is missing or a directory, its header is malformed, a TYPE/SIZE is unknown, the
        data is truncated or corrupt, coordinates are infinite, or the cloud is empty.

    Notes
    -----
    Files that break the spec in an unambiguous way are read with a :mod:`warnings` warning naming
    the file: ``POINTS`` and ``WIDTH x HEIGHT`` disagreeing (the count the data holds is used),
    more whole points than the header promises, trailing bytes after the last point. The Cornell
    stitched clouds (Koppula et al.) are known to need this.
    """
    path = existing_file(path, "a PCD file")
    blob = path.read_bytes()
    header, offset = _parse_header(path, blob)
    if header.point_size == 0:
        raise FormatError(path, "the fields hold no bytes per point")
    columns = _READERS[header.data](path, header, memoryview(blob)[offset:])
    n = len(columns[0])
    if n == 0:
        raise FormatError(path, "empty cloud: the file holds no points")
    cloud = _cloud_from_columns(path, header, columns, n)
    if not keep_nan:
        finite = cloud.finite_mask()
        if not finite.any():
            raise FormatError(path, "no point has finite coordinates")
        if not finite.all():
            cloud = cloud.select(finite)
    cloud.metadata[HEADER_KEY] = header
    return cloud


def _cloud_from_columns(path: Path, header: PCDHeader, columns: list[np.ndarray], n: int) -> PointCloud:
    by_name = {name: col for name, col, c in zip(header.fields, columns, header.counts) if name != "_"}
    counts = dict(zip(header.fields, header.counts))
    used: set[str] = set()
    present = [a for a in "xyz" if a in by_name and counts[a] == 1]
    if present and len(present) < 3:
        raise FormatError(path, f"has coordinate fields {' '.join(present)} but not all of x y z")
    if present:
        xyz = np.stack([by_name[a] for a in "xyz"], axis=1)
        if xyz.dtype.kind != "f":
            xyz = xyz.astype(np.float64)
        if np.isinf(xyz).any():
            raise FormatError(path, f"{int(np.isinf(xyz).any(axis=1).sum())} points have infinite coordinates")
        used.update("xyz")
    else:
        xyz = np.full((n, 3), np.nan, dtype=np.float32)
    rgb = None
    fields: dict[str, np.ndarray] = {}
    colour = next((c for c in _COLOURS if c in by_name and counts[c] == 1 and by_name[c].dtype.itemsize == 4), None)
    if colour is not None:
        bgra = np.ascontiguousarray(by_name[colour]).view(np.uint8).reshape(n, 4)
        rgb = bgra[:, 2::-1].copy()
        used.add(colour)
    normals = None
    if all(a in by_name and counts[a] == 1 for a in _NORMALS):
        normals = np.stack([by_name[a] for a in _NORMALS], axis=1)
        used.update(_NORMALS)
    for name in header.fields:
        if name == colour == "rgba" and "alpha" not in by_name:
            fields["alpha"] = bgra[:, 3].copy()
        elif name != "_" and name not in used:
            fields[name] = np.array(by_name[name])  # a copy: the file buffer is read-only
    # HEIGHT 1 is an unorganised cloud: no image size, as PointCloud.select and concatenate give.
    organised = header.width * header.height == n and header.height > 1
    return PointCloud(
        xyz=np.ascontiguousarray(xyz),
        rgb=rgb,
        normals=normals,
        fields=fields,
        width=header.width if organised else None,
        height=header.height if organised else None,
        viewpoint=np.asarray(header.viewpoint, dtype=np.float64),
    )


# ----------------------------------------------------------------------------------------- write


@dataclass
class _Column:
    name: str
    values: np.ndarray  # (N, count), the dtype written


def _natural_columns(cloud: PointCloud, header: PCDHeader | None) -> dict[str, _Column]:
    """Every column the cloud holds, by PCD field name, in the default order."""
    n = len(cloud)
    columns: dict[str, _Column] = {}
    types = dict(zip(header.fields, header.types)) if header is not None else {}
    if not (header is not None and "x" not in header.fields and np.isnan(cloud.xyz).all()):
        for i, a in enumerate("xyz"):
            columns[a] = _Column(a, cloud.xyz[:, i : i + 1])
    skip_alpha = False
    if cloud.rgb is not None:
        alpha = cloud.fields.get("alpha")
        if header is not None and any(c in header.fields for c in _COLOURS):
            as_rgba = "rgba" in header.fields
        else:
            as_rgba = alpha is not None and alpha.dtype == np.uint8 and alpha.ndim == 1
        name = "rgba" if as_rgba else "rgb"
        if as_rgba and alpha is not None and alpha.ndim == 1:
            a = np.clip(alpha, 0, 255).astype(np.uint8)
            skip_alpha = True
        else:
            a = np.full(n, 255 if as_rgba else 0, dtype=np.uint8)
        bgra = np.column_stack([cloud.rgb[:, 2], cloud.rgb[:, 1], cloud.rgb[:, 0], a])
        packed = bgra.view("<u4") if types.get(name, "U" if as_rgba else "F") == "U" else bgra.view("<f4")
        columns[name] = _Column(name, packed)
    if cloud.normals is not None:
        dtype = np.float64 if header is not None and _field_dtype(header, "normal_x") == np.float64 else np.float32
        for i, a in enumerate(_NORMALS):
            columns[a] = _Column(a, cloud.normals[:, i : i + 1].astype(dtype))
    for name, values in cloud.fields.items():
        if name == "alpha" and skip_alpha:
            continue
        if name in columns or not name or any(ch.isspace() for ch in name) or name == "_":
            raise InvalidInputError(f"field name {name!r} cannot be written to a PCD file")
        values = np.asarray(values)
        if values.ndim > 2:
            raise InvalidInputError(f"field {name!r} has shape {values.shape}; PCD fields are (N,) or (N, k)")
        if values.dtype == np.bool_:
            values = values.astype(np.uint8)
        elif values.dtype == np.float16:
            values = values.astype(np.float32)
        elif values.dtype.kind not in "iuf" or values.dtype.itemsize not in (1, 2, 4, 8):
            raise InvalidInputError(f"field {name!r} has dtype {values.dtype}, which PCD cannot store")
        columns[name] = _Column(name, values.reshape(n, -1))
    return columns


def _field_dtype(header: PCDHeader, name: str) -> np.dtype | None:
    return header.dtypes[header.fields.index(name)] if name in header.fields else None


def _ordered_columns(cloud: PointCloud) -> list[_Column | tuple[int, int]]:
    """The columns to write: the source file's order (with its ``_`` padding) where it fits the cloud.

    A padding field is given as ``(size, count)``.
    """
    header = cloud.metadata.get(HEADER_KEY)
    columns = _natural_columns(cloud, header)
    if header is None:
        return list(columns.values())
    ordered: list[_Column | tuple[int, int]] = []
    for name, size, count in zip(header.fields, header.sizes, header.counts):
        if name == "_":
            ordered.append((size, count))
        elif name in columns:
            ordered.append(columns.pop(name))
    return ordered + list(columns.values())


def write_pcd(path: str | os.PathLike, cloud: PointCloud, *, data: str = "binary_compressed") -> None:
    """Write a cloud as a PCD v0.7 file, atomically.

    Parameters
    ----------
    path : path-like
    cloud : PointCloud
        ``rgb`` is packed as PCL does (``rgb`` as F 4, or ``rgba`` as U 4 when ``fields["alpha"]``
        holds uint8 alpha); fields keep their dtype (bool as U 1, float16 as F 4).
    data : {"ascii", "binary", "binary_compressed"}
        The DATA kind.

    Notes
    -----
    A cloud returned by :func:`read_pcd` carries its file's header in ``metadata["pcd_header"]``
    (kept by ``select`` and ``with_fields``); the fields then keep the file's order, packed-colour
    type and ``_`` padding (written as zeros), so a read-write cycle reproduces the file's layout
    and values exactly.
    """
    if data not in DATA_KINDS:
        raise InvalidInputError(f"unknown PCD data kind {data!r}; expected one of {', '.join(DATA_KINDS)}")
    n = len(cloud)
    if n == 0:
        raise InvalidInputError("cannot write an empty cloud")
    columns = _ordered_columns(cloud)
    fields, sizes, types, counts, arrays = [], [], [], [], []
    for col in columns:
        if isinstance(col, tuple):
            size, count = col
            values = np.zeros((n, count), dtype=_DTYPES["U", size])
            name = "_"
        else:
            name, values = col.name, col.values
        dtype = values.dtype.newbyteorder("<") if values.dtype.itemsize > 1 else values.dtype
        arrays.append(np.ascontiguousarray(values, dtype=dtype))
        fields.append(name)
        sizes.append(dtype.itemsize)
        types.append(_KINDS[dtype.kind])
        counts.append(values.shape[1])
    width, height = (cloud.width, cloud.height) if cloud.width is not None else (n, 1)
    viewpoint = tuple(cloud.viewpoint) if cloud.viewpoint is not None else _DEFAULT_VIEWPOINT
    header = PCDHeader(
        "0.7", tuple(fields), tuple(sizes), tuple(types), tuple(counts), width, height, viewpoint, n, data
    )
    write_bytes_atomic(path, header.to_text().encode("ascii") + _BODY_WRITERS[data](fields, arrays))


def _body_binary(fields: list[str], arrays: list[np.ndarray]) -> bytes:
    record = np.dtype([(f"f{i}", a.dtype, (a.shape[1],)) for i, a in enumerate(arrays)])
    rows = np.empty(len(arrays[0]), dtype=record)
    for i, a in enumerate(arrays):
        rows[f"f{i}"] = a
    return rows.tobytes()


def _body_compressed(fields: list[str], arrays: list[np.ndarray]) -> bytes:
    raw = b"".join(a.T.tobytes() if a.shape[1] == 1 else a.tobytes() for a in arrays)
    # LZF can grow incompressible data by up to 1/32 plus a little; allow that much room.
    packed = lzf.compress(raw, len(raw) + len(raw) // 16 + 64)
    return np.array([len(packed), len(raw)], dtype="<u4").tobytes() + packed


def _body_ascii(fields: list[str], arrays: list[np.ndarray]) -> bytes:
    formats, blocks = [], []
    for name, a in zip(fields, arrays):
        if a.dtype.kind == "f" and name in _COLOURS and a.dtype.itemsize == 4:
            a = a.view("<u4")  # as PCL: packed colours as the integer of their bits (some are NaN floats)
        fmt = "%d" if a.dtype.kind in "iu" else ("%.9g" if a.dtype.itemsize == 4 else "%.17g")
        formats += [fmt] * a.shape[1]
        blocks.append(a.astype(object) if a.dtype.kind in "iu" else a.astype(np.float64))
    buffer = io.StringIO()
    np.savetxt(buffer, np.concatenate(blocks, axis=1), fmt=formats, delimiter=" ")
    return buffer.getvalue().encode("ascii")


_BODY_WRITERS = {"ascii": _body_ascii, "binary": _body_binary, "binary_compressed": _body_compressed}
