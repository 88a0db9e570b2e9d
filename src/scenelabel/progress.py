"""Progress bars and stage lines: bars on for an interactive terminal, off with ``--quiet`` or in
pipes; stage lines (what a long command is doing now) on stderr unless ``--quiet``."""

from __future__ import annotations

import contextlib
import sys
from typing import Any, Iterable, Iterator, TypeVar

T = TypeVar("T")

_quiet = False
# Counters open now (see counter): the work they count shows no bars of its own.
_counters = 0


def set_quiet(quiet: bool) -> None:
    """Turn every progress bar of this process off (``True``) or back to automatic."""
    global _quiet
    _quiet = bool(quiet)


def quiet_requested() -> bool:
    """Whether ``--quiet`` was given (stage lines off too), as opposed to output merely piped."""
    return _quiet


def is_quiet() -> bool:
    """Whether progress output is suppressed (``--quiet`` given, or stderr is not a terminal)."""
    return _quiet or not sys.stderr.isatty()


def _bar(iterable: Iterable[T] | None, **options: Any):
    from tqdm.auto import tqdm  # here, not at the top: tqdm costs start-up time of every command

    return tqdm(iterable, disable=is_quiet() or _counters > 0, leave=False, file=sys.stderr, **options)


def progress(iterable: Iterable[T], *, total: int | None = None, desc: str | None = None) -> Iterable[T]:
    """Wrap ``iterable`` in a progress bar on stderr unless progress is quiet or a :func:`counter` is open."""
    return _bar(iterable, total=total, desc=desc)


@contextlib.contextmanager
def counter(total: int, *, desc: str, unit: str = "it") -> Iterator[Any]:
    """A progress bar of ``total`` ``unit`` advanced by hand (``bar.update(n)``), closed on exit.

    While it is open the bars of the work it counts (:func:`progress`) stay hidden, so that a
    pass made of many calls (HMP3D features a chunk of windows at a time) shows one bar.
    """
    global _counters
    bar = _bar(None, total=total, desc=desc, unit=unit)
    _counters += 1
    try:
        yield bar
    finally:
        _counters -= 1
        bar.close()


def stage(message: str) -> None:
    """Print one stage line on stderr unless ``--quiet`` was given (pipes and logs keep them)."""
    if not quiet_requested():
        print(message, file=sys.stderr)
