"""Tables in a scene: their tops, what they hold up, and what stands on them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scenelabel.geometry.segment import blobs
from scenelabel.geometry.voxelize import voxelize
from scenelabel.scene.pipeline import BlobResult, LevelledScene, combine_probabilities, cut_drawn_up, voxelize_scene
from scenelabel.scene.tables import (
    cut_at_top,
    favour,
    fits,
    has_back,
    leg_of_table,
    surrounded,
    table_top,
    tops_at_level,
)
from scenelabel.types import LabelSet, PointCloud


def test_a_table_holding_recognised_objects_is_read_as_a_table():
    p, slid = favour({"chair": 0.96, "coffee_table": 0.92}, {"chair": np.array([0.9, 0.97])}, ["coffee_table"])
    assert p == {"chair": 0.46, "coffee_table": 0.92}
    np.testing.assert_allclose(slid["chair"], [0.46, 0.46])
    labels = LabelSet.from_names(["chair", "coffee_table"])
    assert labels.names[int(np.argmax(combine_probabilities(p, labels)))] == "coffee_table"


def test_an_object_has_the_top_all_around_it_and_a_seat_back_does_not():
    g = np.arange(0.0, 0.6, 0.02)
    top = np.array([(x, y, 0.45) for x in g for y in g])
    mug = np.array([(x, y, 0.5) for x in (0.28, 0.3, 0.32) for y in (0.28, 0.3, 0.32)])
    back = np.array([(x, 0.58, z) for x in g for z in (0.5, 0.6, 0.7)])
    centres = np.concatenate([top, mug, back])
    surface = np.arange(len(top))
    blob = lambda rows: BlobResult(rows, "tabletop", {}, "coffee_mug", 0.45)  # noqa: E731
    assert surrounded(blob(len(top) + np.arange(len(mug))), centres, surface)
    assert not surrounded(blob(len(top) + len(mug) + np.arange(len(back))), centres, surface)


def _seat(length: float, depth: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel centres (2 cm grid) of a flat top at ``height`` and the rows of its surface."""
    x, y = np.meshgrid(np.arange(0.0, length, 0.02), np.arange(0.0, depth, 0.02))
    top = np.c_[x.ravel(), y.ravel(), np.full(x.size, height)]
    return top, np.arange(len(top))


