"""A multi-view PNG render of a labelled scene.

It takes a cloud in metres with ``up`` (z by default, as for a levelled scene) pointing up and
draws it with our own orthographic z-buffer splatter in numpy, so a million points (300 000
drawn) render in a few seconds on two cores. The interactive HTML page is
:mod:`scenelabel.eval.html`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont
from scipy.ndimage import minimum_filter

from scenelabel.errors import InvalidInputError
from scenelabel.eval._points import UNLABELLED, UNLABELLED_COLOR, class_counts, finite_subsample, up_basis
from scenelabel.io.atomic import atomic_path
from scenelabel.types import LabelSet, PointCloud

_BACKGROUND = (255, 255, 255)
_FRAME = (210, 210, 210)
_INK = (30, 30, 30)
_OBLIQUE_ELEVATION = 45.0  # degrees above the horizon of the oblique views
_FIRST_AZIMUTH = 45.0  # degrees from +x (towards +y) of the first oblique view
_EDGE_DEPTH_PX = 4.0  # a depth step of this many pixel widths between neighbours is an edge
_EDGE_SHADE = 0.55  # brightness kept at the strongest edges


def class_legend(label_set: LabelSet, labels: np.ndarray) -> dict[str, tuple[int, int, int]]:
    """Name -> display colour of the classes that occur in ``labels``, in class-id order.

    Parameters
    ----------
    label_set : LabelSet
    labels : ndarray, shape (N,), int
        Class ids; ids outside the label set (e.g. -1 for unlabelled points) are gathered under
        ``"unlabelled"`` with the grey that :meth:`LabelSet.colors_of` gives them.

    Returns
    -------
    dict of str -> (r, g, b)
    """
    counts, unknown = class_counts(label_set, labels)
    legend = {
        label_set.names[i]: tuple(int(c) for c in np.asarray(label_set.colors)[i]) for i in np.flatnonzero(counts)
    }
    if unknown:
        legend[UNLABELLED] = UNLABELLED_COLOR
    return legend


def frame_points(xyz: np.ndarray, keep: np.ndarray, *, margin: float) -> np.ndarray:
    """Indices of the points inside the x/y box of the ``keep`` points widened by ``margin``.

    What a picture of a levelled scene (z up) should frame: the furniture and half a metre of
    the floor around it rather than the whole floor, so that objects are not specks.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3)
        Levelled points, metres; non-finite rows are never inside.
    keep : ndarray, shape (N,), bool
        The points to frame.
    margin : float
        Metres added on every side of their box.

    Returns
    -------
    ndarray, int64
        Ascending indices; those of all finite points when ``keep`` selects no finite point.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    finite = np.isfinite(xyz).all(axis=1)
    chosen = xyz[np.asarray(keep, dtype=bool) & finite, :2]
    if len(chosen) == 0:
        return np.flatnonzero(finite)
    lo, hi = chosen.min(axis=0) - margin, chosen.max(axis=0) + margin
    with np.errstate(invalid="ignore"):
        return np.flatnonzero(finite & ((xyz[:, :2] >= lo) & (xyz[:, :2] <= hi)).all(axis=1))


