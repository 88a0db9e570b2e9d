"""Classification metrics: confusion matrices, per-class and averaged precision / recall / F.

Two averaging conventions are needed by the two papers:

- **macro** (HMP3D, Table I): every class counts equally, over the classes present in the truth
  or the prediction (or over an explicit list of classes);
- **weighted** (the segment-classification paper, Tables 1-6): the per-class figures are
  averaged with the class supports (number of true examples) as weights; the paper says it
  assumes this for Koppula et al.'s "macro" figures so that rare classes cannot swing the
  result. Its F is the harmonic mean of the weighted P and R (59.59 and 56.41 give 57.95 in its
  Table 6), not the weighted mean of per-class F.

Labels are integer class ids in ``[0, n_classes)``. Per-class values are NaN wherever the ratio
is 0/0 (precision of a class never predicted, recall of a class absent from the truth). In the
averages a 0/0 counts as 0, as scikit-learn's ``zero_division=0``: the segment paper's Table 1
needs exactly this (always predicting class 0 gives a weighted precision equal to the square of
class 0's share, 0.3899^2 = 15.20 % for the office data).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from scenelabel.errors import InvalidInputError


def _check_labels(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> tuple[np.ndarray, np.ndarray]:
    y_true = np.asarray(y_true).ravel()
    y_pred = np.asarray(y_pred).ravel()
    if y_true.shape != y_pred.shape:
        raise InvalidInputError(f"{len(y_true)} true labels but {len(y_pred)} predictions")
    if n_classes < 1:
        raise InvalidInputError(f"n_classes must be at least 1, got {n_classes}")
    for name, y in (("true", y_true), ("predicted", y_pred)):
        if y.size and not np.issubdtype(y.dtype, np.integer):
            if not np.all(np.equal(np.mod(y, 1), 0)):
                raise InvalidInputError(f"{name} labels must be integer class ids")
        if y.size and (y.min() < 0 or y.max() >= n_classes):
            raise InvalidInputError(f"{name} labels must lie in [0, {n_classes}), got [{y.min()}, {y.max()}]")
    return y_true.astype(np.int64), y_pred.astype(np.int64)


def confusion_matrix(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> np.ndarray:
    """Counts of (true, predicted) pairs.

    Parameters
    ----------
    y_true, y_pred : array-like of int, shape (N,)
        Class ids in ``[0, n_classes)``.
    n_classes : int
        Number of classes C.

    Returns
    -------
    ndarray, shape (C, C), int64
        ``cm[i, j]`` is the number of samples of true class i predicted as j (rows true,
        columns predicted).
    """
    y_true, y_pred = _check_labels(y_true, y_pred, n_classes)
    flat = np.bincount(y_true * n_classes + y_pred, minlength=n_classes * n_classes)
    return flat.reshape(n_classes, n_classes).astype(np.int64)


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    num = np.asarray(num, dtype=np.float64)
    den = np.asarray(den, dtype=np.float64)
    out = np.full(np.broadcast(num, den).shape, np.nan)
    np.divide(num, den, out=out, where=den > 0)
    return out


def _harmonic(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """2PR / (P + R); 0 where P = R = 0, NaN where either is NaN."""
    p = np.asarray(p, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    out = _ratio(2.0 * p * r, p + r)
    out[np.isfinite(p) & np.isfinite(r) & (p + r == 0)] = 0.0
    return out


def _prf_from_confusion(cm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    tp = np.diag(cm).astype(np.float64)
    predicted = cm.sum(axis=0)
    support = cm.sum(axis=1)
    precision = _ratio(tp, predicted)
    recall = _ratio(tp, support)
    return precision, recall, _harmonic(precision, recall), support.astype(np.int64)


def per_class_precision_recall(
    y_true: np.ndarray, y_pred: np.ndarray, n_classes: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Precision, recall, F1 and support of every class.

    Returns
    -------
    precision, recall, f1 : ndarray, shape (C,), float64
        In [0, 1]. Precision is NaN for a class never predicted (0/0), recall for a class absent
        from the truth, F1 where either is NaN; F1 is 0 where P = R = 0.
    support : ndarray, shape (C,), int64
        Number of true samples of each class.
    """
    return _prf_from_confusion(confusion_matrix(y_true, y_pred, n_classes))


def _average(values: np.ndarray, weights: np.ndarray) -> float:
    """Weighted mean with 0/0 entries (NaN) counted as 0; NaN when the weights sum to 0."""
    weights = np.asarray(weights, dtype=np.float64)
    if weights.sum() <= 0:
        return float("nan")
    return float(np.average(np.nan_to_num(values, nan=0.0), weights=weights))


def _macro_from_confusion(cm: np.ndarray, classes: Sequence[int] | None) -> tuple[float, float]:
    precision, recall, _, _ = _prf_from_confusion(cm)
    if classes is None:
        chosen = np.flatnonzero((cm.sum(axis=0) + cm.sum(axis=1)) > 0)
    else:
        chosen = np.asarray(list(classes), dtype=np.int64)
        if chosen.size and (chosen.min() < 0 or chosen.max() >= len(cm)):
            raise InvalidInputError(f"classes must lie in [0, {len(cm)})")
    ones = np.ones(len(chosen))
    return _average(precision[chosen], ones), _average(recall[chosen], ones)


