"""Points at the foot of what stands on a support go with it, not with the support."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.scene.contacts import MIN_LIFT, MIN_MARGIN, Contacts, find_contacts, surface_margin

SUPPORT, CAN, BACKGROUND = 9, 5, 0


def _plane_and_can(rng, sigma=0.002, height=0.7):
    """A table top at ``height`` with a 12 cm can standing on it, both with Gaussian height noise."""
    g = np.arange(-0.3, 0.3, 0.01)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    plane = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, height)]
    plane = plane[np.hypot(plane[:, 0], plane[:, 1]) > 0.04]  # the can hides the top under it
    a, h = np.meshgrid(np.linspace(0, 2 * np.pi, 60, endpoint=False), np.arange(0, 0.12, 0.004), indexing="ij")
    can = np.c_[0.035 * np.cos(a.ravel()), 0.035 * np.sin(a.ravel()), height + h.ravel()]
    xyz = np.concatenate([plane, can])
    xyz[:, 2] += rng.normal(0, sigma, len(xyz))
    is_can = np.r_[np.zeros(len(plane), bool), np.ones(len(can), bool)]
    return xyz, is_can


def test_the_foot_of_a_can_goes_with_the_can_and_the_top_stays_the_table():
    rng = np.random.default_rng(0)
    xyz, is_can = _plane_and_can(rng)
    # The support's voxels: everything within 2 cm of the top, the can's foot included.
    low = xyz[:, 2] < 0.72
    labels = np.where(low, SUPPORT, CAN)
    contacts = find_contacts(xyz, np.flatnonzero(low), np.flatnonzero(~low), 0.7, tolerance=0.02, reach=0.04)
    out = contacts.apply(labels, BACKGROUND)
    foot = is_can & low
    raised_foot = foot & (xyz[:, 2] > 0.7 + 0.01)
    assert (out[raised_foot] == CAN).all()
    assert (out[foot] == CAN).mean() > 0.6
    # Of the table's own points, only noise outliers next to the can may move.
    assert (out[~is_can] == CAN).mean() < 0.005
    # Above the support nothing changes.
    np.testing.assert_array_equal(out[~low], labels[~low])


def _plane_and_bowl(rng, sigma=0.002, height=0.7):
    """A table top with a bowl on it (radius 4 cm at its foot widening to 7 cm at its 6 cm rim),
    the top seen from 7.5 cm of the bowl's axis outwards."""
    g = np.arange(-0.3, 0.3, 0.005)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    plane = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, height)]
    plane = plane[np.hypot(plane[:, 0], plane[:, 1]) > 0.075]
    a, h = np.meshgrid(np.linspace(0, 2 * np.pi, 90, endpoint=False), np.arange(0, 0.06, 0.002), indexing="ij")
    r = 0.04 + 0.5 * h.ravel()
    bowl = np.c_[r * np.cos(a.ravel()), r * np.sin(a.ravel()), height + h.ravel()]
    xyz = np.concatenate([plane, bowl])
    xyz[:, 2] += rng.normal(0, sigma, len(xyz))
    return xyz, np.r_[np.zeros(len(plane), bool), np.ones(len(bowl), bool)]


def test_a_foot_inside_the_noise_goes_with_what_stands_there_and_the_top_around_it_stays():
    xyz, is_bowl = _plane_and_bowl(np.random.default_rng(4))
    low = xyz[:, 2] < 0.72
    labels = np.where(low, SUPPORT, CAN)
    contacts = find_contacts(xyz, np.flatnonzero(low), np.flatnonzero(~low), 0.7, tolerance=0.02, reach=0.04)
    out = contacts.apply(labels, BACKGROUND)
    margin = surface_margin(xyz[low & ~is_bowl, 2] - 0.7, 0.02)
    dz = xyz[:, 2] - 0.7
    in_noise = is_bowl & (dz > MIN_LIFT) & (dz <= margin)
    assert in_noise.sum() > 100
    # Within the top's noise, the bowl's foot is told from the top by its outline alone.
    assert (out[in_noise] == CAN).mean() > 0.9
    assert (out[~is_bowl] == SUPPORT).all()
    # The lowest millimetres stay the support's, whatever stands there.
    assert (out[is_bowl & (dz <= MIN_LIFT)] == SUPPORT).all()


def test_a_foot_whose_object_was_taken_away_stays_on_the_support():
    xyz, is_can = _plane_and_can(np.random.default_rng(1))
    low = xyz[:, 2] < 0.72
    contacts = find_contacts(xyz, np.flatnonzero(low), np.flatnonzero(~low), 0.7, tolerance=0.02, reach=0.04)
    assert len(contacts.points) > 0
    labels = np.where(low, SUPPORT, BACKGROUND)  # the MRF called the can background
    np.testing.assert_array_equal(contacts.apply(labels, BACKGROUND), labels)


@pytest.mark.parametrize(
    "sigma, expected",
    [(0.0005, MIN_MARGIN), (0.004, 0.012), (0.05, 0.02)],
)
def test_the_margin_is_three_robust_sigmas_of_the_surface_within_bounds(sigma, expected):
    heights = np.random.default_rng(2).normal(0, sigma, 20_000)
    assert surface_margin(heights, 0.02) == pytest.approx(expected, rel=0.1)


def test_no_standing_points_or_no_raised_points_give_no_contacts():
    xyz, _ = _plane_and_can(np.random.default_rng(3), sigma=0.0)
    flat = np.flatnonzero(xyz[:, 2] <= 0.7)
    assert len(find_contacts(xyz, flat, np.zeros(0, int), 0.7, tolerance=0.02, reach=0.04).points) == 0
    assert len(find_contacts(xyz, flat, np.flatnonzero(xyz[:, 2] > 0.7), 0.7, tolerance=0.02, reach=0.04).points) == 0


def test_contacts_join_and_reindex():
    a = Contacts(np.array([0, 1]), np.array([2, 2]))
    b = Contacts(np.array([3]), np.array([4]))
    joined = Contacts.join([a, b]).reindexed(np.array([10, 11, 12, 13, 14]))
    np.testing.assert_array_equal(joined.points, [10, 11, 13])
    np.testing.assert_array_equal(joined.above, [12, 12, 14])
    assert len(Contacts.join([]).points) == 0
