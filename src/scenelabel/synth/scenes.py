"""Virtual scenes: models placed on a floor or a table top, as HMP3D section IV builds them.

"Synthetic object models are placed in automatically generated virtual scenes where they all
lie on the same plane and may be very close to and/or occlude each other." A scene holds
either tabletop objects on a table (or coffee table), or furniture and distractors on the
floor (section V.A.1: "each virtual scene contains only either tabletop objects or furniture").
Every object gets a random yaw and a uniform scale in [0.85, 1] and is placed so that its
footprint (the rotated rectangle of its bounding box) overlaps no other, except the chairs
drawn up to a set table (:data:`SET_TABLE_SHARE`), which face it and may stand under its top.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import trimesh

from scenelabel.errors import InvalidInputError
from scenelabel.synth.models import (
    CLASSES,
    FURNITURE_CLASSES,
    TABLETOP_CLASSES,
    ModelLibrary,
    ObjectModel,
)
from scenelabel.types import LabelSet

LABELS = LabelSet.from_names(CLASSES)
"""The label set of virtual scenes: id 0 background (floor, distractors), then :data:`CLASSES`."""

SCALE_RANGE = (0.85, 1.0)  # HMP3D section IV: "scaled uniformly at random to be between 0.85 to 1"
_PLACEMENT_TRIES = 60
_TABLE_EDGE_MARGIN = 0.01  # tabletop objects keep 1 cm from the edge of the table top
SET_TABLE_SHARE = 0.3
"""Share of the furniture scenes with chairs drawn up to a table, as dining and meeting rooms
have them: each chair faces the table, its front at the top's edge or pushed under it."""
CHAIRS_AT_TABLE = (2, 4)  # range (inclusive) of the chairs drawn up to a set table
PUSHED_UNDER = (-0.25, 0.05)  # where a chair's front lies from the top's edge (negative: under the top)


@dataclass
class PlacedObject:
    """One model in a scene.

    Parameters
    ----------
    model : ObjectModel
    class_name : str
        The model's class; distractor names for distractors (labelled background).
    instance_id : int
        Unique in the scene, from 1 (0 is the floor).
    pose : ndarray, shape (4, 4)
        Model-to-world similarity: translation, yaw about +z, uniform scale.
    support : int, default 0
        Instance id of the object it stands on (0: the floor).
    """

    model: ObjectModel
    class_name: str
    instance_id: int
    pose: np.ndarray
    support: int = 0

    @property
    def scale(self) -> float:
        """The uniform scale of :attr:`pose`."""
        return float(np.linalg.norm(self.pose[:3, 0]))

    @property
    def yaw(self) -> float:
        """Rotation about +z, radians."""
        return float(np.arctan2(self.pose[1, 0], self.pose[0, 0]))

    @property
    def center(self) -> np.ndarray:
        """World position, shape (3,), of the centre of the model's bounding box."""
        return self.pose[:3, :3] @ np.array([0.0, 0.0, self.model.size[2] / 2]) + self.pose[:3, 3]

    @property
    def size(self) -> np.ndarray:
        """Scaled bounding-box extents in the model's own (yawed) frame, shape (3,), metres."""
        return self.model.size * self.scale

    def footprint(self) -> np.ndarray:
        """Corners, shape (4, 2), of the yawed bounding rectangle on the ground, counter-clockwise."""
        return _footprint(self.pose, self.model.size)

    def world_mesh(self) -> trimesh.Trimesh:
        """A copy of the model's mesh moved to its pose."""
        mesh = self.model.mesh.copy()
        mesh.apply_transform(self.pose)
        return mesh


