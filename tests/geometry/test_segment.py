import itertools

import numpy as np
import pytest

from scenelabel import InvalidInputError
from scenelabel.geometry import segment
from scenelabel.geometry.segment import blobs, half_offsets, neighbour_pairs, region_grow, voxel_components
from scenelabel.types import VoxelGrid


def _grid(coords, normals=None):
    coords = np.asarray(coords)
    attrs = {} if normals is None else {"normal": normals}
    return VoxelGrid(np.zeros(3), 0.1, tuple(coords.max(axis=0) + 1), coords, attrs)


def _brute_pairs(coords, connectivity):
    order = {6: 1, 18: 2, 26: 3}[connectivity]
    out = set()
    for i, j in itertools.combinations(range(len(coords)), 2):
        d = np.abs(coords[i] - coords[j])
        if d.max() == 1 and d.sum() <= order:
            out.add((i, j))
    return out


@pytest.mark.parametrize("connectivity,count", [(6, 3), (18, 9), (26, 13)])
def test_half_offsets(connectivity, count):
    offsets = half_offsets(connectivity)
    assert len(offsets) == count
    both = {tuple(o) for o in offsets} | {tuple(-o) for o in offsets}
    assert len(both) == 2 * count and (0, 0, 0) not in both


@pytest.mark.parametrize("connectivity", [6, 18, 26])
@pytest.mark.parametrize("sparse_lookup", [False, True])
def test_neighbour_pairs_match_brute_force(connectivity, sparse_lookup, monkeypatch):
    if sparse_lookup:
        monkeypatch.setattr(segment, "_DENSE_MIN_CELLS", 0)
        monkeypatch.setattr(segment, "_DENSE_CELLS_PER_VOXEL", 0)
    rng = np.random.default_rng(connectivity)
    coords = np.unique(rng.integers(-3, 4, (120, 3)), axis=0)
    coords = coords[rng.permutation(len(coords))]
    pairs = neighbour_pairs(coords, connectivity=connectivity)
    got = {tuple(sorted(p)) for p in pairs.tolist()}
    assert len(got) == len(pairs)  # each unordered pair once
    assert got == _brute_pairs(coords, connectivity)


def test_diagonal_connects_only_with_26():
    grid = _grid([[0, 0, 0], [1, 1, 1], [3, 3, 3]])
    assert voxel_components(grid, connectivity=26).tolist() == [0, 0, 1]
    assert voxel_components(grid, connectivity=18).tolist() == [0, 1, 2]
    edge = _grid([[0, 0, 0], [1, 1, 0]])
    assert voxel_components(edge, connectivity=18).tolist() == [0, 0]
    assert voxel_components(edge, connectivity=6).tolist() == [0, 1]


def test_methods_agree_and_mask_cuts():
    rng = np.random.default_rng(0)
    coords = np.unique(rng.integers(0, 12, (500, 3)), axis=0)
    grid = _grid(coords)
    mask = rng.random(len(coords)) < 0.7
    for connectivity in (6, 26):
        dense = voxel_components(grid, mask=mask, connectivity=connectivity, method="dense")
        sparse = voxel_components(grid, mask=mask, connectivity=connectivity, method="sparse")
        np.testing.assert_array_equal(dense, sparse)
        assert (dense[~mask] == -1).all() and (dense[mask] >= 0).all()
    # A wall of masked voxels splits a bar in two.
    bar = _grid([[x, 0, 0] for x in range(5)])
    assert voxel_components(bar, mask=np.array([1, 1, 0, 1, 1], bool)).tolist() == [0, 0, -1, 1, 1]
    with pytest.raises(InvalidInputError):
        voxel_components(bar, method="magic")
    with pytest.raises(InvalidInputError):
        voxel_components(bar, connectivity=8)


def test_region_grow_splits_at_a_crease():
    floor = [[x, y, 0] for x in range(6) for y in range(6)]
    wall = [[0, y, z] for y in range(6) for z in range(1, 5)]
    coords = np.array(floor + wall)
    normals = np.array([[0, 0, 1.0]] * len(floor) + [[1.0, 0, 0]] * len(wall), np.float32)
    normals[3] *= -1  # a flipped normal is still smooth
    grid = _grid(coords, normals)
    ids = region_grow(grid, max_normal_angle_deg=20)
    assert len(set(ids[: len(floor)])) == 1 and len(set(ids[len(floor) :])) == 1
    assert ids[0] != ids[-1]
    assert len(set(region_grow(grid, max_normal_angle_deg=95))) == 1
    with pytest.raises(InvalidInputError):
        region_grow(_grid(coords))


