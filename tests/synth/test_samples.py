"""Training windows: window sizes, positives contain their object, off-centre negatives, shards, resume, Dask."""

from __future__ import annotations

import numpy as np
import pytest

from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.geometry.windows import Box
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.samples import (
    ATTRIBUTES,
    OFF_CENTER_RANGE,
    POSITIVE_JITTER,
    _plan_windows,
    _ShardTask,
    capture_stride,
    generate_samples,
    load_samples,
    window_size,
)
from scenelabel.synth.scenes import make_tabletop_scene
from scenelabel.types import PointCloud

LIB = ModelLibrary.builtin()


def test_window_size_of_a_mug_is_the_papers_order_and_yaw_invariant():
    size = window_size("coffee_mug", LIB)
    assert size[0] == size[1]  # square footprint: the mug fits at any yaw
    assert 0.13 < size[0] < 0.19 and 0.09 < size[2] < 0.16  # paper: 16.2 x 16.8 x 14.4 cm
    typical = LIB.typical_size("coffee_mug")
    assert size[0] > np.hypot(typical[0], typical[1]) and size[2] > typical[2]
    assert window_size("sofa", LIB)[0] > 1.5
    assert window_size("coffee_table", LIB)[2] < window_size("table", LIB)[2]


def test_capture_stride_follows_the_voxel_size():
    mug = window_size("coffee_mug", LIB)
    assert capture_stride(mug, 80, "tabletop") == 1
    assert capture_stride(mug, 24, "tabletop") == 2
    assert capture_stride(window_size("sofa", LIB), 24, "furniture") > 8


def _task(name="coffee_mug"):
    return _ShardTask(name, 0, 1, {}, 16, tuple(window_size(name, LIB)), 1, 0, "scene", LIB, "unused")


def test_planned_windows_contain_their_object_and_off_centre_ones_are_off_centre():
    task = _task()
    size = np.asarray(task.size)
    rng = np.random.default_rng(0)
    kinds, shifted = set(), []
    for seed in range(6):
        scene = make_tabletop_scene(LIB, np.random.default_rng(seed), include=["coffee_mug", "coffee_mug"])
        mugs = [o for o in scene.objects if o.class_name == "coffee_mug"]
        plan = _plan_windows(scene, task, {"positive": 5, "other": 5, "off_center": 5, "background": 2}, rng)
        for what, center, obj, offset in plan:
            kinds.add(what)
            box = Box(center, size, rng.uniform(0, 2 * np.pi))
            if what == "positive":
                assert obj.class_name == "coffee_mug"
                horizontal = np.linalg.norm(center[:2] - obj.center[:2])
                assert horizontal <= POSITIVE_JITTER * size[0] + 1e-9
                vertices = obj.world_mesh().vertices
                assert box.contains(vertices).mean() > 0.97  # the window holds the mug at any yaw
            elif what == "off_center":
                for mug in mugs:  # far from every mug, not only the one it was drawn near
                    assert np.linalg.norm(center[:2] - mug.center[:2]) >= OFF_CENTER_RANGE[0] * size[0] - 1e-9
                assert OFF_CENTER_RANGE[0] <= offset <= OFF_CENTER_RANGE[1]
                assert np.linalg.norm(center[:2] - obj.center[:2]) <= OFF_CENTER_RANGE[1] * size[0] + 1e-9
            elif what == "other":
                assert obj.class_name != "coffee_mug" and obj.support == 1  # an object on the table, not the table
                # Standing on the object's support, over the object (off its centre for some).
                assert center[2] == pytest.approx(obj.pose[2, 3] + min(obj.size[2], size[2]) / 2)
                assert np.linalg.norm(center[:2] - obj.center[:2]) <= np.max(obj.size[:2]) / 2 + 1e-9
                shifted.append(bool(np.linalg.norm(center[:2] - obj.center[:2]) > 1e-9))
            else:
                assert obj is None
    assert kinds == {"positive", "other", "off_center", "background"}
    assert 0 < sum(shifted) < len(shifted)  # some other-object windows on the centre, some anywhere over it


def _arrays(samples):
    return [(g.coords, g.attributes["rgb"]) for g in samples.grids]


def test_generate_and_load_samples(tmp_path):
    manifest = generate_samples(["coffee_mug"], 4, tmp_path, library=LIB, resolution=16, shard_size=3, seed=1)
    info = manifest["classes"]["coffee_mug"]
    assert info["positives"] == 4 and info["negatives"] == 4 and len(info["shards"]) == 3
    assert info["grid_shape"][0] == 16 and manifest["resolution"] == 16 and manifest["seed"] == 1
    assert (tmp_path / "manifest.json").is_file()
    samples = load_samples(tmp_path, "coffee_mug")
    assert len(samples) == 8 and samples.targets.sum() == 4
    assert set(samples.classes) == {"coffee_mug"}
    assert (samples.source_class[samples.targets == 1] == "coffee_mug").all()
    assert not (samples.source_class[samples.targets == 0] == "coffee_mug").any()
    np.testing.assert_allclose(samples.window_size, info["window_size"])
    for grid in samples.grids:
        assert grid.shape == tuple(info["grid_shape"])
        assert set(grid.attributes) == set(ATTRIBUTES)
        assert len(grid) >= 8 and grid.coords.max() < 16 and grid.coords.min() >= 0
        assert grid.attributes["rgb"].dtype == np.float32
        norms = np.linalg.norm(grid.attributes["normal"], axis=1)
        unit = np.abs(norms - 1) < 2e-3  # float16 storage; 0 where opposite normals cancel (thin walls)
        assert (unit | (norms < 2e-3)).all() and unit.mean() > 0.9
    assert (samples.meta["coverage"][samples.targets == 1] >= 0.5).all()
    off = samples.source_class == "off_center"
    assert (samples.meta["offset"][off] >= OFF_CENTER_RANGE[0]).all()
    sub = samples.select(samples.targets == 1)
    assert len(sub) == 4 and (sub.targets == 1).all()


