"""Pictures of a labelled scene: a multi-view PNG render and a self-contained interactive HTML page.

Both take a cloud in metres with ``up`` (z by default, as for a levelled scene) pointing up.
The PNG is drawn by our own orthographic z-buffer splatter in numpy, so a million points
(300 000 drawn) render in a few seconds on two cores; the HTML page embeds the points as base64 arrays and draws them with a small
hand-written WebGL viewer (a 2D-canvas z-buffer renderer where WebGL is missing), so it works
offline from a single file.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont
from scipy.ndimage import minimum_filter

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


def write_html_view(
    cloud: PointCloud,
    labels: np.ndarray,
    label_set: LabelSet,
    path: str | os.PathLike,
    *,
    summary: Mapping | None = None,
    max_points: int = 200_000,
    title: str | None = None,
    scan_colors: bool = True,
    up: Sequence[float] = (0.0, 0.0, 1.0),
    random_state: int = 0,
) -> Path:
    """Write one self-contained HTML page with an interactive 3D view of the labelled points.

    The page needs no network: the points are embedded as base64 arrays and drawn by a small
    WebGL viewer written into the page (a 2D-canvas z-buffer renderer takes over where WebGL
    is unavailable). Drag orbits, shift- or right-drag pans, the wheel zooms, a double click
    resets the view; clicking a class in the legend hides or shows it, and the colours switch
    between classes and the scan's own colours. The legend lists the points per class and the
    summary is shown as a table. The page's script reports what it drew in
    ``window.__sceneView`` (``renderer``, ``pointsDrawn``, ``frames``, ``error``, and the
    milliseconds ``firstFrameMs`` from page start to the first picture and ``lastFrameMs`` of
    the last draw); the page address ending ``#renderer=canvas2d`` forces the 2D renderer.

    Parameters
    ----------
    cloud : PointCloud
        Points in metres; rows with a non-finite coordinate are left out.
    labels : ndarray, shape (N,), int
        Class id per point; ids outside ``label_set`` are shown as "unlabelled".
    label_set : LabelSet
        Names and colours of the classes.
    path : path-like
        Output ``.html`` file, written atomically.
    summary : dict, optional
        JSON-ready summary (points per class, time per stage, ...) shown as nested tables.
    max_points : int, default 200000
        Uniform random subsample (seeded by ``random_state``) embedded for the browser; the
        legend's counts are over all finite points.
    title : str, optional
        Page title and heading.
    scan_colors : bool, default True
        Embed the scan's own colours (when the cloud has them) so the view can switch to them.
    up : (3,) float, default (0, 0, 1)
        World direction kept upright while orbiting.
    random_state : int, default 0

    Returns
    -------
    Path
        ``path``.

    Notes
    -----
    Positions are quantised to 16 bits per axis over the drawn points' bounding box (1/65535
    of the box, under 0.2 mm for a 10 m room), halving the page against float32.
    """
    labels = np.asarray(labels)
    if labels.shape != (len(cloud),):
        raise InvalidInputError(f"labels must have shape ({len(cloud)},), got {labels.shape}")
    keep = _finite_subsample(cloud, max_points, random_state)
    finite = cloud.finite_mask()
    counts, unknown = _class_counts(label_set, labels[finite])
    drawn_counts, drawn_unknown = _class_counts(label_set, labels[keep])
    legend = class_legend(label_set, labels[finite])
    ids = [label_set.names.index(name) for name in legend if name != _UNLABELLED]
    entries = [
        {"name": name, "color": list(color),
         "count": int(counts[i]) if i is not None else unknown,
         "drawn": int(drawn_counts[i]) if i is not None else drawn_unknown}
        for (name, color), i in zip(legend.items(), ids + [None])
    ]
    # Entry index per class id; ids outside the label set go to the last ("unlabelled") entry.
    lookup = np.full(len(label_set) + 1, len(entries) - 1, dtype=np.int64)
    lookup[ids] = np.arange(len(ids))
    drawn_labels = labels[keep].astype(np.int64)
    inside = (drawn_labels >= 0) & (drawn_labels < len(label_set))
    entry = lookup[np.where(inside, drawn_labels, len(label_set))]

    xyz = np.asarray(cloud.xyz[keep], dtype=np.float64)
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    quantised = np.rint((xyz - lo) / span * 65535).astype("<u2")
    rgb = cloud.rgb[keep] if scan_colors and cloud.rgb is not None else None
    n_drawn = len(keep)
    data = {
        "count": n_drawn,
        "total": int(np.count_nonzero(finite)),
        "lo": lo.tolist(),
        "hi": (lo + span).tolist(),
        "basis": _up_basis(up).tolist(),
        "positions": _b64(quantised),
        "classBytes": 1 if len(entries) <= 256 else 2,
        "classIndex": _b64(entry.astype("u1" if len(entries) <= 256 else "<u2")),
        "rgb": None if rgb is None else _b64(np.ascontiguousarray(rgb, dtype=np.uint8)),
        "classes": entries,
    }
    title = title or f"Labelled scene, {data['total']} points"
    page = (_HTML_PAGE
            .replace("__TITLE__", html.escape(title))
            .replace("__NOTE__", f"{n_drawn} of {data['total']} points are drawn"
                                 + (" (a uniform random sample)" if n_drawn < data["total"] else ""))
            .replace("__LEGEND__", _legend_rows(entries, data["total"]))
            .replace("__SUMMARY__", _summary_section(summary))
            .replace("__SCRIPT__", _VIEWER_JS)
            .replace("__DATA__", _script_json(data)))
    with atomic_path(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return Path(path)


def _class_counts(label_set: LabelSet, labels: np.ndarray) -> tuple[np.ndarray, int]:
    """Points per class id, shape (K,), and the number of ids outside the label set."""
    labels = np.asarray(labels).ravel()
    if labels.size and not np.issubdtype(labels.dtype, np.integer):
        raise InvalidInputError(f"labels must be integer class ids, got dtype {labels.dtype}")
    inside = (labels >= 0) & (labels < len(label_set))
    counts = np.bincount(labels[inside].astype(np.int64), minlength=len(label_set))
    return counts, int(np.count_nonzero(~inside))


def _b64(array: np.ndarray) -> str:
    """The bytes of ``array`` (C order, its own dtype) in base64."""
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def _script_json(value) -> str:
    """JSON safe to place inside a ``<script>`` element (no ``<``, ``>`` or ``&`` left raw)."""
    text = json.dumps(value, separators=(",", ":"), allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _legend_rows(entries: list[dict], total: int) -> str:
    """Table rows of the legend: swatch, class name, points and share of all points."""
    rows = []
    for k, e in enumerate(entries):
        share = 100.0 * e["count"] / max(total, 1)
        rows.append(
            f'<tr data-index="{k}" title="click to hide or show"><td><span class="sw" style="background:'
            f'rgb({e["color"][0]},{e["color"][1]},{e["color"][2]})"></span></td><td>{html.escape(e["name"])}</td>'
            f'<td class="num">{e["count"]}</td><td class="num">{share:.1f}</td></tr>'
        )
    return "\n".join(rows)


def _summary_section(summary: Mapping | None) -> str:
    """The summary as nested HTML tables, with the raw JSON below."""
    if not summary:
        return ""
    raw = html.escape(json.dumps(summary, indent=2, default=_plain), quote=False)
    return (f'<h2>Summary</h2>{_summary_html(summary)}'
            f'<details><summary>JSON</summary><pre id="summary-json">{raw}</pre></details>')


def _plain(value):
    """numpy scalars and arrays as Python numbers and lists (for JSON); anything else as text."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    return str(value)


