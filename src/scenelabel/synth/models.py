"""Object models for synthetic scenes: procedural families and a user's CAD folders.

Every model, whatever its source, is an :class:`ObjectModel`: a class name, a coloured
``trimesh.Trimesh`` in metres (z up, resting on ``z = 0``, centred in x and y) and a note of
where it came from. A :class:`ModelLibrary` gathers the sources of every class and samples
models from them.

The built-in procedural families cover the HMP3D paper's nine classes (five tabletop objects,
four kinds of furniture) and a set of distractors found in homes and offices, used only as
negatives and clutter. Each family draws its shape parameters (proportions, handle, rim,
legs, arms, back), colours and simple per-face textures from a random generator, within
real-world size ranges.

Notes
-----
HMP3D (section V.A.1) downloads its models from Trimble 3D Warehouse; offline we build them
procedurally instead, and let users add their own CAD files (:meth:`ModelLibrary.from_directory`).
The paper normalises every model to unit length along its longest side before its random
scale in [0.85, 1]; our models carry real-world sizes, so that scale applies to the real
size (the size ranges below are the sizes at scale 1).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Mapping

import numpy as np
import trimesh

from scenelabel.errors import FormatError, InvalidInputError

TABLETOP_CLASSES = ("bowl", "cap", "cereal_box", "coffee_mug", "soda_can")
FURNITURE_CLASSES = ("chair", "coffee_table", "sofa", "table")
CLASSES = TABLETOP_CLASSES + FURNITURE_CLASSES
TABLETOP_DISTRACTORS = ("books", "bottle", "box", "keyboard", "lamp", "monitor", "plant")
FLOOR_DISTRACTORS = ("bin", "bookshelf", "cabinet", "floor_lamp", "floor_plant")
DISTRACTOR_CLASSES = TABLETOP_DISTRACTORS + FLOOR_DISTRACTORS

MESH_SUFFIXES = (".obj", ".off", ".ply", ".stl", ".glb")

# Objects whose longest side is below this are placed on tables, others on the floor
# (for user classes whose placement is not known by name).
_TABLETOP_MAX_EXTENT = 0.6


@dataclass
class ObjectModel:
    """A coloured mesh of one object in metres: z up, resting on ``z = 0``, centred in x/y.

    Parameters
    ----------
    class_name : str
    mesh : trimesh.Trimesh
        With per-face colours (``mesh.visual.face_colors``, (F, 4) uint8).
    source : str
        ``"procedural:<family>"`` or the path of the CAD file.
    """

    class_name: str
    mesh: trimesh.Trimesh
    source: str

    @property
    def size(self) -> np.ndarray:
        """Bounding-box extents (x, y, z), shape (3,), metres."""
        return np.asarray(self.mesh.extents, dtype=np.float64)


# --------------------------------------------------------------------------- parameters


class _Params:
    """Shape parameters drawn from ranges, any of them fixed by a user's ``variant``."""

    def __init__(self, rng: np.random.Generator, variant: Mapping | None):
        self.rng = rng
        self.variant = dict(variant or {})
        self._used: set[str] = set()

    def _fixed(self, name: str):
        self._used.add(name)
        return self.variant.get(name)

    def uniform(self, name: str, lo: float, hi: float) -> float:
        value = self._fixed(name)
        return float(self.rng.uniform(lo, hi)) if value is None else float(value)

    def flag(self, name: str, p: float) -> bool:
        value = self._fixed(name)
        return bool(self.rng.random() < p) if value is None else bool(value)

    def integer(self, name: str, lo: int, hi: int) -> int:
        """An integer in ``[lo, hi]`` (both included)."""
        value = self._fixed(name)
        return int(self.rng.integers(lo, hi + 1)) if value is None else int(value)

    def color(self, name: str, palette: np.ndarray, jitter: float = 14.0) -> np.ndarray:
        value = self._fixed(name)
        if value is not None:
            return np.asarray(value, dtype=np.float64)[:3]
        base = palette[self.rng.integers(len(palette))].astype(np.float64)
        return np.clip(base + self.rng.normal(0.0, jitter, 3), 0, 255)

    def check(self, family: str) -> None:
        unknown = set(self.variant) - self._used
        if unknown:
            raise InvalidInputError(
                f"unknown shape parameters {sorted(unknown)} for {family}; known: {', '.join(sorted(self._used))}"
            )


_WOOD = np.array([[150, 111, 51], [120, 81, 45], [181, 136, 99], [92, 64, 51], [205, 170, 125], [60, 40, 30]])
_PAINT = np.array([[240, 240, 235], [40, 40, 40], [95, 95, 100], [180, 40, 35], [30, 70, 130], [200, 200, 190]])
_FABRIC = np.array(
    [
        [120, 120, 130],
        [60, 70, 110],
        [150, 40, 40],
        [190, 180, 160],
        [70, 100, 70],
        [45, 45, 50],
        [210, 205, 195],
        [130, 90, 60],
    ]
)
_VIVID = np.array(
    [
        [220, 30, 30],
        [30, 120, 220],
        [250, 200, 20],
        [30, 160, 60],
        [240, 120, 20],
        [130, 40, 160],
        [240, 240, 240],
        [20, 20, 20],
        [200, 60, 140],
        [60, 200, 200],
    ]
)
_CERAMIC = np.array(
    [
        [245, 245, 240],
        [230, 225, 210],
        [40, 60, 120],
        [170, 40, 40],
        [60, 130, 80],
        [30, 30, 30],
        [240, 200, 80],
        [150, 150, 155],
    ]
)
_METAL = np.array([[190, 190, 195], [160, 160, 165], [210, 210, 215]])
_GREEN = np.array([[40, 110, 40], [60, 140, 50], [30, 90, 45], [80, 130, 40]])
_DARK = np.array([[25, 25, 28], [45, 45, 50], [70, 70, 75]])


# --------------------------------------------------------------------------- mesh helpers


def _paint(mesh: trimesh.Trimesh, color: np.ndarray) -> trimesh.Trimesh:
    colors = np.empty((len(mesh.faces), 4), dtype=np.uint8)
    colors[:, :3] = np.clip(np.rint(color), 0, 255)
    colors[:, 3] = 255
    mesh.visual.face_colors = colors
    return mesh


