"""Declared shapes of JSON data (model manifests, label sets) and of estimator parameters,
checked by one small validator.

A schema is a tree of the node types below; ``schema.check(value, where)`` raises
:class:`SchemaError` naming the first field that breaks it (``params.n_atoms[1]: expected an
integer in [1, 1048576], got 1e+400``). Loaders validate a whole document before using any of
it, so a foreign or tampered file is refused with one line instead of failing half way with a
``TypeError`` deep in the code that reads it.

Estimators declare their parameter rules the same way, as scikit-learn's
``_parameter_constraints`` do: an :class:`Obj` of the checked parameters, applied to
``get_params()`` before any work. For them numbers may also be numpy scalars and lists may be
tuples (neither occurs in parsed JSON). scikit-learn's own validator is not used: it raises
its ``InvalidParameterError``, outside the project's exception family.
"""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

from scenelabel.errors import InvalidInputError

__all__ = [
    "SchemaError",
    "Schema",
    "Int",
    "Num",
    "Str",
    "Bool",
    "Null",
    "List",
    "MapOf",
    "Obj",
    "OneOf",
    "Anything",
    "Optional",
]

# How much of an offending value a message shows.
_SHOWN = 40


class SchemaError(InvalidInputError):
    """A JSON value does not have its declared shape; the message names the field."""


def _fail(where: str, expected: str, value: Any) -> None:
    shown = repr(value)
    if len(shown) > _SHOWN:
        shown = shown[: _SHOWN - 3] + "..."
    raise SchemaError(f"{where}: expected {expected}, got {shown}")


def _range(lo: float | None, hi: float | None, lo_open: bool = False) -> str:
    if lo is None and hi is None:
        return ""
    if hi is None:
        return f" {'>' if lo_open else '>='} {lo}"
    if lo is None:
        return f" <= {hi}"
    return f" in {'(' if lo_open else '['}{lo}, {hi}]"


def _is_number(value: Any, kind: type) -> bool:
    # bool is an Integral in Python, but True for a count or a size is a mistake, not a 1.
    return isinstance(value, kind) and not isinstance(value, bool)


class Schema:
    """A node of a schema: :meth:`check` raises :class:`SchemaError` or returns None."""

    def check(self, value: Any, where: str) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class Int(Schema):
    """An integer (int or numpy integer, not a bool) in ``[lo, hi]``."""

    lo: int | None = None
    hi: int | None = None

    def describe(self) -> str:
        if self.lo == 1 and self.hi is None:
            return "a positive integer"
        return "an integer" + _range(self.lo, self.hi)

    def check(self, value: Any, where: str) -> None:
        if not _is_number(value, numbers.Integral) or not (
            (self.lo is None or value >= self.lo) and (self.hi is None or value <= self.hi)
        ):
            _fail(where, self.describe(), value)


@dataclass(frozen=True)
class Num(Schema):
    """A finite number (integer or float, numpy scalars too, not a bool) in ``[lo, hi]``;
    ``lo_open`` leaves ``lo`` itself out."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False

    def describe(self) -> str:
        return "a finite number" + _range(self.lo, self.hi, self.lo_open)

    def check(self, value: Any, where: str) -> None:
        if (
            not _is_number(value, numbers.Real)
            or not _finite(value)
            or not (
                (self.lo is None or (value > self.lo if self.lo_open else value >= self.lo))
                and (self.hi is None or value <= self.hi)
            )
        ):
            _fail(where, self.describe(), value)


def _finite(value: numbers.Real) -> bool:
    """Whether ``value`` is a finite number (an integer past float range is not: JSON allows it)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


@dataclass(frozen=True)
class Str(Schema):
    """A string of ``min_len..max_len`` characters, one of ``choices`` or matching ``pattern``."""

    choices: tuple[str, ...] | None = None
    pattern: str | None = None
    min_len: int = 0
    max_len: int = 1000

    def describe(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.pattern is not None:
            return f"a string matching {self.pattern}"
        return f"a string of {self.min_len} to {self.max_len} characters"

    def check(self, value: Any, where: str) -> None:
        if (
            not isinstance(value, str)
            or not self.min_len <= len(value) <= self.max_len
            or (self.choices is not None and value not in self.choices)
            or (self.pattern is not None and re.fullmatch(self.pattern, value) is None)
        ):
            _fail(where, self.describe(), value)


@dataclass(frozen=True)
class Bool(Schema):
    """``true`` or ``false``."""

    def describe(self) -> str:
        return "true or false"

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, bool):
            _fail(where, self.describe(), value)


