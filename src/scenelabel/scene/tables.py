"""Tables in a labelled scene: their tops, what stands on them, and their legs.

A blob read as a table or a coffee table is looked at again by the scene pipeline: its top is
found (:func:`table_top`), what stands above it is cut into objects (:func:`piece_radius` sets
how far apart their points part), an object the size of its class (:func:`is_object`) with the
top all around it (:func:`surrounded`) makes the blob a table, a back rising along the top's
edge (:func:`has_back`) makes it a seat (both :func:`favour`), and blobs under a top that a
furniture class claims, or that reach up to it, are what holds it up (:func:`leg_of_table`).
Before any of this, the chairs drawn up to a table are cut from it (:func:`cut_at_top`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Sequence

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from scenelabel.geometry.segment import voxel_components
from scenelabel.types import VoxelGrid

if TYPE_CHECKING:
    from scenelabel.scene.pipeline import BlobResult

# A horizontal surface: normal within this angle of +z.
_HORIZONTAL_DEG = 20.0
# A table's leg that came apart from it, and that no class claims, reaches to within this of the
# top's height (metres; the top and its shadow hide the rest: a pedestal's column was seen to end
# 15 cm under its top).
_LEG_GAP = 0.2
# Objects on a table top are cut apart where their points part by more than this many times
# their spacing (within these metres): a few millimetres between them merge their voxels.
_PIECE_SPACINGS = 2.5
_PIECE_RADIUS = (0.004, 0.012)
# What stands on a table's top and is wider than twice the largest tabletop window or higher
# than 1.5 times it is part of the table: a few touching objects are narrower, and an object
# up to half again its class's window high (the windows are sized to the class, not to each
# instance).
CLUSTER_SIZE = np.array([2.0, 2.0, 1.5])
# An object on a table's top has the top around it within this (metres).
_SURROUND = 0.1
# A top higher than this (metres) is a table's or a counter's: seats, sofas' and chairs', are
# lower. Furniture drawn up to such a top is cut from it (cut_at_top).
SEAT_HEIGHT = 0.6
# Flat stretches of one height this close (metres) are one top (tops_at_level).
_TOP_GAP = 0.1
# A table's top is at least this wide (metres): the tops of a sofa's back and arms are narrower.
_NARROWEST = 0.4
# What is drawn up to a table is furniture: at least this share of the table's voxels.
_PART_SHARE = 0.1
# Height bins (metres) of the search for a table's top.
_TOP_BIN = 0.01
# A seat's back (and arms) rise from the edge of its top along most of its length: at least this
# share of it, in bins of this many metres along the top's long axis. Objects at the edge of a
# table take a short stretch of it.
_BACK_SHARE = 0.6
_BACK_BIN = 0.05


def above_top(xyz: np.ndarray, height: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mask of positions above ``height`` within the x/y box ``lo``-``hi`` (what stands on a top)."""
    return (xyz[:, 2] > height) & (xyz[:, :2] >= lo).all(axis=1) & (xyz[:, :2] <= hi).all(axis=1)