@dataclass
class VirtualScene:
    """A virtual scene: placed objects, their label set and background surfaces.

    Parameters
    ----------
    kind : {"tabletop", "furniture"}
    objects : list of PlacedObject
    label_set : LabelSet
        Classes outside it (distractors) and the background meshes get its background id.
    background : list of trimesh.Trimesh
        The floor (z = 0) and any other unlabelled surfaces.
    """

    kind: str
    objects: list[PlacedObject]
    label_set: LabelSet
    background: list[trimesh.Trimesh] = field(default_factory=list)
    _mesh: trimesh.Trimesh | None = field(default=None, init=False, repr=False, compare=False)

    def label_of(self, obj: PlacedObject) -> int:
        """The label id of a placed object (background for classes outside the label set)."""
        return (
            self.label_set.id_of(obj.class_name)
            if obj.class_name in self.label_set.names
            else self.label_set.background
        )

    def mesh(self) -> trimesh.Trimesh:
        """Every object and the background in one mesh.

        Returns
        -------
        trimesh.Trimesh
            With per-face colours and ``face_attributes["label"]`` (class id, int32) and
            ``face_attributes["instance"]`` (instance id, 0 for the background, int32).
            Built once and cached; do not modify it.
        """
        if self._mesh is None:
            parts = [obj.world_mesh() for obj in self.objects] + [m.copy() for m in self.background]
            labels = [np.full(len(obj.model.mesh.faces), self.label_of(obj), np.int32) for obj in self.objects]
            instances = [np.full(len(obj.model.mesh.faces), obj.instance_id, np.int32) for obj in self.objects]
            for m in self.background:
                labels.append(np.full(len(m.faces), self.label_set.background, np.int32))
                instances.append(np.zeros(len(m.faces), np.int32))
            mesh = trimesh.util.concatenate(parts)
            mesh.face_attributes["label"] = np.concatenate(labels)
            mesh.face_attributes["instance"] = np.concatenate(instances)
            self._mesh = mesh
        return self._mesh

    @property
    def focus(self) -> np.ndarray:
        """The point, shape (3,), cameras look at: the centre of the objects of interest."""
        objects = [o for o in self.objects if o.support != 0] if self.kind == "tabletop" else self.objects
        objects = objects or self.objects
        return np.mean([o.center for o in objects], axis=0)

    @property
    def radius(self) -> float:
        """Horizontal distance (metres) from :attr:`focus` to the farthest object footprint corner."""
        corners = np.concatenate([o.footprint() for o in self.objects])
        return float(np.linalg.norm(corners - self.focus[:2], axis=1).max())

    def find(self, instance_id: int) -> PlacedObject:
        """The object with ``instance_id``."""
        for obj in self.objects:
            if obj.instance_id == instance_id:
                return obj
        raise InvalidInputError(f"no object with instance id {instance_id} in this scene")


# --------------------------------------------------------------------------- geometry helpers


def _pose(xy: np.ndarray, z: float, yaw: float, scale: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) * scale
    pose[:3, 3] = [xy[0], xy[1], z]
    return pose


def _footprint(pose: np.ndarray, size: np.ndarray, grow: float = 0.0) -> np.ndarray:
    half = size[:2] / 2
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * half
    scale = np.linalg.norm(pose[:3, 0])
    local = local + np.sign(local) * (grow / scale)
    return local @ pose[:2, :2].T + pose[:2, 3]


def rectangles_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex polygons, shape (k, 2), overlap (separating-axis test; touching is not overlap)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for nx, ny in np.c_[-edges[:, 1], edges[:, 0]]:
            pa, pb = a @ (nx, ny), b @ (nx, ny)
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def _top_triangles(mesh: trimesh.Trimesh) -> tuple[np.ndarray, float]:
    """The upward faces at the mesh's top height, shape (T, 3, 2), and that height."""
    top = float(mesh.bounds[1, 2])
    up = (mesh.face_normals[:, 2] > 0.99) & (mesh.triangles_center[:, 2] > top - 0.005)
    return mesh.triangles[up][:, :, :2], top


def _inside_triangles(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Mask, shape (P,), of 2D points inside at least one triangle of (T, 3, 2)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]

    def cross(o, p, q):
        return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (p[..., 1] - o[..., 1]) * (q[..., 0] - o[..., 0])

    pts = points[:, None, :]
    d1, d2, d3 = cross(a, b, pts), cross(b, c, pts), cross(c, a, pts)
    eps = 1e-9
    inside = ((d1 >= -eps) & (d2 >= -eps) & (d3 >= -eps)) | ((d1 <= eps) & (d2 <= eps) & (d3 <= eps))
    return inside.any(axis=1)


# Wood, grey, beige and dark carpet tones.
_FLOOR_COLORS = np.array(
    [
        [150, 110, 70],
        [120, 85, 55],
        [190, 160, 120],
        [128, 128, 125],
        [170, 170, 165],
        [200, 190, 170],
        [70, 70, 80],
        [110, 60, 50],
    ],
    dtype=np.float64,
)