def _turned(xyz: np.ndarray, degrees: float = 30.0) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return xyz @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def test_a_back_along_a_sofas_seat_is_told_from_objects_at_a_tables_edge():
    top, surface = _seat(1.6, 0.6, 0.45)
    # A sofa's back in three cushions with gaps between them, rising 30 cm from the seat's far edge.
    back = np.array([(x, 0.58, z) for x in np.arange(0.0, 1.6, 0.02) if x % 0.55 < 0.5 for z in (0.5, 0.6, 0.7)])
    # Two boxes at the edge of a table as long: each 20 cm along it.
    boxes = np.array(
        [(x, 0.58, z) for x in np.r_[np.arange(0.1, 0.3, 0.02), np.arange(1.2, 1.4, 0.02)] for z in (0.5, 0.6)]
    )
    centres = _turned(np.concatenate([top, back, boxes]))
    cushions = np.array_split(np.arange(len(back)), 3)
    rising_back = [BlobResult(len(top) + rows, "tabletop", {}, "cereal_box", 0.45) for rows in cushions]
    rows = len(top) + len(back) + np.arange(len(boxes))
    rising_boxes = [
        BlobResult(rows[: len(rows) // 2], "tabletop", {}, "cereal_box", 0.45),
        BlobResult(rows[len(rows) // 2 :], "tabletop", {}, "cereal_box", 0.45),
    ]
    assert has_back(rising_back, centres, surface)
    assert not has_back(rising_boxes, centres, surface)
    assert not has_back([], centres, surface)


def test_a_seat_with_a_back_is_read_as_a_seat():
    p, slid = favour({"sofa": 0.96, "coffee_table": 0.999}, {"coffee_table": np.array([0.9, 0.99])}, ["sofa"])
    assert p == {"sofa": 0.96, "coffee_table": 0.48}
    np.testing.assert_allclose(slid["coffee_table"], [0.48, 0.48])


def test_a_noisy_tops_specks_joined_to_an_object_do_not_widen_it():
    # A cereal box on a top at 0.35 m, on a 2 cm grid, joined to a sparse layer of voxels just
    # above the top where its noisy points scatter, 0.7 m across; and a hutch as wide as that
    # all the way up.
    g = np.arange(-0.35, 0.36, 0.02)
    skin = np.array([(x, 0.0, 0.375) for x in g])
    layers = np.arange(0.375, 0.56, 0.02)
    box = np.array([(x, y, z) for x in (-0.1, -0.06, -0.02, 0.02, 0.06, 0.1) for y in (-0.02, 0.02) for z in layers])
    hutch = np.array([(x, 0.0, z) for x in g for z in layers])
    cluster = np.array([0.6, 0.6, 0.46])
    reach = 0.04
    with_skin = np.concatenate([skin, box])
    assert not fits(np.arange(len(with_skin)), 0.35, with_skin, cluster, 0.0)
    assert fits(np.arange(len(with_skin)), 0.35, with_skin, cluster, reach)
    assert not fits(np.arange(len(hutch)), 0.35, hutch, cluster, reach)
    # A flat thing of the lowest layer alone keeps its own footprint.
    assert not fits(np.arange(len(skin)), 0.35, skin, cluster, reach)


def test_what_holds_a_top_up_is_the_table_whatever_it_was_called():
    # A coffee table's top at 0.45 m over 1.0 x 0.6 m; under it, parted from it, four legs
    # joined by a shelf at 0.12 m, seen up to 0.3 m (the top hides the rest).
    g = np.arange(-0.4, 0.41, 0.02)
    shelf = [(x, y, 0.13) for x in g for y in np.arange(-0.24, 0.25, 0.02)]
    legs = [(sx * 0.4, sy * 0.24, z) for sx in (-1, 1) for sy in (-1, 1) for z in np.arange(0.01, 0.3, 0.02)]
    centres = np.array(shelf + legs)
    table = np.array([0.1, 0.9, 0.0])
    tops = [(0.45, np.array([-0.5, -0.3]), np.array([0.5, 0.3]), table, "coffee_table")]
    for label in ("object", "chair"):
        # Unclaimed, or read as a chair (legs and a crossbar look like one): the table's.
        under = BlobResult(np.arange(len(centres)), "furniture", {"chair": 0.9}, label, 0.0)
        probs = np.zeros((len(centres), 3))
        assert leg_of_table(under, probs, centres, tops, 0.02, "object").label == "coffee_table"
        np.testing.assert_allclose(probs, np.tile(table, (len(centres), 1)))
        # Standing out from under the top, or rising above it (a chair pushed under a table):
        # not the table's.
        beyond = centres + [0.3, 0.0, 0.0]
        assert leg_of_table(under, probs, beyond, tops, 0.02, "object").label == label
        above = centres * [1.0, 1.0, 2.0]
        assert leg_of_table(under, probs, above, tops, 0.02, "object").label == label
    # The shelf alone, parted from the legs, low on the floor: the table's when a furniture class
    # claims it (no furniture fits under the top), apart when none does (a bag under a table).
    low = np.array(shelf)
    base = BlobResult(np.arange(len(low)), "furniture", {"chair": 0.9}, "chair", 0.0)
    assert leg_of_table(base, np.zeros((len(low), 3)), low, tops, 0.02, "object").label == "coffee_table"
    bag = replace(base, label="object")
    assert leg_of_table(bag, np.zeros((len(low), 3)), low, tops, 0.02, "object").label == "object"


def testtable_top_is_the_highest_large_surface():
    rng = np.random.default_rng(0)
    up = np.tile([0.0, 0.0, 1.0], (400, 1))
    # A big top at 0.72 m, a bigger shelf at 0.3 m, a small box top at 0.9 m.
    z = np.r_[np.full(200, 0.72), np.full(180, 0.3), np.full(20, 0.9)]
    xyz = np.c_[rng.uniform(0, 1, (400, 2)), z + rng.normal(0, 0.002, 400)]
    height, lo, hi = table_top(xyz, up)
    assert height == pytest.approx(0.72, abs=0.005)
    assert (lo >= 0).all() and (hi <= 1).all()
    # One thin layer (a single histogram bin) works too; too few flat points give None.
    assert table_top(xyz[:30] * [1, 1, 0], up[:30])[0] == pytest.approx(0.0, abs=1e-9)
    assert table_top(xyz[:10], up[:10]) is None


def _box_points(lo, hi, step: float = 0.02) -> np.ndarray:
    """Points on a 2 cm lattice filling the box ``lo``-``hi`` (one per voxel of a 2 cm grid)."""
    axes = [np.arange(a + step / 2, b, step) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _table_points(top_height: float = 0.72) -> list[np.ndarray]:
    """The points of a 1.2 x 0.8 m table on a 2 cm lattice: its top at ``top_height`` and four legs."""
    top = _box_points((0.0, 0.0, top_height - 0.04), (1.2, 0.8, top_height))
    legs = [_box_points((x, y, 0.0), (x + 0.04, y + 0.04, top_height - 0.04)) for x in (0.0, 1.16) for y in (0.0, 0.76)]
    return [top, *legs]


def _table_with(*parts: np.ndarray, top_height: float = 0.72):
    """A 2.5 cm voxel grid (wider than the lattice: no voxel falls between its points) of a table
    (:func:`_table_points`) and ``parts``, all one blob, with the top's voxels; and the rows of
    each piece, table first."""
    table = _table_points(top_height)
    pieces = [np.concatenate(table), *parts]
    grid = voxelize(PointCloud(np.concatenate(pieces)), voxel_size=0.025, attributes=())
    rows = np.split(grid.point_voxel, np.cumsum([len(p) for p in pieces])[:-1])
    top = table[0]
    top_voxels = np.unique(grid.point_voxel[: len(top)][top[:, 2] > top_height - 0.02])
    return grid, np.arange(len(grid)), top_voxels, rows


def _chair(x: float, seat_under: float) -> np.ndarray:
    """A chair facing the table's long side at y = 0, its seat ``seat_under`` under the top and its
    back rising outside to 0.9 m."""
    seat = _box_points((x, -0.45 + seat_under, 0.41), (x + 0.44, seat_under, 0.45))
    back = _box_points((x, -0.45 + seat_under, 0.45), (x + 0.44, -0.41 + seat_under, 0.9))
    legs = [
        _box_points((x + dx, -0.45 + seat_under + dy, 0.0), (x + dx + 0.04, -0.41 + seat_under + dy, 0.45))
        for dx in (0.0, 0.4)
        for dy in (0.0, 0.4)
    ]
    return np.concatenate([seat, back, *legs])


def test_a_chair_drawn_up_to_a_table_is_cut_from_it():
    grid, blob, top_voxels, (table, chair) = _table_with(_chair(0.3, seat_under=0.1))
    pieces = cut_at_top(grid, blob, top_voxels, 0.72, tolerance=0.02, min_voxels=15)
    assert len(pieces) == 2
    # The chair goes whole, its seat under the top with it; the table keeps its top and legs.
    assert set(pieces[1]) == set(chair) - set(table)
    assert set(pieces[0]) == set(table)


def test_a_top_seen_in_patches_is_cut_at_as_a_whole():
    # A sparse scan's top: flat points in one column of every three along each side, and its rim.
    grid, blob, top_voxels, (table, chair) = _table_with(_chair(0.3, seat_under=0.1))
    columns = grid.coords[top_voxels, :2]
    lo, hi = columns.min(axis=0), columns.max(axis=0)
    patches = top_voxels[(((columns - lo) % 3 == 0) | (columns == hi)).all(axis=1)]
    pieces = cut_at_top(grid, blob, patches, 0.72, tolerance=0.02, min_voxels=15)
    assert len(pieces) == 2 and set(pieces[0]) == set(table)


def test_what_is_not_drawn_up_stays_with_the_table():
    box = _box_points((0.5, -0.06, 0.72), (0.7, 0.2, 0.9))  # on the top, over its edge
    pieces = cut_at_top(*_table_with(box)[:3], 0.72, tolerance=0.02, min_voxels=15)
    assert len(pieces) == 1
    # A seat is never a table's top: a sofa's back stays with its seat.
    grid, blob, top_voxels, _ = _table_with(_chair(0.3, seat_under=0.1), top_height=0.45)
    assert len(cut_at_top(grid, blob, top_voxels, 0.45, tolerance=0.02, min_voxels=15)) == 1
    # Nor is the top of a sofa's back, narrower than a table's.
    back = _box_points((0.0, 0.0, 0.0), (1.6, 0.2, 0.84))
    seat = _box_points((0.0, 0.2, 0.0), (1.6, 0.9, 0.45))
    grid = voxelize(PointCloud(np.concatenate([back, seat])), voxel_size=0.025, attributes=())
    top = np.unique(grid.point_voxel[: len(back)][back[:, 2] > 0.82])
    assert len(cut_at_top(grid, np.arange(len(grid)), top, 0.84, tolerance=0.02, min_voxels=15)) == 1


def test_a_sofa_against_a_table_is_cut_from_it():
    sofa = np.concatenate(
        [_box_points((-0.2, -1.0, 0.0), (1.6, -0.1, 0.45)), _box_points((-0.2, -1.0, 0.4), (1.6, -0.8, 0.85))]
    )
    touching = _box_points((0.5, -0.1, 0.3), (0.6, 0.1, 0.45))  # a cushion pushed under the top
    grid, blob, top_voxels, (table, *_) = _table_with(sofa, touching)
    pieces = cut_at_top(grid, blob, top_voxels, 0.72, tolerance=0.02, min_voxels=15)
    assert len(pieces) == 2 and set(pieces[0]) == set(table)


def test_the_scenes_blobs_have_what_is_drawn_up_to_a_table_cut_from_it():
    # An arm's post under the top touches it: the chair and the table are one blob.
    chair = np.concatenate([_chair(0.3, seat_under=0.1), _box_points((0.3, 0.06, 0.45), (0.34, 0.1, 0.68))])
    other_chair = chair * [1, -1, 1] + [0, 0.8, 0]  # at the far side, facing the table
    top, *legs = _table_points()
    table = np.concatenate([top, *legs])
    xyz = np.concatenate([table, chair, other_chair])
    xyz[:, 2] += np.random.default_rng(0).normal(0, 0.002, len(xyz))  # a scan's noise
    # The top's normals are up, the rest's across (the seats' flat points are lower than the top).
    normals = np.tile(np.float32([1, 0, 0]), (len(xyz), 1))
    normals[: len(top)] = [0, 0, 1]
    scene = LevelledScene(np.ones(len(xyz), bool), xyz, None, np.eye(4), None)
    # Voxels wider than the lattice: none falls between its points.
    grid = voxelize_scene(scene, normals, 0.025)
    found = blobs(grid.voxels, min_voxels=15, mask=grid.standing)
    assert len(found) == 1
    cut = cut_drawn_up(grid, xyz, found, tolerance=0.02, min_blob_voxels=15)
    assert len(cut) == 3
    rows = [set(r) for r in np.split(grid.voxels.point_voxel, np.cumsum([len(table), len(chair)]))]
    # Each chair is cut away but for the top of its post, in the top's layer.
    chairs = [(own - rows[0]) & set(found[0]) for own in rows[1:]]
    for piece in cut[1:]:
        (own,) = [own for own in chairs if set(piece) <= own]
        assert len(piece) >= 0.95 * len(own)


def test_sofas_touching_a_tables_legs_are_cut_at_the_tops_edge():
    # Without the top's layer the sofas still hold all four legs: the cut runs along its edge.
    sofa = np.concatenate(
        [_box_points((-0.3, -0.9, 0.0), (1.5, 0.0, 0.45)), _box_points((-0.3, -0.9, 0.4), (1.5, -0.7, 0.85))]
    )
    facing = sofa * [1, -1, 1] + [0, 0.8, 0]
    grid, blob, top_voxels, (table, *sofas) = _table_with(sofa, facing)
    pieces = cut_at_top(grid, blob, top_voxels, 0.72, tolerance=0.02, min_voxels=15)
    assert len(pieces) == 3 and set(table) <= set(pieces[0])
    for piece in pieces[1:]:
        (own,) = [set(rows) for rows in sofas if set(piece) <= set(rows)]
        assert len(piece) >= 0.9 * len(own)


def test_the_flat_voxels_of_one_height_part_into_the_surfaces_they_make():
    top = _box_points((0.0, 0.0, 0.7), (1.2, 0.8, 0.72))
    arm = _box_points((1.4, 0.0, 0.7), (1.6, 0.8, 0.72))
    grid = voxelize(PointCloud(np.concatenate([arm, top])), voxel_size=0.025, attributes=())
    tops = tops_at_level(grid, np.arange(len(grid)), min_columns=15)
    rows = np.split(grid.point_voxel, [len(arm)])
    assert [set(t) for t in tops] == [set(rows[1]), set(rows[0])]
    assert len(tops_at_level(grid, np.arange(len(grid)), min_columns=500)) == 1
