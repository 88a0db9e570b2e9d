"""Kinect sensor artifacts of ``capture(sensor_artifacts=True)``: disparity levels, grazing and
edge dropouts, flying pixels, and frames that still match the cloud."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy import ndimage

import scenelabel.synth.capture as capture_module
from scenelabel.synth.capture import DISPARITY_STEP, capture, look_at, quantise_disparity, viewpoints
from scenelabel.synth.models import ModelLibrary, ObjectModel
from scenelabel.synth.scenes import LABELS, PlacedObject, VirtualScene, make_tabletop_scene
from scenelabel.types import CameraIntrinsics

SMALL = CameraIntrinsics(80, 60, 65.6, 65.6, 39.5, 29.5)  # the Kinect's field of view at 1/8 size
SCENE = make_tabletop_scene(ModelLibrary.builtin(), np.random.default_rng(1))
EYE = np.array([0.0, 0.0, 1.0])
POSE = look_at(EYE, EYE + [0.0, 3.0, 0.0])  # looks along +y
CROSS = ndimage.generate_binary_structure(2, 1)


def _slab(extents, yaw=0.0, at=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    """A box of ``extents`` turned by ``yaw`` (radians) about +z and centred at ``at``."""
    slab = trimesh.creation.box(extents=extents)
    slab.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    slab.apply_translation(at)
    return slab


def _frame(scene, monkeypatch, **options):
    """The one frame of ``scene`` seen from :data:`POSE`, with Kinect noise."""
    monkeypatch.setattr(capture_module, "viewpoints", lambda *args, **kwargs: POSE[None])
    shot = capture(scene, intrinsics=SMALL, depth_noise=True, random_state=3, return_frames=True, **options)
    return shot.frames[0]


def _levels_offset(depth):
    """How far each depth's inverse lies from the nearest disparity level, in levels."""
    levels = 1 / (depth.astype(np.float64) * DISPARITY_STEP)
    return np.abs(levels - np.round(levels))


def test_quantised_depths_lie_on_the_disparity_levels():
    steps = np.diff(np.unique(quantise_disparity(np.linspace(0.99, 1.01, 500))))
    np.testing.assert_allclose(steps, 0.0028, rtol=0.02)  # 2.8 mm at 1 m
    steps = np.diff(np.unique(quantise_disparity(np.linspace(4.9, 5.1, 500))))
    np.testing.assert_allclose(steps, 0.07, rtol=0.03)  # 7 cm at 5 m
    on, off = (
        capture(
            SCENE,
            intrinsics=SMALL,
            n_views=2,
            depth_noise=True,
            random_state=1,
            sensor_artifacts=flag,
            return_frames=True,
        )
        for flag in (True, False)
    )
    for frame in on.frames:
        assert _levels_offset(frame.depth[frame.depth > 0]).max() < 1e-3
    assert np.median(_levels_offset(off.frames[0].depth[off.frames[0].depth > 0])) > 0.1  # noise alone is off them


def test_box_in_front_of_a_wall_loses_and_mixes_pixels_on_its_silhouette_only(monkeypatch):
    wall = _slab((6.0, 0.1, 4.0), at=(0.0, 3.05, 1.0))  # front face 3 m away, fills the view
    box = ObjectModel("cereal_box", _slab((0.4, 0.4, 0.4), at=(0.0, 0.0, 0.2)), "test")
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 1.5, 0.8]  # front face 1.3 m away, the camera's height in its middle
    scene = VirtualScene("furniture", [PlacedObject(box, "cereal_box", 1, pose)], LABELS, [wall])
    off, on = _frame(scene, monkeypatch), _frame(scene, monkeypatch, sensor_artifacts=True)
    seen = off.fields["instance"] == 1
    assert (off.depth > 0).all() and 200 < seen.sum() < 800
    outside = ndimage.binary_dilation(seen, CROSS) & ~seen  # the wall pixels beside the box
    rim = seen & ~ndimage.binary_erosion(seen, CROSS)  # the box pixels beside the wall
    missing = on.depth == 0
    assert missing.sum() >= 10 and not (missing & ~outside).any()
    assert (on.fields["label"][missing] == 0).all() and (on.fields["instance"][missing] == 0).all()
    mixed = (on.depth > 1.3 + 0.1) & (on.depth < 3.0 - 0.2)
    assert mixed.sum() >= 5 and not (mixed & ~rim).any()
    assert (on.fields["instance"][mixed] == 1).all()  # the nearer surface's
    # Elsewhere each depth is the same noisy depth, only quantised.
    rest = ~(outside | rim)
    np.testing.assert_allclose(on.depth[rest], quantise_disparity(off.depth[rest]), rtol=1e-5)
    assert (on.fields["instance"] == off.fields["instance"])[~missing].all()