def test_blobs_largest_first_and_small_dropped():
    big = [[x, y, 0] for x in range(5) for y in range(5)]
    mid = [[10 + x, 0, 0] for x in range(8)]
    speck = [[20, 20, 20]]
    grid = _grid(np.array(speck + mid + big))
    found = blobs(grid, min_voxels=2)
    assert [len(b) for b in found] == [25, 8]
    assert found[1].tolist() == list(range(1, 9))
    ground = np.zeros(len(grid), bool)
    ground[9:] = True
    assert [len(b) for b in blobs(grid, min_voxels=1, mask=~ground)] == [8, 1]


def test_components_scale_to_many_voxels():
    # Surface voxels of a 300 x 300 floor with 30 boxes: ~250 000 voxels, one pass each.
    rng = np.random.default_rng(3)
    floor = np.stack(np.meshgrid(np.arange(300), np.arange(300), [0], indexing="ij"), -1).reshape(-1, 3)
    pillars = [floor[:0]]
    for x, y in rng.integers(0, 280, (30, 2)):
        g = np.stack(np.meshgrid(np.arange(x, x + 15), np.arange(y, y + 15), np.arange(5, 50), indexing="ij"), -1)
        g = g.reshape(-1, 3)
        pillars.append(g[((g[:, :2] == [x, y]) | (g[:, :2] == [x + 14, y + 14])).any(axis=1)])
    coords = np.unique(np.concatenate([floor] + pillars), axis=0)
    grid = _grid(coords)
    ids = voxel_components(grid, method="sparse")
    np.testing.assert_array_equal(ids, voxel_components(grid, method="dense"))
    floor_ids = ids[coords[:, 2] == 0]
    assert (floor_ids == floor_ids[0]).all()
    # The boxes float above the floor (z >= 5): none joins it.
    assert not np.isin(ids[coords[:, 2] >= 5], floor_ids[0]).any() and ids.max() >= 1


def _two_boxes(gap, spacing=0.003):
    """Surface points of two 6 cm cubes side by side along x, ``gap`` metres apart."""
    g = np.arange(0, 0.06, spacing)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    faces = []
    for axis in range(3):
        for level in (0.0, 0.06):
            face = np.zeros((gx.size, 3))
            others = [a for a in range(3) if a != axis]
            face[:, others[0]], face[:, others[1]], face[:, axis] = gx.ravel(), gy.ravel(), level
            faces.append(face)
    cube = np.unique(np.concatenate(faces).round(6), axis=0)
    return np.concatenate([cube, cube + [0.06 + gap, 0, 0]]), np.r_[np.zeros(len(cube), int), np.ones(len(cube), int)]


def test_point_clusters_join_points_closer_than_the_radius():
    xyz, which = _two_boxes(0.006)
    ids = segment.point_clusters(xyz, 0.0045)
    assert ids.max() == 1 and (ids == which).all()
    assert segment.point_clusters(xyz, 0.008).max() == 0
    with pytest.raises(InvalidInputError):
        segment.point_clusters(xyz, 0.0)


def test_split_blob_cuts_objects_a_few_millimetres_apart_though_their_voxels_touch():
    from scenelabel.geometry.voxelize import voxelize
    from scenelabel.types import PointCloud

    xyz, which = _two_boxes(0.006)
    grid = voxelize(PointCloud(xyz.astype(np.float32)), voxel_size=0.02, attributes=())
    (blob,) = blobs(grid, min_voxels=1)
    assert len(blob) == len(grid)  # one blob on the 2 cm grid
    parts = segment.split_blob(blob, grid.point_voxel, xyz, grid.centers()[blob], 0.0045, min_voxels=3)
    assert len(parts) == 2 and sum(map(len, parts)) == len(blob)
    for part in parts:
        owners = which[np.isin(grid.point_voxel, part)]
        assert np.bincount(owners).max() / len(owners) > 0.8
    # Points that hold together, or a piece too small to stand alone, leave the blob whole.
    assert len(segment.split_blob(blob, grid.point_voxel, xyz, grid.centers()[blob], 0.008)) == 1
    assert len(segment.split_blob(blob, grid.point_voxel, xyz, grid.centers()[blob], 0.0045, min_voxels=100)) == 1