def _recolor(mesh: trimesh.Trimesh, mask: np.ndarray, color: np.ndarray) -> None:
    colors = np.array(mesh.visual.face_colors)
    colors[mask, :3] = np.clip(np.rint(color), 0, 255)
    mesh.visual.face_colors = colors


def _box(extents, center, color) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(center)
    return _paint(mesh, color)


def _cylinder(radius: float, z0: float, z1: float, color, xy=(0.0, 0.0), sections: int = 24) -> trimesh.Trimesh:
    mesh = trimesh.creation.cylinder(radius=radius, height=z1 - z0, sections=sections)
    mesh.apply_translation([xy[0], xy[1], (z0 + z1) / 2])
    return _paint(mesh, color)


def _revolve(profile_rz: np.ndarray, color, sections: int = 32) -> trimesh.Trimesh:
    """Surface of revolution about z of a (radius, height) polyline."""
    mesh = trimesh.creation.revolve(np.asarray(profile_rz, dtype=np.float64), sections=sections)
    return _paint(mesh, color)


def _shell_profile(
    radius_at: Callable[[np.ndarray], np.ndarray],
    height: float,
    thickness: float,
    n: int = 12,
    bottom: float | None = None,
) -> np.ndarray:
    """Closed (r, z) profile of an open-topped vessel with walls ``thickness`` thick."""
    bottom = thickness if bottom is None else bottom
    z = np.linspace(0.0, height, n)
    outer = np.c_[radius_at(z), z]
    zi = np.linspace(height, bottom, n)
    inner = np.c_[np.maximum(radius_at(zi) - thickness, 1e-4), zi]
    return np.vstack([[0.0, 0.0], outer, inner, [0.0, bottom]])


def _tube(path: np.ndarray, radius: float, color, sides: int = 10) -> trimesh.Trimesh:
    """A tube of circular section along a 3D polyline (open ends)."""
    path = np.asarray(path, dtype=np.float64)
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    ref = np.array([0.0, 1.0, 0.0]) if abs(tangents[0, 1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(tangents, ref)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangents, normal)
    angles = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    rings = path[:, None, :] + radius * (
        np.cos(angles)[None, :, None] * normal[:, None, :] + np.sin(angles)[None, :, None] * binormal[:, None, :]
    )
    vertices = rings.reshape(-1, 3)
    i, j = np.meshgrid(np.arange(len(path) - 1), np.arange(sides), indexing="ij")
    a = i * sides + j
    b = i * sides + (j + 1) % sides
    c = a + sides
    d = b + sides
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return _paint(trimesh.Trimesh(vertices, faces, process=False), color)


def _prism(polygon: np.ndarray, z0: float, z1: float, color) -> trimesh.Trimesh:
    """Extrusion of a convex counter-clockwise 2D polygon between heights z0 and z1."""
    polygon = np.asarray(polygon, dtype=np.float64)
    k = len(polygon)
    vertices = np.vstack([np.c_[polygon, np.full(k, z0)], np.c_[polygon, np.full(k, z1)]])
    idx = np.arange(k)
    nxt = (idx + 1) % k
    sides = np.concatenate([np.c_[idx, nxt, nxt + k], np.c_[idx, nxt + k, idx + k]])
    fan = np.c_[np.zeros(k - 2, int), np.arange(1, k - 1), np.arange(2, k)]
    faces = np.concatenate([sides, fan[:, ::-1], fan + k])
    return _paint(trimesh.Trimesh(vertices, faces, process=False), color)


def _fine_box(extents, center, color, max_edge: float) -> trimesh.Trimesh:
    """A box subdivided into faces no longer than ``max_edge``, for per-face textures."""
    box = trimesh.creation.box(extents=extents)
    vertices, faces = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=max_edge)
    mesh = trimesh.Trimesh(vertices + np.asarray(center, dtype=np.float64), faces, process=False)
    return _paint(mesh, color)


def _legs(
    xy_half: tuple[float, float], inset: float, width: float, z0: float, z1: float, color, round_legs: bool
) -> list[trimesh.Trimesh]:
    hx, hy = xy_half
    parts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (hx - inset - width / 2), sy * (hy - inset - width / 2)
            if round_legs:
                parts.append(_cylinder(width / 2, z0, z1, color, xy=(x, y), sections=12))
            else:
                parts.append(_box((width, width, z1 - z0), (x, y, (z0 + z1) / 2), color))
    return parts


def _join(parts: Iterable[trimesh.Trimesh]) -> trimesh.Trimesh:
    return trimesh.util.concatenate(list(parts))


# --------------------------------------------------------------------------- tabletop families


def _bowl(p: _Params) -> trimesh.Trimesh:
    diameter = p.uniform("diameter", 0.12, 0.20)
    height = min(p.uniform("height", 0.05, 0.08), 0.55 * diameter)
    base = p.uniform("base_ratio", 0.35, 0.6) * diameter / 2
    curve = p.uniform("curvature", 0.45, 0.9)
    thickness = p.uniform("thickness", 0.003, 0.006)
    top = diameter / 2
    profile = _shell_profile(lambda z: base + (top - base) * (z / height) ** curve, height, thickness, n=14)
    mesh = _revolve(profile, p.color("color", _CERAMIC), sections=40)
    centroids = mesh.triangles_center
    radial = np.linalg.norm(centroids[:, :2], axis=1)
    outer_r = base + (top - base) * (np.clip(centroids[:, 2], 0, height) / height) ** curve
    inside = radial < outer_r - thickness / 2
    _recolor(mesh, inside, p.color("inner_color", _CERAMIC))
    if p.flag("rim_band", 0.4):
        _recolor(mesh, (centroids[:, 2] > height * 0.8) & ~inside, p.color("band_color", _VIVID))
    return mesh


