"""Pictures of a labelled scene: a multi-view PNG render and a self-contained interactive HTML page.

Both take a cloud in metres with ``up`` (z by default, as for a levelled scene) pointing up.
The PNG is drawn by our own orthographic z-buffer splatter in numpy, so a million points render
in about a second; the HTML page embeds the points as base64 arrays and draws them with a small
hand-written WebGL viewer (a 2D-canvas z-buffer renderer where WebGL is missing), so it works
offline from a single file.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont
from scipy.ndimage import maximum_filter

from scenelabel.errors import InvalidInputError
from scenelabel.io.atomic import atomic_path
from scenelabel.types import LabelSet, PointCloud

_BACKGROUND = (255, 255, 255)
_FRAME = (210, 210, 210)
_INK = (30, 30, 30)
_UNLABELLED = "unlabelled"
_UNLABELLED_COLOR = (128, 128, 128)  # what LabelSet.colors_of gives ids outside the set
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
    counts, unknown = _class_counts(label_set, labels)
    legend = {
        label_set.names[i]: tuple(int(c) for c in np.asarray(label_set.colors)[i])
        for i in np.flatnonzero(counts)
    }
    if unknown:
        legend[_UNLABELLED] = _UNLABELLED_COLOR
    return legend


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
        raise InvalidInputError(f"render_views needs views >= 1, a size of at least 16 x 16 px and point_size >= 1, "
                                f"got views={views}, size={size}, point_size={point_size}")
    colors = np.asarray(colors)
    if colors.shape != (len(cloud), 3):
        raise InvalidInputError(f"colors must have shape ({len(cloud)}, 3), got {colors.shape}")
    keep = _finite_subsample(cloud, max_points, random_state)
    xyz = np.asarray(cloud.xyz[keep], dtype=np.float64)
    xyz = (xyz - xyz.mean(axis=0)).astype(np.float32)  # centred first, so float32 keeps mm precision
    colors = np.clip(colors[keep], 0, 255).astype(np.uint8)
    basis = _up_basis(up)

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
        raise InvalidInputError(f"an image of {width} x {height} px leaves no room for panels under the title and legend")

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


def _class_counts(label_set: LabelSet, labels: np.ndarray) -> tuple[np.ndarray, int]:
    """Points per class id, shape (K,), and the number of ids outside the label set."""
    labels = np.asarray(labels).ravel()
    if labels.size and not np.issubdtype(labels.dtype, np.integer):
        raise InvalidInputError(f"labels must be integer class ids, got dtype {labels.dtype}")
    inside = (labels >= 0) & (labels < len(label_set))
    counts = np.bincount(labels[inside].astype(np.int64), minlength=len(label_set))
    return counts, int(np.count_nonzero(~inside))


def _finite_subsample(cloud: PointCloud, max_points: int, random_state: int) -> np.ndarray:
    """Sorted indices of the finite points, a seeded uniform random ``max_points`` of them when more."""
    if max_points < 1:
        raise InvalidInputError(f"max_points must be at least 1, got {max_points}")
    index = np.flatnonzero(cloud.finite_mask())
    if len(index) == 0:
        raise InvalidInputError("the cloud has no points with finite coordinates to draw")
    if len(index) > max_points:
        index = np.sort(np.random.default_rng(random_state).choice(index, max_points, replace=False))
    return index


def _up_basis(up: Sequence[float]) -> np.ndarray:
    """Rows ``e1, e2, up``: a right-handed orthonormal frame whose third axis is ``up``."""
    up = np.asarray(up, dtype=np.float64)
    norm = np.linalg.norm(up)
    if up.shape != (3,) or not np.isfinite(norm) or norm == 0:
        raise InvalidInputError(f"up must be a non-zero 3-vector, got {up.tolist()}")
    up = up / norm
    # e1 is world x made perpendicular to up (world y when up is along x), so z-up gives x, y, z.
    seed = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = seed - seed.dot(up) * up
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(up, e1), up])


def _camera_axes(basis: np.ndarray, azimuth: float, elevation: float) -> np.ndarray:
    """Rows ``right, screen up, towards camera`` in world coordinates for a view from (azimuth, elevation) degrees."""
    a, e = math.radians(azimuth), math.radians(elevation)
    e1, e2, up = basis
    toward = math.cos(e) * (math.cos(a) * e1 + math.sin(a) * e2) + math.sin(e) * up
    right = -math.sin(a) * e1 + math.cos(a) * e2
    return np.stack([right, np.cross(toward, right), toward])


def _viewpoints(views: int) -> list[tuple[float, float, str]]:
    """(azimuth, elevation, caption) of each panel."""
    if views == 1:
        return [(_FIRST_AZIMUTH, _OBLIQUE_ELEVATION, f"azimuth {_FIRST_AZIMUTH:.0f}°, elevation {_OBLIQUE_ELEVATION:.0f}°")]
    out = []
    for k in range(views - 1):
        azimuth = (_FIRST_AZIMUTH + k * 360.0 / (views - 1)) % 360.0
        out.append((azimuth, _OBLIQUE_ELEVATION, f"azimuth {azimuth:.0f}°, elevation {_OBLIQUE_ELEVATION:.0f}°"))
    out.append((-90.0, 90.0, "top"))  # a plan: e1 (x) to the right, e2 (y) up
    return out


def _grid(views: int, width: int, height: int) -> tuple[int, int]:
    """(rows, cols) whose panels are the largest squares-ish, preferring fewer empty cells."""
    def score(cols: int) -> tuple[float, int]:
        rows = math.ceil(views / cols)
        return min(width / cols, height / rows), -(rows * cols - views)

    cols = max(range(1, views + 1), key=score)
    return math.ceil(views / cols), cols


def _render_panel(xyz: np.ndarray, colors: np.ndarray, basis: np.ndarray, azimuth: float, elevation: float,
                  width: int, height: int, point_size: int | None) -> np.ndarray:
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


def _point_sizes(sx: np.ndarray, sy: np.ndarray, depth: np.ndarray, width: int, height: int,
                 coverage: float = 0.97, cell: int = 8, largest: int = 6) -> np.ndarray:
    """Per-point square side (px) that closes the visible surface around each point.

    The screen is cut into ``cell`` px cells; in each, the points within a few cells' depth of
    the nearest one are the visible layer, and their number gives the density d (points per
    pixel; the largest of the 3 x 3 neighbouring cells, so a surface's rim counts as its
    interior). Squares of side s at random places cover 1 - exp(-d s^2) of a surface, so s is
    the smallest side reaching ``coverage``.
    """
    gw, gh = width // cell + 1, height // cell + 1
    cx = np.clip(np.floor(sx / cell).astype(np.int64), -1, gw)
    cy = np.clip(np.floor(sy / cell).astype(np.int64), -1, gh)
    on = (cx >= 0) & (cx < gw) & (cy >= 0) & (cy < gh)
    cid = np.where(on, cy * gw + cx, 0)
    nearest = np.full(gw * gh, np.inf)
    np.minimum.at(nearest, cid[on], depth[on])
    front = on & (depth <= nearest[cid] + 1.5 * cell)
    density = np.bincount(cid[front], minlength=gw * gh).reshape(gh, gw) / float(cell * cell)
    density = maximum_filter(density, size=3, mode="constant")
    with np.errstate(divide="ignore"):
        side = np.ceil(np.sqrt(-math.log1p(-coverage) / density.ravel()[cid]))
    return np.where(on, np.clip(side, 1, largest), 1).astype(np.int64)


def _splat(sx: np.ndarray, sy: np.ndarray, depth: np.ndarray, colors: np.ndarray, width: int, height: int,
           sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer a square of ``sizes`` px (per point) centred at each (sx, sy): the nearest point wins each pixel.

    Returns the image, shape (height, width, 3) uint8, background where empty, and the depth
    buffer, shape (height, width), ``inf`` where empty.
    """
    pixels, points = [], []
    for side in np.unique(sizes):
        point = np.flatnonzero(sizes == side)
        offsets = np.arange(side)
        px = np.floor(sx[point] - side / 2 + 0.5).astype(np.int64)
        py = np.floor(sy[point] - side / 2 + 0.5).astype(np.int64)
        px = (px[:, None, None] + offsets[None, None, :]).repeat(side, axis=1).ravel()
        py = (py[:, None, None] + offsets[None, :, None]).repeat(side, axis=2).ravel()
        point = np.repeat(point, side * side)
        inside = (px >= 0) & (px < width) & (py >= 0) & (py < height)
        pixels.append(py[inside] * width + px[inside])
        points.append(point[inside])
    pixel, point = np.concatenate(pixels), np.concatenate(points)
    zbuf = np.full(height * width, np.inf)
    np.minimum.at(zbuf, pixel, depth[point])
    nearest = depth[point] == zbuf[pixel]  # equal-depth ties paint the same pixel, either colour is right
    image = np.empty((height * width, 3), dtype=np.uint8)
    image[:] = _BACKGROUND
    image[pixel[nearest]] = colors[point[nearest]]
    return image.reshape(height, width, 3), zbuf.reshape(height, width)


