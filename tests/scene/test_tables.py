"""Tables in a scene: their tops, what they hold up, and what stands on them."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.scene.pipeline import BlobResult, combine_probabilities
from scenelabel.scene.tables import held_up, surrounded, table_top
from scenelabel.types import LabelSet


def test_a_table_holding_recognised_objects_is_read_as_a_table():
    p, slid = held_up({"chair": 0.96, "coffee_table": 0.92}, {"chair": np.array([0.9, 0.97])}, ["coffee_table"])
    assert p == {"chair": 0.46, "coffee_table": 0.92}
    np.testing.assert_allclose(slid["chair"], [0.46, 0.46])
    labels = LabelSet.from_names(["chair", "coffee_table"])
    assert labels.names[int(np.argmax(combine_probabilities(p, labels)))] == "coffee_table"


def test_an_object_has_the_top_all_around_it_and_a_seat_back_does_not():
    g = np.arange(0.0, 0.6, 0.02)
    top = np.array([(x, y, 0.45) for x in g for y in g])
    mug = np.array([(x, y, 0.5) for x in (0.28, 0.3, 0.32) for y in (0.28, 0.3, 0.32)])
    back = np.array([(x, 0.58, z) for x in g for z in (0.5, 0.6, 0.7)])
    centres = np.concatenate([top, mug, back])
    surface = np.arange(len(top))
    blob = lambda rows: BlobResult(rows, "tabletop", {}, "coffee_mug", 0.45)  # noqa: E731
    assert surrounded(blob(len(top) + np.arange(len(mug))), centres, surface)
    assert not surrounded(blob(len(top) + len(mug) + np.arange(len(back))), centres, surface)


def testtable_top_is_the_highest_large_surface():
    rng = np.random.default_rng(0)
    up = np.tile([0.0, 0.0, 1.0], (400, 1))
    # A big top at 0.72 m, a bigger shelf at 0.3 m, a small box top at 0.9 m.
    z = np.r_[np.full(200, 0.72), np.full(180, 0.3), np.full(20, 0.9)]
    xyz = np.c_[rng.uniform(0, 1, (400, 2)), z + rng.normal(0, 0.002, 400)]
    height, lo, hi = table_top(xyz, up)
    assert height == pytest.approx(0.72, abs=0.005)
    assert (lo >= 0).all() and (hi <= 1).all()
    # One thin layer (a single histogram bin) works too; too few flat points give None.
    assert table_top(xyz[:30] * [1, 1, 0], up[:30])[0] == pytest.approx(0.0, abs=1e-9)
    assert table_top(xyz[:10], up[:10]) is None
