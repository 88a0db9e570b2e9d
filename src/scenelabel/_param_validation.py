"""Declared parameter constraints and the one function that checks them.

An estimator declares its rules once, in the style of scikit-learn's
``_parameter_constraints``: a mapping from parameter name to one of the constraints below,
checked by :func:`check_params` when work starts. A broken rule raises
:class:`~scenelabel.errors.InvalidInputError` naming the parameter, the rule and the value.

scikit-learn's own validator (``sklearn.utils._param_validation``) is not used: it raises
its ``InvalidParameterError``, outside our exception family, lives in a private module, and
has no rule for HMP3D's per-layer pairs.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Collection, Mapping

import numpy as np

from scenelabel.errors import InvalidInputError

__all__ = ["Constraint", "Integer", "ListOf", "Options", "OrNone", "Real", "check_params"]


class Constraint:
    """A rule for one parameter value: :meth:`accepts` and a noun phrase for messages."""

    def accepts(self, value: Any) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError

    def describe_plural(self) -> str:
        """The rule for several values at once (used by :class:`ListOf`)."""
        return f"values each {self.describe()}"


def _is_number(value: Any, kind: type) -> bool:
    # bool is an Integral in Python, but True for a count is a mistake, not a 1.
    return isinstance(value, kind) and not isinstance(value, (bool, np.bool_))


@dataclass(frozen=True)
class Integer(Constraint):
    """An integer (int or numpy integer, not a bool) of at least ``low``."""

    low: int = 1

    def accepts(self, value: Any) -> bool:
        return _is_number(value, numbers.Integral) and value >= self.low

    def describe(self) -> str:
        return "a positive integer" if self.low == 1 else f"an integer >= {self.low}"

    def describe_plural(self) -> str:
        return "positive integers" if self.low == 1 else f"integers >= {self.low}"


@dataclass(frozen=True)
class Real(Constraint):
    """A finite real number (not a bool) in ``[low, high]``; ``low_open`` excludes ``low``."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False

    def accepts(self, value: Any) -> bool:
        if not _is_number(value, numbers.Real) or not math.isfinite(value):
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or value <= self.high

    def describe(self) -> str:
        if self.low is not None and self.high is not None:
            return f"a number in {'(' if self.low_open else '['}{self.low}, {self.high}]"
        if self.low is not None:
            return f"a finite number {'>' if self.low_open else '>='} {self.low}"
        if self.high is not None:
            return f"a finite number <= {self.high}"
        return "a finite number"


@dataclass(frozen=True)
class Options(Constraint):
    """One of a fixed set of strings."""

    choices: Collection[str]

    def accepts(self, value: Any) -> bool:
        return isinstance(value, str) and value in self.choices

    def describe(self) -> str:
        return "one of " + ", ".join(repr(c) for c in sorted(self.choices))


@dataclass(frozen=True)
class OrNone(Constraint):
    """None, or a value that ``item`` accepts."""

    item: Constraint

    def accepts(self, value: Any) -> bool:
        return value is None or self.item.accepts(value)

    def describe(self) -> str:
        return f"{self.item.describe()} or None"


@dataclass(frozen=True)
class ListOf(Constraint):
    """A tuple, list or 1-D array of values that ``item`` accepts.

    ``length`` fixes the number of values (None: one or more); ``meaning`` names them in
    messages, e.g. ``"(layer 1, layer 2)"``.
    """

    item: Constraint
    length: int | None = None
    meaning: str = ""

    def accepts(self, value: Any) -> bool:
        if not isinstance(value, (tuple, list, np.ndarray)) or np.ndim(value) != 1:
            return False
        wrong_length = len(value) != self.length if self.length is not None else len(value) == 0
        if wrong_length:
            return False
        return all(self.item.accepts(v) for v in value)

    def describe(self) -> str:
        count = "one or more" if self.length is None else {2: "two", 3: "three"}.get(self.length, str(self.length))
        return f"{count} {self.item.describe_plural()}" + (f" {self.meaning}" if self.meaning else "")


def check_params(params: Mapping[str, Any], constraints: Mapping[str, Constraint], owner: str | None = None) -> None:
    """Check each constrained value of ``params`` against its rule.

    Parameters
    ----------
    params : mapping of str to any
        Parameter values by name, e.g. ``estimator.get_params(deep=False)``.
    constraints : mapping of str to Constraint
        The declared rules. Parameters without a rule are checked where they are used (a
        random state by numpy, ``n_jobs`` by joblib).
    owner : str, optional
        The estimator's name, put before the parameter's in messages.

    Raises
    ------
    InvalidInputError
        For the first value, in the order of ``constraints``, that its rule refuses.
    """
    for name, constraint in constraints.items():
        value = params[name]
        if not constraint.accepts(value):
            prefix = f"{owner} " if owner else ""
            raise InvalidInputError(f"{prefix}{name} must be {constraint.describe()}, got {value!r}")
