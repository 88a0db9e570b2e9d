"""Progress bars and stage lines: bars on for an interactive terminal, off with ``--quiet`` or in
pipes; stage lines (what a long command is doing now) on stderr unless ``--quiet``."""

from __future__ import annotations

import sys
from typing import Iterable, TypeVar

T = TypeVar("T")

_quiet = False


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


def progress(iterable: Iterable[T], *, total: int | None = None, desc: str | None = None) -> Iterable[T]:
    """Wrap ``iterable`` in a progress bar on stderr unless progress is quiet."""
    from tqdm.auto import tqdm  # here, not at the top: tqdm costs start-up time of every command

    return tqdm(iterable, total=total, desc=desc, disable=is_quiet(), leave=False, file=sys.stderr)


def stage(message: str) -> None:
    """Print one stage line on stderr unless ``--quiet`` was given (pipes and logs keep them)."""
    if not quiet_requested():
        print(message, file=sys.stderr)