def _floor(rng: np.random.Generator, half: float) -> trimesh.Trimesh:
    """A square floor at z = 0 with a tile or plank texture."""
    tile = rng.uniform(0.25, 0.6)
    n = int(np.ceil(2 * half / tile))
    edges = np.linspace(-half, half, n + 1)
    gx, gy = np.meshgrid(edges, edges, indexing="ij")
    vertices = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    faces = np.concatenate([np.c_[a, a + n + 1, a + n + 2], np.c_[a, a + n + 2, a + 1]])
    base = _FLOOR_COLORS[rng.integers(len(_FLOOR_COLORS))] + rng.normal(0, 8, 3)
    if rng.random() < 0.5:  # checker tiles
        pattern = ((i + j) % 2).ravel()
    else:  # planks with varying tone
        pattern = rng.integers(0, 3, n)[i.ravel()]
    tones = base * rng.uniform(0.8, 1.1, (3, 1))  # the same hue, lighter and darker
    colors = np.empty((len(faces), 4), np.uint8)
    colors[:, :3] = np.clip(np.tile(tones[pattern], (2, 1)), 0, 255)
    colors[:, 3] = 255
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.visual.face_colors = colors
    return mesh


def _classes_to_place(include: Sequence[str], pool: Sequence[str], count: int, rng: np.random.Generator) -> list[str]:
    """``include`` then classes of ``pool`` up to ``count``, each class once before any repeats."""
    extra = max(count - len(include), 0)
    if not pool or not extra:
        return list(include)
    rest = [c for c in pool if c not in include] or list(pool)
    order = [rest[i] for i in rng.permutation(len(rest))]
    while len(order) < extra:
        order += [pool[i] for i in rng.permutation(len(pool))]
    return list(include) + order[:extra]


def _random_pose(
    model: ObjectModel, rng: np.random.Generator, center: np.ndarray, spread: float, z: float
) -> np.ndarray:
    xy = center + rng.normal(0.0, spread, 2)
    return _pose(xy, z, rng.uniform(0.0, 2 * np.pi), rng.uniform(*SCALE_RANGE))


def _place(
    objects: list[PlacedObject],
    model: ObjectModel,
    class_name: str,
    rng: np.random.Generator,
    *,
    center: np.ndarray,
    spread: float,
    z: float,
    gap: float,
    support: int,
    fits: Callable[[np.ndarray], bool],
    edge_margin: float = 0.0,
) -> bool:
    """Try random poses for ``model`` until its footprint fits and overlaps nothing; append it.

    ``fits`` gets the footprint grown by ``edge_margin``; ``gap`` is the least distance kept
    to the footprints of other objects on the same support.
    """
    for _ in range(_PLACEMENT_TRIES):
        pose = _random_pose(model, rng, center, spread, z)
        grown = _footprint(pose, model.size, gap / 2)
        if not fits(_footprint(pose, model.size, edge_margin)):
            continue
        if any(
            o.support == support and rectangles_overlap(grown, _footprint(o.pose, o.model.size, gap / 2))
            for o in objects
        ):
            continue
        objects.append(PlacedObject(model, class_name, len(objects) + 1, pose, support))
        return True
    return False


def _check_include(include: Sequence[str], allowed: Sequence[str], kind: str) -> None:
    wrong = [c for c in include if c not in allowed]
    if wrong:
        raise InvalidInputError(
            f"{', '.join(wrong)} cannot appear in a {kind} scene; {kind} classes: {', '.join(allowed)}"
        )


def _count(rng: np.random.Generator, bounds: tuple[int, int]) -> int:
    lo, hi = bounds
    if not 0 <= lo <= hi:
        raise InvalidInputError(f"a count range needs 0 <= low <= high, got {bounds}")
    return int(rng.integers(lo, hi + 1))


# --------------------------------------------------------------------------- scene makers


