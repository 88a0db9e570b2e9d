"""Argument types shared by several command modules."""

from __future__ import annotations

import argparse


def int_pair(text: str) -> tuple[int, int]:
    """``"150,1000"`` -> ``(150, 1000)``: a per-layer setting of HMP3D's two layers."""
    try:
        a, b = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two integers 'layer1,layer2' like 150,1000, got {text!r}") from None
    return a, b


def add_jobs(parser: argparse.ArgumentParser, what: str = "worker processes") -> None:
    """``-j/--jobs``, spelled the same on every command that has workers."""
    parser.add_argument("-j", "--jobs", type=int, default=1, metavar="N", help=f"{what} (default 1; -1 all cores)")


def add_scheduler(parser: argparse.ArgumentParser) -> None:
    """``--scheduler``: run the parallel work on a Dask cluster (the ``distributed`` extra)."""
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a dask.distributed scheduler (tcp://host:8786) to run the work on; needs "
        "pip install 'scenelabel[distributed]'",
    )
