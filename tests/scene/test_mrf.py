import itertools

import numpy as np
import pytest

from scenelabel import InvalidInputError
from scenelabel.scene.mrf import (
    PAPER_ALPHA,
    convexity,
    data_term,
    label_voxels_mrf,
    mrf_energy,
    neighbour_pairs,
    pairwise_weights,
    solve_mrf,
)


def test_neighbour_pairs_of_a_block_match_brute_force():
    coords = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pairs = neighbour_pairs(coords[::-1])
    brute = sum(1 for a, b in itertools.combinations(coords, 2) if np.abs(a - b).max() == 1)
    assert len(pairs) == brute == 158
    assert len({tuple(sorted(p)) for p in pairs.tolist()}) == len(pairs)
    # The centre voxel of the block touches all 26 others.
    centre = 13  # reversed order keeps (1, 1, 1) in the middle
    assert ((pairs == centre).any(axis=1)).sum() == 26


def test_convexity_indicator_on_hand_made_pairs():
    coords = np.array([[0, 0, 0], [1, 0, 0]])
    # A ridge (convex): normals tilt away from each other.
    ridge = np.array([[-0.6, 0, 0.8], [0.6, 0, 0.8]])
    # A valley (concave, e.g. a cup standing on a table): normals tilt toward each other.
    valley = np.array([[0.6, 0, 0.8], [-0.6, 0, 0.8]])
    pairs = np.array([[0, 1]])
    assert convexity(coords, ridge, pairs).tolist() == [True]
    assert convexity(coords, valley, pairs).tolist() == [False]
    assert convexity(coords, ridge, pairs[:, ::-1]).tolist() == [True]  # symmetric
    w_ridge = pairwise_weights(coords, ridge, pairs, lam=50, epsilon=0.25)
    w_valley = pairwise_weights(coords, valley, pairs, lam=50, epsilon=0.25)
    np.testing.assert_allclose(w_ridge, 50 / 1.2 * 1.25)
    np.testing.assert_allclose(w_valley, 50 / 1.2 * 0.25)
    flat = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    np.testing.assert_allclose(pairwise_weights(coords, flat, pairs, min_distance=0.1), 50 / 0.1 * 0.25)


def test_data_term_is_the_mean_log_likelihood():
    point_voxel = np.array([0, 0, 1, -1])
    p_vox = np.array([[0.5, 0.5], [0.25, 0.75], [0.9, 0.1], [0.0, 1.0]])
    p_im = np.array([[0.2, 0.8], [0.2, 0.8], [0.5, 0.5], [0.5, 0.5]])
    with np.errstate(divide="ignore"):
        log_p_vox = np.log(p_vox)
    unary = data_term(point_voxel, 3, log_p_vox)
    np.testing.assert_allclose(unary[0], -(np.log([0.5, 0.5]) + np.log([0.25, 0.75])) / 2)
    np.testing.assert_allclose(unary[1], -np.log([0.9, 0.1]))
    np.testing.assert_allclose(unary[2], [0, 0])  # no points
    both = data_term(point_voxel, 3, log_p_vox, np.log(p_im))
    expected = -(PAPER_ALPHA * np.log(p_vox[:2]) + (1 - PAPER_ALPHA) * np.log(p_im[:2])).mean(axis=0)
    np.testing.assert_allclose(both[0], expected)
    with np.errstate(divide="ignore"):
        assert np.isfinite(data_term(np.array([0]), 1, np.log([[0.0, 1.0]]))).all()
    with pytest.raises(InvalidInputError):
        data_term(point_voxel, 3, log_p_vox[:3])


def _chain_problem(seed, n=6, n_labels=3):
    rng = np.random.default_rng(seed)
    unary = rng.uniform(0, 4, (n, n_labels))
    pairs = np.array([[a, b] for a, b in itertools.combinations(range(n), 2) if rng.random() < 0.6])
    weights = rng.uniform(0, 3, len(pairs))
    return unary, pairs, weights


