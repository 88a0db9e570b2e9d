"""Triangle meshes (OFF, OBJ, STL, PLY, GLB/glTF) as ``trimesh.Trimesh``, and surface sampling.

OFF has its own fast reader that also accepts the malformed ModelNet40 header, where the counts
follow ``OFF`` on the same line (``OFF3514 3546 0``); the other formats go through trimesh, and a
multi-part scene (OBJ groups, GLB nodes) is merged into one mesh with its node transforms applied.
A PLY header (:func:`scenelabel.io.ply.read_ply_header`) and the chunk lengths of a GLB are
checked before trimesh sees the file, and every mesh is checked after loading: three finite
coordinates per vertex, three indices per face, each naming an existing vertex.
"""

from __future__ import annotations

import os
import re
import struct
from pathlib import Path

import numpy as np
import trimesh

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.io._limits import check_count, library_errors
from scenelabel.io.ply import read_ply_header
from scenelabel.types import PointCloud

MESH_SUFFIXES = (".off", ".obj", ".stl", ".ply", ".glb", ".gltf")
UP_AXES = ("z", "y")
# y-up to z-up: a +90 degree turn about x takes +y to +z.
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_MAX_POINTS = 50_000_000  # beyond this a sample is almost surely a units mistake, and would exhaust memory
_OFF_HEADER = re.compile(r"^\s*(C?N?OFF)(.*)$", re.DOTALL)


def _numbers(path: Path, lines: list[str], what: str) -> np.ndarray:
    try:
        return np.array(" ".join(lines).split(), dtype=np.float64)
    except ValueError:
        raise FormatError(path, f"OFF {what} hold a value that is not a number") from None


def _read_off(path: Path) -> trimesh.Trimesh:
    try:
        text = path.read_text(encoding="ascii")
    except UnicodeDecodeError:
        raise FormatError(path, "not an ascii OFF file") from None
    match = _OFF_HEADER.match(text)
    if match is None:
        raise FormatError(path, "not an OFF file: it does not start with OFF")
    kind, rest = match.groups()
    lines = [line.split("#", 1)[0].strip() for line in rest.splitlines()]
    lines = [line for line in lines if line]
    try:
        nv, nf = (int(v) for v in lines[0].split()[:2])
    except (IndexError, ValueError):
        raise FormatError(path, "OFF header lacks the vertex and face counts") from None
    # the shortest vertex or face line is two characters ("0\n")
    check_count(path, "vertices", nv, available=len(text), bytes_each=2)
    check_count(path, "faces", nf, available=len(text), bytes_each=2)
    if len(lines) < 1 + nv + nf:
        raise FormatError(
            path, f"truncated: OFF header promises {nv} vertices and {nf} faces, the file has {len(lines) - 1} lines"
        )
    vertex_lines, face_lines = lines[1 : 1 + nv], lines[1 + nv : 1 + nv + nf]
    width = len(vertex_lines[0].split()) if nv else 3
    values = _numbers(path, vertex_lines, "vertices")
    if values.size != nv * width or width < 3:
        raise FormatError(path, "OFF vertex lines do not all hold the same number of values (x y z ...)")
    values = values.reshape(nv, width)
    vertices = values[:, :3]
    vertex_colors = values[:, 3:6] if kind.startswith("C") and width >= 6 else None
    faces, face_colors = _off_faces(path, face_lines, nv)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    if face_colors is not None:
        mesh.visual.face_colors = _as_uint8_colors(face_colors)
    elif vertex_colors is not None:
        mesh.visual.vertex_colors = _as_uint8_colors(vertex_colors)
    return mesh