def render_views(
    cloud: PointCloud,
    colors: np.ndarray,
    path: str | os.PathLike,
    *,
    views: int = 4,
    title: str | None = None,
    max_points: int = 300_000,
    size: tuple[int, int] = (1600, 1200),
    legend: Mapping[str, Sequence[int]] | None = None,
    point_size: int | None = None,
    up: Sequence[float] = (0.0, 0.0, 1.0),
    random_state: int = 0,
) -> Path:
    """Write a PNG of the coloured points seen from ``views`` viewpoints around the scene.

    With ``views >= 2`` the panels are ``views - 1`` oblique views 45 degrees above the horizon,
    their azimuths spread evenly around the scene, and a view from straight above; a single view
    is oblique. Each panel is an orthographic projection fitted to the scene, drawn with a
    z-buffer (the nearest point wins each pixel) and darkened slightly at depth edges so shapes
    read without lighting.

    Parameters
    ----------
    cloud : PointCloud
        Points in metres; rows with a non-finite coordinate are ignored.
    colors : ndarray, shape (N, 3), uint8
        Colour per point (e.g. ``label_set.colors_of(labels)`` or ``cloud.rgb``).
    path : path-like
        Output PNG, written atomically.
    views : int, default 4
        Number of panels.
    title : str, optional
        Heading drawn above the panels.
    max_points : int, default 300000
        Uniform random subsample (seeded by ``random_state``) drawn when there are more points.
    size : (int, int), default (1600, 1200)
        Width and height of the image in pixels.
    legend : dict of str -> (r, g, b), optional
        Colour swatches drawn below the panels, e.g. :func:`class_legend`.
    point_size : int, optional
        Side in pixels of the square each point covers; by default chosen per point from the
        density of the visible surface around it on screen, so surfaces come out closed
        (1 px where the cloud is dense, at most 6 px).
    up : (3,) float, default (0, 0, 1)
        World direction drawn upwards in the oblique views.
    random_state : int, default 0

    Returns
    -------
    Path
        ``path``.
    """
    width, height = (int(s) for s in size)
    if views < 1 or width < 16 or height < 16 or (point_size is not None and point_size < 1):
        raise InvalidInputError(
            f"render_views needs views >= 1, a size of at least 16 x 16 px and point_size >= 1, "
            f"got views={views}, size={size}, point_size={point_size}"
        )
    colors = np.asarray(colors)
    if colors.shape != (len(cloud), 3):
        raise InvalidInputError(f"colors must have shape ({len(cloud)}, 3), got {colors.shape}")
    keep = finite_subsample(cloud, max_points, random_state)
    xyz = np.asarray(cloud.xyz[keep], dtype=np.float64)
    xyz = (xyz - xyz.mean(axis=0)).astype(np.float32)  # centred first, so float32 keeps mm precision
    colors = np.clip(colors[keep], 0, 255).astype(np.uint8)
    basis = up_basis(up)

    image = Image.new("RGB", (width, height), _BACKGROUND)
    draw = ImageDraw.Draw(image)
    small = _font(max(12, height // 60))
    top = 0
    if title:
        heading = _font(max(14, height // 40))
        draw.text((12, 8), title, fill=_INK, font=heading)
        top = int(heading.size * 1.6) + 8
    legend_rows = _legend_layout(legend or {}, width, small)
    bottom = height - (len(legend_rows) * int(small.size * 1.8) + 12 if legend_rows else 0)
    if bottom - top < 16:
        raise InvalidInputError(
            f"an image of {width} x {height} px leaves no room for panels under the title and legend"
        )

    rows, cols = _grid(views, width, bottom - top)
    pw, ph = width // cols, (bottom - top) // rows
    for k, (azimuth, elevation, caption) in enumerate(_viewpoints(views)):
        panel = _render_panel(xyz, colors, basis, azimuth, elevation, pw - 2, ph - 2, point_size)
        x0, y0 = (k % cols) * pw, top + (k // cols) * ph
        image.paste(Image.fromarray(panel), (x0 + 1, y0 + 1))
        draw.rectangle((x0, y0, x0 + pw - 1, y0 + ph - 1), outline=_FRAME)
        draw.text((x0 + 8, y0 + 6), caption, fill=_INK, font=small)
    _draw_legend(draw, legend_rows, bottom + 6, small)

    with atomic_path(path) as tmp:
        image.save(tmp, format="PNG")
    return Path(path)


def _camera_axes(basis: np.ndarray, azimuth: float, elevation: float) -> np.ndarray:
    """Rows ``right, screen up, towards camera`` in world coordinates for a view from (azimuth, elevation) degrees."""
    a, e = math.radians(azimuth), math.radians(elevation)
    e1, e2, up = basis
    toward = math.cos(e) * (math.cos(a) * e1 + math.sin(a) * e2) + math.sin(e) * up
    right = -math.sin(a) * e1 + math.cos(a) * e2
    return np.stack([right, np.cross(toward, right), toward])


def _viewpoints(views: int) -> list[tuple[float, float, str]]:
    """(azimuth, elevation, caption) of each panel."""
    obliques = max(views - 1, 1)
    out = []
    for k in range(obliques):
        azimuth = (_FIRST_AZIMUTH + k * 360.0 / obliques) % 360.0
        out.append((azimuth, _OBLIQUE_ELEVATION, f"azimuth {azimuth:.0f}°, elevation {_OBLIQUE_ELEVATION:.0f}°"))
    if views > 1:
        out.append((-90.0, 90.0, "top"))  # a plan: e1 (x) to the right, e2 (y) up
    return out


def _grid(views: int, width: int, height: int) -> tuple[int, int]:
    """(rows, cols) whose panels are the largest squares-ish, preferring fewer empty cells."""

    def score(cols: int) -> tuple[float, int]:
        rows = math.ceil(views / cols)
        return min(width / cols, height / rows), -(rows * cols - views)

    cols = max(range(1, views + 1), key=score)
    return math.ceil(views / cols), cols


def _render_panel(
    xyz: np.ndarray,
    colors: np.ndarray,
    basis: np.ndarray,
    azimuth: float,
    elevation: float,
    width: int,
    height: int,
    point_size: int | None,
) -> np.ndarray:
    """One orthographic view of centred points, shape (height, width, 3) uint8, fitted with a margin."""
    axes = _camera_axes(basis, azimuth, elevation)
    cam = xyz @ axes.T.astype(np.float32)
    # Fit the central 99.6 % so a few stray points do not shrink the scene to a dot.
    lo, hi = np.percentile(cam[:, :2], [0.2, 99.8], axis=0)
    span = np.maximum(hi - lo, 1e-9)
    scale = 0.92 * min(width / span[0], height / span[1])
    mid = (lo + hi) / 2
    sx = (cam[:, 0] - mid[0]) * scale + width / 2
    sy = height / 2 - (cam[:, 1] - mid[1]) * scale
    depth = -cam[:, 2] * scale  # in pixel widths, smaller is nearer
    if point_size is None:
        sizes = _point_sizes(sx, sy, depth, width, height)
    else:
        sizes = np.full(len(sx), point_size)
    image, zbuf = _splat(sx, sy, depth, colors, width, height, sizes)
    return _shade_edges(*_fill_holes(image, zbuf))


def _point_sizes(
    sx: np.ndarray,
    sy: np.ndarray,
    depth: np.ndarray,
    width: int,
    height: int,
    coverage: float = 0.97,
    cell: int = 8,
    largest: int = 6,
) -> np.ndarray:
    """Per-point square side (px) that closes the surface each point lies on.

    The screen is cut into ``cell`` px cells and depth into slabs ``1.5 cell`` px thick; the
    points sharing a point's cell and slab are its surface there, and their number gives the
    density d (points per pixel; the larger of two half-shifted slab grids, so a surface on a
    slab boundary is not split). Squares of side s at random places cover 1 - exp(-d s^2) of a
    surface, so s is the smallest side reaching ``coverage``. A stray point in front of a
    surface thus gets a large square of its own without thinning the surface behind it; cells
    a surface only partly covers (its rim) read sparser, so rims get up to about twice the side.
    """
    gw = width // cell + 2
    cx = np.clip(np.floor(sx / cell).astype(np.int64) + 1, 0, gw - 1)
    cy = np.clip(np.floor(sy / cell).astype(np.int64) + 1, 0, height // cell + 1)
    cid = cy * gw + cx
    slab_depth = depth / (1.5 * cell)
    density = np.zeros(len(sx))
    for shift in (0.0, 0.5):
        slab = np.floor(slab_depth + shift).astype(np.int64)
        _, inverse, counts = np.unique(cid * (1 << 32) + (slab - slab.min()), return_inverse=True, return_counts=True)
        density = np.maximum(density, counts[inverse] / float(cell * cell))
    side = np.ceil(np.sqrt(-math.log1p(-coverage) / density))
    return np.clip(side, 1, largest).astype(np.int64)


def _splat(
    sx: np.ndarray, sy: np.ndarray, depth: np.ndarray, colors: np.ndarray, width: int, height: int, sizes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer a square of ``sizes`` px (per point) about each (sx, sy): the nearest point wins each pixel.

    Each size class is z-buffered at one pixel per point, on depth ranks, then widened to its
    squares by a minimum filter, so the cost does not grow with the squares' area.

    Returns the image, shape (height, width, 3) uint8, background where empty, and the depth
    buffer, shape (height, width), ``inf`` where empty.
    """
    order = np.argsort(depth, kind="stable")
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    empty = len(order)
    px, py = np.floor(sx).astype(np.int64), np.floor(sy).astype(np.int64)
    best = np.full((height, width), empty, dtype=np.int64)
    for side in np.unique(sizes):
        reach = int(side) // 2  # how far a square reaches beyond the border, as the filter centres it
        point = np.flatnonzero(
            (sizes == side) & (px >= -reach) & (px < width + reach) & (py >= -reach) & (py < height + reach)
        )
        layer = np.full((height + 2 * reach, width + 2 * reach), empty, dtype=np.int64)
        np.minimum.at(layer, (py[point] + reach, px[point] + reach), rank[point])
        if side > 1:
            layer = minimum_filter(layer, size=int(side), mode="constant", cval=empty)
        np.minimum(best, layer[reach : reach + height, reach : reach + width], out=best)
    hit = best < empty
    nearest = order[best[hit]]
    image = np.empty((height, width, 3), dtype=np.uint8)
    image[:] = _BACKGROUND
    image[hit] = colors[nearest]
    zbuf = np.full((height, width), np.inf, dtype=np.float32)
    zbuf[hit] = depth[nearest]
    return image, zbuf


_OFFSETS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]


def _neighbour(padded: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """The depth buffer shifted so each pixel sees its neighbour at (dy, dx); ``padded`` has a 1 px rim."""
    h, w = padded.shape[0] - 2, padded.shape[1] - 2
    return padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]


def _fill_holes(image: np.ndarray, zbuf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give pixels seen through gaps of a sparse surface that surface's nearest neighbouring point.

    A pixel (empty or not) whose 8 neighbours include at least 6 that lie nearer by more than
    an edge step is a hole in a nearer surface, not a surface of its own.
    """
    padded = np.pad(zbuf, 1, constant_values=np.inf)
    nearer = np.zeros(zbuf.shape, dtype=np.int8)
    nearest = np.full(zbuf.shape, np.inf, dtype=zbuf.dtype)
    which = np.zeros(zbuf.shape, dtype=np.int8)
    with np.errstate(invalid="ignore"):
        for k, (dy, dx) in enumerate(_OFFSETS):
            other = _neighbour(padded, dy, dx)
            nearer += zbuf - other > _EDGE_DEPTH_PX
            closer = other < nearest
            nearest[closer] = other[closer]
            which[closer] = k
    ys, xs = np.nonzero(nearer >= 6)
    if len(ys) == 0:
        return image, zbuf
    dy, dx = np.array(_OFFSETS).T
    src_y, src_x = ys + dy[which[ys, xs]], xs + dx[which[ys, xs]]
    image, zbuf = image.copy(), zbuf.copy()
    image[ys, xs] = image[src_y, src_x]
    zbuf[ys, xs] = zbuf[src_y, src_x]
    return image, zbuf


def _shade_edges(image: np.ndarray, zbuf: np.ndarray) -> np.ndarray:
    """Darken pixels lying well behind a neighbour (silhouettes and creases); flat regions keep their colour."""
    padded = np.pad(zbuf, 1, constant_values=np.inf)
    step = np.zeros(zbuf.shape, dtype=zbuf.dtype)
    with np.errstate(invalid="ignore"):
        for dy, dx in _OFFSETS:
            np.fmax(step, zbuf - _neighbour(padded, dy, dx), out=step)  # nan / -inf where either is empty
    step[~np.isfinite(step)] = 0.0
    shade = 1.0 - (1.0 - _EDGE_SHADE) * np.clip((step - _EDGE_DEPTH_PX) / (2 * _EDGE_DEPTH_PX), 0.0, 1.0)
    return np.rint(image * shade[..., None]).astype(np.uint8)


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's bundled font at ``size`` px."""
    return ImageFont.load_default(size=size)


def _legend_layout(legend: Mapping[str, Sequence[int]], width: int, font) -> list[list[tuple[str, tuple, int]]]:
    """Legend entries (name, colour, x) wrapped into rows that fit ``width``."""
    rows: list[list[tuple[str, tuple, int]]] = []
    x = width  # forces a first row
    swatch = font.size
    for name, color in legend.items():
        color = tuple(int(c) for c in color)
        if len(color) != 3:
            raise InvalidInputError(f"legend colour of {name!r} must be (r, g, b), got {color}")
        entry = swatch + 6 + int(font.getlength(str(name))) + 24
        if x + entry > width - 12:
            rows.append([])
            x = 12
        rows[-1].append((str(name), color, x))
        x += entry
    return rows


def _draw_legend(draw: ImageDraw.ImageDraw, rows: list[list[tuple[str, tuple, int]]], y: int, font) -> None:
    """Swatch and name of each legend entry, row by row from ``y``."""
    swatch = font.size
    for row in rows:
        for name, color, x in row:
            draw.rectangle((x, y, x + swatch, y + swatch), fill=color, outline=_INK)
            draw.text((x + swatch + 6, y - 1), name, fill=_INK, font=font)
        y += int(font.size * 1.8)
