"""``scenelabel synth ...``: model galleries, virtual scenes and training windows."""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np

from scenelabel.cli._options import add_jobs, add_scheduler


def _add_library_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--models", metavar="DIR", help="a CAD folder (one sub-folder per class) added to the built-in models"
    )
    parser.add_argument("--unit-scale", type=float, default=1.0, help="metres per CAD file unit (default 1)")
    parser.add_argument("--up-axis", default="z", choices=("z", "y"), help="CAD files' up axis (default z)")
    parser.add_argument(
        "--strict-models", action="store_true", help="stop at a CAD file that does not load (default: skip it)"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def _library(args: argparse.Namespace):
    from scenelabel.synth.models import ModelLibrary

    library = ModelLibrary.builtin(seed=args.seed)
    if args.models:
        user = ModelLibrary.from_directory(
            args.models,
            unit_scale=args.unit_scale,
            up_axis=args.up_axis,
            on_error="raise" if args.strict_models else "skip",
        )
        library = library.merge(user)
    return library


def _gallery(args: argparse.Namespace) -> int:
    from scenelabel.synth.gallery import render_gallery

    start = time.perf_counter()
    classes = args.classes.split(",") if args.classes else None
    paths = render_gallery(_library(args), args.output, per_class=args.per_class, seed=args.seed, classes=classes)
    print(
        f"wrote {len(paths)} gallery sheets ({args.per_class} models each) to {args.output} "
        f"in {time.perf_counter() - start:.1f} s"
    )
    return 0


def _scenes(args: argparse.Namespace) -> int:
    from scenelabel.io.atomic import write_text_atomic
    from scenelabel.progress import progress
    from scenelabel.synth.capture import capture, write_capture
    from scenelabel.synth.scenes import LABELS, make_scene

    start = time.perf_counter()
    library = _library(args)
    out = Path(args.output)
    classes: Counter = Counter()
    points = 0
    for i in progress(range(args.n), total=args.n, desc=f"{args.kind} scenes"):
        rng = np.random.default_rng([args.seed, i])
        scene = make_scene(args.kind, library, rng)
        result = capture(
            scene,
            n_views=args.views,
            trajectory=args.trajectory,
            stride=args.stride,
            depth_noise=args.sensor_artifacts,
            sensor_artifacts=args.sensor_artifacts,
            random_state=rng,
            return_frames=args.frames,
        )
        folder = write_capture(result, out / f"{args.kind}_{i:03d}", LABELS)
        write_text_atomic(folder / "scene.json", json.dumps(_scene_record(scene), indent=1))
        seen = np.unique(result.cloud.fields["label"])
        classes.update(LABELS.names[k] for k in seen if k != LABELS.background)
        points += len(result.cloud)
    print(f"wrote {args.n} {args.kind} scenes ({points:,} points) to {out} in {time.perf_counter() - start:.1f} s")
    print("scenes showing each class: " + ", ".join(f"{name} {count}" for name, count in sorted(classes.items())))
    return 0


def _scene_record(scene) -> dict:
    return {
        "kind": scene.kind,
        "labels": scene.label_set.to_dict(),
        "objects": [
            {
                "class": o.class_name,
                "instance": o.instance_id,
                "label": scene.label_of(o),
                "support": o.support,
                "source": o.model.source,
                "size": o.size.round(4).tolist(),
                "pose": o.pose.round(6).tolist(),
            }
            for o in scene.objects
        ],
    }


def _samples(args: argparse.Namespace) -> int:
    from scenelabel.errors import InvalidInputError
    from scenelabel.synth.models import CLASSES
    from scenelabel.synth.samples import generate_samples

    if bool(args.all) == bool(args.classes):
        raise InvalidInputError("give either --classes a,b,... or --all")
    classes = list(CLASSES) if args.all else [c.strip() for c in args.classes.split(",") if c.strip()]
    start = time.perf_counter()
    manifest = generate_samples(
        classes,
        args.per_class,
        args.output,
        library=_library(args),
        resolution=args.resolution,
        negatives_per_positive=args.negatives,
        seed=args.seed,
        n_jobs=args.jobs,
        scheduler=args.scheduler,
        shard_size=args.shard_size,
    )
    seconds = time.perf_counter() - start
    total = 0
    print(f"{'class':<14} {'positives':>9} {'negatives':>9} {'scenes':>6}  window (cm)         grid")
    for name in classes:
        info = manifest["classes"][name]
        total += info["count"]
        window = " x ".join(f"{s * 100:.1f}" for s in info["window_size"])
        grid = "x".join(str(s) for s in info["grid_shape"])
        print(f"{name:<14} {info['positives']:>9} {info['negatives']:>9} {info['scenes']:>6}  {window:<19} {grid}")
    print(f"wrote {total} windows to {args.output} in {seconds:.1f} s ({total / max(seconds, 1e-9):.1f} windows/s)")
    return 0


def register(commands, group) -> None:
    """Add ``scenelabel synth gallery|scenes|samples``."""
    synth = group("synth")

    gallery = synth.add_parser("gallery", help="PNG sheets of sampled models, one per class")
    gallery.add_argument("-o", "--output", required=True, help="output folder")
    gallery.add_argument("--per-class", type=int, default=6, help="models per class (default 6)")
    gallery.add_argument("--classes", help="comma-separated classes (default: every class and distractor)")
    _add_library_options(gallery)
    gallery.set_defaults(handler=_gallery)

    scenes = synth.add_parser("scenes", help="captured virtual scenes as labelled PLY clouds")
    scenes.add_argument("--kind", required=True, choices=("tabletop", "furniture"))
    scenes.add_argument("--n", type=int, default=1, help="number of scenes (default 1)")
    scenes.add_argument("-o", "--output", required=True, help="output folder (one sub-folder per scene)")
    scenes.add_argument("--frames", action="store_true", help="also write colour/depth frames, intrinsics and poses")
    scenes.add_argument("--views", type=int, help="views per scene (default random 3-8)")
    scenes.add_argument("--trajectory", default="random", choices=("random", "circle"))
    scenes.add_argument("--stride", type=int, default=1, help="cast every k-th pixel (default 1: 640 x 480)")
    scenes.add_argument(
        "--sensor-artifacts",
        action="store_true",
        help="Kinect-like depth: noise along the rays, disparity levels, missing and flying pixels "
        "(default: 2 mm isotropic noise)",
    )
    _add_library_options(scenes)
    scenes.set_defaults(handler=_scenes)

    samples = synth.add_parser("samples", help="voxelised training windows for the voxel classifiers")
    samples.add_argument("--classes", help="comma-separated classes")
    samples.add_argument("--all", action="store_true", help="all nine classes")
    samples.add_argument("--per-class", type=int, required=True, help="positive windows per class")
    samples.add_argument("-o", "--output", required=True, help="output folder (shards and manifest.json)")
    samples.add_argument("--resolution", type=int, default=80, help="voxels along a window's longest side (default 80)")
    samples.add_argument("--negatives", type=float, default=1.0, help="negatives per positive (default 1)")
    samples.add_argument("--shard-size", type=int, default=64, help="windows per shard file (default 64)")
    add_jobs(samples)
    add_scheduler(samples)  # its workers must see the output folder
    _add_library_options(samples)
    samples.set_defaults(handler=_samples)
