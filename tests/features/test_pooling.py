import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.features.pooling import GridMaxPool, l2_normalize, max_pool_cells, pyramid_max_pool


def _dense(shape, m, seed, fill=0.4):
    rng = np.random.default_rng(seed)
    values = rng.standard_normal(shape + (m,)).astype(np.float32)
    present = rng.random(shape) < fill
    values[~present] = 0
    return values, np.argwhere(present)


def test_max_pool_cells_by_hand():
    values = np.zeros((4, 2, 2, 2), dtype=np.float32)
    values[0, 0, 0] = [1, -5]
    values[1, 1, 1] = [3, -1]
    values[3, 0, 1] = [-2, 7]
    pooled = max_pool_cells(values, 2)
    assert pooled.shape == (2, 1, 1, 2)
    np.testing.assert_array_equal(pooled[0, 0, 0], [3, 0])  # the zero codes of the cell count
    np.testing.assert_array_equal(pooled[1, 0, 0], [0, 7])


def test_max_pool_cells_matches_loop_with_partial_edge_cells():
    values, _ = _dense((7, 5, 6), 4, seed=0)
    pooled = max_pool_cells(values, 3)
    assert pooled.shape == (3, 2, 2, 4)
    for i, j, k in np.ndindex(3, 2, 2):
        block = values[3 * i : 3 * i + 3, 3 * j : 3 * j + 3, 3 * k : 3 * k + 3].reshape(-1, 4)
        np.testing.assert_array_equal(pooled[i, j, k], block.max(axis=0))


def test_sparse_form_equals_dense_form():
    values, coords = _dense((9, 4, 5), 3, seed=1)
    sparse = max_pool_cells(values[tuple(coords.T)], 2, coords=coords, shape=(9, 4, 5))
    np.testing.assert_array_equal(sparse, max_pool_cells(values, 2))


def test_fully_covered_cell_keeps_negative_maximum():
    coords = np.argwhere(np.ones((2, 2, 2), dtype=bool))
    codes = -np.arange(1, 9, dtype=np.float32)[:, None]
    np.testing.assert_array_equal(max_pool_cells(codes, 2, coords=coords, shape=(2, 2, 2)).ravel(), [-1])
    # one position missing: its zero code is the maximum
    np.testing.assert_array_equal(max_pool_cells(codes[1:], 2, coords=coords[1:], shape=(2, 2, 2)).ravel(), [0])


def test_pyramid_layout_and_values():
    values, coords = _dense((7, 5, 6), 4, seed=2)
    vector = pyramid_max_pool(coords, values[tuple(coords.T)], (7, 5, 6), levels=(1, 2, 3))
    assert vector.shape == ((1 + 8 + 27) * 4,) and vector.dtype == np.float32
    expected = []
    for level in (1, 2, 3):
        cells = [np.arange(s) * level // s for s in (7, 5, 6)]
        for i, j, k in np.ndindex(level, level, level):
            expected.append(values[np.ix_(cells[0] == i, cells[1] == j, cells[2] == k)].reshape(-1, 4).max(axis=0))
    np.testing.assert_array_equal(vector, np.concatenate(expected))


def test_pyramid_hand_made():
    # Two codes in opposite corners of an 4^3 grid: level 1 takes both, level 2 puts them in cells 0 and 7.
    coords = np.array([[0, 0, 0], [3, 3, 3]])
    codes = np.array([[1.0, 0.0], [0.0, 2.0]], dtype=np.float32)
    vector = pyramid_max_pool(coords, codes, (4, 4, 4), levels=(1, 2))
    np.testing.assert_array_equal(vector[:2], [1, 2])
    level2 = vector[2:].reshape(8, 2)
    np.testing.assert_array_equal(level2[0], [1, 0])
    np.testing.assert_array_equal(level2[7], [0, 2])
    assert not level2[1:7].any()


def test_streaming_chunks_equal_one_call():
    values, coords = _dense((8, 8, 8), 5, seed=3)
    codes = values[tuple(coords.T)]
    pool = GridMaxPool.cells_of((8, 8, 8), 3, 5)
    for part in np.array_split(np.arange(len(coords)), 4):
        pool.add(coords[part], codes[part])
    np.testing.assert_array_equal(pool.pooled(), max_pool_cells(values, 3))


def test_translation_keeps_top_level():
    rng = np.random.default_rng(4)
    coords = rng.integers(2, 8, size=(60, 3))
    coords = np.unique(coords, axis=0)
    codes = np.abs(rng.standard_normal((len(coords), 6))).astype(np.float32)
    a = pyramid_max_pool(coords, codes, (20, 20, 20))
    b = pyramid_max_pool(coords + [5, 3, 1], codes, (20, 20, 20))
    np.testing.assert_array_equal(a[:6], b[:6])


def test_positions_outside_the_grid_are_refused():
    with pytest.raises(InvalidInputError):
        pyramid_max_pool(np.array([[0, 0, 5]]), np.ones((1, 2), np.float32), (4, 4, 4))


def test_l2_normalize():
    v = l2_normalize(np.array([3.0, 4.0]), eps=0.0)
    np.testing.assert_allclose(v, [0.6, 0.8], rtol=1e-6)
    assert not l2_normalize(np.zeros(5)).any()
    rows = l2_normalize(np.array([[1.0, 0.0], [0.0, 2.0]]), eps=0.0)
    np.testing.assert_allclose(np.linalg.norm(rows, axis=1), 1.0, rtol=1e-6)


def test_pyramid_finer_than_the_grid_keeps_its_length():
    coords = np.array([[0, 0, 0], [1, 1, 0]])
    codes = np.array([[1.0], [2.0]], dtype=np.float32)
    vector = pyramid_max_pool(coords, codes, (2, 2, 1), levels=(1, 3))
    assert vector.shape == (1 + 27,)
    assert vector[0] == 2 and vector[1:].max() == 2 and vector[1:].min() == 0