def _coffee_mug(p: _Params) -> trimesh.Trimesh:
    height = p.uniform("height", 0.08, 0.12)
    radius = p.uniform("diameter", 0.07, 0.095) / 2
    taper = p.uniform("taper", 0.82, 1.0)
    thickness = p.uniform("thickness", 0.004, 0.006)
    profile = _shell_profile(lambda z: radius * (taper + (1 - taper) * z / height), height, thickness, n=12)
    body = _revolve(profile, p.color("color", _CERAMIC), sections=36)
    centroids = body.triangles_center
    radial = np.linalg.norm(centroids[:, :2], axis=1)
    inside = radial < radius * (taper + (1 - taper) * np.clip(centroids[:, 2], 0, height) / height) - thickness / 2
    _recolor(body, inside, p.color("inner_color", _CERAMIC))
    if p.flag("band", 0.35):
        z0 = p.uniform("band_low", 0.3, 0.55) * height
        _recolor(
            body,
            ~inside & (centroids[:, 2] > z0) & (centroids[:, 2] < z0 + 0.25 * height),
            p.color("band_color", _VIVID),
        )
    parts = [body]
    if p.flag("handle", 0.95):
        reach = p.uniform("handle_reach", 0.02, 0.035)
        low, high = p.uniform("handle_low", 0.12, 0.3) * height, p.uniform("handle_high", 0.75, 0.9) * height
        t = np.linspace(-np.pi / 2, np.pi / 2, 14)
        mid, half = (low + high) / 2, (high - low) / 2
        wall = radius - thickness / 2
        x = wall + reach * np.cos(t) * p.uniform("handle_squareness", 1.0, 1.25)
        path = np.c_[np.maximum(x, wall), np.zeros_like(t), mid + half * np.sin(t)]
        path = np.vstack([[wall - thickness, 0, path[0, 2]], path, [wall - thickness, 0, path[-1, 2]]])
        handle_color = (
            p.color("handle_color", _CERAMIC) if p.flag("contrast_handle", 0.2) else body.visual.face_colors[0, :3]
        )
        parts.append(_tube(path, p.uniform("handle_thickness", 0.004, 0.007), handle_color))
    return _join(parts)


def _soda_can(p: _Params) -> trimesh.Trimesh:
    height = p.uniform("height", 0.115, 0.125)
    radius = p.uniform("diameter", 0.064, 0.068) / 2
    neck = p.uniform("neck", 0.8, 0.88) * radius
    z = np.r_[0.0, 0.004, np.linspace(0.012, height - 0.014, 12), height - 0.004, height]
    r = np.interp(
        z,
        [0, 0.004, 0.012, height - 0.014, height - 0.004, height],
        [radius * 0.8, radius * 0.97, radius, radius, neck, neck],
    )
    profile = np.vstack([[0, 0], np.c_[r, z], [neck * 0.92, height], [neck * 0.9, height - 0.003], [0, height - 0.003]])
    mesh = _revolve(profile, p.color("color", _VIVID), sections=36)
    cz = mesh.triangles_center[:, 2]
    metal = p.color("metal_color", _METAL, 6.0)
    _recolor(mesh, (cz < 0.012) | (cz > height - 0.014), metal)
    for k in range(p.integer("bands", 1, 3)):
        z0 = p.uniform(f"band{k}_low", 0.15, 0.75) * height
        _recolor(
            mesh,
            (cz > z0) & (cz < z0 + p.uniform(f"band{k}_width", 0.06, 0.2) * height) & (cz < height - 0.014),
            p.color(f"band{k}_color", _VIVID),
        )
    return mesh


def _cap(p: _Params) -> trimesh.Trimesh:
    radius = p.uniform("radius", 0.088, 0.102)
    crown = p.uniform("crown_height", 0.075, 0.1)
    length = p.uniform("length_ratio", 1.0, 1.12)
    theta = np.linspace(0.0, np.pi / 2, 12)
    outer = np.c_[radius * np.cos(theta), crown * np.sin(theta)]
    inner = np.c_[(radius - 0.003) * np.cos(theta[::-1]), (crown - 0.003) * np.sin(theta[::-1])]
    dome = _revolve(np.vstack([outer, inner]), p.color("color", _FABRIC), sections=36)
    dome.apply_scale([length, 1.0, 1.0])
    centroids = dome.triangles_center
    if p.flag("front_logo", 0.5):
        front = (
            (centroids[:, 0] > 0.4 * radius)
            & (np.abs(centroids[:, 1]) < 0.35 * radius)
            & (centroids[:, 2] > 0.3 * crown)
            & (centroids[:, 2] < 0.75 * crown)
        )
        _recolor(dome, front, p.color("logo_color", _VIVID))
    brim_len = p.uniform("brim_length", 0.06, 0.085)
    phi = np.linspace(-np.pi / 2, np.pi / 2, 15)
    outline = np.c_[(radius * length + brim_len) * np.cos(phi) * 0.999, radius * 0.95 * np.sin(phi)]
    outline[:, 0] = np.maximum(outline[:, 0], 0.0)
    brim = _prism(outline, 0.0, p.uniform("brim_thickness", 0.003, 0.006), p.color("brim_color", _FABRIC))
    pitch = math.radians(p.uniform("brim_pitch", 0.0, 12.0))
    brim.apply_transform(trimesh.transformations.rotation_matrix(pitch, [0, 1, 0], [radius * length * 0.6, 0, 0]))
    button = trimesh.creation.icosphere(subdivisions=1, radius=0.007)
    button.apply_translation([0, 0, crown - 0.002])
    return _join([dome, brim, _paint(button, dome.visual.face_colors[0, :3])])


def _cereal_box(p: _Params) -> trimesh.Trimesh:
    width = p.uniform("width", 0.19, 0.30)
    depth = p.uniform("depth", 0.05, 0.09)
    height = p.uniform("height", 0.22, 0.32)
    mesh = _fine_box((width, depth, height), (0, 0, height / 2), p.color("color", _VIVID), max_edge=0.025)
    c = mesh.triangles_center
    n = mesh.face_normals
    panel = np.abs(n[:, 1]) > 0.9
    side = np.abs(n[:, 0]) > 0.9
    _recolor(mesh, side, p.color("side_color", _VIVID))
    _recolor(mesh, np.abs(n[:, 2]) > 0.9, p.color("top_color", _CERAMIC))
    # A title band near the top and a picture patch in the middle of the front and back panels.
    top_band = p.uniform("band_height", 0.12, 0.25) * height
    _recolor(mesh, panel & (c[:, 2] > height - top_band), p.color("band_color", _VIVID))
    pw, ph = p.uniform("patch_width", 0.4, 0.8) * width, p.uniform("patch_height", 0.25, 0.5) * height
    pz = p.uniform("patch_center", 0.3, 0.55) * height
    _recolor(mesh, panel & (np.abs(c[:, 0]) < pw / 2) & (np.abs(c[:, 2] - pz) < ph / 2), p.color("patch_color", _VIVID))
    return mesh


