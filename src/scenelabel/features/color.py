"""RGB colour histograms of a segment (the segment paper, section 3.1)."""

from __future__ import annotations

import numpy as np

from scenelabel.errors import InvalidInputError


def rgb_histogram(rgb: np.ndarray, bins: int = 16) -> np.ndarray:
    """Joint RGB histogram with ``bins`` bins per channel, every bin started at 1, summing to 1.

    Parameters
    ----------
    rgb : ndarray, shape (N, 3), uint8 (or integers in [0, 255])
        The segment's colours.
    bins : int, default 16
        Bins per channel; the paper tries 4, 8 and 16 (64, 512 and 4096 features) and uses 16.
        Channel value v falls in bin ``v * bins // 256``, so the bins split [0, 255] evenly when
        ``bins`` divides 256.

    Returns
    -------
    ndarray, shape (bins**3,), float64
        Flattened with red slowest and blue fastest (index ``(r * bins + g) * bins + b``). Each
        bin holds ``(1 + count) / (N + bins**3)``: the paper starts every bin at 1 so that no bin
        is 0 (the chi-squared distance divides by sums of bins), then divides by the total.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 2 or rgb.shape[1] != 3:
        raise InvalidInputError(f"rgb must have shape (N, 3), got {rgb.shape}")
    if not 1 <= bins <= 256:
        raise InvalidInputError(f"bins must lie in [1, 256], got {bins}")
    if rgb.dtype != np.uint8:
        if rgb.size and (rgb.min() < 0 or rgb.max() > 255):
            raise InvalidInputError("rgb values must lie in [0, 255]")
        rgb = rgb.astype(np.uint8)
    q = (rgb.astype(np.int64) * bins) >> 8
    index = (q[:, 0] * bins + q[:, 1]) * bins + q[:, 2]
    counts = np.bincount(index, minlength=bins**3).astype(np.float64) + 1.0
    return counts / counts.sum()