def test_grazing_surfaces_lose_points_and_frontal_ones_do_not(monkeypatch):
    frontal = VirtualScene("furniture", [], LABELS, [_slab((6.0, 0.1, 4.0), at=(0.0, 3.05, 1.0))])
    on = _frame(frontal, monkeypatch, sensor_artifacts=True)
    assert (on.depth > 0).all()
    # A wall 0.5 m away whose normal is 70 degrees off the view direction: rays meet it at
    # 40 degrees on the left of the image, more and more obliquely toward its vanishing line.
    yaw = np.radians(70)
    normal = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    slanted = VirtualScene("furniture", [], LABELS, [_slab((40.0, 0.02, 12.0), yaw, EYE + 0.51 * normal)])
    off, on = _frame(slanted, monkeypatch), _frame(slanted, monkeypatch, sensor_artifacts=True)
    v, u = np.mgrid[: SMALL.height, : SMALL.width]
    rays = np.stack([(u - SMALL.cx) / SMALL.fx, (v - SMALL.cy) / SMALL.fy, np.ones(u.shape)], -1) @ POSE[:3, :3].T
    incidence = np.degrees(np.arccos(np.abs(rays @ normal) / np.linalg.norm(rays, axis=-1)))
    hit = off.depth > 0
    lost = hit & (on.depth == 0)

    def lost_share(lo, hi):
        band = hit & (incidence >= lo) & (incidence < hi)
        assert band.sum() >= 40
        return lost[band].mean()

    assert lost_share(0, 72) == 0
    assert 0.02 < lost_share(75, 80) < 0.4
    assert lost_share(84, 90) > 0.5


@pytest.mark.parametrize("options", [{}, {"sensor_artifacts": False}])
def test_artifacts_off_is_the_capture_without_them(options):
    for noise in ({"depth_noise": True}, {"noise_sigma": 0.003}):
        a = capture(SCENE, intrinsics=SMALL, n_views=3, random_state=9, return_frames=True, **noise)
        b = capture(SCENE, intrinsics=SMALL, n_views=3, random_state=9, return_frames=True, **noise, **options)
        for name in ("xyz", "rgb", "normals"):
            np.testing.assert_array_equal(getattr(a.cloud, name), getattr(b.cloud, name))
        for name in ("label", "instance"):
            np.testing.assert_array_equal(a.cloud.fields[name], b.cloud.fields[name])
        for fa, fb in zip(a.frames, b.frames, strict=True):
            np.testing.assert_array_equal(fa.depth, fb.depth)
            np.testing.assert_array_equal(fa.color, fb.color)
            for name in ("label", "instance"):
                np.testing.assert_array_equal(fa.fields[name], fb.fields[name])
    on = capture(SCENE, intrinsics=SMALL, n_views=3, random_state=9, depth_noise=True, sensor_artifacts=True)
    assert len(on.cloud) < len(a.cloud)


@pytest.mark.parametrize("depth_noise", [True, False])
def test_artifacts_off_draws_the_viewpoints_then_one_noise_per_hit(depth_noise):
    rng = np.random.default_rng(4)
    shot = capture(SCENE, intrinsics=SMALL, n_views=2, depth_noise=depth_noise, random_state=rng, return_frames=True)
    replay = np.random.default_rng(4)
    viewpoints(SCENE, 2, replay)
    for frame in shot.frames:
        hits = int((frame.depth > 0).sum())
        replay.standard_normal(hits if depth_noise else (hits, 3), dtype=np.float32)
    assert rng.random() == replay.random()  # the caller's stream goes on where it did


@pytest.mark.parametrize("noise", [{"depth_noise": True}, {"noise_sigma": 0.0}])
def test_frames_hold_exactly_the_points_of_the_cloud(noise):
    result = capture(
        SCENE, intrinsics=SMALL, n_views=3, random_state=2, sensor_artifacts=True, return_frames=True, **noise
    )
    start = 0
    for frame in result.frames:
        v, u = np.nonzero(frame.depth > 0)  # row-major, the order of the view's points
        view = slice(start, start + len(u))
        start += len(u)
        z = frame.depth[v, u]
        cam = np.c_[(u - SMALL.cx) / SMALL.fx * z, (v - SMALL.cy) / SMALL.fy * z, z]
        np.testing.assert_allclose(cam @ frame.pose[:3, :3].T + frame.pose[:3, 3], result.cloud.xyz[view], atol=1e-4)
        np.testing.assert_array_equal(frame.color[v, u], result.cloud.rgb[view])
        for name in ("label", "instance"):
            np.testing.assert_array_equal(frame.fields[name][v, u], result.cloud.fields[name][view])
            assert (frame.fields[name][frame.depth == 0] == 0).all()
    assert start == len(result.cloud)