# --------------------------------------------------------------------------- furniture families


def _top(p: _Params, length: float, width: float, z: float, thickness: float, color, round_p: float):
    """A table top; round with probability ``round_p`` (diameter the mean of length and width)."""
    if p.flag("round", round_p):
        radius = (length + width) / 4
        return _cylinder(radius, z - thickness, z, color, sections=40), (radius / math.sqrt(2),) * 2
    return _box((length, width, thickness), (0, 0, z - thickness / 2), color), (length / 2, width / 2)


def _table(p: _Params) -> trimesh.Trimesh:
    height = p.uniform("height", 0.70, 0.78)
    length = p.uniform("length", 1.0, 1.8)
    width = min(p.uniform("width", 0.6, 0.9), length)
    thickness = p.uniform("thickness", 0.025, 0.045)
    color = p.color("color", np.vstack([_WOOD, _PAINT]))
    top, half = _top(p, length, width, height, thickness, color, 0.2)
    leg_color = p.color("leg_color", np.vstack([_WOOD, _DARK, _METAL]))
    parts = [top]
    if p.flag("pedestal", 0.15):
        parts += [
            _cylinder(p.uniform("pedestal_radius", 0.04, 0.08), 0.03, height - thickness, leg_color),
            _cylinder(min(half) * 0.8, 0.0, 0.03, leg_color, sections=28),
        ]
    else:
        leg = p.uniform("leg_width", 0.04, 0.07)
        inset = p.uniform("leg_inset", 0.02, 0.08)
        parts += _legs(half, inset, leg, 0.0, height - thickness, leg_color, p.flag("round_legs", 0.4))
        if p.flag("apron", 0.5):
            apron = p.uniform("apron_height", 0.06, 0.1)
            hx, hy = half[0] - inset - leg / 2, half[1] - inset - leg / 2
            z = height - thickness - apron / 2
            parts += [_box((2 * hx, 0.02, apron), (0, s * hy, z), color) for s in (-1, 1)]
            parts += [_box((0.02, 2 * hy, apron), (s * hx, 0, z), color) for s in (-1, 1)]
    return _join(parts)


def _coffee_table(p: _Params) -> trimesh.Trimesh:
    height = p.uniform("height", 0.35, 0.50)
    length = p.uniform("length", 0.8, 1.3)
    width = min(p.uniform("width", 0.45, 0.75), length)
    thickness = p.uniform("thickness", 0.02, 0.05)
    color = p.color("color", np.vstack([_WOOD, _PAINT]))
    top, half = _top(p, length, width, height, thickness, color, 0.2)
    parts = [top]
    if p.flag("panel_sides", 0.25):
        panel = p.uniform("panel_thickness", 0.025, 0.05)
        parts += [
            _box(
                (panel, 2 * half[1] * 0.95, height - thickness),
                (s * (half[0] * 0.95 - panel / 2), 0, (height - thickness) / 2),
                color,
            )
            for s in (-1, 1)
        ]
    else:
        leg = p.uniform("leg_width", 0.035, 0.07)
        inset = p.uniform("leg_inset", 0.01, 0.06)
        parts += _legs(
            half,
            inset,
            leg,
            0.0,
            height - thickness,
            p.color("leg_color", np.vstack([_WOOD, _DARK])),
            p.flag("round_legs", 0.4),
        )
    if p.flag("shelf", 0.4):
        shelf_z = p.uniform("shelf_height", 0.08, 0.16)
        parts.append(_box((2 * half[0] * 0.85, 2 * half[1] * 0.85, 0.02), (0, 0, shelf_z), color))
    return _join(parts)


def _chair(p: _Params) -> trimesh.Trimesh:
    if p.flag("swivel", 0.5):
        return _office_chair(p)
    seat_h = p.uniform("seat_height", 0.42, 0.48)
    width = p.uniform("seat_width", 0.40, 0.50)
    depth = p.uniform("seat_depth", 0.40, 0.50)
    thick = p.uniform("seat_thickness", 0.03, 0.07)
    top = p.uniform("back_height", 0.80, 1.00)
    color = p.color("color", np.vstack([_WOOD, _PAINT, _FABRIC]))
    seat_color = p.color("seat_color", _FABRIC) if p.flag("cushion", 0.5) else color
    leg = p.uniform("leg_width", 0.025, 0.045)
    parts = [_box((width, depth, thick), (0, 0, seat_h - thick / 2), seat_color)]
    parts += _legs((width / 2, depth / 2), 0.0, leg, 0.0, seat_h - thick, color, p.flag("round_legs", 0.4))
    back_t = p.uniform("back_thickness", 0.025, 0.05)
    back_y = -depth / 2 + back_t / 2
    back_z0 = seat_h + p.uniform("back_gap", 0.0, 0.12)
    if p.flag("slats", 0.35):
        rail = 0.06
        parts.append(_box((width, back_t, rail), (0, back_y, top - rail / 2), color))
        n = p.integer("slat_count", 2, 5)
        slat_w = width / (2 * n + 1)
        for k in range(n):
            x = -width / 2 + slat_w * (2 * k + 1.5)
            parts.append(
                _box((slat_w, back_t * 0.8, top - rail - back_z0), (x, back_y, (back_z0 + top - rail) / 2), color)
            )
        posts = [(s * (width / 2 - leg / 2), back_y) for s in (-1, 1)]
        parts += [_box((leg, back_t, top - seat_h), (x, y, (seat_h + top) / 2), color) for x, y in posts]
    else:
        parts.append(_box((width, back_t, top - back_z0), (0, back_y, (back_z0 + top) / 2), seat_color))
        if back_z0 > seat_h + 0.01:
            parts += [
                _box(
                    (leg, back_t, back_z0 - seat_h), (s * (width / 2 - leg / 2), back_y, (seat_h + back_z0) / 2), color
                )
                for s in (-1, 1)
            ]
    tilt = math.radians(p.uniform("back_tilt", 0.0, 12.0))
    back = _join(parts[5:])
    back.apply_transform(trimesh.transformations.rotation_matrix(-tilt, [1, 0, 0], [0, back_y, seat_h]))
    parts = parts[:5] + [back]
    if p.flag("arms", 0.3):
        arm_h = seat_h + p.uniform("arm_height", 0.18, 0.25)
        for s in (-1, 1):
            x = s * (width / 2 - 0.02)
            parts.append(_box((0.04, depth * 0.9, 0.03), (x, 0.0, arm_h), color))
            parts.append(_box((0.03, 0.03, arm_h - seat_h), (x, depth * 0.4, (arm_h + seat_h) / 2), color))
    return _join(parts)