@dataclass(frozen=True)
class Null(Schema):
    """``null``."""

    def describe(self) -> str:
        return "null"

    def check(self, value: Any, where: str) -> None:
        if value is not None:
            _fail(where, self.describe(), value)


@dataclass(frozen=True)
class Anything(Schema):
    """Any JSON value (free-form provenance that nothing reads back)."""

    def describe(self) -> str:
        return "any value"

    def check(self, value: Any, where: str) -> None:
        return None


@dataclass(frozen=True)
class List(Schema):
    """A list (or tuple) of ``min_len..max_len`` items, each of schema ``item``."""

    item: Schema
    min_len: int = 0
    max_len: int | None = None

    def describe(self) -> str:
        if self.min_len == self.max_len:
            return f"a list of {self.min_len} items"
        return f"a list of {self.min_len} to {self.max_len if self.max_len is not None else 'any number of'} items"

    def check(self, value: Any, where: str) -> None:
        sized = isinstance(value, (list, tuple))
        if not sized or len(value) < self.min_len or (self.max_len is not None and len(value) > self.max_len):
            _fail(where, self.describe(), value)
        for i, item in enumerate(value):
            self.item.check(item, f"{where}[{i}]")


@dataclass(frozen=True)
class MapOf(Schema):
    """An object whose keys are strings (matching ``keys``) and whose values are of schema ``value``."""

    value: Schema
    keys: Str = Str(min_len=1)
    max_len: int | None = None

    def describe(self) -> str:
        return "an object"

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, dict) or (self.max_len is not None and len(value) > self.max_len):
            _fail(where, self.describe() + (f" of at most {self.max_len} entries" if self.max_len else ""), value)
        for key, item in value.items():
            self.keys.check(key, f"{where} key")
            self.value.check(item, f"{where}.{key}")


@dataclass(frozen=True)
class Obj(Schema):
    """An object with the ``required`` keys, any of the ``optional`` ones and, with ``extra``, others."""

    required: Mapping[str, Schema]
    optional: Mapping[str, Schema] = field(default_factory=dict)
    extra: bool = False

    def describe(self) -> str:
        keys = list(self.required)
        return "an object" + (f" with keys {', '.join(keys[:3])}" + (", ..." if len(keys) > 3 else "") if keys else "")

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, dict):
            _fail(where, self.describe(), value)
        missing = [k for k in self.required if k not in value]
        if missing:
            raise SchemaError(f"{where}: missing {', '.join(repr(k) for k in missing)}")
        if not self.extra:
            unknown = [k for k in value if k not in self.required and k not in self.optional]
            if unknown:
                raise SchemaError(f"{where}: unknown {', '.join(repr(k) for k in unknown[:5])}")
        for key, schema in (*self.required.items(), *self.optional.items()):
            if key in value:
                schema.check(value[key], f"{where}.{key}")


@dataclass(frozen=True)
class OneOf(Schema):
    """A value matching at least one of ``options``."""

    options: tuple[Schema, ...]

    def describe(self) -> str:
        return " or ".join(o.describe() for o in self.options)

    def check(self, value: Any, where: str) -> None:
        for option in self.options:
            try:
                option.check(value, where)
                return
            except SchemaError:
                continue
        _fail(where, self.describe(), value)


def Optional(schema: Schema) -> OneOf:  # noqa: N802 - reads as a type, like typing.Optional
    """``schema`` or ``null``."""
    return OneOf((schema, Null()))


def list_of(items: Any, kind: type, plural: str) -> list:
    """``items`` as a non-empty list of ``kind`` instances, or an InvalidInputError naming the first misfit.

    ``plural`` names the items in the messages (``"voxel grids"``).
    """
    if isinstance(items, kind):
        raise InvalidInputError(f"give a list of {plural}, not a single {kind.__name__}")
    items = list(items)
    if not items:
        raise InvalidInputError(f"no {plural} given")
    for i, item in enumerate(items):
        if not isinstance(item, kind):
            raise InvalidInputError(f"item {i} is {type(item).__name__}, expected {kind.__name__}")
    return items