def make_tabletop_scene(
    library: ModelLibrary,
    rng: np.random.Generator,
    *,
    n_objects: tuple[int, int] = (3, 5),
    table_class: str | None = None,
    n_distractors: tuple[int, int] = (0, 2),
    include: Sequence[str] = (),
) -> VirtualScene:
    """A table or coffee table on the floor with tabletop objects close together on its top.

    Parameters
    ----------
    library : ModelLibrary
    rng : numpy.random.Generator
        The only source of randomness: the same state gives the same scene bit for bit.
    n_objects : (int, int), default (3, 5)
        Range (inclusive) of the number of objects of :data:`TABLETOP_CLASSES` (RGB-D Scenes v2:
        "three to five objects ... are placed on each coffee table or table").
    table_class : {"table", "coffee_table"}, optional
        Random when not given.
    n_distractors : (int, int), default (0, 2)
        Range of tabletop distractors (books, bottles, ...) added among the objects.
    include : sequence of str
        Tabletop classes that must appear (one object each, placed first).

    Returns
    -------
    VirtualScene
        Instance 1 is the table; the objects stand on it (``support == 1``).

    Notes
    -----
    Objects cluster around a random point of the top (normal spread 0.1-0.2 m) with gaps of
    0.5-3 cm between footprints, so they stand close and often occlude each other. An object
    that finds no free place in 60 tries is left out, so a small top may hold fewer objects.
    """
    _check_include(include, TABLETOP_CLASSES, "tabletop")
    tables = [c for c in ("table", "coffee_table") if c in library.classes]
    if table_class is None:
        if not tables:
            raise InvalidInputError("the model library has no table or coffee_table models for tabletop scenes")
        table_class = tables[int(rng.integers(len(tables)))]
    elif table_class not in ("table", "coffee_table"):
        raise InvalidInputError(f"table_class must be 'table' or 'coffee_table', got {table_class!r}")
    table_model = library.sample(table_class, rng)
    table = PlacedObject(
        table_model, table_class, 1, _pose(np.zeros(2), 0.0, rng.uniform(0, 2 * np.pi), rng.uniform(*SCALE_RANGE))
    )
    triangles, top = _top_triangles(table.world_mesh())
    objects = [table]

    def fits(corners: np.ndarray) -> bool:
        return bool(_inside_triangles(corners, triangles).all())

    tri_centers = triangles.mean(axis=1)
    cluster = tri_centers[int(rng.integers(len(tri_centers)))] * rng.uniform(0.0, 0.6)
    spread = rng.uniform(0.1, 0.2)
    pool = [c for c in TABLETOP_CLASSES if c in library.classes]
    wanted = _classes_to_place(include, pool, _count(rng, n_objects), rng)
    n_classes = len(wanted)
    distractors = [c for c in library.distractors if library.placement(c) == "tabletop"]
    wanted += _classes_to_place((), distractors, _count(rng, n_distractors), rng)
    for k, name in enumerate(wanted):
        # Distractors go anywhere on the top, the objects of interest close together.
        near = k < n_classes
        placed = _place(
            objects,
            library.sample(name, rng),
            name,
            rng,
            center=cluster if near else np.zeros(2),
            spread=spread if near else 0.35,
            z=top,
            gap=rng.uniform(0.005, 0.03),
            support=1,
            fits=fits,
            edge_margin=_TABLE_EDGE_MARGIN,
        )
        if not placed and k < len(include):
            # A required object goes anywhere on the top rather than be missing.
            _place(
                objects,
                library.sample(name, rng),
                name,
                rng,
                center=np.zeros(2),
                spread=0.5,
                z=top,
                gap=0.005,
                support=1,
                fits=fits,
                edge_margin=_TABLE_EDGE_MARGIN,
            )
    return VirtualScene("tabletop", objects, LABELS, [_floor(rng, 4.0)])