def _office_chair(p: _Params) -> trimesh.Trimesh:
    """A swivel chair: a padded seat and back on a column over a five-spoked base on casters.

    Offices are full of them, and they share nothing under the seat with a four-legged chair:
    a chair classifier that had seen only legs recognised none of a real meeting room's
    (docs/scene.md, the office benchmark). Sizes are those of real office chairs.
    """
    seat_h = p.uniform("seat_height", 0.44, 0.52)
    width = p.uniform("seat_width", 0.48, 0.55)
    depth = p.uniform("seat_depth", 0.45, 0.52)
    thick = p.uniform("seat_thickness", 0.06, 0.10)
    top = p.uniform("back_height", 0.90, 1.05)
    upholstery = p.color("color", np.vstack([_FABRIC, _DARK]))
    frame = p.color("frame_color", np.vstack([_DARK, _METAL]))
    reach = p.uniform("base_radius", 0.32, 0.36)
    caster = p.uniform("caster_height", 0.05, 0.07)
    hub = caster + 0.03
    turn = p.uniform("base_turn", 0.0, 2 * math.pi / 5)
    parts = [_cylinder(0.045, caster, hub + 0.02, frame, sections=16)]
    for k in range(5):
        angle = turn + 2 * math.pi * k / 5
        tip = reach * np.array([math.cos(angle), math.sin(angle)])
        spoke = _box((reach, 0.045, 0.03), (reach / 2, 0.0, caster + 0.015), frame)
        spoke.apply_transform(trimesh.transformations.rotation_matrix(angle, [0, 0, 1]))
        parts += [spoke, _cylinder(0.025, 0.0, caster, _DARK[0], xy=tip, sections=10)]
    parts.append(_cylinder(p.uniform("column_radius", 0.022, 0.032), hub, seat_h - thick, frame, sections=14))
    parts.append(_box((width, depth, thick), (0, 0.02, seat_h - thick / 2), upholstery))
    back_t = p.uniform("back_thickness", 0.04, 0.08)
    back_y = -depth / 2 + 0.02 - back_t / 2
    back_z0 = seat_h + p.uniform("back_gap", 0.04, 0.14)
    back_w = min(width, p.uniform("back_width", 0.45, 0.54))
    back = _join(
        [
            _box((back_w, back_t, top - back_z0), (0, back_y, (back_z0 + top) / 2), upholstery),
            # The spine that holds the back up from under the seat.
            _box((0.06, 0.02, back_z0 - seat_h + thick), (0, back_y, (seat_h - thick + back_z0) / 2), frame),
        ]
    )
    tilt = math.radians(p.uniform("back_tilt", 3.0, 15.0))
    back.apply_transform(trimesh.transformations.rotation_matrix(-tilt, [1, 0, 0], [0, back_y, seat_h]))
    parts.append(back)
    if p.flag("arms", 0.6):
        arm_h = seat_h + p.uniform("arm_height", 0.18, 0.25)
        for s in (-1, 1):
            x = s * (width / 2 + 0.03)
            parts.append(_box((0.05, depth * 0.55, 0.03), (x, 0.0, arm_h), _DARK[0]))
            parts.append(_box((0.03, 0.04, arm_h - seat_h + thick), (x, -0.02, (arm_h + seat_h - thick) / 2), frame))
    return _join(parts)


def _sofa(p: _Params) -> trimesh.Trimesh:
    length = p.uniform("length", 1.5, 2.2)
    depth = p.uniform("depth", 0.8, 0.95)
    height = p.uniform("height", 0.80, 0.90)
    seat_h = p.uniform("seat_height", 0.40, 0.46)
    fabric = p.color("color", _FABRIC)
    cushion_color = p.color("cushion_color", _FABRIC) if p.flag("contrast_cushions", 0.3) else fabric
    feet = p.uniform("feet_height", 0.03, 0.1)
    arm_w = p.uniform("arm_width", 0.12, 0.25) if p.flag("arms", 0.9) else 0.0
    back_t = p.uniform("back_thickness", 0.15, 0.25)
    base_top = seat_h - p.uniform("cushion_thickness", 0.1, 0.16)
    inner = length - 2 * arm_w
    parts = [
        _box((length, depth, base_top - feet), (0, 0, (base_top + feet) / 2), fabric),
        _box((length, back_t, height - feet), (0, -depth / 2 + back_t / 2, (height + feet) / 2), fabric),
    ]
    parts += _legs((length / 2, depth / 2), 0.02, 0.05, 0.0, feet, p.color("feet_color", _DARK), False)
    if arm_w:
        arm_top = p.uniform("arm_height", 0.55, 0.70)
        parts += [
            _box((arm_w, depth, arm_top - feet), (s * (length - arm_w) / 2, 0, (arm_top + feet) / 2), fabric)
            for s in (-1, 1)
        ]
    n = p.integer("cushions", 2, 3)
    gap = 0.01
    cw = (inner - gap * (n + 1)) / n
    for k in range(n):
        x = -inner / 2 + gap + cw / 2 + k * (cw + gap)
        parts.append(
            _box((cw, depth - back_t - gap, seat_h - base_top), (x, back_t / 2, (seat_h + base_top) / 2), cushion_color)
        )
        if p.flag(f"back_cushion{k}", 0.6):
            parts.append(
                _box(
                    (cw, 0.12, (height - seat_h) * 0.8),
                    (x, -depth / 2 + back_t + 0.06, seat_h + (height - seat_h) * 0.42),
                    cushion_color,
                )
            )
    return _join(parts)


