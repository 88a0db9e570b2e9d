"""Ray-cast capture speed: rays per second and seconds per 8-view 640 x 480 tabletop capture.

Casts the rays of one 8-view Kinect capture (8 x 640 x 480 = 2.46 M rays) of a procedural
tabletop scene through scenelabel's Embree caster (embreex called directly, float32), then the
same rays through trimesh's own Embree wrapper (``mesh.ray.intersects_first``) and a sample of
them through trimesh's pure-numpy ``ray_triangle`` intersector (and Open3D's RaycastingScene
when it is installed), and times the whole ``capture()`` (cast, noise, colours, normals,
labels, fusion), then with Kinect depth noise with and without the sensor artifacts
(``sensor_artifacts=True``: disparity levels, missing and flying pixels) to give what the
artifacts add. Medians of repeated runs; ratios against scenelabel's caster.

    python benchmarks/capture.py [--repeats 5] [--slow-rays 400] [--out benchmarks/results/capture.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import trimesh

from scenelabel.io.atomic import write_text_atomic
from scenelabel.synth.capture import capture, make_caster, pixel_rays, viewpoints
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.scenes import make_tabletop_scene
from scenelabel.types import CameraIntrinsics

REPO = Path(__file__).resolve().parents[1]
TARGET_RAYS_PER_S, TARGET_CAPTURE_S = 5e6, 1.0


def _median_time(func, repeats: int, cpu: dict | None = None, key: str = "") -> float:
    """Median wall seconds of ``func``; its median CPU seconds go to ``cpu[key]`` (steadier on a busy machine)."""
    walls, cpus = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        func()
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - start_cpu)
    if cpu is not None:
        cpu[key] = statistics.median(cpus)
    return statistics.median(walls)


def _open3d_caster(mesh):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32))

    def cast(origins, directions):
        rays = o3d.core.Tensor(np.hstack([origins, directions]).astype(np.float32))
        return scene.cast_rays(rays)["t_hit"].numpy()

    return cast


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--slow-rays", type=int, default=400, help="rays timed through trimesh's ray_triangle")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "capture.json")
    args = parser.parse_args()

    scene = make_tabletop_scene(ModelLibrary.builtin(), np.random.default_rng(args.seed))
    mesh = scene.mesh()
    rng = np.random.default_rng(args.seed)
    directions, _ = pixel_rays(CameraIntrinsics.kinect())
    poses = viewpoints(scene, 8, rng)
    world = np.concatenate([directions @ p[:3, :3].T for p in poses])
    origins = np.concatenate([np.broadcast_to(p[:3, 3], directions.shape) for p in poses])
    n = len(world)
    print(f"scene: {len(mesh.faces):,} faces; rays: {n:,} (8 views x 640 x 480); cores: {os.cpu_count()}")

    ours = make_caster(mesh, "embree")
    rows, cpu = {}, {}
    ours_name = "scenelabel (embreex, float32)"
    rows[ours_name] = n / _median_time(lambda: ours(origins, world), args.repeats, cpu, ours_name)
    cpu[ours_name] = n / cpu[ours_name]
    intersector = mesh.ray
    if type(intersector).__module__.endswith("ray_pyembree"):
        name = "trimesh mesh.ray (Embree wrapper)"
        rows[name] = n / _median_time(
            lambda: intersector.intersects_first(origins, world), max(1, args.repeats // 2), cpu, name
        )
        cpu[name] = n / cpu[name]
    pick = rng.choice(n, args.slow_rays, replace=False)
    slow = make_caster(mesh, "trimesh")
    name = "trimesh ray_triangle (no Embree)"
    rows[name] = args.slow_rays / _median_time(lambda: slow(origins[pick], world[pick]), 1, cpu, name)
    cpu[name] = args.slow_rays / cpu[name]
    try:
        o3d_cast = _open3d_caster(mesh)
    except ImportError:
        print("open3d not installed: RaycastingScene not compared")
    else:
        name = "Open3D RaycastingScene"
        rows[name] = n / _median_time(lambda: o3d_cast(origins, world), args.repeats, cpu, name)
        cpu[name] = n / cpu[name]

    base = rows[ours_name]
    print(f"\n{'ray caster':<36} {'rays/s (wall)':>14} {'rays/CPU-s':>11} {'vs scenelabel':>14} {'8 views (s)':>12}")
    for name, rate in rows.items():
        print(f"{name:<36} {rate:>14.3g} {cpu[name]:>11.3g} {rate / base:>13.4f}x {n / rate:>12.2f}")

    capture(scene, n_views=8, random_state=0)  # warm-up: first-touch allocations
    times = {}
    capture_s = _median_time(lambda: capture(scene, n_views=8, random_state=0), args.repeats, times, "cpu")
    points = len(capture(scene, n_views=8, random_state=0).cloud)
    print(
        f"\ncapture(): 8 views at 640 x 480, {points:,} points fused: median {capture_s:.3f} s wall, "
        f"{times['cpu']:.3f} CPU-s (target <= {TARGET_CAPTURE_S} s); ray casting alone {n / base:.3f} s"
    )
    print(
        f"scenelabel ray casting: {base / 1e6:.1f} M rays/s wall, {cpu[ours_name] / 1e6:.1f} M rays per CPU-second "
        f"(target >= {TARGET_RAYS_PER_S / 1e6:.0f} M rays/s; embreex traces on one thread)"
    )
    kinect, kinect_cpu = {}, {}
    for name, on in (("without_artifacts", False), ("with_sensor_artifacts", True)):
        kinect[name] = _median_time(
            lambda: capture(scene, n_views=8, random_state=0, depth_noise=True, sensor_artifacts=on),
            args.repeats,
            kinect_cpu,
            name,
        )
    added_cpu = kinect_cpu["with_sensor_artifacts"] - kinect_cpu["without_artifacts"]
    print(
        f"capture() with Kinect noise, without -> with sensor artifacts: {kinect['without_artifacts']:.3f} -> "
        f"{kinect['with_sensor_artifacts']:.3f} s wall, {kinect_cpu['without_artifacts']:.3f} -> "
        f"{kinect_cpu['with_sensor_artifacts']:.3f} CPU-s (+{added_cpu:.3f} CPU-s, "
        f"{100 * added_cpu / (n / cpu[ours_name]):.0f} % of the ray casting's)"
    )
    print(f"load average while running: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    result = {
        "benchmark": "capture",
        "rays": n,
        "faces": len(mesh.faces),
        "repeats": args.repeats,
        "rays_per_second": rows,
        "rays_per_cpu_second": cpu,
        "ratio_to_scenelabel": {k: v / base for k, v in rows.items()},
        "capture_seconds_8_views_640x480": capture_s,
        "capture_cpu_seconds": times["cpu"],
        "kinect_capture_seconds": kinect,
        "kinect_capture_cpu_seconds": kinect_cpu,
        "points": points,
        "load_average": os.getloadavg()[0],
        "targets": {"rays_per_second": TARGET_RAYS_PER_S, "capture_seconds": TARGET_CAPTURE_S},
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(), "trimesh": trimesh.__version__},
    }
    write_text_atomic(args.out, json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