def test_resume_skips_complete_shards_and_remakes_missing_ones(tmp_path):
    generate_samples(["soda_can"], 3, tmp_path, library=LIB, resolution=12, shard_size=2)
    first = load_samples(tmp_path)
    shards = sorted((tmp_path / "soda_can").glob("shard-*.npz"))
    assert len(shards) == 3
    stamps = [p.stat().st_mtime_ns for p in shards]
    shards[1].unlink()
    generate_samples(["soda_can"], 3, tmp_path, library=LIB, resolution=12, shard_size=2)
    assert shards[0].stat().st_mtime_ns == stamps[0] and shards[2].stat().st_mtime_ns == stamps[2]
    again = load_samples(tmp_path)
    for (ca, ra), (cb, rb) in zip(_arrays(first), _arrays(again)):
        np.testing.assert_array_equal(ca, cb)
        np.testing.assert_array_equal(ra, rb)
    # another class into the same folder keeps the first in the manifest
    generate_samples(["bowl"], 1, tmp_path, library=LIB, resolution=12)
    assert set(load_samples(tmp_path).classes) == {"soda_can", "bowl"}
    with pytest.raises(InvalidInputError, match="window_sizes"):
        load_samples(tmp_path).window_size


def test_dask_cluster_gives_the_same_windows(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    generate_samples(["cap"], 2, tmp_path / "local", library=LIB, resolution=10, shard_size=2)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        generate_samples(
            ["cap"], 2, tmp_path / "dask", library=LIB, resolution=10, shard_size=2, scheduler=cluster.scheduler_address
        )
    local, remote = load_samples(tmp_path / "local"), load_samples(tmp_path / "dask")
    assert len(local) == len(remote) == 4
    for (ca, ra), (cb, rb) in zip(_arrays(local), _arrays(remote)):
        np.testing.assert_array_equal(ca, cb)
        np.testing.assert_array_equal(ra, rb)


def test_bad_inputs_and_damaged_files(tmp_path):
    with pytest.raises(InvalidInputError, match="unicorn"):
        generate_samples(["unicorn"], 1, tmp_path)
    with pytest.raises(InvalidInputError):
        generate_samples(["bowl"], 0, tmp_path)
    with pytest.raises(InvalidInputError, match="resolution"):
        generate_samples(["bowl"], 1, tmp_path, resolution=0)
    with pytest.raises(FormatError, match="manifest"):
        load_samples(tmp_path)
    generate_samples(["bowl"], 1, tmp_path, library=LIB, resolution=8)
    with pytest.raises(InvalidInputError, match="sofa"):
        load_samples(tmp_path, "sofa")
    shard = next((tmp_path / "bowl").glob("*.npz"))
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.raises(FormatError, match=shard.name):
        load_samples(tmp_path)


def _floor_voxels(samples) -> np.ndarray:
    """Occupied voxels within a voxel of z = 0 (a furniture scene's floor) in each positive window."""
    counts = []
    for grid, target, center in zip(samples.grids, samples.targets, samples.meta["center"]):
        if target:
            z = center[2] + grid.origin[2] + (grid.coords[:, 2] + 0.5) * grid.voxel_size
            counts.append(int((np.abs(z) <= grid.voxel_size).sum()))
    return np.array(counts)


def test_furniture_windows_without_the_floor_see_the_feet_and_not_the_floor(tmp_path, monkeypatch):
    from scenelabel.synth import samples as module

    floor = {}
    for share in (0.0, 1.0):
        monkeypatch.setattr(module, "FLOORLESS_SHARE", share)
        out = tmp_path / f"share{share}"
        generate_samples(["chair"], 3, out, library=LIB, resolution=12, seed=2, negatives_per_positive=0.0)
        floor[share] = _floor_voxels(load_samples(out, "chair"))
    assert len(floor[0.0]) == len(floor[1.0]) == 3
    # With a floor the window's bottom is the floor around the chair; without it, the feet alone.
    assert floor[1.0].max() * 3 < floor[0.0].min()
    assert floor[1.0].min() > 0


def test_tabletop_windows_are_the_same_whatever_the_floorless_share(tmp_path, monkeypatch):
    from scenelabel.synth import samples as module

    made = []
    for share in (0.0, 1.0):
        monkeypatch.setattr(module, "FLOORLESS_SHARE", share)
        generate_samples(["soda_can"], 2, tmp_path / f"{share}", library=LIB, resolution=10, seed=2)
        made.append(_arrays(load_samples(tmp_path / f"{share}", "soda_can")))
    for (ca, ra), (cb, rb) in zip(*made, strict=True):
        np.testing.assert_array_equal(ca, cb)
        np.testing.assert_array_equal(ra, rb)


def test_other_object_negatives_leave_out_the_bottom_of_something_taller():
    from scenelabel.synth.models import make_model
    from scenelabel.synth.samples import _sees_only_bottom
    from scenelabel.synth.scenes import PlacedObject

    table = PlacedObject(make_model("table", np.random.default_rng(0)), "table", 3, np.eye(4))
    points = table.world_mesh().sample(4000)
    cloud = PointCloud(points, fields={"instance": np.full(len(points), 3, np.int32)})
    centre = np.r_[table.center[:2], 0.25]
    # A coffee table's window on a table sees its legs: never asked by the labeller, no negative.
    assert _sees_only_bottom(cloud, centre, window_size("coffee_table", LIB), table)
    # A chair's window is as high as the table: the table is a negative for it.
    assert not _sees_only_bottom(cloud, centre, window_size("chair", LIB), table)