# --------------------------------------------------------------------------- distractor families


def _books(p: _Params) -> trimesh.Trimesh:
    parts = []
    z = 0.0
    for k in range(p.integer("count", 1, 4)):
        w, d, t = p.uniform(f"w{k}", 0.15, 0.24), p.uniform(f"d{k}", 0.2, 0.3), p.uniform(f"t{k}", 0.015, 0.05)
        book = _box((w, d, t), (0, 0, z + t / 2), p.color(f"color{k}", _VIVID))
        book.apply_transform(trimesh.transformations.rotation_matrix(p.uniform(f"yaw{k}", -0.3, 0.3), [0, 0, 1]))
        book.apply_translation([p.uniform(f"dx{k}", -0.02, 0.02), p.uniform(f"dy{k}", -0.02, 0.02), 0])
        parts.append(book)
        z += t
    return _join(parts)


def _bottle(p: _Params) -> trimesh.Trimesh:
    height = p.uniform("height", 0.2, 0.32)
    radius = p.uniform("radius", 0.03, 0.045)
    neck = p.uniform("neck_radius", 0.011, 0.016)
    shoulder = p.uniform("shoulder", 0.55, 0.75) * height
    z = np.linspace(0, height, 16)
    r = np.interp(
        z,
        [0, shoulder, shoulder + 0.2 * (height - shoulder), height * 0.9, height],
        [radius, radius, neck * 1.6, neck, neck],
    )
    mesh = _revolve(np.vstack([[0, 0], np.c_[r, z], [0, height]]), p.color("color", np.vstack([_GREEN, _VIVID])))
    cz = mesh.triangles_center[:, 2]
    _recolor(mesh, cz > height * 0.92, p.color("cap_color", _VIVID))
    z0 = p.uniform("label_low", 0.15, 0.35) * height
    _recolor(mesh, (cz > z0) & (cz < z0 + 0.25 * height), p.color("label_color", _CERAMIC))
    return mesh


def _box_family(p: _Params) -> trimesh.Trimesh:
    size = (p.uniform("length", 0.1, 0.4), p.uniform("width", 0.08, 0.3), p.uniform("height", 0.05, 0.3))
    mesh = _fine_box(size, (0, 0, size[2] / 2), p.color("color", np.vstack([_WOOD[[2, 4]], _VIVID])), 0.04)
    if p.flag("tape", 0.5):
        c = mesh.triangles_center
        _recolor(mesh, (np.abs(c[:, 0]) < 0.025) & (c[:, 2] > size[2] * 0.6), p.color("tape_color", _PAINT))
    return mesh


def _keyboard(p: _Params) -> trimesh.Trimesh:
    size = (p.uniform("length", 0.36, 0.46), p.uniform("width", 0.12, 0.17), p.uniform("height", 0.02, 0.035))
    color = p.color("color", np.vstack([_DARK, _PAINT[[0]]]))
    mesh = _fine_box(size, (0, 0, size[2] / 2), color, 0.019)
    c = mesh.triangles_center
    keys = (mesh.face_normals[:, 2] > 0.9) & ((np.floor(c[:, 0] / 0.019) + np.floor(c[:, 1] / 0.019)) % 2 == 0)
    _recolor(mesh, keys, p.color("key_color", np.vstack([_DARK, _PAINT[[0, 5]]])))
    return mesh


def _monitor(p: _Params) -> trimesh.Trimesh:
    width, height = p.uniform("width", 0.45, 0.65), p.uniform("screen_height", 0.28, 0.40)
    lift = p.uniform("lift", 0.06, 0.15)
    body = p.color("color", _DARK)
    screen = _fine_box((width, p.uniform("thickness", 0.02, 0.05), height), (0, 0, lift + height / 2), body, 0.05)
    front = screen.face_normals[:, 1] > 0.9
    c = screen.triangles_center
    inner = front & (np.abs(c[:, 0]) < width / 2 - 0.02) & (np.abs(c[:, 2] - lift - height / 2) < height / 2 - 0.02)
    _recolor(screen, inner, p.color("screen_color", np.array([[15, 20, 30], [40, 60, 90], [200, 210, 220]])))
    neck = _box((0.05, 0.03, lift + 0.05), (0, -0.03, (lift + 0.05) / 2), body)
    base = _box((p.uniform("base_width", 0.18, 0.26), 0.18, 0.015), (0, -0.03, 0.0075), body)
    return _join([screen, neck, base])


def _lamp_parts(p: _Params, height: float, shade_r: float, base_r: float) -> trimesh.Trimesh:
    color = p.color("color", np.vstack([_METAL, _DARK, _PAINT[[0]]]))
    shade_h = p.uniform("shade_height", 0.6, 1.0) * shade_r * 2
    shade_top = p.uniform("shade_taper", 0.5, 0.9) * shade_r
    shade = _revolve(
        np.array([[shade_r, 0], [shade_top, shade_h], [shade_top - 0.003, shade_h], [shade_r - 0.003, 0.0]]),
        p.color("shade_color", np.vstack([_CERAMIC, _FABRIC])),
        28,
    )
    shade.apply_translation([0, 0, height - shade_h])
    return _join(
        [
            _cylinder(base_r, 0.0, 0.02, color, sections=24),
            _cylinder(0.008, 0.02, height - shade_h * 0.5, color, sections=8),
            shade,
        ]
    )


def _lamp(p: _Params) -> trimesh.Trimesh:
    return _lamp_parts(
        p, p.uniform("height", 0.35, 0.55), p.uniform("shade_radius", 0.08, 0.14), p.uniform("base_radius", 0.06, 0.1)
    )


def _floor_lamp(p: _Params) -> trimesh.Trimesh:
    return _lamp_parts(
        p, p.uniform("height", 1.4, 1.8), p.uniform("shade_radius", 0.15, 0.25), p.uniform("base_radius", 0.12, 0.18)
    )