def piece_radius(xyz: np.ndarray) -> float:
    """How far apart two points of one object may lie: :data:`_PIECE_SPACINGS` times the points'
    median spacing (at most 2 000 of them sampled), within :data:`_PIECE_RADIUS`."""
    sample = xyz[:: max(1, len(xyz) // 2000)]
    spacing = float(np.median(cKDTree(xyz).query(sample, k=2)[0][:, 1]))
    return float(np.clip(_PIECE_SPACINGS * spacing, *_PIECE_RADIUS))


def fits(voxels: np.ndarray, support_height: float, centres: np.ndarray, size: np.ndarray, skin: float) -> bool:
    """Whether the voxels standing on ``support_height`` fit a window of ``size``: no higher, and
    no wider (footprint diagonal) than its side.

    The footprint is that of the voxels more than ``skin`` above the support (all of them when
    none are; 0 measures them all): a noisy top's points scatter above it into the lowest voxel layer, and those
    specks joined to an object would widen it by the top's width.
    """
    xyz = centres[voxels]
    body = xyz[xyz[:, 2] > support_height + skin]
    foot = (body if len(body) else xyz)[:, :2]
    width = float(np.linalg.norm(foot.max(axis=0) - foot.min(axis=0)))
    return float(xyz[:, 2].max()) - support_height <= size[2] and width <= size[0]


def is_object(part: BlobResult, centres: np.ndarray, window_sizes: dict[str, np.ndarray], skin: float) -> bool:
    """Whether a part classified on a top is the size of an object of its class (a sofa's back or
    a chair's is not); ``skin`` as for :func:`fits`."""
    return fits(part.voxels, part.support_height, centres, window_sizes[part.label], skin)


def surrounded(part: BlobResult, centres: np.ndarray, surface: np.ndarray) -> bool:
    """Whether the top's surface voxels ``surface`` lie all around a part, within
    :data:`_SURROUND` of its footprint, in each of eight directions: an object stands on a top,
    where a chair's or a sofa's back rises from the edge of its seat."""
    xy = centres[part.voxels, :2]
    centre = xy.mean(axis=0)
    radius = float(np.sqrt(((xy - centre) ** 2).sum(axis=1).max()))
    offsets = centres[surface, :2] - centre
    distance = np.sqrt((offsets**2).sum(axis=1))
    ring = offsets[(distance > radius) & (distance <= radius + _SURROUND)]
    sectors = np.floor((np.arctan2(ring[:, 1], ring[:, 0]) + np.pi) / (2 * np.pi) * 8).astype(int) % 8
    return len(np.unique(sectors)) == 8


def has_back(rising: Sequence[BlobResult], centres: np.ndarray, surface: np.ndarray) -> bool:
    """Whether the parts rising from a top's edge (``rising``: those it does not surround, see
    :func:`surrounded`) run along at least :data:`_BACK_SHARE` of the top's length, as a sofa's
    or a chair's back does along its seat.

    The top's length is measured along the principal axis of its surface voxels ``surface``, in
    bins of :data:`_BACK_BIN`; a bin counts when a rising voxel lies in it.
    """
    if not rising or len(surface) < 2:
        return False
    top = centres[surface, :2]
    middle = top.mean(axis=0)
    axis = np.linalg.svd(top - middle, full_matrices=False)[2][0]
    along = (top - middle) @ axis
    start, n_bins = along.min(), max(1, int(np.ceil((along.max() - along.min()) / _BACK_BIN)))
    edge = (centres[np.concatenate([part.voxels for part in rising]), :2] - middle) @ axis
    bins = np.floor((edge - start) / _BACK_BIN).astype(np.int64)
    covered = np.unique(bins[(bins >= 0) & (bins < n_bins)])
    return len(covered) >= _BACK_SHARE * n_bins


def favour(
    p: dict[str, float], slid: dict[str, np.ndarray], kept: Sequence[str]
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """A blob's responses with every class but ``kept`` capped below half the best kept response.

    Used when the blob's top tells what it is: objects the tabletop classifiers recognise, the
    size of their class (:func:`is_object`) and with the top all around them (:func:`surrounded`),
    make it a table (a coffee table laden with a box, a bowl and a can otherwise reads as a chair
    seat); a back rising along the top's edge (:func:`has_back`) makes it a seat (a sofa's seat
    otherwise reads as a coffee table).
    """
    cap = max(p[c] for c in kept) / 2
    return (
        {c: v if c in kept else min(v, cap) for c, v in p.items()},
        {c: v if c in kept else np.minimum(v, cap) for c, v in slid.items()},
    )


def leg_of_table(
    result: BlobResult,
    probs: np.ndarray,
    centres: np.ndarray,
    tops: Sequence[tuple[float, np.ndarray, np.ndarray, np.ndarray, str]],
    voxel_size: float,
    unclaimed: str,
) -> BlobResult:
    """A blob under a table's top, within its footprint and no higher than it, is the table's
    own when a furniture class claims it, or when no class does (labelled ``unclaimed``) and it
    reaches up to just below the top: one of its legs, its base, or a shelf between its legs.

    The top hides its own underside from sensors above it, so what holds it up can come apart
    from its table on the voxel grid and be classified alone, where no furniture window fits it
    and legs, a base or a shelf read as a chair's. Such a blob takes the table's distribution
    (written into ``probs``) and label. No furniture fits under a table's top: a chair pushed
    under it rises above the top, or sticks out from under it. Unclaimed things on the floor
    under a table (a bin, a bag) stay apart from it.
    """
    if result.label in {label for *_, label in tops}:
        return result
    xyz = centres[result.voxels]
    lo, hi = xyz[:, :2].min(axis=0), xyz[:, :2].max(axis=0)
    highest = float(xyz[:, 2].max())
    for height, top_lo, top_hi, distribution, label in tops:
        inside = (lo >= top_lo - voxel_size).all() and (hi <= top_hi + voxel_size).all()
        holds_up = result.label != unclaimed or highest >= height - _LEG_GAP
        if inside and highest <= height and holds_up:
            probs[result.voxels] = distribution
            return replace(result, label=label)
    return result


def flat_levels(xyz: np.ndarray, normals: np.ndarray, above: float = -np.inf) -> list[np.ndarray]:
    """Masks of the points of a blob's large horizontal surfaces higher than ``above``, highest first.

    Horizontal points (normal within 20 degrees of vertical) are histogrammed by height in
    1 cm bins, smoothed over three; a surface is a run of bins holding at least a third of the
    fullest bin (so the top of a cereal box on a table, or a shelf under it, is none), taken at
    the run's highest bin with the points within 1.5 bins of it. None without 20 horizontal
    points.
    """
    flat = np.flatnonzero((np.abs(normals[:, 2]) >= np.cos(np.radians(_HORIZONTAL_DEG))) & (xyz[:, 2] > above))
    z = xyz[flat, 2]
    if len(z) < 20:
        return []
    bins = np.floor(z / _TOP_BIN).astype(np.int64)
    padded = np.pad(np.bincount(bins - bins.min()), 1)
    smooth = padded[:-2] + padded[1:-1] + padded[2:]
    large = np.r_[smooth >= smooth.max() / 3, False]
    levels = bins.min() + np.flatnonzero(large[:-1] & ~large[1:])[::-1]
    masks = []
    for level in levels:
        mask = np.zeros(len(xyz), dtype=bool)
        mask[flat[np.abs(z - (level + 0.5) * _TOP_BIN) <= 1.5 * _TOP_BIN]] = True
        masks.append(mask)
    return masks


def table_top(xyz: np.ndarray, normals: np.ndarray):
    """Height and x/y extent of a table blob's top, its highest large horizontal surface
    (:func:`flat_levels`): ``(height, lo (2,), hi (2,))``, or None when the blob has too few
    horizontal points."""
    levels = flat_levels(xyz, normals)
    if not levels:
        return None
    top = xyz[levels[0]]
    return float(np.median(top[:, 2])), top[:, :2].min(axis=0), top[:, :2].max(axis=0)


def tops_at_level(grid: VoxelGrid, level_voxels: np.ndarray, min_columns: int) -> list[np.ndarray]:
    """The voxels of one height's flat points (``level_voxels``), in the surfaces they make apart:
    groups of columns at most :data:`_TOP_GAP` apart, of at least ``min_columns`` columns, largest
    first (a table's top, a sofa's arms beside it at the same height; the chairs and what stands
    on a top hide stretches of it from the sensor)."""
    columns = grid.coords[level_voxels, :2]
    origin = columns.min(axis=0)
    reach = _gap_reach(grid.voxel_size)
    plan = np.zeros(columns.max(axis=0) - origin + 1 + 2 * reach, dtype=bool)
    cells = tuple((columns - origin + reach).T)
    plan[cells] = True
    ids, _ = ndimage.label(ndimage.binary_dilation(plan, np.ones((3, 3), dtype=bool), iterations=reach))
    sizes = np.bincount(ids[plan])
    of_voxel = ids[cells]
    order = np.argsort(-sizes[1:], kind="stable") + 1
    return [level_voxels[of_voxel == top] for top in order if sizes[top] >= min_columns]


def cut_at_top(
    grid: VoxelGrid, blob: np.ndarray, top_voxels: np.ndarray, height: float, tolerance: float, min_voxels: int
) -> list[np.ndarray]:
    """A blob with a table's top (``top_voxels``, at ``height``), cut into the table and what stands
    drawn up to it: chairs at a table touch its top or reach under it, and their voxels join the
    table's in one blob that the chair's windows, sliding over it, then take for chairs; so does
    a sofa against the table.

    Without the top's layer (its voxels' columns, with its patches :data:`_TOP_GAP` apart closed
    up, and a voxel around them, within ``tolerance`` and a voxel of its height) the blob falls
    apart. A part of at least ``min_voxels`` and :data:`_PART_SHARE` of the table that reaches
    out of the top's footprint and down below its layer stands drawn up to it: a chair's seat
    pushed under the top goes with its back. Where the blob does not fall apart so (what is drawn
    up touches the table's legs), it is cut at the footprint's edge as well, and what stands
    under the top is the table's. Everything else (the top, the legs, what stands on the top) is
    the table's, and a cut holds only where that still stands on the floor (reaches below half
    the top's height): the top of a chair's back, whose seat holds it up, is no table's. Nor is
    a top lower than :data:`SEAT_HEIGHT`, or narrower than :data:`_NARROWEST` (a sofa's back or
    arm).

    Returns
    -------
    list of ndarray
        The table's voxels first, then each part cut away (rows of ``grid``), or ``[blob]``.
    """
    if height < SEAT_HEIGHT or len(top_voxels) == 0:
        return [blob]
    coords = grid.coords
    origin = coords[blob, :2].min(axis=0) - 1
    footprint = np.zeros(coords[blob, :2].max(axis=0) - origin + 2, dtype=bool)
    columns = coords[top_voxels, :2] - origin
    footprint[columns[:, 0], columns[:, 1]] = True
    # A sparse scan's top, or one that what stands on it hides in places, is seen in patches.
    footprint = _closed(footprint, _gap_reach(grid.voxel_size))
    # At least _NARROWEST wide where it survives this erosion (0 iterations would erode it away).
    reach = max(1, int(round((_NARROWEST / grid.voxel_size - 1) / 2)))
    if not ndimage.binary_erosion(footprint, iterations=reach).any():
        return [blob]  # narrower than a table's top
    local = coords[blob, :2] - origin
    inside = ndimage.binary_dilation(footprint, np.ones((3, 3), dtype=bool))[local[:, 0], local[:, 1]]
    z = grid.centers()[blob, 2]
    low = height - tolerance - grid.voxel_size
    layer = inside & (z >= low) & (z <= height + tolerance + grid.voxel_size)
    for cut in (layer, inside):
        mask = np.zeros(len(grid), dtype=bool)
        mask[blob[~cut]] = True
        ids = voxel_components(grid, mask=mask)[blob]
        sizes = np.bincount(ids[~cut])
        reaching = [ids == part for part in np.flatnonzero(sizes >= min_voxels)]
        reaching = [member for member in reaching if not inside[member].all() and z[member].min() < low]
        # Specks of the table's own legs' noise poke out of its footprint too: what is drawn up to
        # a table is furniture, a share of the table's size.
        share = _PART_SHARE * (len(blob) - sum(int(member.sum()) for member in reaching))
        drawn_up = [member for member in reaching if member.sum() >= share]
        if not drawn_up:
            continue
        table = ~np.any(drawn_up, axis=0)
        if z[table].min() <= height / 2:
            return [blob[table], *(blob[member] for member in drawn_up)]
    return [blob]


def _gap_reach(voxel_size: float) -> int:
    """How many voxels a top's patches grow by to meet across :data:`_TOP_GAP`."""
    return max(1, int(round(_TOP_GAP / 2 / voxel_size)))


def _closed(plan: np.ndarray, reach: int) -> np.ndarray:
    """``plan`` with its gaps up to ``2 * reach`` cells wide and its holes filled (a morphological
    closing, padded so that its edges do not erode)."""
    square = np.ones((3, 3), dtype=bool)
    grown = ndimage.binary_dilation(np.pad(plan, reach), square, iterations=reach)
    shrunk = ndimage.binary_erosion(grown, square, iterations=reach, border_value=1)
    return ndimage.binary_fill_holes(shrunk[reach:-reach, reach:-reach]) | plan
