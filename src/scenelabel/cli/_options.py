"""Argument types and options shared by several command modules."""

from __future__ import annotations

import argparse
import importlib
import inspect
from typing import Any, Callable


def int_pair(text: str) -> tuple[int, int]:
    """``"3,4"`` -> ``(3, 4)``: a setting with two parts (HMP3D's two layers, the table-top and
    furniture scene counts); the option's help says which part is which."""
    try:
        a, b = (int(v) for v in text.split(","))
    except ValueError:
        message = f"expected two integers joined by a comma (like 20,20), got {text!r}"
        raise argparse.ArgumentTypeError(message) from None
    return a, b


def attribute_sets(text: str) -> tuple[tuple[str, ...], ...]:
    """``"normal,gray+rgb"`` -> ``(("normal",), ("gray", "rgb"))``: HMP3D's voxel attribute sets,
    each coded with its own dictionaries (``+`` joins attributes into one set)."""
    sets = tuple(tuple(name.strip() for name in group.split("+")) for group in text.split(","))
    if any(not name for group in sets for name in group):
        raise argparse.ArgumentTypeError(f"expected attribute sets like normal,gray or normal,gray+rgb, got {text!r}")
    return sets


def add_jobs(
    parser: argparse.ArgumentParser,
    what: str = "worker processes",
    *,
    default: int | None = 1,
    default_help: str = "default 1",
) -> None:
    """``-j/--jobs``, spelled the same on every command that has workers."""
    parser.add_argument(
        "-j", "--jobs", type=int, default=default, metavar="N", help=f"{what} ({default_help}; -1 all cores)"
    )


def add_scheduler(parser: argparse.ArgumentParser) -> None:
    """``--scheduler``: run the parallel work on a Dask cluster (the ``distributed`` extra)."""
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a dask.distributed scheduler (tcp://host:8786) to run the work on; needs "
        "pip install 'scenelabel[distributed]'",
    )


class _SignatureDefault:
    """The default of one parameter of a library callable, looked up when a help text shows it.

    Help is the only place the command line needs it, and importing the callable's module
    (HMP3D brings numba) at parser construction would slow every command's start-up.
    """

    def __init__(self, owner: str, parameter: str) -> None:
        self.owner = owner
        self.parameter = parameter

    def value(self) -> Any:
        module, name = self.owner.split(":")
        return inspect.signature(getattr(importlib.import_module(module), name)).parameters[self.parameter].default

    def __str__(self) -> str:
        value = self.value()
        if not isinstance(value, tuple):
            return str(value)
        # As the options spell them: HMP3D's attribute sets are a tuple of tuples.
        return ",".join("+".join(v) if isinstance(v, tuple) else str(v) for v in value)


class _LibraryDefaultOption(argparse.Action):
    """Stores the value like ``store``; keeps the library default for ``%(library_default)s`` in the help."""

    def __init__(self, option_strings, dest, *, owner: str, **kwargs) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.library_default = _SignatureDefault(owner, dest)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, values)


def add_library_option(
    parser: argparse.ArgumentParser,
    flag: str,
    parameter: str,
    owner: str,
    what: str,
    *,
    type: Callable[[str], Any] = int_pair,
    note: str = "",
) -> None:
    """An option for parameter ``parameter`` of ``owner`` (``"module:name"``), which defaults it.

    The option defaults to None, so that only what the user sets is passed on (see
    :func:`given`); its help shows the owner's default, read from the owner's signature.
    """
    parser.add_argument(
        flag,
        dest=parameter,
        metavar=flag.lstrip("-").upper().replace("-", "_"),
        type=type,
        default=None,
        action=_LibraryDefaultOption,
        owner=owner,
        help=f"{what} (default %(library_default)s{note})",
    )


def given(args: argparse.Namespace, *parameters: str) -> dict[str, Any]:
    """The ``parameters`` the command line set (not None): the others keep the library's defaults."""
    return {name: getattr(args, name) for name in parameters if getattr(args, name) is not None}