def _off_faces(path: Path, lines: list[str], nv: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Faces (polygons triangulated as fans) and optional per-triangle colours of an OFF file."""
    if not lines:
        return np.zeros((0, 3), dtype=np.int64), None
    first = lines[0].split()
    k = int(first[0]) if first[0].isdigit() else -1
    values = _numbers(path, lines, "faces")
    if not np.isfinite(values).all():
        raise FormatError(path, "OFF faces hold NaN or infinite values")
    colors = None
    if k >= 3 and values.size == len(lines) * (k + 1) and (values[:: k + 1] == k).all():
        # every face has k corners and nothing else: one block
        corners = values.reshape(len(lines), k + 1)[:, 1:]
        if not ((corners == np.round(corners)) & (np.abs(corners) < 2**62)).all():  # int64 would wrap
            raise FormatError(path, "OFF faces hold vertex indices that are not integers")
        blocks = [(corners.astype(np.int64), np.arange(len(lines)))]
    else:  # mixed polygon sizes or per-face colours: line by line
        blocks, colour_rows = [], []
        for i, line in enumerate(lines):
            row = line.split()
            try:
                k = int(row[0])
                polygon = np.array(row[1 : 1 + k], dtype=np.int64)
                colour_rows.append([float(v) for v in row[1 + k : 4 + k]])
            except (ValueError, OverflowError):
                raise FormatError(path, f"bad OFF face line {line[:60]!r}") from None
            if k < 3 or len(polygon) != k:
                raise FormatError(
                    path, f"bad OFF face line {line[:60]!r}: expected a count >= 3 then that many indices"
                )
            blocks.append((polygon[None, :], np.array([i])))
        if all(len(c) == 3 for c in colour_rows):
            colors = np.array(colour_rows)
    triangles, owner = [], []
    for polygons, rows in blocks:
        for j in range(1, polygons.shape[1] - 1):
            triangles.append(polygons[:, [0, j, j + 1]])
            owner.append(rows)
    faces = np.concatenate(triangles)
    if faces.min() < 0 or faces.max() >= nv:
        raise FormatError(path, f"OFF faces index vertices outside 0..{nv - 1}")
    return faces, None if colors is None else colors[np.concatenate(owner)]


def _as_uint8_colors(colors: np.ndarray) -> np.ndarray:
    if colors.size and colors.max() <= 1.0:  # OFF colours may be floats in [0, 1]
        colors = colors * 255.0
    return np.clip(np.rint(colors), 0, 255).astype(np.uint8)


def _check_glb_chunks(path: Path) -> None:
    """Refuse GLB chunk lengths that run past the end of the file: trimesh reads (allocates) each one whole."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        offset = 12  # magic, version, total length
        f.seek(offset)
        while len(head := f.read(8)) == 8:
            (length,) = struct.unpack("<I", head[:4])
            if offset + 8 + length > size:
                raise FormatError(
                    path, f"truncated GLB: a chunk of {length} bytes at offset {offset}, the file holds {size}"
                )
            offset += 8 + length
            f.seek(offset)


def _read_with_trimesh(path: Path) -> trimesh.Trimesh:
    suffix = path.suffix.lower()
    if suffix == ".ply":
        read_ply_header(path)
    elif suffix == ".glb":
        _check_glb_chunks(path)
    with library_errors(path, "cannot read mesh"):
        loaded = trimesh.load(str(path), process=False)
        if isinstance(loaded, trimesh.Scene):
            parts = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
            if not parts:
                raise FormatError(path, "the file holds no triangle mesh")
            loaded = parts[0] if len(parts) == 1 else trimesh.util.concatenate(parts)
    if not isinstance(loaded, trimesh.Trimesh):
        raise FormatError(path, f"the file holds a {type(loaded).__name__}, not a triangle mesh")
    return loaded


def load_mesh(path: str | os.PathLike, *, unit_scale: float = 1.0, up_axis: str = "z") -> trimesh.Trimesh:
    """Load a triangle mesh.

    Parameters
    ----------
    path : path-like
        ``.off``, ``.obj``, ``.stl``, ``.ply``, ``.glb`` or ``.gltf``.
    unit_scale : float, default 1.0
        Factor from the file's units to metres (e.g. 0.01 for centimetres).
    up_axis : {"z", "y"}
        The file's up axis; ``"y"`` turns a y-up model so that z is up.

    Returns
    -------
    trimesh.Trimesh
        Vertices and faces as in the file (no merging), scenes merged into one mesh.

    Raises
    ------
    FormatError
        Missing file or directory, unknown suffix, a broken file, no faces, non-finite vertices.
    """
    path = Path(path)
    if up_axis not in UP_AXES:
        raise InvalidInputError(f"up_axis must be one of {', '.join(UP_AXES)}, got {up_axis!r}")
    if not unit_scale > 0:
        raise InvalidInputError(f"unit_scale must be positive, got {unit_scale}")
    if path.is_dir():
        raise FormatError(path, "is a directory, expected a mesh file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise FormatError(
            path, f"unknown mesh suffix {path.suffix or '(none)'!r}; expected one of {', '.join(MESH_SUFFIXES)}"
        )
    if not path.is_file():
        raise FormatError(path, "no such file")
    mesh = _read_off(path) if suffix == ".off" else _read_with_trimesh(path)
    _check_mesh(path, mesh)
    transform = np.eye(4)
    transform[:3, :3] = (_Y_UP_TO_Z_UP if up_axis == "y" else np.eye(3)) * unit_scale
    if not np.array_equal(transform, np.eye(4)):
        mesh.apply_transform(transform)
    return mesh


def _check_mesh(path: Path, mesh: trimesh.Trimesh) -> None:
    """Refuse what trimesh accepts but cannot compute with: short vertices, faces naming missing vertices."""
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if len(faces) == 0 or len(vertices) == 0:
        raise FormatError(path, "empty mesh: no faces")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise FormatError(path, "mesh vertices do not all hold three coordinates (x y z)")
    if not np.isfinite(vertices).all():
        raise FormatError(path, "mesh vertices have NaN or infinite coordinates")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
        raise FormatError(path, "mesh faces are not triangles of vertex indices")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise FormatError(path, f"mesh faces index vertices outside 0..{len(vertices) - 1}")


def _point_colors(mesh: trimesh.Trimesh, face: np.ndarray, barycentric: np.ndarray) -> np.ndarray | None:
    """RGB of sampled points from face colours, or vertex colours interpolated, when the mesh has them."""
    visual = mesh.visual
    if visual.kind == "texture":
        try:
            visual = visual.to_color()
        except Exception:  # a texture trimesh cannot sample: no colours rather than a failure
            return None
    if visual.kind == "face":
        return np.asarray(visual.face_colors)[face, :3]
    if visual.kind == "vertex":
        corner = np.asarray(visual.vertex_colors)[mesh.faces[face], :3].astype(np.float64)
        return np.einsum("nk,nkc->nc", barycentric, corner)
    return None


def sample_surface(
    mesh: trimesh.Trimesh,
    *,
    density: float | None = None,
    n_points: int | None = None,
    random_state: int | np.random.Generator | None = None,
) -> PointCloud:
    """Sample points uniformly on a mesh's surface.

    Give exactly one of ``density`` (points per square unit of area, so the expected density is
    the same everywhere and across meshes) or ``n_points``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    density : float, optional
        Points per square unit (per m^2 for a mesh in metres); ``round(density * area)`` points.
    n_points : int, optional
    random_state : int or numpy Generator, optional

    Returns
    -------
    PointCloud
        ``xyz`` (float64), ``normals`` = the normals of the faces sampled, ``rgb`` from face or
        vertex colours when the mesh has them, and ``fields["face"]`` (int64) the face index of
        each point.
    """
    if (density is None) == (n_points is None):
        raise InvalidInputError("give exactly one of density or n_points")
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    total = float(area.sum())
    if not total > 0:
        raise InvalidInputError("cannot sample a mesh with zero surface area")
    if density is not None:
        if not density > 0:
            raise InvalidInputError(f"density must be positive, got {density}")
        n_points = max(1, int(round(density * total)))
    if n_points < 1:
        raise InvalidInputError(f"n_points must be positive, got {n_points}")
    if n_points > _MAX_POINTS:
        raise InvalidInputError(
            f"{n_points} points asked for (area {total:.4g} square units); the limit is {_MAX_POINTS}: "
            "lower the density or scale the mesh to metres (load_mesh(..., unit_scale=))"
        )
    rng = np.random.default_rng(random_state)
    face = np.searchsorted(np.cumsum(area), rng.random(n_points) * total, side="right")
    face = np.minimum(face, len(area) - 1)
    # Uniform barycentric coordinates by the square-root rule (Osada et al. 2002).
    r1, r2 = np.sqrt(rng.random(n_points)), rng.random(n_points)
    barycentric = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)
    corners = np.asarray(mesh.vertices, dtype=np.float64)[mesh.faces[face]]
    xyz = np.einsum("nk,nkc->nc", barycentric, corners)
    return PointCloud(
        xyz=xyz,
        rgb=_point_colors(mesh, face, barycentric),
        normals=np.asarray(mesh.face_normals, dtype=np.float32)[face],
        fields={"face": face.astype(np.int64)},
    )
