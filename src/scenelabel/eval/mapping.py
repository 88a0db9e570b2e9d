"""Comparing labelled clouds whose ids follow different schemes: id mappings and one evaluation call.

A ground truth rarely uses the ids of our classes: mOSD labels segments (1-9 the table's parts,
20 and above the objects'), other data sets have their own class lists. A
:class:`LabelMapping` sends the truth's ids, and the prediction's class names, to common target
names; :func:`evaluate_clouds` aligns two clouds, leaves out what cannot be compared (invalid
points, truth ids the mapping leaves out) and scores the rest per class; :func:`evaluate_files`
does it for two cloud files, taking the class names a labelled PLY carries.

A mapping is written as ``KEY=TARGET`` pairs, in a ``--map`` string (``1-9=table,20-=object``)
or a JSON object (``{"1-9": "table", "20-": "object"}``). A key is one of

- a truth id range: ``5``, ``1-9`` (inclusive), ``20-`` (20 and above);
- a prediction class name: ``coffee_table=table``;
- ``*``: the target of every other prediction class (without it, and for a class named like a
  truth target, a class keeps its name).

Truth ids no range covers are left out of the counts.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from scenelabel.errors import InvalidInputError
from scenelabel.eval.metrics import EvaluationReport, evaluate_labels
from scenelabel.types import PointCloud

_RANGE = re.compile(r"^(\d+)(?:(-)(\d*))?$")
_OTHERS = "*"


@dataclass(frozen=True)
class LabelMapping:
    """Truth ids and prediction class names -> common target names.

    Parameters
    ----------
    truth : tuple of (int, int or None, str)
        ``(first, last, target)`` id ranges, inclusive, ``last`` None for open; the first range
        holding an id wins.
    prediction : dict of str -> str
        Prediction class name -> target.
    others : str, optional
        Target of the prediction classes not in ``prediction`` and not named like a truth
        target; None keeps their own names.
    """

    truth: tuple[tuple[int, int | None, str], ...] = ()
    prediction: Mapping[str, str] = field(default_factory=dict)
    others: str | None = None

    @classmethod
    def from_pairs(cls, pairs: Mapping[str, str]) -> "LabelMapping":
        """A mapping from ``{key: target}`` pairs (see the module docstring for the keys)."""
        truth, prediction, others = [], {}, None
        for key, target in pairs.items():
            key, target = str(key).strip(), str(target).strip()
            if not key or not target:
                raise InvalidInputError(f"mapping entry {key!r}={target!r}: both sides must be given")
            match = _RANGE.match(key)
            if key == _OTHERS:
                others = target
            elif match:
                first = int(match.group(1))
                last = first if not match.group(2) else (int(match.group(3)) if match.group(3) else None)
                if last is not None and last < first:
                    raise InvalidInputError(f"mapping entry {key}: the range is empty")
                truth.append((first, last, target))
            else:
                prediction[key] = target
        return cls(tuple(truth), prediction, others)

    @classmethod
    def parse(cls, spec: str) -> "LabelMapping":
        """A mapping from ``"1-9=table,20-=object,*=object"``."""
        pairs = {}
        for item in (part.strip() for part in spec.split(",")):
            if item:
                key, sep, target = item.partition("=")
                if not sep:
                    raise InvalidInputError(f"mapping entry {item!r} is not KEY=TARGET (like 1-9=table)")
                pairs[key] = target
        if not pairs:
            raise InvalidInputError(f"empty mapping {spec!r}; expected KEY=TARGET pairs like 1-9=table,20-=object")
        return cls.from_pairs(pairs)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "LabelMapping":
        """A mapping from a JSON file holding one object of ``"KEY": "TARGET"`` pairs."""
        path = Path(path)
        try:
            pairs = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InvalidInputError(f"{path}: not a readable JSON mapping ({exc})") from None
        if not isinstance(pairs, dict) or not all(isinstance(v, str) for v in pairs.values()):
            raise InvalidInputError(f'{path}: expected one JSON object of "KEY": "TARGET" strings')
        return cls.from_pairs(pairs)

    @classmethod
    def resolve(cls, text: str, presets: Mapping[str, "LabelMapping"]) -> "LabelMapping":
        """A preset's name, a ``.json`` file, or a ``KEY=TARGET,...`` string, as a mapping."""
        if text in presets:
            return presets[text]
        if text.lower().endswith(".json"):
            return cls.load(text)
        if "=" not in text:
            raise InvalidInputError(
                f"unknown mapping {text!r}: give a preset ({', '.join(presets)}), a .json file "
                "or KEY=TARGET pairs like 1-9=table,20-=object"
            )
        return cls.parse(text)

    def to_pairs(self) -> dict[str, str]:
        """The ``{key: target}`` form (JSON-ready; :meth:`from_pairs` inverts it)."""
        pairs = {(f"{a}" if a == b else f"{a}-{'' if b is None else b}"): t for a, b, t in self.truth}
        pairs.update(self.prediction)
        if self.others is not None:
            pairs[_OTHERS] = self.others
        return pairs

    def targets(self) -> list[str]:
        """The target names, in the order they first appear."""
        names = [t for _, _, t in self.truth] + list(self.prediction.values()) + [self.others]
        return list(dict.fromkeys(n for n in names if n is not None))

    def map_truth(self, ids: np.ndarray, names: Sequence[str]) -> np.ndarray:
        """Positions in ``names`` of the targets of truth ``ids``, shape (N,), int64; -1 where unmapped."""
        ids = np.asarray(ids).astype(np.int64).ravel()
        out = np.full(len(ids), -1, dtype=np.int64)
        for first, last, target in reversed(self.truth):  # reversed: the first matching range wins
            inside = (ids >= first) if last is None else ((ids >= first) & (ids <= last))
            out[inside] = list(names).index(target)
        return out

    def target_of(self, class_name: str) -> str:
        """The target of one prediction class: as named, else itself when it is a truth target, else ``others``."""
        if class_name in self.prediction:
            return self.prediction[class_name]
        if self.others is None or class_name in (t for _, _, t in self.truth):
            return class_name
        return self.others