def _summary_html(value) -> str:
    """A JSON-like value as HTML: dicts and lists of dicts become tables, scalars text."""
    if isinstance(value, (np.generic, np.ndarray)):
        value = value.tolist()
    if isinstance(value, Mapping):
        rows = "".join(f"<tr><th>{html.escape(str(k))}</th>{_summary_cell(v)}</tr>" for k, v in value.items())
        return f'<table class="summary">{rows}</table>'
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, Mapping) for v in value):
        columns = list(dict.fromkeys(k for row in value for k in row))
        head = "".join(f"<th>{html.escape(str(c))}</th>" for c in columns)
        body = "".join("<tr>" + "".join(_summary_cell(row.get(c, "")) for c in columns) + "</tr>" for row in value)
        return f'<table class="summary"><tr>{head}</tr>{body}</table>'
    if isinstance(value, (list, tuple)):
        return html.escape(", ".join(_format_scalar(v) for v in value))
    return html.escape(_format_scalar(value))


def _summary_cell(value) -> str:
    numeric = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    return f'<td class="num">{_summary_html(value)}</td>' if numeric else f"<td>{_summary_html(value)}</td>"


def _format_scalar(value) -> str:
    """Numbers to 4 significant digits (whole numbers in full); anything else as text."""
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return f"{value:.0f}" if abs(value) >= 1e4 and math.isfinite(value) else f"{value:.4g}"
    return str(value)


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


