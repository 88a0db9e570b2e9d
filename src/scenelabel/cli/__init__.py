"""The ``scenelabel`` command: parses arguments, calls the library, prints.

Each area of the toolkit has one module here with a ``register(commands, group)`` function
that adds its subcommands; ``group(name)`` returns the subparsers of a command group
(``bench``, ``synth``, ``segments``: :data:`GROUPS`), which several modules may share. A handler returns the exit
code. A :class:`~scenelabel.errors.ScenelabelError` becomes one line on stderr and exit
code 2; no user mistake shows a traceback.

Start-up stays fast because only the modules that register the command being run are
imported (all of them for a top-level ``--help`` or an unknown command), and those modules
import the library inside their handlers.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import Callable, Sequence

from scenelabel import __version__
from scenelabel.errors import ScenelabelError
from scenelabel.progress import set_quiet

# Module -> the top-level commands it registers (a test checks this against the modules).
COMMAND_MODULES: dict[str, tuple[str, ...]] = {
    "files": ("info", "convert", "voxelize"),
    "shapes": ("bench",),
    "views": ("bench",),
    "synth": ("synth",),
    "scene": ("train", "label", "evaluate", "model", "demo", "bench"),
    "segments": ("segments",),
}
# Command groups and their help.
GROUPS: dict[str, str] = {
    "bench": "benchmarks that reproduce the papers' tables",
    "synth": "synthetic training data from CAD and procedural models",
    "segments": "segment classification (RGB, shape, context, SIFT bag-of-words)",
}
_HELP = ("-h", "--help")


def build_parser(modules: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser with the subcommands of the given command modules (all when None)."""
    parser = argparse.ArgumentParser(prog="scenelabel", description="Label 3D indoor scenes with learned features.")
    parser.add_argument("--version", action="version", version=f"scenelabel {__version__}")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars or stage lines")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    groups: dict[str, argparse._SubParsersAction] = {}

    def group(name: str) -> argparse._SubParsersAction:
        if name not in groups:
            sub = commands.add_parser(name, help=GROUPS[name], description=GROUPS[name])
            groups[name] = sub.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND", required=True)
        return groups[name]

    for name in COMMAND_MODULES if modules is None else modules:
        importlib.import_module(f"scenelabel.cli.{name}").register(commands, group)
    _quiet_everywhere(parser)
    return parser


def _quiet_everywhere(parser: argparse.ArgumentParser) -> None:
    """Let ``-q`` also follow the command name (SUPPRESS: an absent one keeps the top level's value)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                sub.add_argument(
                    "-q",
                    "--quiet",
                    action="store_true",
                    default=argparse.SUPPRESS,
                    help="no progress bars or stage lines",
                )
                _quiet_everywhere(sub)


def _modules_for(argv: Sequence[str]) -> list[str] | None:
    """The command modules ``argv`` needs: its command's; all (None) for a top-level help or an
    unknown command, so that argparse can list them; none without a command (``--version``)."""
    for arg in argv:
        if arg in _HELP:
            return None
        if not arg.startswith("-"):
            modules = [name for name, commands in COMMAND_MODULES.items() if arg in commands]
            return modules or None
    return []


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 2 a user's error)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(_modules_for(argv)).parse_args(argv)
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
    except BrokenPipeError:
        # The reader of a pipe (`| head`) stopped early: end quietly, as other Unix tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
