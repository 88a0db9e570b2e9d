"""Reports of evaluations: aligned plain-text tables and percentages, confusion-matrix PNGs, JSON files.

Every file is written atomically (:mod:`scenelabel.io.atomic`), so a failed run never leaves
half a PNG or half a JSON behind.
"""

from __future__ import annotations

import json
import math
import os
import textwrap
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.io.atomic import atomic_path, write_text_atomic


def format_percent(value: float | None, width: int = 0) -> str:
    """A fraction as a percentage with one decimal, e.g. ``0.9123`` -> ``"91.2"``.

    Parameters
    ----------
    value : float or None
        The fraction; None, NaN and infinities print as ``-``.
    width : int, default 0
        Pad to this many characters (numbers right-aligned, ``-`` centred), so that pairs
        such as ``"P / R"`` line up in a column of text.

    Returns
    -------
    str
    """
    if value is None or not math.isfinite(value):
        return "-".center(width)
    return f"{100 * value:.1f}".rjust(width)


def _cell(value: Any, decimals: int) -> str:
    if value is None:
        return "-"
    if isinstance(value, (float, np.floating)):
        return "-" if math.isnan(value) else f"{value:.{decimals}f}"
    return str(value)


def format_table(rows: Sequence[Sequence[Any]], header: Sequence[str], *, decimals: int = 2) -> str:
    """An aligned plain-text table.

    Parameters
    ----------
    rows : sequence of sequences
        One list of cells per row, as many cells as ``header``. Floats print with ``decimals``
        decimals, NaN and None as ``-``; text is left-aligned, numbers right-aligned.
    header : sequence of str
    decimals : int, default 2

    Returns
    -------
    str
        The header, a rule of dashes, and the rows, joined by newlines (no trailing newline).
    """
    header = [str(h) for h in header]
    for row in rows:
        if len(row) != len(header):
            raise InvalidInputError(f"table row has {len(row)} cells for {len(header)} columns: {list(row)}")
    cells = [[_cell(v, decimals) for v in row] for row in rows]
    numeric = [
        all(isinstance(row[j], (int, float, np.integer, np.floating)) or row[j] is None for row in rows) and bool(rows)
        for j in range(len(header))
    ]
    widths = [max([len(header[j])] + [len(c[j]) for c in cells]) for j in range(len(header))]

    def line(values: Sequence[str]) -> str:
        parts = [v.rjust(w) if num else v.ljust(w) for v, w, num in zip(values, widths, numeric)]
        return "  ".join(parts).rstrip()

    out = [line(header), "  ".join("-" * w for w in widths)]
    out.extend(line(c) for c in cells)
    return "\n".join(out)


def plot_confusion_matrix(
    cm: np.ndarray,
    names: Sequence[str],
    path: str | os.PathLike,
    *,
    normalize: bool = True,
    title: str | None = None,
) -> Path:
    """Draw a confusion matrix to a PNG file (matplotlib, Agg backend), atomically.

    Parameters
    ----------
    cm : ndarray, shape (C, C)
        Counts, rows true and columns predicted.
    names : sequence of str
        The C class names.
    path : path-like
        The PNG to write.
    normalize : bool, default True
        Show each row as fractions of its true class (rows of zeros stay zero); the counts are
        printed in the cells either way when C is small enough to read them.
    title : str, optional

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    cm = np.asarray(cm)
    if cm.ndim != 2 or cm.shape[0] != cm.shape[1] or cm.shape[0] != len(names):
        raise InvalidInputError(f"confusion matrix of shape {cm.shape} does not match {len(names)} class names")
    counts = cm.astype(np.float64)
    shown = counts
    if normalize:
        totals = counts.sum(axis=1, keepdims=True)
        shown = np.divide(counts, totals, out=np.zeros_like(counts), where=totals > 0)
    n = len(names)
    size = max(4.0, 0.45 * n + 2.5)
    fig = Figure(figsize=(size + 1.0, size))
    ax = fig.add_subplot(1, 1, 1)
    image = ax.imshow(shown, cmap="Blues", vmin=0, vmax=1 if normalize else max(1.0, shown.max()))
    fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04, label="fraction of true class" if normalize else "count")
    ax.set_xticks(range(n), labels=list(names), rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(n), labels=list(names), fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    if n <= 25:
        limit = shown.max() / 2 if shown.max() > 0 else 0.5
        for i in range(n):
            for j in range(n):
                if counts[i, j]:
                    ax.text(
                        j,
                        i,
                        f"{int(counts[i, j])}",
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="white" if shown[i, j] > limit else "black",
                    )
    if title:
        ax.set_title(textwrap.fill(title, width=int(10 * size), break_long_words=False), fontsize=9)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    return path


def _json_default(value: Any) -> Any:
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return _finite_or_none(float(value))
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "to_dict"):
        return value.to_dict()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _clean(data: Any) -> Any:
    """Replace non-finite floats (NaN, inf) by None, which JSON can hold."""
    if isinstance(data, float):
        return _finite_or_none(data)
    if isinstance(data, dict):
        return {str(k): _clean(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_clean(v) for v in data]
    if isinstance(data, (np.floating, np.ndarray)):
        return _json_default(data)
    return data


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """Write ``data`` as indented JSON, atomically.

    Numpy scalars and arrays become numbers and lists, objects with ``to_dict()`` their dict,
    paths strings; NaN and infinities become ``null`` (strict JSON has no NaN).
    """
    text = json.dumps(_clean(data), indent=2, default=_json_default, allow_nan=False)
    write_text_atomic(path, text + "\n")
    return Path(path)
