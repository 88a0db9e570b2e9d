import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.features.color import rgb_histogram


@pytest.mark.parametrize("bins", [4, 8, 16])
def test_histogram_sums_to_one_with_every_bin_started_at_one(bins):
    rgb = np.random.default_rng(0).integers(0, 256, size=(500, 3), dtype=np.uint8)
    h = rgb_histogram(rgb, bins=bins)
    assert h.shape == (bins**3,)
    assert h.sum() == pytest.approx(1.0)
    assert h.min() >= 1.0 / (500 + bins**3) - 1e-15
    if bins == 16:  # 4096 bins for 500 colours: some are empty and hold just their starting 1
        assert h.min() == pytest.approx(1.0 / (500 + bins**3))


def test_bin_placement():
    rgb = np.array([[0, 0, 0], [255, 255, 255], [64, 0, 255], [63, 128, 191]], dtype=np.uint8)
    h = rgb_histogram(rgb, bins=4) * (4 + 64)  # back to counts + 1
    expected = np.ones(64)
    for r, g, b in [(0, 0, 0), (3, 3, 3), (1, 0, 3), (0, 2, 2)]:
        expected[(r * 4 + g) * 4 + b] += 1
    np.testing.assert_allclose(h, expected)


def test_matches_histogramdd():
    rgb = np.random.default_rng(1).integers(0, 256, size=(2000, 3), dtype=np.uint8)
    counts, _ = np.histogramdd(rgb.astype(float), bins=(8, 8, 8), range=[(0, 256)] * 3)
    expected = (counts.ravel() + 1) / (counts.sum() + 512)
    np.testing.assert_allclose(rgb_histogram(rgb, bins=8), expected)


def test_bad_input():
    with pytest.raises(InvalidInputError):
        rgb_histogram(np.zeros((3, 4), dtype=np.uint8))
    with pytest.raises(InvalidInputError):
        rgb_histogram(np.full((3, 3), 300))