def _neighbours(zbuf: np.ndarray) -> np.ndarray:
    """The depths of each pixel's 8 neighbours, shape (8, H, W), ``inf`` beyond the border."""
    padded = np.pad(zbuf, 1, constant_values=np.inf)
    h, w = zbuf.shape
    return np.stack([padded[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3) if (dy, dx) != (1, 1)])


def _fill_holes(image: np.ndarray, zbuf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give pixels seen through gaps of a sparse surface that surface's nearest neighbouring point.

    A pixel (empty or not) whose 8 neighbours include at least 6 that lie nearer by more than
    an edge step is a hole in a nearer surface, not a surface of its own.
    """
    near = _neighbours(zbuf)
    with np.errstate(invalid="ignore"):
        nearer = np.count_nonzero(zbuf[None] - near > _EDGE_DEPTH_PX, axis=0)
    hole = nearer >= 6
    if not hole.any():
        return image, zbuf
    h, w = zbuf.shape
    pick = np.argmin(near[:, hole], axis=0)  # which neighbour is nearest
    offsets = [(dy - 1, dx - 1) for dy in range(3) for dx in range(3) if (dy, dx) != (1, 1)]
    ys, xs = np.nonzero(hole)
    dy, dx = np.array(offsets).T
    src_y, src_x = ys + dy[pick], xs + dx[pick]
    image, zbuf = image.copy(), zbuf.copy()
    image[ys, xs] = image[src_y, src_x]
    zbuf[ys, xs] = zbuf[src_y, src_x]
    return image, zbuf


def _shade_edges(image: np.ndarray, zbuf: np.ndarray) -> np.ndarray:
    """Darken pixels lying well behind a neighbour (silhouettes and creases); flat regions keep their colour."""
    with np.errstate(invalid="ignore"):
        step = np.fmax.reduce(zbuf[None] - _neighbours(zbuf), axis=0)  # nan / -inf where empty
    step = np.nan_to_num(step, nan=0.0, posinf=0.0, neginf=0.0)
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
