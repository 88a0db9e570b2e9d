"""Ray-cast capture: determinism, points on the labelled surfaces, frames, casters, files."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from scenelabel.errors import InvalidInputError
from scenelabel.synth.capture import (
    capture,
    kinect_axial_sigma,
    look_at,
    make_caster,
    pixel_rays,
    write_capture,
)
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.scenes import LABELS, make_furniture_scene, make_tabletop_scene
from scenelabel.types import CameraIntrinsics

LIB = ModelLibrary.builtin()
SMALL = CameraIntrinsics(80, 60, 65.6, 65.6, 39.5, 29.5)  # the Kinect's field of view at 1/8 size
SCENE = make_tabletop_scene(LIB, np.random.default_rng(1))


def _surface_distance(scene, cloud, rng, per_instance=150):
    """Distance of sampled points to the surface of the object each is labelled with."""
    out = []
    for obj in scene.objects:
        idx = np.flatnonzero(cloud.fields["instance"] == obj.instance_id)
        if len(idx) == 0:
            continue
        idx = rng.choice(idx, min(per_instance, len(idx)), replace=False)
        _, dist, _ = trimesh.proximity.closest_point(obj.world_mesh(), cloud.xyz[idx].astype(np.float64))
        out.append(dist)
        assert (cloud.fields["label"][idx] == scene.label_of(obj)).all()
    return np.concatenate(out)


def test_same_seed_same_capture():
    a = capture(SCENE, intrinsics=SMALL, random_state=5)
    b = capture(SCENE, intrinsics=SMALL, random_state=5)
    np.testing.assert_array_equal(a.cloud.xyz, b.cloud.xyz)
    np.testing.assert_array_equal(a.cloud.rgb, b.cloud.rgb)
    np.testing.assert_array_equal(a.cloud.fields["label"], b.cloud.fields["label"])
    assert 3 <= len(a.view_origins) <= 8  # random view count
    c = capture(SCENE, intrinsics=SMALL, random_state=6, n_views=3)
    assert len(c.view_origins) == 3 and not np.array_equal(c.cloud.xyz[:100], a.cloud.xyz[:100])


def test_labelled_points_lie_on_their_object_within_noise():
    rng = np.random.default_rng(0)
    exact = capture(SCENE, intrinsics=SMALL, n_views=6, noise_sigma=0.0, random_state=1)
    assert {exact.cloud.fields["label"].dtype, exact.cloud.fields["instance"].dtype} == {np.dtype(np.int32)}
    assert len(np.unique(exact.cloud.fields["instance"])) >= 4  # the table and objects were seen
    assert _surface_distance(SCENE, exact.cloud, rng).max() < 1e-4
    noisy = capture(SCENE, intrinsics=SMALL, n_views=6, noise_sigma=0.002, random_state=1)
    dist = _surface_distance(SCENE, noisy.cloud, rng)
    assert dist.max() < 0.002 * 6 and np.median(dist) < 0.002 * 2
    assert np.median(dist) > 0.0003  # noise was really added
    for obj in SCENE.objects:
        mine = noisy.cloud.fields["instance"] == obj.instance_id
        assert (noisy.cloud.fields["label"][mine] == SCENE.label_of(obj)).all()
        rgb = noisy.cloud.rgb[mine]
        colours = {tuple(c) for c in np.asarray(obj.model.mesh.visual.face_colors)[:, :3]}
        assert all(tuple(c) in colours for c in rgb[:50])  # colours come from the object's faces


def test_normals_face_the_camera_and_frames_back_project():
    result = capture(SCENE, intrinsics=SMALL, n_views=1, noise_sigma=0.0, random_state=2, return_frames=True)
    cloud, (frame,) = result.cloud, result.frames
    np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-5)
    to_point = cloud.xyz - result.view_origins[0]
    assert (np.einsum("ij,ij->i", cloud.normals, to_point) <= 1e-6).all()
    assert frame.depth.shape == (60, 80) and frame.color.shape == (60, 80, 3)
    v, u = np.nonzero(frame.depth > 0)
    assert len(u) == len(cloud)
    z = frame.depth[v, u]
    cam = np.c_[(u - SMALL.cx) / SMALL.fx * z, (v - SMALL.cy) / SMALL.fy * z, z]
    world = cam @ frame.pose[:3, :3].T + frame.pose[:3, 3]
    np.testing.assert_allclose(world, cloud.xyz, atol=1e-4)


def test_stride_and_circle_trajectory():
    result = capture(SCENE, n_views=6, trajectory="circle", stride=8, random_state=3, return_frames=True)
    frame = result.frames[0]
    assert frame.depth.shape == (60, 80)
    assert frame.intrinsics.fx == pytest.approx(525 / 8) and frame.intrinsics.width == 80
    origins = result.view_origins
    focus = SCENE.focus
    radial = np.linalg.norm(origins[:, :2] - focus[:2], axis=1)
    assert np.ptp(radial) < 0.3 and np.ptp(origins[:, 2]) < 0.3  # one circle, one height
    bearings = np.sort(np.arctan2(origins[:, 1] - focus[1], origins[:, 0] - focus[0]))
    gaps = np.diff(np.r_[bearings, bearings[0] + 2 * np.pi])
    np.testing.assert_allclose(gaps, 2 * np.pi / 6, atol=0.3)
    assert (np.linalg.norm(origins - focus, axis=1) > 0.9).all()


def test_depth_dependent_noise():
    np.testing.assert_allclose(kinect_axial_sigma(np.array([0.4, 3.0])), [0.0012, 0.0012 + 0.0019 * 2.6**2])
    rng = np.random.default_rng(0)
    noisy = capture(SCENE, intrinsics=SMALL, n_views=4, depth_noise=True, random_state=4)
    dist = _surface_distance(SCENE, noisy.cloud, rng)
    assert 0.0005 < np.median(dist) < 0.02


def test_furniture_capture_sees_the_furniture():
    scene = make_furniture_scene(LIB, np.random.default_rng(0))
    result = capture(scene, intrinsics=SMALL, n_views=8, random_state=0)
    seen = set(np.unique(result.cloud.fields["label"]).tolist())
    wanted = {scene.label_of(o) for o in scene.objects} - {0}
    assert wanted <= seen


def test_embree_and_trimesh_casters_agree():
    obj = SCENE.objects[1]
    mesh = obj.world_mesh()
    directions, _ = pixel_rays(CameraIntrinsics(16, 12, 40.0, 40.0, 7.5, 5.5))
    pose = look_at(obj.center + [0.4, -0.3, 0.3], obj.center)
    rays = directions @ pose[:3, :3].T
    origins = np.broadcast_to(pose[:3, 3], rays.shape).copy()
    tri_e, t_e = make_caster(mesh, "embree")(origins, rays)
    tri_t, t_t = make_caster(mesh, "trimesh")(origins, rays)
    hit = tri_e >= 0
    assert 0.2 < hit.mean() < 1.0
    np.testing.assert_array_equal(hit, tri_t >= 0)
    np.testing.assert_allclose(t_e[hit], t_t[hit], rtol=1e-4)
    with pytest.raises(InvalidInputError, match="caster"):
        make_caster(mesh, "optix")


def test_look_at_and_bad_arguments():
    pose = look_at([2.0, 0.0, 1.0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(pose[:3, 2], [-1, 0, 0])  # looks along +z of the camera
    np.testing.assert_allclose(pose[:3, 1], [0, 0, -1])  # image y points down
    with pytest.raises(InvalidInputError):
        capture(SCENE, intrinsics=SMALL, n_views=0)
    with pytest.raises(InvalidInputError, match="trajectory"):
        capture(SCENE, intrinsics=SMALL, trajectory="spiral")
    with pytest.raises(InvalidInputError, match="stride"):
        capture(SCENE, intrinsics=SMALL, stride=0)


def test_write_capture_round_trips(tmp_path):
    from scenelabel.io.ply import read_ply
    from scenelabel.io.rgbd import read_depth, read_intrinsics, read_trajectory

    result = capture(SCENE, intrinsics=SMALL, n_views=3, random_state=0, return_frames=True)
    folder = write_capture(result, tmp_path / "scene", LABELS)
    cloud = read_ply(folder / "cloud.ply")
    assert len(cloud) == len(result.cloud)
    np.testing.assert_array_equal(cloud.fields["label"], result.cloud.fields["label"])
    np.testing.assert_array_equal(cloud.fields["instance"], result.cloud.fields["instance"])
    assert read_intrinsics(folder / "intrinsics.json") == SMALL
    poses = read_trajectory(folder / "trajectory.log")
    np.testing.assert_allclose(np.array(poses), result.poses, atol=1e-6)
    depth = read_depth(folder / "depth" / "000001.png")
    np.testing.assert_allclose(depth, result.frames[1].depth, atol=6e-4)
    assert sorted(p.name for p in (folder / "color").iterdir()) == ["000000.png", "000001.png", "000002.png"]


def test_region_casts_fewer_rays_and_keeps_the_points_inside():
    obj = SCENE.objects[2]
    region = np.array([obj.center - 0.1, obj.center + 0.1])
    full = capture(SCENE, intrinsics=SMALL, n_views=4, noise_sigma=0.0, random_state=8, stride=1)
    part = capture(SCENE, intrinsics=SMALL, n_views=4, noise_sigma=0.0, random_state=8, region=region)
    assert len(part.cloud) < len(full.cloud) / 3

    def inside(cloud):
        keep = ((cloud.xyz >= region[0]) & (cloud.xyz <= region[1])).all(axis=1)
        return np.unique(np.round(cloud.xyz[keep], 6), axis=0)

    assert len(inside(full.cloud)) > 20
    np.testing.assert_array_equal(inside(full.cloud), inside(part.cloud))


def test_missing_embree_falls_back_with_a_warning(monkeypatch):
    import scenelabel.synth.capture as capture_module

    monkeypatch.setattr(capture_module, "embree_available", lambda: False)
    obj = SCENE.objects[1]
    with pytest.warns(UserWarning, match="embreex"):
        cast = capture_module.make_caster(obj.world_mesh())
    above = obj.center + [0.0, 0.0, 1.0]
    tri, t = cast(np.array([above, above + [5.0, 0.0, 0.0]]), np.array([[0.0, 0.0, -1.0]] * 2))
    assert tri[0] >= 0 and tri[1] == -1
    assert 1.0 - obj.size[2] / 2 - 1e-6 <= t[0] <= 1.0 + obj.size[2] / 2 + 1e-6