def _plant_parts(p: _Params, pot_h: float, pot_r: float, foliage: float) -> trimesh.Trimesh:
    profile = _shell_profile(lambda z: pot_r * (0.75 + 0.25 * z / pot_h), pot_h, 0.006, n=6)
    parts = [_revolve(profile, p.color("pot_color", np.vstack([_WOOD, _CERAMIC])), 24)]
    for k in range(p.integer("clumps", 3, 6)):
        ball = trimesh.creation.icosphere(subdivisions=2, radius=foliage * p.uniform(f"r{k}", 0.35, 0.55))
        ball.vertices *= 1.0 + p.rng.uniform(-0.15, 0.15, ball.vertices.shape)
        ang = p.uniform(f"a{k}", 0, 2 * np.pi)
        off = foliage * p.uniform(f"o{k}", 0.0, 0.35)
        ball.apply_translation(
            [off * math.cos(ang), off * math.sin(ang), pot_h + foliage * p.uniform(f"z{k}", 0.4, 1.0)]
        )
        parts.append(_paint(ball, p.color(f"leaf{k}", _GREEN)))
    return _join(parts)


def _plant(p: _Params) -> trimesh.Trimesh:
    return _plant_parts(
        p, p.uniform("pot_height", 0.07, 0.14), p.uniform("pot_radius", 0.05, 0.09), p.uniform("foliage", 0.1, 0.2)
    )


def _floor_plant(p: _Params) -> trimesh.Trimesh:
    return _plant_parts(
        p, p.uniform("pot_height", 0.25, 0.45), p.uniform("pot_radius", 0.15, 0.25), p.uniform("foliage", 0.35, 0.6)
    )


def _bin(p: _Params) -> trimesh.Trimesh:
    height, radius = p.uniform("height", 0.3, 0.45), p.uniform("diameter", 0.24, 0.35) / 2
    taper = p.uniform("taper", 0.75, 1.0)
    profile = _shell_profile(lambda z: radius * (taper + (1 - taper) * z / height), height, 0.004, n=8)
    return _revolve(profile, p.color("color", np.vstack([_DARK, _PAINT, _VIVID])), 32)


def _cabinet(p: _Params) -> trimesh.Trimesh:
    size = (p.uniform("width", 0.4, 1.0), p.uniform("depth", 0.4, 0.6), p.uniform("height", 0.6, 1.2))
    color = p.color("color", np.vstack([_WOOD, _PAINT]))
    mesh = _fine_box(size, (0, 0, size[2] / 2), color, 0.08)
    c = mesh.triangles_center
    drawers = p.integer("drawers", 2, 5)
    seam = (mesh.face_normals[:, 1] > 0.9) & (np.abs((c[:, 2] / size[2] * drawers) % 1 - 0.5) > 0.46)
    _recolor(mesh, seam, np.asarray(color) * 0.6)
    handle = p.color("handle_color", _METAL)
    handles = [
        _box((0.1, 0.02, 0.02), (0, size[1] / 2 + 0.01, (k + 0.5) * size[2] / drawers), handle) for k in range(drawers)
    ]
    return _join([mesh] + handles)


def _bookshelf(p: _Params) -> trimesh.Trimesh:
    width, depth, height = p.uniform("width", 0.6, 1.0), p.uniform("depth", 0.25, 0.35), p.uniform("height", 1.0, 1.9)
    color = p.color("color", np.vstack([_WOOD, _PAINT]))
    board = 0.02
    parts = [_box((board, depth, height), (s * (width - board) / 2, 0, height / 2), color) for s in (-1, 1)]
    parts.append(_box((width, board, height), (0, -depth / 2 + board / 2, height / 2), color))
    shelves = p.integer("shelves", 3, 5)
    step = height / shelves
    for k in range(shelves + 1):
        z = min(k * step, height - board / 2)
        parts.append(_box((width, depth, board), (0, 0, max(z, board / 2)), color))
        if k < shelves and p.flag(f"books{k}", 0.7):
            x = -width / 2 + board
            while x < width / 2 - board - 0.05:
                t = p.rng.uniform(0.02, 0.05)
                h = p.rng.uniform(0.5, 0.85) * step
                parts.append(
                    _box(
                        (t, depth * 0.8, h),
                        (x + t / 2, 0.0, k * step + board / 2 + h / 2),
                        p.color(f"b{k}_{x:.3f}", _VIVID),
                    )
                )
                x += t + 0.002
    return _join(parts)


_FAMILIES: dict[str, Callable[[_Params], trimesh.Trimesh]] = {
    "bowl": _bowl,
    "cap": _cap,
    "cereal_box": _cereal_box,
    "coffee_mug": _coffee_mug,
    "soda_can": _soda_can,
    "chair": _chair,
    "coffee_table": _coffee_table,
    "sofa": _sofa,
    "table": _table,
    "books": _books,
    "bottle": _bottle,
    "box": _box_family,
    "keyboard": _keyboard,
    "lamp": _lamp,
    "monitor": _monitor,
    "plant": _plant,
    "bin": _bin,
    "bookshelf": _bookshelf,
    "cabinet": _cabinet,
    "floor_lamp": _floor_lamp,
    "floor_plant": _floor_plant,
}


def _normalise(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Rest the mesh on z = 0 and centre its bounding box in x and y."""
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return mesh


def make_model(class_name: str, rng: np.random.Generator, *, variant: Mapping | None = None) -> ObjectModel:
    """A random procedural model of ``class_name`` in real-world size.

    Parameters
    ----------
    class_name : str
        One of :data:`CLASSES` or :data:`DISTRACTOR_CLASSES`.
    rng : numpy.random.Generator
        Source of every random choice: the same generator state gives the same model.
    variant : dict, optional
        Shape parameters to fix instead of drawing them, e.g. ``{"handle": False,
        "height": 0.1}`` for a coffee mug (metres, colours as RGB triples). Unknown names raise.

    Returns
    -------
    ObjectModel
        Resting on z = 0, centred in x/y, with per-face colours; the mug's handle points +x,
        a cap's brim +x, a chair's and a sofa's back -y.
    """
    family = _FAMILIES.get(class_name)
    if family is None:
        raise InvalidInputError(f"no procedural family {class_name!r}; families: {', '.join(_FAMILIES)}")
    params = _Params(rng, variant)
    mesh = family(params)
    params.check(class_name)
    return ObjectModel(class_name, _normalise(mesh), f"procedural:{class_name}")


# --------------------------------------------------------------------------- library


def _with_face_colors(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Turn a textured or vertex-coloured mesh into per-face colours (grey when it has none)."""
    visual = mesh.visual
    if visual.kind == "texture":
        visual = visual.to_color()
    colors = np.asarray(visual.face_colors, dtype=np.uint8) if visual.kind is not None else None
    if colors is None or colors.shape != (len(mesh.faces), 4):
        colors = np.tile(np.array([160, 160, 160, 255], np.uint8), (len(mesh.faces), 1))
    mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=colors)
    return mesh


