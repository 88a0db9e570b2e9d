"""Class windows on blobs, with a stand-in model whose every window answers 0.1: when the centred
window counts among the sliding ones, and when a window is not needed (far too small or low,
under something much taller)."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.scene.blob_windows import BlobWindows
from scenelabel.types import PointCloud


class _FlatModel:
    """Stands in for a SceneModel in `BlobWindows`: every window's response is 0.1."""

    resolution = 8
    voxel_attributes = ("occupancy",)
    window_sizes = {"can": np.array([0.1, 0.1, 0.12]), "stool": np.array([0.6, 0.6, 0.5])}
    object_lengths = {"can": 0.06, "stool": 0.4}
    groups = {"can": "tabletop", "stool": "furniture"}

    def features(self, grids):
        return np.zeros((len(grids), 1))

    def class_probability(self, name, *, features):
        return np.full(len(features), 0.1)


def test_the_centred_window_counts_where_a_blob_may_be_one_object():
    rng = np.random.default_rng(0)
    voxel_xy = np.zeros((1, 2))
    for radius, height, expected in ((0.055, 0.1, 0.9), (0.07, 0.1, 0.1), (0.055, 0.17, 0.1)):
        # A can's blob 10 % wider than its window (noise, flying points) keeps the centred
        # window's response (0.9; every sliding window's is 0.1); one 40 % wider may hold two
        # cans, and one as wide but 40 % higher than the window is no one can: only the sliding
        # windows count.
        angle = rng.uniform(0, 2 * np.pi, 400)
        xyz = np.c_[radius * np.cos(angle), radius * np.sin(angle), rng.uniform(0, height, 400)]
        windows = BlobWindows(_FlatModel(), PointCloud(xyz), ["can"])
        assert windows.slide(xyz, voxel_xy, 0.0, centred={"can": 0.9})["can"][0] == pytest.approx(expected)


def test_a_blob_much_shorter_than_the_class_s_smaller_objects_is_none_of_them():
    rng = np.random.default_rng(0)
    for length, flying, expected in ((0.4, 0, 0.1), (0.27, 0, 0.1), (0.2, 0, 0.0), (0.2, 3, 0.0)):
        # The model's stools are 40 cm long at the least: a blob of that length or a part of
        # one gets the window's response (0.1); a blob half as long, as high, is no stool, and a
        # few flying points 60 cm off it do not make it longer.
        xyz = np.c_[rng.uniform(-length / 2, length / 2, 400), rng.uniform(-0.05, 0.05, 400), rng.uniform(0, 0.45, 400)]
        xyz[:flying, 0] = 0.6
        windows = BlobWindows(_FlatModel(), PointCloud(xyz), ["stool", "can"])
        assert windows.probabilities(xyz, 0.0, classes=["stool"])["stool"] == pytest.approx(expected)
    # Tabletop objects are cut apart by their points (a box's face alone): no bound for them.
    can_face = np.c_[rng.uniform(-0.01, 0.01, 400), rng.uniform(-0.005, 0.005, 400), rng.uniform(0, 0.12, 400)]
    windows = BlobWindows(_FlatModel(), PointCloud(can_face), ["can"])
    assert windows.probabilities(can_face, 0.0)["can"] == pytest.approx(0.1)


def test_a_blob_on_the_ground_much_lower_than_the_class_s_window_is_none_of_its_objects():
    rng = np.random.default_rng(1)
    for width, height, expected in ((0.4, 0.04, 0.0), (1.5, 0.04, 0.0), (0.4, 0.3, 0.1)):
        # A bump of the floor's noise 4 cm high, however wide, is no stool (its window is 50 cm
        # high), where a stool's seat seen alone is, centred or slid over.
        xyz = np.c_[rng.uniform(-width / 2, width / 2, (800, 2)), rng.uniform(height - 0.02, height, 800)]
        windows = BlobWindows(_FlatModel(), PointCloud(xyz), ["stool"])
        centred = windows.probabilities(xyz, 0.0)
        assert centred["stool"] == pytest.approx(expected)
        slid = windows.slide(xyz, xyz[:, :2], 0.0, centred=centred)
        assert ("stool" in slid) == (width > 0.6 and expected > 0)


def test_a_sliding_window_under_something_much_taller_than_the_class_does_not_count():
    rng = np.random.default_rng(0)
    # Three can windows long: a can-high slab, then a wall three can heights high. The windows
    # over the wall see only its bottom and count as 0; those over the slab keep their 0.1.
    x = rng.uniform(0, 0.3, 2000)
    xyz = np.c_[x, rng.uniform(-0.03, 0.03, 2000), rng.uniform(0, np.where(x < 0.15, 0.1, 0.4))]
    windows = BlobWindows(_FlatModel(), PointCloud(xyz), ["can"])
    p = windows.slide(xyz, np.array([[0.01, 0.0], [0.29, 0.0]]), 0.0, centred={"can": 0.9})["can"]
    np.testing.assert_allclose(p, [0.1, 0.0])


def test_the_centred_window_on_something_much_taller_than_the_class_does_not_count():
    rng = np.random.default_rng(0)
    for tall_share, expected in ((0.0, 0.1), (0.1, 0.1), (0.6, 0.0)):
        # A stool's footprint with a share of its points up to three stool windows high: a few
        # (a lamp's stem beside it, flying points) leave the window's response (0.1); a
        # bookshelf, most of it above the window, is no stool.
        n_tall = int(400 * tall_share)
        z = np.r_[rng.uniform(0, 0.45, 400 - n_tall), rng.uniform(0.6, 1.5, n_tall)]
        xyz = np.c_[rng.uniform(-0.2, 0.2, 400), rng.uniform(-0.15, 0.15, 400), z]
        windows = BlobWindows(_FlatModel(), PointCloud(xyz), ["stool"])
        assert windows.probabilities(xyz, 0.0)["stool"] == pytest.approx(expected)
