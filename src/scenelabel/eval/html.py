"""A self-contained interactive HTML page of a labelled scene.

The page embeds the points as base64 arrays and draws them with a small hand-written WebGL
viewer (a 2D-canvas z-buffer renderer where WebGL is missing), so it works offline from a
single file. The page, its style sheet and its script are package files in
``scenelabel/eval/viewer/`` (``page.html``, ``viewer.css``, ``viewer.js``), read with
:mod:`importlib.resources` and inlined into each page written.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import re
from importlib import resources
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.eval._points import UNLABELLED, class_counts, finite_subsample, up_basis
from scenelabel.eval.render import class_legend
from scenelabel.io.atomic import atomic_path
from scenelabel.types import LabelSet, PointCloud

# A slot of the page template: __TITLE__, __DATA__ ...
_SLOT = re.compile(r"__([A-Z]+)__")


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
    focus: np.ndarray | None = None,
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
    focus : ndarray, optional
        The points the start view frames (a boolean mask or indices, e.g. what was labelled);
        the start view fits the drawn points inside their bounding box. Default: all points.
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
    keep = finite_subsample(cloud, max_points, random_state)
    finite = cloud.finite_mask()
    counts, unknown = class_counts(label_set, labels[finite])
    drawn_counts, drawn_unknown = class_counts(label_set, labels[keep])
    legend = class_legend(label_set, labels[finite])
    ids = [label_set.names.index(name) for name in legend if name != UNLABELLED]
    entries = [
        {
            "name": name,
            "color": list(color),
            "count": int(counts[i]) if i is not None else unknown,
            "drawn": int(drawn_counts[i]) if i is not None else drawn_unknown,
        }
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
    box = None
    if focus is not None:
        inside = np.asarray(cloud.xyz[np.asarray(focus)], dtype=np.float64).reshape(-1, 3)
        inside = inside[np.isfinite(inside).all(axis=1)]
        if len(inside):
            pad = span / 65535  # one quantum, so the quantised positions of its points stay inside
            box = [(inside.min(axis=0) - pad).tolist(), (inside.max(axis=0) + pad).tolist()]
    data = {
        "count": n_drawn,
        "total": int(np.count_nonzero(finite)),
        "lo": lo.tolist(),
        "hi": (lo + span).tolist(),
        "basis": up_basis(up).tolist(),
        "positions": _b64(quantised),
        "classBytes": 1 if len(entries) <= 256 else 2,
        "classIndex": _b64(entry.astype("u1" if len(entries) <= 256 else "<u2")),
        "rgb": None if rgb is None else _b64(np.ascontiguousarray(rgb, dtype=np.uint8)),
        "classes": entries,
        "focus": box,
    }
    title = title or f"Labelled scene, {data['total']} points"
    page = _fill(
        _asset("page.html"),
        {
            "TITLE": html.escape(title),
            "NOTE": f"{n_drawn} of {data['total']} points are drawn"
            + (" (a uniform random sample)" if n_drawn < data["total"] else ""),
            "LEGEND": _legend_rows(entries, data["total"]),
            "SUMMARY": _summary_section(summary),
            "STYLE": _asset("viewer.css"),
            "SCRIPT": _asset("viewer.js"),
            "DATA": _script_json(data),
        },
    )
    with atomic_path(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return Path(path)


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
    return (
        f"<h2>Summary</h2>{_summary_html(summary)}"
        f'<details><summary>JSON</summary><pre id="summary-json">{raw}</pre></details>'
    )


def _plain(value):
    """numpy scalars and arrays as Python numbers and lists (for JSON); anything else as text."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    return str(value)


def _summary_html(value) -> str:
    """A JSON-like value as HTML.

    Dicts become key/value tables, lists of dicts tables with a column per key (in a box that
    scrolls sideways if it must), lists of lists a matrix, scalars text.
    """
    value = _listed(value)
    if isinstance(value, Mapping):
        return f'<table class="summary">{"".join(_summary_row(k, v) for k, v in value.items())}</table>'
    if _is_table(value) and all(isinstance(v, Mapping) for v in value):
        columns = list(dict.fromkeys(k for row in value for k in row))
        head = "".join(f"<th>{_column_name(c)}</th>" for c in columns)
        body = "".join("<tr>" + "".join(_record_cell(row.get(c, "")) for c in columns) + "</tr>" for row in value)
        return f'<div class="wide"><table class="summary records"><tr>{head}</tr>{body}</table></div>'
    if _is_table(value):
        body = "".join("<tr>" + "".join(_summary_cell(v) for v in row) + "</tr>" for row in value)
        return f'<table class="matrix">{body}</table>'
    if isinstance(value, (list, tuple)):
        return html.escape(", ".join(_format_scalar(v) for v in value))
    return html.escape(_format_scalar(value))


def _listed(value):
    """numpy arrays and scalars as Python lists and numbers; anything else unchanged."""
    return value.tolist() if isinstance(value, (np.generic, np.ndarray)) else value


def _is_table(value) -> bool:
    """Whether ``value`` is a non-empty list whose items are all dicts or all lists (drawn as a table)."""
    return (
        isinstance(value, (list, tuple))
        and bool(value)
        and (all(isinstance(v, Mapping) for v in value) or all(isinstance(v, (list, tuple)) for v in value))
    )


def _summary_row(key, value) -> str:
    """One entry of a dict: key and value side by side, or a nested table below its key, full width.

    Nesting tables in the value column halved the width at every level, so the side panel's
    content grew to 834 px for the label command's summary; below its key a nested table keeps
    the panel's width.
    """
    value, name = _listed(value), html.escape(str(key))
    if isinstance(value, Mapping) or _is_table(value):
        return f'<tr><th colspan="2">{name}</th></tr><tr><td colspan="2" class="nest">{_summary_html(value)}</td></tr>'
    return f"<tr><th>{name}</th>{_summary_cell(value)}</tr>"


def _column_name(key) -> str:
    """A column heading that may break after its underscores (``support_height``), and nowhere else."""
    return html.escape(str(key)).replace("_", "_<wbr>")


def _record_cell(value) -> str:
    """A cell of a table of dicts; a dict in it as ``key value, ...`` text, which wraps."""
    value = _listed(value)
    if isinstance(value, Mapping):
        return "<td>" + html.escape(", ".join(f"{k} {_format_scalar(v)}" for k, v in value.items())) + "</td>"
    return _summary_cell(value)


def _summary_cell(value) -> str:
    numeric = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    return f'<td class="num">{_summary_html(value)}</td>' if numeric else f"<td>{_summary_html(value)}</td>"


def _format_scalar(value) -> str:
    """Numbers to 4 significant digits (whole numbers in full); anything else as text."""
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return f"{value:.0f}" if abs(value) >= 1e4 and math.isfinite(value) else f"{value:.4g}"
    return str(value)


def _asset(name: str) -> str:
    """The text of one of the viewer's package files (``scenelabel/eval/viewer/``)."""
    return resources.files("scenelabel.eval").joinpath("viewer", name).read_text(encoding="utf-8")


def _fill(template: str, values: Mapping[str, str]) -> str:
    """``template`` with each ``__NAME__`` replaced by ``values[NAME]``, in one pass.

    One pass, so a title or class name that happens to read ``__DATA__`` stays text.
    """
    return _SLOT.sub(lambda m: values[m.group(1)], template)
