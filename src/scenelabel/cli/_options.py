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
