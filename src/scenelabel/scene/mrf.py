"""The voxel MRF of HMP3D (paper 000, section II, equations 1-3), minimised by graph cuts.

One node per occupied voxel, edges between 26-neighbours. The energy (eq. 1) is

    E(y) = sum_v psi_v(y_v) + sum_{i,j} phi_ij(y_i, y_j),

with the data term psi (eq. 2, :func:`data_term`) and the Potts-type pairwise term
phi_ij = w_ij [y_i != y_j] (eq. 3, :func:`pairwise_weights`). It is minimised by multi-label
alpha-expansion (Boykov, Veksler and Zabih), each expansion move one s-t min cut solved
with PyMaxflow (the Boykov-Kolmogorov max-flow library).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import maxflow
import numba
import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.geometry.segment import neighbour_pairs as _grid_neighbour_pairs

# Paper defaults (section V.A): "The MRF parameters were alpha = 1/6, epsilon = 1/4, and lambda = 50".
PAPER_ALPHA = 1.0 / 6.0
PAPER_EPSILON = 0.25
PAPER_LAMBDA = 50.0
# Normals closer than this (chord length between unit vectors; 0.05 is about 2.9 degrees, the
# scatter of voxel-averaged Kinect normals on a flat surface) count as equally smooth, so the
# weight lambda / d stays finite: at most lambda (1 + epsilon) / 0.05 = 1250 with the defaults.
MIN_NORMAL_DISTANCE = 0.05
# Probabilities are floored here before the logarithm so that p = 0 costs a finite amount.
_LOG_FLOOR = np.log(1e-10)
# Excess is pushed to region roots before each cut (see _push_to_roots) when the median pair
# weight is at least this many times the median unary gap: on the benchmark scene that gap ratio
# is 119 at lambda = 50 (pushing makes the cuts about 3 times faster) and 12 at lambda = 5
# (pushing made a solve slower: 1.24 s against 0.96 s). Either way the moves are the same.
_PUSH_MIN_STIFFNESS = 30.0
# Voxels per region of the push forest: 64 to 1024 performed alike on the benchmark scene.
_PUSH_REGION_SIZE = 256


@dataclass
class MRFResult:
    """Outcome of :func:`solve_mrf`.

    Attributes
    ----------
    labels : ndarray, shape (V,), int64
        Label per voxel.
    energy_initial, energy_final : float
        Energy (eq. 1) of the initial labelling and of ``labels``.
    n_cycles : int
        Expansion cycles run (a cycle tries every label once).
    seconds : float
        Wall time of the minimisation.
    """

    labels: np.ndarray
    energy_initial: float
    energy_final: float
    n_cycles: int
    seconds: float


def neighbour_pairs(coords: np.ndarray) -> np.ndarray:
    """Each unordered pair of 26-neighbouring occupied voxels once, shape (E, 2), int64.

    ``coords`` (V, 3) are integer voxel indices; row ``(i, j)`` has ``coords[j] - coords[i]``
    one of the 13 offsets whose first non-zero component is positive.
    """
    return _grid_neighbour_pairs(coords, connectivity=26)


def convexity(coords: np.ndarray, normals: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """The indicator I(n_i, n_j) = [(n_i - n_j) . (i - j) > 0] per pair, shape (E,), bool.

    True where the surface between voxels i and j is convex (normals open away from each
    other), the test of the paper's ref. [24]; i, j are the voxel positions.
    """
    i, j = pairs[:, 0], pairs[:, 1]
    delta_n = normals[i].astype(np.float64) - normals[j]
    delta_x = coords[i].astype(np.float64) - coords[j]
    return np.einsum("ij,ij->i", delta_n, delta_x) > 0


def pairwise_weights(
    coords: np.ndarray,
    normals: np.ndarray,
    pairs: np.ndarray,
    *,
    lam: float = PAPER_LAMBDA,
    epsilon: float = PAPER_EPSILON,
    min_distance: float = MIN_NORMAL_DISTANCE,
) -> np.ndarray:
    """Eq. 3: the cost w_ij = lam / d(n_i, n_j) * (I(n_i, n_j) + epsilon) of cutting pair (i, j).

    Parameters
    ----------
    coords : ndarray, shape (V, 3), int
        Voxel indices.
    normals : ndarray, shape (V, 3)
        Unit voxel normals, oriented consistently (toward the sensor); NaN rows count as zero.
    pairs : ndarray, shape (E, 2), int
        From :func:`neighbour_pairs`.
    lam, epsilon : float
        The paper's lambda = 50 and epsilon = 1/4.
    min_distance : float, default 0.05
        Guard on d: ``d = max(||n_i - n_j||, min_distance)``.

    Returns
    -------
    ndarray, shape (E,), float64
        Non-negative weights; convex pairs cost ``(1 + epsilon) / epsilon`` times more to cut
        than concave ones with the same normal distance.
    """
    coords, normals, pairs = _check_graph(coords, normals, pairs)
    if not (lam >= 0 and epsilon >= 0 and min_distance > 0):
        raise InvalidInputError(f"need lam >= 0, epsilon >= 0, min_distance > 0; got {lam}, {epsilon}, {min_distance}")
    normals = np.nan_to_num(normals.astype(np.float64))
    distance = np.linalg.norm(normals[pairs[:, 0]] - normals[pairs[:, 1]], axis=1)
    distance = np.maximum(distance, min_distance)
    return lam / distance * (convexity(coords, normals, pairs) + epsilon)


def _check_graph(coords, normals, pairs):
    coords, normals, pairs = np.asarray(coords), np.asarray(normals), np.asarray(pairs)
    if coords.ndim != 2 or coords.shape[1] != 3 or normals.shape != coords.shape:
        raise InvalidInputError(f"need coords and normals of shape (V, 3), got {coords.shape} and {normals.shape}")
    if pairs.ndim != 2 or pairs.shape[1] != 2:
        raise InvalidInputError(f"pairs must have shape (E, 2), got {pairs.shape}")
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= len(coords)):
        raise InvalidInputError(f"pairs refer to voxels outside 0..{len(coords) - 1}")
    return coords, normals, pairs.astype(np.int64, copy=False)


def data_term(
    point_voxel: np.ndarray,
    n_voxels: int,
    log_p_vox: np.ndarray,
    log_p_im: np.ndarray | None = None,
    *,
    alpha: float = PAPER_ALPHA,
) -> np.ndarray:
    """Eq. 2: psi_v(y) = -mean over the voxel's points of alpha ln p_vox + (1 - alpha) ln p_im.

    Parameters
    ----------
    point_voxel : ndarray, shape (N,), int
        Voxel of each point (``VoxelGrid.point_voxel``); -1 points are ignored.
    n_voxels : int
        V.
    log_p_vox : ndarray, shape (N, L)
        Natural log of the voxel classifiers' probabilities per point.
    log_p_im : ndarray, shape (N, L), optional
        Natural log of the image detectors' probabilities per point.
    alpha : float, default 1/6
        The paper's trade-off between the two.

    Returns
    -------
    ndarray, shape (V, L), float64
        The unary costs; zero (no preference) for voxels without points.

    Notes
    -----
    Without ``log_p_im`` the image term is absent and alpha is taken as 1, so the cost is
    -mean ln p_vox. (With a uniform p_im the alpha-weighted form would only scale the voxel
    term by alpha and add a constant, i.e. the same as a 6-times-larger lambda.) Log
    probabilities below ln 1e-10 are raised to it, so that a zero probability costs 23, not
    infinity.
    """
    point_voxel = np.asarray(point_voxel).reshape(-1)
    log_p_vox = np.asarray(log_p_vox, dtype=np.float64)
    if log_p_vox.ndim != 2 or len(log_p_vox) != len(point_voxel):
        raise InvalidInputError(f"log_p_vox must have shape ({len(point_voxel)}, L), got {log_p_vox.shape}")
    if np.isnan(log_p_vox).any():
        raise InvalidInputError("voxel-classifier log probabilities contain NaN")
    log_p = np.maximum(log_p_vox, _LOG_FLOOR)
    if log_p_im is not None:
        log_p_im = np.asarray(log_p_im, dtype=np.float64)
        if log_p_im.shape != log_p_vox.shape:
            raise InvalidInputError(f"log_p_im must have shape {log_p_vox.shape}, got {log_p_im.shape}")
        if np.isnan(log_p_im).any():
            raise InvalidInputError("image-detector log probabilities contain NaN")
        if not 0 <= alpha <= 1:
            raise InvalidInputError(f"alpha must be in [0, 1], got {alpha}")
        log_p = alpha * log_p + (1 - alpha) * np.maximum(log_p_im, _LOG_FLOOR)
    if len(point_voxel) and point_voxel.max() >= n_voxels:
        raise InvalidInputError(f"point_voxel refers to voxel {point_voxel.max()} of {n_voxels}")
    inside = point_voxel >= 0
    voxel = point_voxel[inside]
    counts = np.bincount(voxel, minlength=n_voxels).astype(np.float64)
    sums = np.stack([np.bincount(voxel, weights=column, minlength=n_voxels) for column in log_p[inside].T], axis=1)
    mean = np.divide(sums, counts[:, None], out=np.zeros((n_voxels, log_p.shape[1])), where=counts[:, None] > 0)
    return 0.0 - mean  # not -mean: empty voxels get +0.0, not -0.0


def mrf_energy(unary: np.ndarray, pairs: np.ndarray, weights: np.ndarray, labels: np.ndarray) -> float:
    """Eq. 1 for a labelling: sum of unary costs plus the weights of pairs with differing labels."""
    labels = np.asarray(labels)
    data = unary[np.arange(len(labels)), labels].sum()
    return float(data + weights[labels[pairs[:, 0]] != labels[pairs[:, 1]]].sum())


@numba.njit(cache=True)
def _move_terms(unary, i, j, weights, labels, alpha, movable):  # pragma: no cover - compiled
    """Nodes, terminal costs and edges of one alpha-expansion's binary problem (one pass).

    Also returns each voxel's node (-1 when fixed) and each pair's edge (-1 when an end is
    fixed), which :func:`_push_to_roots` walks by.
    """
    n = len(labels)
    local = np.full(n, -1, dtype=np.int64)
    count = 0
    for v in range(n):
        if movable[v] and labels[v] != alpha:
            local[v] = count
            count += 1
    nodes = np.empty(count, dtype=np.int64)
    keep = np.empty(count)  # cost of x = 0: keep the current label
    take = np.empty(count)  # cost of x = 1: switch to alpha
    for v in range(n):
        k = local[v]
        if k >= 0:
            nodes[k] = v
            keep[k] = unary[v, labels[v]]
            take[k] = unary[v, alpha]
    edge_i = np.empty(len(i), dtype=np.int32)
    edge_j = np.empty(len(i), dtype=np.int32)
    cap = np.empty(len(i))
    rev = np.empty(len(i))
    pair_edge = np.full(len(i), -1, dtype=np.int64)  # graph edge of each pair, -1 if it has a fixed end
    m = 0
    for e in range(len(i)):
        a, b = labels[i[e]], labels[j[e]]
        ki, kj = local[i[e]], local[j[e]]
        w = weights[e]
        if ki >= 0 and kj >= 0:
            pair_edge[e] = m
            edge_i[m] = ki
            edge_j[m] = kj
            cap[m] = w
            if a == b:
                rev[m] = w
            else:
                # E(0,0) = E(0,1) = E(1,0) = w, E(1,1) = 0 as w + w x_i' x_j - w x_j.
                rev[m] = 0.0
                take[kj] -= w
            m += 1
        elif ki >= 0:  # j fixed
            if a != b:
                keep[ki] += w
            if b != alpha:
                take[ki] += w
        elif kj >= 0:  # i fixed
            if a != b:
                keep[kj] += w
            if a != alpha:
                take[kj] += w
    return nodes, keep, take, edge_i[:m], edge_j[:m], cap[:m], rev[:m], local, pair_edge


@numba.njit(cache=True)
def _push_forest(n, i, j, region_size):  # pragma: no cover - compiled
    """Breadth-first trees of at most ``region_size`` voxels over the pairs, covering all voxels.

    Returns the voxels tree by tree in breadth-first order, and each voxel's pair to its
    parent (-1 at the roots).
    """
    start = np.zeros(n + 1, dtype=np.int64)
    for e in range(len(i)):
        start[i[e] + 1] += 1
        start[j[e] + 1] += 1
    for v in range(n):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    incident = np.empty(2 * len(i), dtype=np.int64)
    for e in range(len(i)):
        incident[fill[i[e]]] = e
        fill[i[e]] += 1
        incident[fill[j[e]]] = e
        fill[j[e]] += 1
    seen = np.zeros(n, dtype=np.bool_)
    parent_pair = np.full(n, -1, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    tail = 0
    for root in range(n):
        if seen[root]:
            continue
        first = head = tail
        order[tail] = root
        tail += 1
        seen[root] = True
        while head < tail and tail - first < region_size:
            v = order[head]
            head += 1
            for k in range(start[v], start[v + 1]):
                e = incident[k]
                u = j[e] if i[e] == v else i[e]
                if not seen[u] and tail - first < region_size:
                    seen[u] = True
                    parent_pair[u] = e
                    order[tail] = u
                    tail += 1
    return order, parent_pair


@numba.njit(cache=True)
def _push_to_roots(order, parent_pair, local, pair_edge, i, j, cap, rev, excess):  # pragma: no cover - compiled
    """Move each node's terminal excess up its push-forest tree, leaves first, in place.

    ``excess`` is the signed terminal capacity (source minus sink) of the graph nodes; ``cap``
    and ``rev`` are the residual capacities of edge i -> j and j -> i. Sending f along an edge
    lowers its capacity by f, raises the reverse one by f and moves f of excess across: a
    reparametrisation (every cut keeps its cost up to one constant), so the min cuts are the
    same. Positive and negative excess cancel on the way, and what is left sits at few roots,
    which spares the max-flow most of its short augmentations when the weights dwarf the
    unary costs.
    """
    for q in range(len(order) - 1, -1, -1):
        v = order[q]
        e = parent_pair[v]
        if e < 0 or local[v] < 0 or pair_edge[e] < 0:
            continue  # a root, or the voxel or its parent is no node of this move
        m, child = pair_edge[e], local[v]
        forward = v == i[e]  # the child is the i end: it sends along i -> j
        up, down = (cap[m], rev[m]) if forward else (rev[m], cap[m])
        f = min(max(excess[child], -down), up)
        if forward:
            cap[m] -= f
            rev[m] += f
        else:
            rev[m] -= f
            cap[m] += f
        excess[child] -= f
        excess[local[j[e] if forward else i[e]]] += f


def _expansion_move(
    unary: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    weights: np.ndarray,
    labels: np.ndarray,
    alpha: int,
    movable: np.ndarray,
    forest: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """One alpha-expansion: the voxels (of ``movable``) that should switch to ``alpha``.

    Each movable voxel not yet labelled alpha gets a binary variable x (1: take alpha, the
    sink side of the cut). Potts pairs between two variables become graph edges (w both ways
    when their labels agree; i->j w plus -w on x_j's terminal when they differ, the standard
    reparametrisation of E(0,0) = E(0,1) = E(1,0) = w, E(1,1) = 0); pairs with a fixed end
    fold into the other end's terminal costs. With ``forest`` (from :func:`_push_forest`) the
    terminal excess is first pushed toward the tree roots (:func:`_push_to_roots`), which
    leaves the min cuts unchanged.
    """
    nodes, keep, take, edge_i, edge_j, cap, rev, local, pair_edge = _move_terms(
        unary, i, j, weights, labels, alpha, movable
    )
    if len(nodes) == 0:
        return nodes
    excess = take - keep  # source minus sink capacity: x = 1 costs take, x = 0 costs keep
    if forest is not None:
        _push_to_roots(forest[0], forest[1], local, pair_edge, i, j, cap, rev, excess)
    graph = maxflow.Graph[float](len(nodes), len(edge_i))
    ids = graph.add_nodes(len(nodes))
    graph.add_edges(edge_i, edge_j, cap, rev)
    graph.add_grid_tedges(ids, np.maximum(excess, 0.0), np.maximum(-excess, 0.0))
    graph.maxflow()
    # BK's sink side is the nodes that reach the sink in the final residual graph: the smallest
    # sink side of all min cuts, so the same voxels switch with or without the push.
    return nodes[graph.get_grid_segments(ids)]


def _stiffness(unary: np.ndarray, weights: np.ndarray, sample: int = 10_000) -> float:
    """Median pair weight over the median gap between a voxel's costs and its cheapest one.

    Both medians are taken on an evenly strided sample of about ``sample`` values (a full
    median over V x L costs more than a cheap move).
    """
    gaps = unary[:: max(1, len(unary) * unary.shape[1] // sample)]
    gaps = gaps - gaps.min(axis=1, keepdims=True)
    gap = np.median(gaps)
    weight = np.median(weights[:: max(1, len(weights) // sample)])
    return float(weight / gap) if gap > 0 else np.inf


def _dilate(mask: np.ndarray, i: np.ndarray, j: np.ndarray, rings: int) -> np.ndarray:
    """``mask`` grown by ``rings`` steps along the pairs (i, j)."""
    for _ in range(rings):
        grown = mask.copy()
        grown[j[mask[i]]] = True
        grown[i[mask[j]]] = True
        mask = grown
    return mask


def solve_mrf(
    unary: np.ndarray,
    pairs: np.ndarray,
    weights: np.ndarray,
    *,
    init: np.ndarray | None = None,
    max_cycles: int = 5,
    labels_to_try: Sequence[int] | None = None,
    retry_rings: int | None = None,
) -> MRFResult:
    """Minimise eq. 1 by multi-label alpha-expansion.

    Parameters
    ----------
    unary : ndarray, shape (V, L)
        Data costs psi_v(l).
    pairs : ndarray, shape (E, 2), int
        Neighbouring voxels.
    weights : ndarray, shape (E,)
        Non-negative cost of giving pair e two different labels.
    init : ndarray, shape (V,), int, optional
        Starting labels; the per-voxel argmin of ``unary`` by default.
    max_cycles : int, default 5
        Most cycles over the labels; it stops earlier when a whole cycle changes nothing.
    labels_to_try : sequence of int, optional
        Labels to expand, in order; all labels by default.
    retry_rings : int, optional
        When given, a label's second and later expansions move only the voxels that changed
        since its previous expansion, grown by this many neighbour rings (a restricted move:
        much cheaper late in the run, still never raising the energy). By default every
        expansion is a full one, as in Boykov, Veksler and Zabih.

    Returns
    -------
    MRFResult

    Notes
    -----
    A move is kept only when it lowers the energy, so the energy never increases. A label is
    skipped when no voxel changed since it was last expanded (its move would change nothing);
    the run ends when every label is skipped or after ``max_cycles``. Each move's graph is
    built in one compiled pass over the pairs; the max-flow is PyMaxflow's. When the pair
    weights are at least 30 times the unary gaps (medians; the paper's lambda = 50 on 2 cm
    voxels), each move's terminal excess is first pushed up breadth-first trees of 256
    voxels: an exact reparametrisation that leaves the moves unchanged and makes the cuts
    about three times faster there (Boykov-Kolmogorov max-flow is slow when every node has a
    tiny terminal capacity and huge edges, as it saturates one terminal per augmentation).
    """
    started = time.perf_counter()
    unary = np.ascontiguousarray(unary, dtype=np.float64)
    if unary.ndim != 2 or unary.shape[1] < 1 or not np.isfinite(unary).all():
        raise InvalidInputError(f"unary must be a finite (V, L) array, got shape {unary.shape}")
    n, n_labels = unary.shape
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    weights = np.ascontiguousarray(weights, dtype=np.float64).reshape(-1)
    if len(weights) != len(pairs) or (len(pairs) and (pairs.min() < 0 or pairs.max() >= n)):
        raise InvalidInputError(f"need one weight per pair and pairs within 0..{n - 1}")
    if not (np.isfinite(weights).all() and (weights >= 0).all()):
        raise InvalidInputError("pairwise weights must be finite and non-negative")
    labels = np.argmin(unary, axis=1) if init is None else np.asarray(init, dtype=np.int64).copy()
    if labels.shape != (n,) or (n and (labels.min() < 0 or labels.max() >= n_labels)):
        raise InvalidInputError(f"init must hold {n} labels in 0..{n_labels - 1}")
    order = list(range(n_labels)) if labels_to_try is None else [int(label) for label in labels_to_try]
    if any(not 0 <= label < n_labels for label in order):
        raise InvalidInputError(f"labels_to_try must be in 0..{n_labels - 1}, got {list(labels_to_try)}")
    if retry_rings is not None and retry_rings < 0:
        raise InvalidInputError(f"retry_rings must be non-negative, got {retry_rings}")

    i, j = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
    everything = np.ones(n, dtype=bool)
    # changed[label]: voxels relabelled since that label was last expanded (all of them before its first).
    changed = {label: everything.copy() for label in order}
    energy = energy_initial = mrf_energy(unary, pairs, weights, labels)
    forest = None
    if len(pairs) and _stiffness(unary, weights) >= _PUSH_MIN_STIFFNESS:
        forest = _push_forest(n, i, j, _PUSH_REGION_SIZE)
    cycles = 0
    while cycles < max_cycles:
        cycles += 1
        moved = False
        for alpha in order:
            if not changed[alpha].any():
                continue
            first = changed[alpha].all()
            movable = everything if first or retry_rings is None else _dilate(changed[alpha], i, j, retry_rings)
            changed[alpha][:] = False
            switch = _expansion_move(unary, i, j, weights, labels, alpha, movable, forest)
            if len(switch) == 0:
                continue
            proposal = labels.copy()
            proposal[switch] = alpha
            new_energy = mrf_energy(unary, pairs, weights, proposal)
            if new_energy < energy:
                labels, energy = proposal, new_energy
                for label in order:
                    if label != alpha:
                        changed[label][switch] = True
                moved = True
        if not moved:
            break
    return MRFResult(labels, energy_initial, energy, cycles, time.perf_counter() - started)


def label_voxels_mrf(
    coords: np.ndarray,
    normals: np.ndarray,
    unary: np.ndarray,
    *,
    lam: float = PAPER_LAMBDA,
    epsilon: float = PAPER_EPSILON,
    min_distance: float = MIN_NORMAL_DISTANCE,
    **kwargs,
) -> MRFResult:
    """Build the 26-neighbour MRF of eq. 1-3 over occupied voxels and solve it.

    Parameters
    ----------
    coords : ndarray, shape (V, 3), int
        Occupied voxel indices (``VoxelGrid.coords``).
    normals : ndarray, shape (V, 3)
        Voxel normals (``VoxelGrid.attributes["normal"]``).
    unary : ndarray, shape (V, L)
        Data costs, e.g. from :func:`data_term`.
    lam, epsilon, min_distance : float
        As in :func:`pairwise_weights`.
    **kwargs
        Passed to :func:`solve_mrf` (``init``, ``max_cycles``, ``labels_to_try``, ``retry_rings``).

    Returns
    -------
    MRFResult
        ``seconds`` covers building the graph and solving it.
    """
    started = time.perf_counter()
    unary = np.asarray(unary)
    if unary.ndim != 2 or len(unary) != len(coords):
        raise InvalidInputError(f"unary must have shape ({len(coords)}, L), got {unary.shape}")
    pairs = neighbour_pairs(coords)
    weights = pairwise_weights(coords, normals, pairs, lam=lam, epsilon=epsilon, min_distance=min_distance)
    result = solve_mrf(unary, pairs, weights, **kwargs)
    result.seconds = time.perf_counter() - started
    return result