def make_furniture_scene(
    library: ModelLibrary,
    rng: np.random.Generator,
    *,
    n_objects: tuple[int, int] = (2, 4),
    n_distractors: tuple[int, int] = (1, 3),
    include: Sequence[str] = (),
    set_table: bool | None = None,
) -> VirtualScene:
    """Furniture and floor distractors (cabinets, bins, lamps, plants, shelves) on the floor.

    Parameters
    ----------
    library : ModelLibrary
    rng : numpy.random.Generator
    n_objects : (int, int), default (2, 4)
        Range (inclusive) of the number of pieces of :data:`FURNITURE_CLASSES`.
    n_distractors : (int, int), default (1, 3)
        Range of floor distractors.
    include : sequence of str
        Furniture classes that must appear (placed first).
    set_table : bool, optional
        Whether a table comes first with 2-4 chairs drawn up to it (:func:`_draw_up_chairs`);
        drawn with chance :data:`SET_TABLE_SHARE` when not given. Needs tables and chairs in
        the library.

    Returns
    -------
    VirtualScene
        Everything stands on the floor (``support == 0``) within about 2 m of the origin,
        with 10-40 cm between footprints, except the chairs at a set table.
    """
    _check_include(include, FURNITURE_CLASSES, "furniture")
    pool = [c for c in FURNITURE_CLASSES if c in library.classes]
    if set_table is None:
        set_table = bool(rng.random() < SET_TABLE_SHARE)
    set_table = set_table and {"table", "chair"} <= set(pool)
    wanted = ["table"] if set_table else []
    wanted += _classes_to_place(include, pool, _count(rng, n_objects) - len(wanted), rng)
    distractors = [c for c in library.distractors if library.placement(c) == "floor"]
    wanted += _classes_to_place((), distractors, _count(rng, n_distractors), rng)
    objects: list[PlacedObject] = []
    spread = rng.uniform(0.7, 1.1)
    for k, name in enumerate(wanted):
        _place(
            objects,
            library.sample(name, rng),
            name,
            rng,
            center=np.zeros(2),
            spread=spread,
            z=0.0,
            gap=rng.uniform(0.1, 0.4),
            support=0,
            fits=lambda corners: True,
        )
        if set_table and k == 0 and objects:
            _draw_up_chairs(objects, objects[0], library, rng)
    if not objects:
        raise InvalidInputError("a furniture scene needs at least one object: raise n_objects or n_distractors")
    return VirtualScene("furniture", objects, LABELS, [_floor(rng, 6.0)])


def _draw_up_chairs(
    objects: list[PlacedObject], table: PlacedObject, library: ModelLibrary, rng: np.random.Generator
) -> None:
    """Put 2-4 chairs at ``table``'s sides, facing it, their fronts :data:`PUSHED_UNDER` from its edge.

    A chair's footprint may lie under the top but not over another chair's. Chairs that find no
    room are left out.
    """
    yaw, half = table.yaw, table.size[:2] / 2
    axes = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])  # table frame -> world
    chairs: list[PlacedObject] = []
    for _ in range(_count(rng, CHAIRS_AT_TABLE)):
        model = library.sample("chair", rng)
        for _ in range(_PLACEMENT_TRIES):
            scale = rng.uniform(*SCALE_RANGE)
            width, depth = model.size[0] * scale, model.size[1] * scale
            side = int(rng.integers(4))
            along, across = (0, 1) if side < 2 else (1, 0)
            outward = np.zeros(2)
            outward[across] = 1.0 if side % 2 == 0 else -1.0
            room = half[along] - width / 2
            if room < 0:
                continue
            local = np.zeros(2)
            local[along] = rng.uniform(-room, room)
            local[across] = outward[across] * (half[across] + rng.uniform(*PUSHED_UNDER) + depth / 2)
            facing = -(axes @ outward)  # the chair's front (+y of its model) toward the table
            pose = _pose(table.pose[:2, 3] + axes @ local, 0.0, float(np.arctan2(-facing[0], facing[1])), scale)
            if any(rectangles_overlap(_footprint(pose, model.size), c.footprint()) for c in chairs):
                continue
            chairs.append(PlacedObject(model, "chair", len(objects) + 1, pose, 0))
            objects.append(chairs[-1])
            break


SCENE_MAKERS: dict[str, Callable[..., VirtualScene]] = {
    "tabletop": make_tabletop_scene,
    "furniture": make_furniture_scene,
}


def make_scene(kind: str, library: ModelLibrary, rng: np.random.Generator, **kwargs) -> VirtualScene:
    """A scene of ``kind`` (``"tabletop"`` or ``"furniture"``); keyword arguments go to its maker."""
    maker = SCENE_MAKERS.get(kind)
    if maker is None:
        raise InvalidInputError(f"unknown scene kind {kind!r}; kinds: {', '.join(SCENE_MAKERS)}")
    return maker(library, rng, **kwargs)


def scene_kind(class_name: str) -> str:
    """The scene kind a class appears in: ``"tabletop"`` or ``"furniture"``."""
    if class_name in TABLETOP_CLASSES:
        return "tabletop"
    if class_name in FURNITURE_CLASSES:
        return "furniture"
    raise InvalidInputError(f"{class_name!r} is not one of the classes {', '.join(CLASSES)}")