class ModelLibrary:
    """The model sources of every class: procedural families and CAD files.

    Parameters
    ----------
    procedural : iterable of str
        Classes with a procedural family (each :meth:`sample` makes a fresh random model).
    files : dict of str -> list of ObjectModel, optional
        Loaded CAD models per class.
    seed : int, default 0
        Seed of the generator :meth:`sample` uses when it is given none.

    Notes
    -----
    A class with both a procedural family and CAD models draws from each half of the time.
    Classes outside :data:`CLASSES` are distractors (background in every label set).
    """

    def __init__(
        self, *, procedural: Iterable[str] = (), files: Mapping[str, list[ObjectModel]] | None = None, seed: int = 0
    ):
        self.procedural = tuple(dict.fromkeys(procedural))
        for name in self.procedural:
            if name not in _FAMILIES:
                raise InvalidInputError(f"no procedural family {name!r}; families: {', '.join(_FAMILIES)}")
        self.files = {name: list(models) for name, models in (files or {}).items() if models}
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self._typical: dict[tuple, np.ndarray] = {}

    @classmethod
    def builtin(cls, seed: int = 0) -> "ModelLibrary":
        """Procedural families for the nine classes and every distractor."""
        return cls(procedural=CLASSES + DISTRACTOR_CLASSES, seed=seed)

    @classmethod
    def from_directory(
        cls, path, *, unit_scale: float = 1.0, up_axis: str = "z", on_error: str = "skip", seed: int = 0
    ) -> "ModelLibrary":
        """Load a CAD folder with one sub-folder per class of OBJ/OFF/PLY/STL/GLB files.

        Parameters
        ----------
        path : path-like
            ``path/<class>/<model>.<ext>``; sub-folders not named after one of :data:`CLASSES`
            hold distractors.
        unit_scale : float, default 1.0
            Metres per file unit (0.01 for centimetres, 0.0254 for inches).
        up_axis : {"z", "y"}
            The files' up axis (``"y"``: turned so that it becomes +z), as
            :func:`scenelabel.io.mesh.load_mesh`.
        on_error : {"skip", "raise"}
            A file that does not load is skipped with a warning naming it, or raises
            :class:`~scenelabel.errors.FormatError` naming it.
        """
        from scenelabel.io.mesh import load_mesh

        if on_error not in ("skip", "raise"):
            raise InvalidInputError(f"on_error must be 'skip' or 'raise', got {on_error!r}")
        root = Path(path)
        if not root.is_dir():
            raise InvalidInputError(f"{root}: not a folder of model classes")
        files: dict[str, list[ObjectModel]] = {}
        for folder in sorted(d for d in root.iterdir() if d.is_dir() and not d.name.startswith(".")):
            for file in sorted(f for f in folder.iterdir() if f.suffix.lower() in MESH_SUFFIXES):
                try:
                    mesh = load_mesh(file, unit_scale=unit_scale, up_axis=up_axis)
                except FormatError as exc:
                    if on_error == "raise":
                        raise
                    warnings.warn(f"skipping model {exc}", stacklevel=2)
                    continue
                files.setdefault(folder.name, []).append(
                    ObjectModel(folder.name, _normalise(_with_face_colors(mesh)), str(file))
                )
        if not files:
            raise InvalidInputError(f"{root}: no loadable {'/'.join(MESH_SUFFIXES)} models in any class folder")
        return cls(files=files, seed=seed)

    def merge(self, other: "ModelLibrary") -> "ModelLibrary":
        """A library with the sources of both (this one's seed)."""
        files = {name: list(models) for name, models in self.files.items()}
        for name, models in other.files.items():
            files.setdefault(name, []).extend(models)
        return ModelLibrary(procedural=self.procedural + other.procedural, files=files, seed=self.seed)

    @property
    def classes(self) -> tuple[str, ...]:
        """Every class with a source: the paper's classes first, then the others sorted."""
        present = set(self.procedural) | set(self.files)
        return tuple(c for c in CLASSES if c in present) + tuple(sorted(present - set(CLASSES)))

    @property
    def distractors(self) -> tuple[str, ...]:
        """Classes outside :data:`CLASSES`."""
        return tuple(c for c in self.classes if c not in CLASSES)

    def placement(self, class_name: str) -> str:
        """``"tabletop"`` or ``"floor"``: where objects of this class stand in a scene."""
        if class_name in TABLETOP_CLASSES or class_name in TABLETOP_DISTRACTORS:
            return "tabletop"
        if class_name in FURNITURE_CLASSES or class_name in FLOOR_DISTRACTORS:
            return "floor"
        return "tabletop" if self.typical_size(class_name, n=5).max() < _TABLETOP_MAX_EXTENT else "floor"

    def sample(self, class_name: str, rng: np.random.Generator | None = None) -> ObjectModel:
        """One model of ``class_name``: a fresh procedural one, or one of the CAD files."""
        rng = self._rng if rng is None else rng
        has_family = class_name in self.procedural
        models = self.files.get(class_name, [])
        if not has_family and not models:
            raise InvalidInputError(f"no models of class {class_name!r}; the library has {', '.join(self.classes)}")
        if has_family and (not models or rng.random() < 0.5):
            return make_model(class_name, rng)
        return models[int(rng.integers(len(models)))]

    def typical_size(self, class_name: str, n: int = 50, seed: int = 0) -> np.ndarray:
        """Median bounding-box extents (x, y, z), shape (3,), metres, of ``n`` sampled models."""
        key = (class_name, n, seed)
        if key not in self._typical:
            rng = np.random.default_rng(seed)
            self._typical[key] = np.median([self.sample(class_name, rng).size for _ in range(n)], axis=0)
        return self._typical[key].copy()