def _splat(sx: np.ndarray, sy: np.ndarray, depth: np.ndarray, colors: np.ndarray, width: int, height: int,
           sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
        point = np.flatnonzero((sizes == side) & (px >= -reach) & (px < width + reach) & (py >= -reach)
                               & (py < height + reach))
        layer = np.full((height + 2 * reach, width + 2 * reach), empty, dtype=np.int64)
        np.minimum.at(layer, (py[point] + reach, px[point] + reach), rank[point])
        if side > 1:
            layer = minimum_filter(layer, size=int(side), mode="constant", cval=empty)
        np.minimum(best, layer[reach:reach + height, reach:reach + width], out=best)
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
    return padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]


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


_HTML_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>__TITLE__</title>
<style>
html, body { margin: 0; height: 100%; font: 14px/1.4 system-ui, sans-serif; color: #222; background: #fff; }
#app { display: flex; height: 100vh; }
#view { flex: 1; position: relative; min-width: 0; }
#canvas { width: 100%; height: 100%; display: block; cursor: grab; touch-action: none; }
#status { position: absolute; left: 8px; bottom: 6px; color: #555; font-size: 12px; pointer-events: none; }
#side { width: 360px; overflow: auto; border-left: 1px solid #ddd; padding: 10px 14px; box-sizing: border-box; }
h1 { font-size: 17px; margin: 4px 0 8px; }
h2 { font-size: 14px; margin: 16px 0 6px; }
table { border-collapse: collapse; width: 100%; }
td, th { padding: 2px 6px; border-bottom: 1px solid #eee; text-align: left; vertical-align: top; }
th { font-weight: 600; }
.num { text-align: right; font-variant-numeric: tabular-nums; }
#legend tr { cursor: pointer; }
#legend tr.off { opacity: 0.35; }
.sw { display: inline-block; width: 12px; height: 12px; border: 1px solid #333; vertical-align: middle; }
.help, .note { color: #666; font-size: 12px; }
pre { font-size: 11px; overflow: auto; }
</style>
</head>
<body>
<div id="app">
<div id="view"><canvas id="canvas"></canvas><div id="status">loading points...</div></div>
<div id="side">
<h1>__TITLE__</h1>
<div>colours:
<label><input type="radio" name="mode" value="class" checked> class</label>
<label><input type="radio" name="mode" value="scan" id="mode-scan"> scan</label></div>
<div>point size <input type="range" id="size" min="1" max="8" step="1" value="2">
<button id="reset" type="button">reset view</button></div>
<p class="help">drag: orbit &middot; shift-drag or right-drag: pan &middot; wheel: zoom &middot;
double-click: reset &middot; click a class to hide or show it</p>
<h2>Classes</h2>
<table><thead><tr><th></th><th>class</th><th class="num">points</th><th class="num">%</th></tr></thead>
<tbody id="legend">
__LEGEND__
</tbody></table>
<p class="note">__NOTE__</p>
__SUMMARY__
</div>
</div>
<script type="application/json" id="scene-data">__DATA__</script>
<script>
__SCRIPT__
</script>
</body>
</html>
"""

# The viewer: decode the embedded arrays, keep an orbit camera about the scene's up axis, and draw
# with WebGL point sprites, or with a z-buffer into 2D-canvas pixels where WebGL is missing.
_VIEWER_JS = r"""
(function () {
"use strict";
var state = window.__sceneView = {ready: false, renderer: null, pointsDrawn: 0, pointsOnScreen: null,
                                  frames: 0, error: null, firstFrameMs: null, lastFrameMs: null};
try {
  main();
} catch (err) {
  fail(err);
}

function fail(err) {
  state.error = String(err && err.stack || err);
  console.error("scene view failed:", err);
  document.getElementById("status").textContent = "cannot draw the points: " + err;
}

function main() {
  var data = JSON.parse(document.getElementById("scene-data").textContent);
  var n = data.count, i, k;
  // The arrays were written little-endian, as every browser platform stores typed arrays.
  var q = new Uint16Array(bytes(data.positions).buffer);
  var cls = data.classBytes === 2 ? new Uint16Array(bytes(data.classIndex).buffer) : bytes(data.classIndex);
  var rgb = data.rgb ? bytes(data.rgb) : null;
  var classes = data.classes, visible = classes.map(function () { return true; });
  var lo = data.lo, hi = data.hi, basis = data.basis, centre = [0, 0, 0], diag2 = 0;
  for (k = 0; k < 3; k++) { centre[k] = (lo[k] + hi[k]) / 2; diag2 += (hi[k] - lo[k]) * (hi[k] - lo[k]); }
  var radius = Math.max(Math.sqrt(diag2) / 2, 1e-6);
  var pos = new Float32Array(3 * n);  // metres about the box centre, so float32 stays precise
  for (i = 0; i < n; i++) {
    for (k = 0; k < 3; k++) pos[3 * i + k] = lo[k] + q[3 * i + k] * (hi[k] - lo[k]) / 65535 - centre[k];
  }

  var canvas = document.getElementById("canvas"), statusLine = document.getElementById("status");
  var forced = /renderer=canvas2d/.test(location.hash);
  var renderer = forced ? null : makeWebGL(canvas);
  if (!renderer) {
    var fresh = canvas.cloneNode(false);  // a canvas that holds a WebGL context cannot give a 2D one
    canvas.parentNode.replaceChild(fresh, canvas);
    canvas = fresh;
    renderer = makeCanvas2D(canvas);
  }
  state.renderer = renderer.name;

  var FOV = 45 * Math.PI / 180;
  var cam = {};
  function resetCamera() {
    // Look from azimuth 45, elevation 35 degrees, at the middle of the points' extent on screen, from
    // where that extent fills the view: the fitting distance counts from the point nearest the camera.
    cam.az = 45 * Math.PI / 180; cam.el = 35 * Math.PI / 180; cam.target = [0, 0, 0]; cam.dist = 1;
    var a = axes(), d = [-a.f[0], -a.f[1], -a.f[2]], aspect = Math.max(canvas.clientWidth, 1) / Math.max(canvas.clientHeight, 1);
    var sLo = Infinity, sHi = -Infinity, uLo = Infinity, uHi = -Infinity, nearest = -Infinity;
    for (var j = 0; j < 3 * n; j += 3) {
      var x = pos[j], y = pos[j + 1], z = pos[j + 2];
      var ps = x * a.s[0] + y * a.s[1] + z * a.s[2], pu = x * a.u[0] + y * a.u[1] + z * a.u[2];
      sLo = Math.min(sLo, ps); sHi = Math.max(sHi, ps); uLo = Math.min(uLo, pu); uHi = Math.max(uHi, pu);
      nearest = Math.max(nearest, x * d[0] + y * d[1] + z * d[2]);
    }
    for (var m = 0; m < 3; m++) cam.target[m] = a.s[m] * (sLo + sHi) / 2 + a.u[m] * (uLo + uHi) / 2;
    var half = Math.max((uHi - uLo) / 2, (sHi - sLo) / 2 / aspect, radius * 1e-3);
    cam.dist = 1.1 * half / Math.tan(FOV / 2) + Math.max(nearest, 0);
  }
  resetCamera();

  var mode = "class", pointSize = 2, drawCount = 0, pending = false;
  function rebuild() {
    var m = 0, j = 0;
    for (i = 0; i < n; i++) if (visible[cls[i]]) m++;
    var p = new Float32Array(3 * m), c = new Uint8Array(3 * m), scan = mode === "scan" && rgb;
    for (i = 0; i < n; i++) {
      var e = cls[i];
      if (!visible[e]) continue;
      var col = scan ? [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]] : classes[e].color;
      for (k = 0; k < 3; k++) { p[3 * j + k] = pos[3 * i + k]; c[3 * j + k] = col[k]; }
      j++;
    }
    renderer.upload(p, c, m);
    drawCount = m;
    state.pointsDrawn = m;
    requestDraw();
  }

  function axes() {  // camera position, right and screen-up vectors
    var ce = Math.cos(cam.el), d = [], eye = [];
    for (k = 0; k < 3; k++) {
      d[k] = ce * Math.cos(cam.az) * basis[0][k] + ce * Math.sin(cam.az) * basis[1][k] + Math.sin(cam.el) * basis[2][k];
      eye[k] = cam.target[k] + cam.dist * d[k];
    }
    var f = [-d[0], -d[1], -d[2]], s = norm(cross(f, basis[2])), u = cross(s, f);
    return {eye: eye, f: f, s: s, u: u};
  }
  function mvp(aspect) {
    var a = axes(), e = a.eye, s = a.s, u = a.u, f = a.f;
    var view = [s[0], u[0], -f[0], 0, s[1], u[1], -f[1], 0, s[2], u[2], -f[2], 0,
                -dot(s, e), -dot(u, e), dot(f, e), 1];
    var near = Math.max(cam.dist - 2 * radius, cam.dist * 0.01), far = cam.dist + 2 * radius;
    var t = 1 / Math.tan(FOV / 2);
    var proj = [t / aspect, 0, 0, 0, 0, t, 0, 0, 0, 0, (far + near) / (near - far), -1,
                0, 0, 2 * far * near / (near - far), 0];
    return mul(proj, view);
  }

  function requestDraw() {
    if (!pending) { pending = true; requestAnimationFrame(frame); }
  }
  function frame() {
    try {
      draw();
    } catch (err) {
      fail(err);
    }
  }
  function draw() {
    pending = false;
    var dpr = window.devicePixelRatio || 1;
    var w = Math.max(1, Math.round(canvas.clientWidth * dpr)), h = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    var start = performance.now();
    var onScreen = renderer.draw(mvp(w / h), Math.max(1, Math.round(pointSize * dpr)), w, h);
    if (onScreen !== null) state.pointsOnScreen = onScreen;
    state.lastFrameMs = performance.now() - start;
    if (state.firstFrameMs === null) state.firstFrameMs = performance.now();  // since the page began loading
    state.frames++;
    state.ready = true;
    statusLine.textContent = drawCount + " of " + data.total + " points drawn with " + renderer.name;
  }

  // Mouse: drag orbits, shift-drag or right-drag pans, the wheel zooms, a double click resets.
  var drag = null;
  canvas.addEventListener("contextmenu", function (ev) { ev.preventDefault(); });
  canvas.addEventListener("pointerdown", function (ev) {
    drag = {x: ev.clientX, y: ev.clientY, pan: ev.shiftKey || ev.button === 2};
    canvas.setPointerCapture(ev.pointerId);
    canvas.style.cursor = "grabbing";
  });
  canvas.addEventListener("pointermove", function (ev) {
    if (!drag) return;
    var dx = ev.clientX - drag.x, dy = ev.clientY - drag.y;
    drag.x = ev.clientX; drag.y = ev.clientY;
    if (drag.pan) {
      var a = axes(), scale = 2 * cam.dist * Math.tan(FOV / 2) / Math.max(canvas.clientHeight, 1);
      for (k = 0; k < 3; k++) cam.target[k] += (-dx * a.s[k] + dy * a.u[k]) * scale;
    } else {
      cam.az -= dx * 0.008;
      cam.el = Math.max(-1.55, Math.min(1.55, cam.el + dy * 0.008));
    }
    requestDraw();
  });
  function endDrag() { drag = null; canvas.style.cursor = "grab"; }
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("wheel", function (ev) {
    ev.preventDefault();
    cam.dist = Math.max(radius * 1e-3, Math.min(radius * 100, cam.dist * Math.exp(ev.deltaY * 0.001)));
    requestDraw();
  }, {passive: false});
  canvas.addEventListener("dblclick", function () { resetCamera(); requestDraw(); });
  window.addEventListener("resize", requestDraw);

  document.getElementById("reset").addEventListener("click", function () { resetCamera(); requestDraw(); });
  document.getElementById("size").addEventListener("input", function (ev) {
    pointSize = Number(ev.target.value); requestDraw();
  });
  var scanRadio = document.getElementById("mode-scan");
  if (!rgb) { scanRadio.disabled = true; scanRadio.parentNode.title = "the scan has no colours"; }
  document.querySelectorAll("input[name=mode]").forEach(function (el) {
    el.addEventListener("change", function () { mode = el.value; rebuild(); });
  });
  document.querySelectorAll("#legend tr").forEach(function (row) {
    row.addEventListener("click", function () {
      var e = Number(row.getAttribute("data-index"));
      visible[e] = !visible[e];
      row.classList.toggle("off", !visible[e]);
      rebuild();
    });
  });
  rebuild();
}

function makeWebGL(canvas) {
  var opts = {antialias: false, preserveDrawingBuffer: true};
  var gl = canvas.getContext("webgl2", opts) || canvas.getContext("webgl", opts);
  if (!gl) { console.warn("WebGL is unavailable; drawing with the 2D canvas"); return null; }
  var vs = "attribute vec3 position; attribute vec3 color; uniform mat4 mvp; uniform float size;" +
           "varying vec3 vColor; void main() { gl_Position = mvp * vec4(position, 1.0);" +
           "gl_PointSize = size; vColor = color; }";
  var fs = "precision mediump float; varying vec3 vColor; void main() { gl_FragColor = vec4(vColor, 1.0); }";
  var prog = gl.createProgram();
  [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]].forEach(function (pair) {
    var sh = gl.createShader(pair[0]);
    gl.shaderSource(sh, pair[1]);
    gl.compileShader(sh);
    gl.attachShader(prog, sh);
  });
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) {
    console.warn("WebGL shaders failed (" + gl.getProgramInfoLog(prog) + "); drawing with the 2D canvas");
    return null;
  }
  var posLoc = gl.getAttribLocation(prog, "position"), colLoc = gl.getAttribLocation(prog, "color");
  var mvpLoc = gl.getUniformLocation(prog, "mvp"), sizeLoc = gl.getUniformLocation(prog, "size");
  var posBuf = gl.createBuffer(), colBuf = gl.createBuffer(), count = 0;
  var sizeRange = gl.getParameter(gl.ALIASED_POINT_SIZE_RANGE);
  return {
    name: typeof WebGL2RenderingContext !== "undefined" && gl instanceof WebGL2RenderingContext ? "webgl2" : "webgl",
    upload: function (p, c, m) {
      gl.bindBuffer(gl.ARRAY_BUFFER, posBuf); gl.bufferData(gl.ARRAY_BUFFER, p, gl.STATIC_DRAW);
      gl.bindBuffer(gl.ARRAY_BUFFER, colBuf); gl.bufferData(gl.ARRAY_BUFFER, c, gl.STATIC_DRAW);
      count = m;
    },
    draw: function (matrix, size, w, h) {
      gl.viewport(0, 0, w, h);
      gl.clearColor(1, 1, 1, 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);
      gl.useProgram(prog);
      gl.bindBuffer(gl.ARRAY_BUFFER, posBuf);
      gl.enableVertexAttribArray(posLoc); gl.vertexAttribPointer(posLoc, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, colBuf);
      gl.enableVertexAttribArray(colLoc); gl.vertexAttribPointer(colLoc, 3, gl.UNSIGNED_BYTE, true, 0, 0);
      gl.uniformMatrix4fv(mvpLoc, false, new Float32Array(matrix));
      gl.uniform1f(sizeLoc, Math.min(size, sizeRange[1]));
      if (count) gl.drawArrays(gl.POINTS, 0, count);
      var err = gl.getError();
      if (err !== gl.NO_ERROR) throw new Error("WebGL error " + err);
      return null;  // the GPU does the clipping; it does not say how many points landed on screen
    }
  };
}

function makeCanvas2D(canvas) {
  var ctx = canvas.getContext("2d"), P = null, C = null, M = 0, img = null, pix = null, zbuf = null;
  if (!ctx) throw new Error("the browser gives neither a WebGL nor a 2D canvas context");
  return {
    name: "canvas2d",
    upload: function (p, c, m) { P = p; C = c; M = m; },
    draw: function (m, size, w, h) {
      if (!img || img.width !== w || img.height !== h) {
        img = ctx.createImageData(w, h); pix = new Uint32Array(img.data.buffer); zbuf = new Float32Array(w * h);
      }
      pix.fill(0xffffffff);
      zbuf.fill(Infinity);
      var half = size / 2, onScreen = 0;
      for (var i = 0; i < M; i++) {
        var x = P[3 * i], y = P[3 * i + 1], z = P[3 * i + 2];
        var cw = m[3] * x + m[7] * y + m[11] * z + m[15];
        if (cw <= 0) continue;
        var cz = (m[2] * x + m[6] * y + m[10] * z + m[14]) / cw;
        if (cz < -1 || cz > 1) continue;
        var px = Math.floor(((m[0] * x + m[4] * y + m[8] * z + m[12]) / cw + 1) * 0.5 * w - half + 0.5);
        var py = Math.floor((1 - (m[1] * x + m[5] * y + m[9] * z + m[13]) / cw) * 0.5 * h - half + 0.5);
        if (px >= w || py >= h || px + size <= 0 || py + size <= 0) continue;
        onScreen++;
        var col = (0xff000000 | (C[3 * i + 2] << 16) | (C[3 * i + 1] << 8) | C[3 * i]) >>> 0;  // RGBA bytes
        for (var dy = Math.max(0, -py); dy < size && py + dy < h; dy++) {
          var row = (py + dy) * w;
          for (var dx = Math.max(0, -px); dx < size && px + dx < w; dx++) {
            var at = row + px + dx;
            if (cz < zbuf[at]) { zbuf[at] = cz; pix[at] = col; }
          }
        }
      }
      ctx.putImageData(img, 0, 0);
      return onScreen;
    }
  };
}

function bytes(b64) {
  var s = atob(b64), out = new Uint8Array(s.length);
  for (var i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
  return out;
}
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function norm(a) { var l = Math.sqrt(dot(a, a)) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }
function mul(a, b) {  // column-major 4 x 4 product a * b
  var out = new Array(16);
  for (var c = 0; c < 4; c++) {
    for (var r = 0; r < 4; r++) {
      var v = 0;
      for (var k = 0; k < 4; k++) v += a[k * 4 + r] * b[c * 4 + k];
      out[c * 4 + r] = v;
    }
  }
  return out;
}
})();
"""