def _weighted_from_confusion(cm: np.ndarray) -> tuple[float, float, float]:
    precision, recall, _, support = _prf_from_confusion(cm)
    p = _average(precision, support)
    r = _average(recall, support)
    return p, r, float(_harmonic(np.array([p]), np.array([r]))[0])


def macro_precision_recall(
    y_true: np.ndarray,
    y_pred: np.ndarray,
    n_classes: int,
    *,
    classes: Sequence[int] | None = None,
) -> tuple[float, float]:
    """Macro-averaged precision and recall: every class weighs the same (HMP3D Table I).

    Parameters
    ----------
    y_true, y_pred : array-like of int, shape (N,)
    n_classes : int
    classes : sequence of int, optional
        The classes to average over. By default, the classes present in the truth or in the
        prediction (scikit-learn's default labels). A class never predicted counts with
        precision 0, a class never true with recall 0.

    Returns
    -------
    (precision, recall) : tuple of float
        In [0, 1]; NaN if there is no class to average over.
    """
    return _macro_from_confusion(confusion_matrix(y_true, y_pred, n_classes), classes)


def weighted_prf(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> tuple[float, float, float]:
    """Support-weighted precision and recall, and their harmonic mean (the segment paper's P/R/F).

    Returns
    -------
    (precision, recall, f) : tuple of float
        In [0, 1]. P and R average the per-class values weighted by class support (a class
        never predicted counts with precision 0); F is ``2 P R / (P + R)`` of those two averages.

    Notes
    -----
    The weighted recall equals the accuracy. The paper's F is consistent with the harmonic mean
    of the averaged P and R (Table 6: 59.59 and 56.41 give 57.95), which is what we compute;
    scikit-learn's ``average="weighted"`` F instead averages per-class F values.
    """
    return _weighted_from_confusion(confusion_matrix(y_true, y_pred, n_classes))


@dataclass
class EvaluationReport:
    """Every figure of one evaluation, per class and averaged.

    Attributes
    ----------
    names : list of str
        Class names, index = class id.
    precision, recall, f1 : ndarray, shape (C,), float64
        Per-class values in [0, 1] (NaN where 0/0).
    support : ndarray, shape (C,), int64
    confusion : ndarray, shape (C, C), int64
        Rows true, columns predicted.
    macro_precision, macro_recall : float
        Equal weight over the classes present in truth or prediction.
    weighted_precision, weighted_recall, weighted_f : float
        Support-weighted, F the harmonic mean of the two.
    accuracy : float
    extra : dict
        Anything a caller adds (run settings, timings); merged into :meth:`to_dict`.
    """

    names: list[str]
    precision: np.ndarray
    recall: np.ndarray
    f1: np.ndarray
    support: np.ndarray
    confusion: np.ndarray
    macro_precision: float
    macro_recall: float
    weighted_precision: float
    weighted_recall: float
    weighted_f: float
    accuracy: float
    extra: dict = field(default_factory=dict)

    @property
    def macro_f(self) -> float:
        """The harmonic mean of the macro precision and recall (NaN when both are 0 or NaN)."""
        p, r = self.macro_precision, self.macro_recall
        return 2 * p * r / (p + r) if p + r > 0 else float("nan")

    def to_dict(self) -> dict:
        """A JSON-ready dict (NaN becomes None)."""

        def clean(values):
            return [None if np.isnan(v) else float(v) for v in np.asarray(values, dtype=np.float64)]

        def scalar(v):
            return None if np.isnan(v) else float(v)

        return {
            "names": list(self.names),
            "per_class": {
                "precision": clean(self.precision),
                "recall": clean(self.recall),
                "f1": clean(self.f1),
                "support": [int(s) for s in self.support],
            },
            "confusion": self.confusion.astype(int).tolist(),
            "macro": {
                "precision": scalar(self.macro_precision),
                "recall": scalar(self.macro_recall),
                "f": scalar(self.macro_f),
            },
            "weighted": {
                "precision": scalar(self.weighted_precision),
                "recall": scalar(self.weighted_recall),
                "f": scalar(self.weighted_f),
            },
            "accuracy": scalar(self.accuracy),
            **self.extra,
        }


def evaluate_labels(y_true: np.ndarray, y_pred: np.ndarray, names: Sequence[str]) -> EvaluationReport:
    """Evaluate predicted class ids against the truth.

    Parameters
    ----------
    y_true, y_pred : array-like of int, shape (N,)
        Class ids in ``[0, len(names))``.
    names : sequence of str
        Class names; their number fixes C.

    Returns
    -------
    EvaluationReport
    """
    names = list(names)
    cm = confusion_matrix(y_true, y_pred, len(names))
    precision, recall, f1, support = _prf_from_confusion(cm)
    macro_p, macro_r = _macro_from_confusion(cm, None)
    wp, wr, wf = _weighted_from_confusion(cm)
    total = cm.sum()
    return EvaluationReport(
        names=names,
        precision=precision,
        recall=recall,
        f1=f1,
        support=support,
        confusion=cm,
        macro_precision=macro_p,
        macro_recall=macro_r,
        weighted_precision=wp,
        weighted_recall=wr,
        weighted_f=wf,
        accuracy=float(np.trace(cm) / total) if total else float("nan"),
    )