def evaluate_clouds(
    prediction: PointCloud,
    truth: PointCloud,
    *,
    field: str = "label",
    names: Sequence[str] | None = None,
    mapping: LabelMapping | None = None,
    sources: tuple[str, str] = ("prediction", "truth"),
) -> EvaluationReport:
    """Per-point precision / recall of a labelled cloud against a ground-truth cloud.

    Parameters
    ----------
    prediction, truth : PointCloud
        Both with an integer ``field``. They hold the same points in the same order, or the
        prediction holds the truth's finite points in order (what ``scenelabel label`` writes
        for an organised input).
    field : str, default "label"
    names : sequence of str, optional
        Class names of the prediction's ids (id = position). None: the ids name themselves.
    mapping : LabelMapping, optional
        Sends the truth's ids and the prediction's classes to common names. Without one the
        truth's ids must be ids of the same classes as the prediction's.
    sources : (str, str)
        What to call the two clouds in messages (their file names).

    Returns
    -------
    EvaluationReport
        Over the compared points; ``extra`` holds ``points`` (compared), ``left_out``
        (``invalid``: non-finite in either cloud; ``unmapped_truth``: truth ids the mapping
        leaves out), ``unmatched_prediction_classes`` (predicted names that no truth point
        has: they can only count as errors) and the ``mapping`` pairs.

    Raises
    ------
    InvalidInputError
        A cloud without ``field``, clouds that do not hold the same points, prediction ids
        without a name, truth ids of another scheme given without a mapping, or truth and
        prediction without a class in common.
    """
    for source, cloud in zip(sources, (prediction, truth)):
        if field not in cloud.fields:
            raise InvalidInputError(f"{source}: no {field!r} field (fields: {', '.join(cloud.fields) or 'none'})")
    if len(prediction) != len(truth) and len(prediction) == int(truth.finite_mask().sum()):
        truth = truth.select(truth.finite_mask())  # a labelled PLY holds an organised truth's finite points
    if len(prediction) != len(truth):
        raise InvalidInputError(
            f"{sources[0]} has {len(prediction)} points but {sources[1]} has {len(truth)}; "
            "the clouds must hold the same points in the same order"
        )
    valid = prediction.finite_mask() & truth.finite_mask()
    y_pred = np.asarray(prediction.fields[field]).astype(np.int64).ravel()[valid]
    y_true = np.asarray(truth.fields[field]).astype(np.int64).ravel()[valid]
    if y_pred.size and y_pred.min() < 0:
        raise InvalidInputError(f"{sources[0]}: negative {field} ids")
    n_pred = int(y_pred.max(initial=-1)) + 1
    if names is None:
        names = [str(i) for i in range(max(n_pred, int(y_true.max(initial=-1)) + 1))]
    names = list(names)
    if n_pred > len(names):
        raise InvalidInputError(f"{sources[0]}: {field} ids reach {n_pred - 1} but there are {len(names)} class names")
    if mapping is None:
        unknown = np.unique(y_true[(y_true < 0) | (y_true >= len(names))])
        if unknown.size:
            raise InvalidInputError(
                f"{sources[1]}: {field} ids {_ids(unknown)} are not ids of the prediction's {len(names)} classes "
                "(the truth uses another id scheme): give a mapping, such as the mosd preset for mOSD scenes"
            )
        targets, pred_index, true_index = names, y_pred, y_true
    else:
        pred_targets = [mapping.target_of(n) for n in names]
        targets = list(dict.fromkeys(mapping.targets() + pred_targets))
        pred_index = np.array([targets.index(t) for t in pred_targets], dtype=np.int64)[y_pred]
        true_index = mapping.map_truth(y_true, targets)
    mapped = true_index >= 0
    true_index, pred_index = true_index[mapped], pred_index[mapped]
    in_truth, in_pred = np.unique(true_index), np.unique(pred_index)
    if true_index.size and not np.intersect1d(in_truth, in_pred).size:
        raise InvalidInputError(
            f"{sources[0]} and {sources[1]} have no class in common (truth: {', '.join(targets[i] for i in in_truth)}; "
            f"prediction: {', '.join(targets[i] for i in in_pred)}): give a mapping between them"
        )
    report = evaluate_labels(true_index, pred_index, targets)
    report.extra.update(
        points=int(mapped.sum()),
        left_out={"invalid": int((~valid).sum()), "unmapped_truth": int((~mapped).sum())},
        unmatched_prediction_classes=[targets[i] for i in np.setdiff1d(in_pred, in_truth)],
        mapping=None if mapping is None else mapping.to_pairs(),
    )
    return report


