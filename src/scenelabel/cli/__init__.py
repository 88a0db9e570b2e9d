"""The ``scenelabel`` command: parses arguments, calls the library, prints.

Each area of the toolkit has one module here with a ``register(commands, group)`` function
that adds its subcommands; ``group(name, help)`` returns the subparsers of a command group
(``bench``, ``synth``, ``segments``) shared by several modules. A handler returns the exit
code. A :class:`~scenelabel.errors.ScenelabelError` becomes one line on stderr and exit
code 2; no user mistake shows a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Callable, Sequence

from scenelabel import __version__
from scenelabel.errors import ScenelabelError
from scenelabel.progress import set_quiet

# One module per area; each registers its own subcommands.
COMMAND_MODULES = ("files", "shapes", "synth", "scene", "segments")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every area's subcommands registered."""
    parser = argparse.ArgumentParser(prog="scenelabel", description="Label 3D indoor scenes with learned features.")
    parser.add_argument("--version", action="version", version=f"scenelabel {__version__}")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    groups: dict[str, argparse._SubParsersAction] = {}

    def group(name: str, help: str) -> argparse._SubParsersAction:
        if name not in groups:
            sub = commands.add_parser(name, help=help, description=help)
            groups[name] = sub.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND", required=True)
        return groups[name]

    for name in COMMAND_MODULES:
        importlib.import_module(f"scenelabel.cli.{name}").register(commands, group)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 2 a user's error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    set_quiet(args.quiet)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return int(handler(args) or 0)
    except ScenelabelError as exc:
        print(f"scenelabel: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("scenelabel: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