@pytest.mark.parametrize("seed", range(12))
def test_expansion_reaches_brute_force_optimum_on_tiny_problems(seed):
    unary, pairs, weights = _chain_problem(seed)
    best = min(
        mrf_energy(unary, pairs, weights, np.array(labels)) for labels in itertools.product(range(3), repeat=len(unary))
    )
    result = solve_mrf(unary, pairs, weights, max_cycles=10)
    assert result.energy_final <= result.energy_initial + 1e-12
    np.testing.assert_allclose(result.energy_final, mrf_energy(unary, pairs, weights, result.labels))
    # alpha-expansion is within a factor 2 of the optimum for Potts; on these tiny graphs it
    # finds the optimum itself.
    assert result.energy_final == pytest.approx(best, abs=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_energy_never_increases_from_any_start(seed):
    rng = np.random.default_rng(100 + seed)
    unary = rng.normal(0, 1, (200, 5))
    pairs = np.stack([rng.integers(0, 200, 800), rng.integers(0, 200, 800)], axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    weights = rng.uniform(0, 2, len(pairs))
    init = rng.integers(0, 5, 200)
    for retry_rings in (None, 0, 1):
        result = solve_mrf(unary, pairs, weights, init=init, retry_rings=retry_rings)
        assert result.energy_final <= result.energy_initial
        assert result.energy_final == pytest.approx(mrf_energy(unary, pairs, weights, result.labels))
    one = solve_mrf(unary, pairs, weights, init=init, max_cycles=1)
    assert one.n_cycles == 1 and one.energy_final < one.energy_initial


def test_noisy_two_region_surface_is_cleaned():
    rng = np.random.default_rng(7)
    # A 30 x 20 floor (label 0) with a 10 x 10 x 10 box standing on it (label 1, its top and
    # sides); concave floor-box edges make the cheap cut.
    floor = [[x, y, 0] for x in range(30) for y in range(20)]
    box = [
        [x, y, z]
        for x in range(10, 20)
        for y in range(5, 15)
        for z in range(1, 11)
        if x in (10, 19) or y in (5, 14) or z == 10
    ]
    coords = np.array(floor + box)
    normals = np.zeros((len(coords), 3))
    normals[: len(floor)] = [0, 0, 1]
    c = np.array(box)
    normals[len(floor) :] = np.where(
        (c[:, 2] == 10)[:, None],
        [0, 0, 1],
        np.where(
            (c[:, 0] == 10)[:, None],
            [-1, 0, 0],
            np.where((c[:, 0] == 19)[:, None], [1, 0, 0], np.where((c[:, 1] == 5)[:, None], [0, -1, 0], [0, 1, 0])),
        ),
    )
    truth = np.r_[np.zeros(len(floor), int), np.ones(len(box), int)]
    p_true = np.where(rng.random(len(coords)) < 0.7, 0.8, 0.3)  # 30 % of voxels are misled
    p = np.stack([np.where(truth == 0, p_true, 1 - p_true), np.where(truth == 1, p_true, 1 - p_true)], axis=1)
    unary = data_term(np.arange(len(coords)), len(coords), np.log(p))
    noisy = np.argmin(unary, axis=1)
    assert 0.25 < (noisy != truth).mean() < 0.35
    result = label_voxels_mrf(coords, normals, unary, lam=1.0)
    assert result.energy_final < result.energy_initial
    assert (result.labels != truth).mean() < 0.02


def test_bad_inputs_are_refused():
    unary, pairs, weights = _chain_problem(0)
    with pytest.raises(InvalidInputError):
        solve_mrf(unary, pairs, -weights)
    with pytest.raises(InvalidInputError):
        solve_mrf(unary, pairs, weights[:-1])
    with pytest.raises(InvalidInputError):
        solve_mrf(unary, pairs, weights, init=np.full(len(unary), 7))
    with pytest.raises(InvalidInputError):
        solve_mrf(unary, pairs, weights, labels_to_try=[5])
    with pytest.raises(InvalidInputError):
        pairwise_weights(np.zeros((2, 3)), np.zeros((3, 3)), np.array([[0, 1]]))


def _cut_cost(excess, edge_i, edge_j, cap, rev, x):
    """Cost of the s-t cut with x = 1 on the sink side, for signed terminal capacities."""
    terminal = np.where(x == 1, np.maximum(excess, 0), np.maximum(-excess, 0)).sum()
    xi, xj = x[edge_i], x[edge_j]
    return terminal + (cap * ((xi == 0) & (xj == 1))).sum() + (rev * ((xi == 1) & (xj == 0))).sum()


@pytest.mark.parametrize("seed", range(4))
def test_push_to_roots_shifts_every_cut_by_one_constant(seed):
    from scenelabel.scene.mrf import _push_forest, _push_to_roots

    rng = np.random.default_rng(seed)
    n = 8
    pairs = np.array([[a, b] for a, b in itertools.combinations(range(n), 2) if rng.random() < 0.4])
    i, j = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
    cap, rev = rng.uniform(0, 2, len(pairs)), rng.uniform(0, 2, len(pairs))
    excess = rng.normal(0, 3, n)
    order, parent = _push_forest(n, i, j, 4)
    assert sorted(order.tolist()) == list(range(n))
    new_cap, new_rev, new_excess = cap.copy(), rev.copy(), excess.copy()
    _push_to_roots(order, parent, np.arange(n), np.arange(len(pairs)), i, j, new_cap, new_rev, new_excess)
    assert (new_cap >= 0).all() and (new_rev >= 0).all()
    assert not np.allclose(new_excess, excess)  # something was pushed
    shifts = [
        _cut_cost(excess, i, j, cap, rev, np.array(x)) - _cut_cost(new_excess, i, j, new_cap, new_rev, np.array(x))
        for x in itertools.product((0, 1), repeat=n)
    ]
    np.testing.assert_allclose(shifts, shifts[0], atol=1e-9)


def test_stiff_problems_get_the_same_labels_with_and_without_the_push(monkeypatch):
    import scenelabel.scene.mrf as mrf

    rng = np.random.default_rng(3)
    coords = np.stack(np.meshgrid(np.arange(30), np.arange(30), [0], indexing="ij"), -1).reshape(-1, 3)
    pairs = neighbour_pairs(coords)
    truth = (coords[:, 0] >= 12).astype(int) + (coords[:, 1] >= 20)
    unary = rng.uniform(0, 2, (len(coords), 3))
    unary[np.arange(len(coords)), truth] -= 1.5
    # Weights about 100 times the unary gaps, except weak ones across the true boundaries (the
    # concave creases of a real scene).
    weights = np.where(truth[pairs[:, 0]] == truth[pairs[:, 1]], rng.uniform(100, 300, len(pairs)), 0.5)
    pushed = solve_mrf(unary, pairs, weights)
    monkeypatch.setattr(mrf, "_PUSH_MIN_STIFFNESS", np.inf)
    plain = solve_mrf(unary, pairs, weights)
    assert pushed.energy_final < pushed.energy_initial
    np.testing.assert_array_equal(pushed.labels, plain.labels)
    assert pushed.energy_final == plain.energy_final
    assert (pushed.labels == truth).mean() > 0.95


@pytest.mark.parametrize("seed", range(6))
def test_expansion_with_the_push_reaches_brute_force_optimum(seed):
    unary, pairs, weights = _chain_problem(seed)
    weights = weights * 40  # stiff enough for the push to run
    best = min(
        mrf_energy(unary, pairs, weights, np.array(labels)) for labels in itertools.product(range(3), repeat=len(unary))
    )
    assert solve_mrf(unary, pairs, weights, max_cycles=10).energy_final == pytest.approx(best, abs=1e-9)