def evaluate_files(
    prediction: str | os.PathLike,
    truth: str | os.PathLike,
    *,
    field: str = "label",
    names: Sequence[str] | None = None,
    default_names: Sequence[str] | None = None,
    mapping: LabelMapping | None = None,
) -> EvaluationReport:
    """:func:`evaluate_clouds` of two cloud files (``scenelabel evaluate``).

    Parameters
    ----------
    prediction, truth : path-like
        Cloud files (any suffix :func:`~scenelabel.io.clouds.read_cloud` reads).
    field : str, default "label"
    names : sequence of str, optional
        Class names of the prediction's ids. None: the names a labelled PLY prediction gives in
        its header (:func:`~scenelabel.io.ply.read_ply_label_set`), else ``default_names``.
    default_names : sequence of str, optional
        The names when neither ``names`` nor the file gives them; None: the ids name themselves.
    mapping : LabelMapping, optional

    Returns
    -------
    EvaluationReport
        As :func:`evaluate_clouds`; messages name the two files.
    """
    from scenelabel.io.clouds import read_cloud
    from scenelabel.io.ply import read_ply_label_set

    prediction, truth = Path(prediction), Path(truth)
    if names is None and prediction.suffix.lower() == ".ply":
        named = read_ply_label_set(prediction)
        names = None if named is None else named.names
    return evaluate_clouds(
        read_cloud(prediction),
        read_cloud(truth),
        field=field,
        names=default_names if names is None else names,
        mapping=mapping,
        sources=(str(prediction), str(truth)),
    )


def _ids(ids: np.ndarray, shown: int = 8) -> str:
    text = ", ".join(str(i) for i in ids[:shown])
    return text + (f" and {len(ids) - shown} more" if len(ids) > shown else "")
