import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scenelabel.features.sift3d import (
    ORIENTATION_BINS,
    _normalise_clip,
    icosahedron_face_centres,
    segment_sift3d,
    sift3d_descriptors,
    voxel_image,
)


def test_eighty_nearly_equal_orientation_cells():
    assert ORIENTATION_BINS.shape == (80, 3)
    np.testing.assert_allclose(np.linalg.norm(ORIENTATION_BINS, axis=1), 1.0)
    assert icosahedron_face_centres(0).shape == (20, 3)
    v = np.random.default_rng(0).normal(size=(100000, 3))
    share = np.bincount(np.argmax(v @ ORIENTATION_BINS.T, axis=1), minlength=80) / 100000 * 80
    assert share.min() > 0.9 and share.max() < 1.1


def _ramp(direction, size=24):
    grid = np.stack(np.meshgrid(*[np.arange(size)] * 3, indexing="ij"), axis=-1).astype(float)
    return (grid @ direction).astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotated_gradient_moves_to_the_expected_bin(seed):
    start = ORIENTATION_BINS[7] + 0.05 * ORIENTATION_BINS[8]  # off-centre: no boundary ties
    start /= np.linalg.norm(start)
    turned = Rotation.random(random_state=seed).as_matrix() @ start
    keypoint = np.array([[12, 12, 12]])
    for direction in (start, turned):
        desc = sift3d_descriptors(_ramp(direction), keypoint)
        assert desc.shape == (1, 640)
        per_cube = desc.reshape(8, 80)
        expected = int(np.argmax(ORIENTATION_BINS @ direction))
        # every sub-cube puts all of its weight in the bin of the gradient's direction
        assert np.all(np.argmax(per_cube, axis=1) == expected)
        assert np.count_nonzero(per_cube) == 8
        assert np.linalg.norm(desc) == pytest.approx(1.0, abs=1e-5)
    assert np.argmax(ORIENTATION_BINS @ start) != np.argmax(ORIENTATION_BINS @ turned)


def test_clipping_at_0_2_then_renormalising():
    hist = np.zeros((2, 640))
    hist[0, :2] = [3.0, 4.0]  # unit: 0.6, 0.8 -> clipped 0.2, 0.2 -> renormalised 0.707 each
    np.testing.assert_allclose(_normalise_clip(hist, 0.2)[0, :2], [2**-0.5, 2**-0.5])
    assert _normalise_clip(hist, 0.2)[1].sum() == 0


def test_step_edge_votes_along_its_normal():
    image = np.zeros((20, 20, 20), np.float32)
    image[:, :, 10:] = 1.0
    desc = sift3d_descriptors(image, np.array([[10, 10, 10]]))[0]
    z_bin = int(np.argmax(ORIENTATION_BINS @ [0, 0, 1]))
    cubes = desc.reshape(8, 80)
    assert all(np.argmax(c) == z_bin for c in cubes if c.any()) and cubes.any()
    assert sift3d_descriptors(np.zeros((9, 9, 9)), np.array([[4, 4, 4]])).sum() == 0


def test_voxel_image_and_segment_descriptors():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (3000, 3)) * [1.0, 0.5, 0.2]
    rgb = np.zeros((3000, 3), np.uint8)  # black points are not blank
    image, occupied = voxel_image(pts, rgb, size=75)
    assert image.shape == (75, 75, 75) and occupied.any() and image.max() == 0
    assert occupied.any(axis=(1, 2)).sum() == 75  # the longest side spans the grid
    desc = segment_sift3d(pts, rng.integers(0, 256, (3000, 3)).astype(np.uint8), random_state=0)
    assert desc.shape == (40, 640) and desc.dtype == np.float32
    few = pts[:50]
    again = segment_sift3d(few, rgb[:50], random_state=0, n_keypoints=5000)
    assert len(again) == np.count_nonzero(voxel_image(few, rgb[:50])[1])  # capped at the occupied voxels
