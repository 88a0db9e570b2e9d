"""Scene labelling commands: ``train``, ``label``, ``evaluate``, ``demo``, ``model`` and ``bench scenes``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from scenelabel.cli._options import add_jobs, add_library_option, add_scheduler, attribute_sets, given, int_pair
from scenelabel.io.atomic import check_outputs, output_unit
from scenelabel.progress import quiet_requested, stage

# The estimator whose defaults the training options keep unless they are given.
_HMP3D = "scenelabel.features.hmp:HMP3D"
_HMP3D_OPTIONS = ("n_atoms", "n_nonzero_coefs", "n_patches", "ksvd_iter", "pool_size", "layer2_patch", "attributes")


# Where `bench scenes` finds each real data set by default.
_BENCH_ROOTS = {"mosd": Path("../shared/data/pcl-mosd"), "office": Path("../shared/data/bobkov-office-segmentation")}


def register(commands, group) -> None:
    """Add the scene-labelling subcommands."""
    p = commands.add_parser(
        "train",
        help="learn HMP3D dictionaries and voxel classifiers from a samples folder",
        description="Learn HMP3D dictionaries (unsupervised, on the windows) and one calibrated "
        "linear SVM per class from the windows `scenelabel synth samples` wrote.",
    )
    p.add_argument("--samples", required=True, type=Path, help="samples folder")
    p.add_argument("-o", "--output", required=True, type=Path, help="model folder to write")
    add_library_option(p, "--atoms", "n_atoms", _HMP3D, "dictionary sizes M1,M2")
    add_library_option(p, "--sparsity", "n_nonzero_coefs", _HMP3D, "OMP non-zeros T1,T2")
    add_library_option(p, "--patches", "n_patches", _HMP3D, "training patches per layer")
    add_library_option(p, "--ksvd-iter", "ksvd_iter", _HMP3D, "K-SVD iterations per layer")
    add_library_option(p, "--pool-size", "pool_size", _HMP3D, "layer-1 pooling cell in voxels", type=int)
    add_library_option(p, "--layer2-patch", "layer2_patch", _HMP3D, "layer-2 patch in pooled cells", type=int)
    add_library_option(
        p,
        "--attributes",
        "attributes",
        _HMP3D,
        "voxel attributes, each set with its own dictionaries: comma-separated sets of occupancy, gray, "
        "rgb, normal, + joining attributes into one set",
        type=attribute_sets,
    )
    p.add_argument("--dictionary-windows", type=int, default=None, help="windows per class for the dictionaries")
    p.add_argument("--classes", type=lambda s: s.split(","), default=None, help="comma-separated classes (default all)")
    p.add_argument("-C", type=float, default=1.0, help="SVM regularisation (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--detector-scenes",
        type=int_pair,
        default=(8, 8),
        metavar="T,F",
        help="tabletop and furniture scenes of the built-in library whose frames train the HMP2D image "
        "detectors (default 8,8; 0,0: no detectors)",
    )
    add_jobs(p)
    p.set_defaults(handler=_train)

    p = commands.add_parser(
        "label",
        help="label every point of scenes (.pcd, .ply, ...) with a trained model",
        description="Label every point of one or more scenes (files, folders of them, or quoted "
        "glob patterns) with one model, loaded once. Writes OUT/<name>.labelled.ply, "
        "<name>.summary.json, <name>.png and <name>.html per scene, skips scenes whose "
        "outputs are already there, and prints one table of all scenes.",
    )
    p.add_argument("scenes", nargs="+", metavar="SCENE", help="scene files, folders or glob patterns")
    p.add_argument(
        "--model",
        type=Path,
        default=None,
        help="model folder from `scenelabel train` or the demo (default: the default model, built once "
        "on first use; see `scenelabel model`)",
    )
    p.add_argument("-o", "--output", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument(
        "--mode",
        choices=("auto", "floor", "tabletop"),
        default="auto",
        help="floor: a room; tabletop: a table-top view without floor; auto: tabletop for an organised "
        "(single-frame) cloud whose largest plane is no larger than a table's top (2 m), floor otherwise",
    )
    p.add_argument(
        "--ground",
        choices=("auto", "min-z"),
        default="auto",
        help="auto: RANSAC plane; min-z: the cloud is level and the ground is its lowest z",
    )
    p.add_argument(
        "--up",
        type=_vector,
        default=None,
        help="rough up direction x,y,z of the input (default 0,0,1; 0,-1,0, a Kinect camera's, for an organised cloud)",
    )
    p.add_argument(
        "--voxel-size", type=float, default=None, help="scene grid in metres (default 0.02 floor, 0.01 tabletop)"
    )
    p.add_argument("--no-mrf", action="store_true", help="keep the classifiers' labels (no MRF)")
    p.add_argument(
        "--lambda",
        dest="lam",
        type=float,
        default=None,
        help="MRF smoothness lambda (default: the model's, chosen on validation scenes; the paper's is 50)",
    )
    p.add_argument("--force", action="store_true", help="label scenes again even when their outputs are there")
    add_jobs(p, "scenes labelled at once")
    add_scheduler(p)
    p.add_argument(
        "--normals",
        choices=("auto", "knn", "image"),
        default="auto",
        help="normal estimator: auto (image-space for organised clouds, else k nearest neighbours), knn or image",
    )
    p.add_argument(
        "--no-other-objects",
        dest="other_objects",
        action="store_false",
        help="call what stands on the ground or a table but fits no class background, not 'object'",
    )
    p.add_argument(
        "--probabilities",
        action="store_true",
        help="also write each point's class probabilities into the PLY (prob_<class>, float32)",
    )
    p.add_argument(
        "--frames",
        type=Path,
        default=None,
        metavar="DIR",
        help="the scene's posed RGB-D frames (color/, depth/, intrinsics.json, trajectory.log, as `synth scenes "
        "--frames` writes), for the model's image detectors; one scene only (an organised cloud is its own frame)",
    )
    p.add_argument("--no-images", action="store_true", help="ignore the model's image detectors")
    p.set_defaults(handler=_label)

    p = commands.add_parser(
        "evaluate",
        help="per-point precision/recall of a labelled cloud against ground truth",
        description="Compare the label fields of two clouds with the same points in the same order "
        "(or the prediction holding the truth's finite points, in order): "
        "per-class precision and recall, their macro average (equal class weight, as "
        "Table I), the confusion matrix. Invalid points are left out. A truth with "
        "other ids (segments, another class list) needs --map.",
    )
    p.add_argument("prediction", type=Path)
    p.add_argument("truth", type=Path)
    p.add_argument(
        "--map",
        dest="mapping",
        metavar="MAPPING",
        default=None,
        help="truth ids and predicted classes to common names: a preset (mosd), a JSON file of "
        '"KEY": "TARGET" pairs, or pairs like 1-9=table,20-=object,background=table,*=object '
        "(id ranges for the truth, class names or * for the prediction)",
    )
    p.add_argument(
        "--names",
        type=lambda s: s.split(","),
        default=None,
        help="comma-separated class names by id (default: those a labelled PLY names in its header, "
        "else the built-in label set when the ids fit)",
    )
    p.add_argument("--field", default="label", help="label field of both clouds (default label)")
    p.add_argument("--confusion", type=Path, default=None, help="write a confusion-matrix PNG here")
    p.add_argument("--json", type=Path, default=None, help="write the figures as JSON here")
    p.set_defaults(handler=_evaluate)

    p = commands.add_parser(
        "model",
        help="where the default model lives; build it again",
        description="The default model (the demo's training, built once on first use by "
        "`scenelabel label` without --model) lives in the user's cache folder "
        "($XDG_CACHE_HOME/scenelabel/models, else ~/.cache/scenelabel/models).",
    )
    what = p.add_mutually_exclusive_group()
    what.add_argument(
        "--where", action="store_true", help="print its folder only (the default action also says whether it is built)"
    )
    what.add_argument(
        "--rebuild",
        action="store_true",
        help="train it again (about 6 minutes on 2 cores: the demo's first four stages)",
    )
    add_jobs(
        p,
        "worker processes of the build",
        default=None,
        default_help="default: as the demo, 1 for HMP3D's training and every core for the rest",
    )
    p.set_defaults(handler=_model)

    p = commands.add_parser(
        "demo",
        help="train on procedural data, label held-out scenes, print Table I",
        description="The whole system on built-in procedural data: training windows, HMP3D and "
        "classifiers, held-out test scenes, per-point evaluation with and without the "
        "MRF, and a report folder.",
    )
    p.add_argument(
        "-o", "--output", type=Path, default=Path("scenelabel-demo"), help="report folder (default scenelabel-demo)"
    )
    size = p.add_mutually_exclusive_group()
    size.add_argument("--full", action="store_true", help="the paper's settings (80 voxels, HMP3D's defaults; hours)")
    size.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0)
    add_jobs(
        p,
        "worker processes of every stage",
        default=None,
        default_help="default: 1 for HMP3D's training, whose last bits depend on the count, and every core for "
        "the training windows and the labelling, whose results do not",
    )
    p.set_defaults(handler=_demo)

    bench = group("bench")
    p = bench.add_parser(
        "scenes",
        help="label real scenes with the synthetic-only model and score them",
        description="Label scenes the model never saw and score them per point and per object: the real "
        "Kinect table-top frames of mOSD (tabletop mode: table against objects), fresh synthetic scenes, or "
        "a real office scan (floor mode: chairs and a table).",
    )
    p.add_argument(
        "--dataset",
        choices=("mosd", "synth", "office"),
        default="mosd",
        help="mosd: the real Kinect table-top frames; synth: fresh synthetic scenes with seeds and shapes "
        "apart from all training, captured with varied settings, positions and colours only; office: a "
        "real multi-view scan of a meeting room (chairs around a table), positions only",
    )
    p.add_argument(
        "--root",
        type=Path,
        default=None,
        help="dataset folder (default " + ", ".join(f"{k}: {v}" for k, v in _BENCH_ROOTS.items()) + ")",
    )
    p.add_argument(
        "--model",
        type=Path,
        default=None,
        help="model folder (default: the default model, built once on first use; see `scenelabel model`)",
    )
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        default=None,
        metavar="JSON",
        help="JSON of the results (default benchmarks/results/scenes_<dataset>.json)",
    )
    p.add_argument("--no-mrf", action="store_true", help="mosd only: score the classifiers without the MRF")
    p.add_argument(
        "--scenes", type=int_pair, default=(20, 20), help="synth only: tabletop,furniture scene counts (default 20,20)"
    )
    p.add_argument("--seed", type=int, default=None, help="synth only: scene seed (default: the benchmark's own)")
    p.add_argument(
        "--sensor-artifacts",
        action="store_true",
        help="synth only: the Kinect-noise scenes get the sensor's disparity levels and missing and "
        "flying pixels too, as one raw frame has them (a fused scan averages them away)",
    )
    p.add_argument(
        "--without-floor",
        dest="floor",
        action="store_false",
        help="synth only: leave the floor's points out of every scene, as segmentation datasets' scans "
        "and rooms cropped above the floor come",
    )
    p.add_argument(
        "--no-other-objects",
        dest="other_objects",
        action="store_false",
        help="call things on a support that fit no class background, not 'object' (which mosd counts "
        "as object and synth as background, the truth of distractors)",
    )
    add_jobs(p, "mosd and synth: scenes labelled at once, in worker processes (the figures do not depend on it)")
    p.set_defaults(handler=_bench_scenes)


def _vector(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected three numbers like 0,0,1, got {text!r}")
    return values


def _train(args) -> int:
    from scenelabel.features.hmp import HMP3D
    from scenelabel.scene.training import train_image_detectors, train_scene_model

    check_outputs([args.output], directory=True)
    hmp = HMP3D(**given(args, *_HMP3D_OPTIONS), random_state=args.seed, n_jobs=args.jobs)
    model = train_scene_model(
        args.samples,
        classes=args.classes,
        hmp=hmp,
        dictionary_windows=args.dictionary_windows,
        C=args.C,
        random_state=args.seed,
        log=stage,
    )
    if sum(args.detector_scenes):
        stage(f"image detectors on the frames of {sum(args.detector_scenes)} synthetic scenes")
        model.detectors = train_image_detectors(model, args.detector_scenes, library_seed=args.seed, log=stage)
    model.save(args.output)
    print(f"model with {len(model.classes)} classes ({', '.join(model.classes)}) written to {args.output}")
    return 0


def _label(args) -> int:
    from scenelabel.eval.report import format_table
    from scenelabel.scene.batch import find_scenes, label_files

    paths = find_scenes(args.scenes)
    frames = None
    if args.frames is not None:
        from scenelabel.errors import InvalidInputError
        from scenelabel.io.rgbd import read_sequence

        if len(paths) != 1:
            raise InvalidInputError(f"--frames belong to one scene; {len(paths)} scenes were given")
        frames = read_sequence(args.frames)

    def load():
        model, folder = _load_model(args.model)
        stage(f"model: {folder} ({len(model.classes)} classes), loaded once for all scenes")
        return model

    options = {
        "ground": args.ground,
        "voxel_size": args.voxel_size,
        "use_mrf": not args.no_mrf,
        "lam": args.lam,
        "normals_method": args.normals,
        "other_objects": args.other_objects,
        "frames": frames,
        "use_images": not args.no_images,
    }
    rows = label_files(
        paths,
        load,
        args.output,
        mode=args.mode,
        up=args.up,
        n_jobs=args.jobs,
        scheduler=args.scheduler,
        skip_done=not args.force,
        probabilities=args.probabilities,
        log=stage,
        **options,
    )
    table = [
        [
            r["scene"],
            r["status"],
            r.get("mode", "-"),
            r.get("points", "-"),
            r.get("invalid_points", "-"),
            r.get("seconds", "-"),
            _top_classes(r),
        ]
        for r in rows
    ]
    print(format_table(table, ["scene", "status", "mode", "points", "invalid", "seconds", "points per class"]))
    failed = [r for r in rows if r["status"] == "failed"]
    for r in failed:
        print(f"scenelabel: error: {r['error']}", file=sys.stderr)
    done = len(rows) - len(failed)
    print(f"{done} of {len(rows)} scenes labelled or already done" + (f"; outputs in {args.output}" if done else ""))
    return 2 if failed else 0


def _load_model(path: Path | None):
    """The model at ``path``, or the default model (built first when needed, with the demo's workers
    whatever ``label``'s ``-j``, which counts scenes), and its folder."""
    if path is not None:
        from scenelabel.learn.model import SceneModel

        return SceneModel.load(path), path
    from scenelabel.experiments.default_model import load_default_model

    return load_default_model(log=stage)


def _top_classes(row: dict, shown: int = 4) -> str:
    """The most frequent classes of a scene: ``table 162k, cereal_box 20k, ...``."""
    if row["status"] == "failed":
        return row["error"][:60]
    counts = sorted(((v, k) for k, v in row["points_per_class"].items() if v), reverse=True)
    text = ", ".join(f"{k} {v}" for v, k in counts[:shown])
    return text + (f", +{len(counts) - shown} more" if len(counts) > shown else "")


def _evaluate(args) -> int:
    from scenelabel.eval.mapping import LabelMapping, evaluate_files
    from scenelabel.eval.report import format_percent, format_table, plot_confusion_matrix, write_json
    from scenelabel.synth.scenes import LABELS

    outputs = [p for p in (args.confusion, args.json) if p is not None]
    check_outputs(outputs)
    mapping = None
    if args.mapping is not None:
        from scenelabel.experiments.presets import MAPPING_PRESETS

        mapping = LabelMapping.resolve(args.mapping, MAPPING_PRESETS)
    report = evaluate_files(
        args.prediction, args.truth, field=args.field, names=args.names, default_names=LABELS.names, mapping=mapping
    )
    rows = [
        [n, format_percent(report.precision[i]), format_percent(report.recall[i]), int(report.support[i])]
        for i, n in enumerate(report.names)
        if report.support[i] or report.confusion[:, i].sum()
    ]
    rows.append(
        [
            "macro average",
            format_percent(report.macro_precision),
            format_percent(report.macro_recall),
            int(report.support.sum()),
        ]
    )
    print(format_table(rows, ["class", "precision %", "recall %", "points"]))
    left_out = report.extra["left_out"]
    print(
        f"accuracy {format_percent(report.accuracy)} % over {report.extra['points']} points; left out: "
        f"{left_out['invalid']} invalid, {left_out['unmapped_truth']} with truth ids the mapping leaves out"
    )
    if report.extra["unmatched_prediction_classes"]:
        print(
            f"note: predicted classes no truth point has (counted as errors): "
            f"{', '.join(report.extra['unmatched_prediction_classes'])}; map them with NAME=TARGET or *=TARGET"
        )
    with output_unit(outputs) as staged:
        if args.confusion is not None:
            plot_confusion_matrix(
                report.confusion,
                report.names,
                staged[args.confusion],
                title=f"{args.prediction.name} vs {args.truth.name}",
            )
        if args.json is not None:
            write_json(staged[args.json], report.to_dict())
    if args.confusion is not None:
        print(f"confusion matrix: {args.confusion}")
    if args.json is not None:
        print(f"figures: {args.json}")
    return 0


def _model(args) -> int:
    from scenelabel.experiments.default_model import build_default_model, default_model_dir, is_built

    folder = default_model_dir()
    if args.rebuild:
        build_default_model(n_jobs=args.jobs, log=stage)
    elif not args.where:
        state = "built" if is_built(folder) else "not built yet: `scenelabel label` without --model builds it"
        print(f"default model: {folder} ({state}); `scenelabel model --rebuild` builds it again")
        return 0
    print(folder)
    return 0


def _demo(args) -> int:
    from scenelabel.experiments.demo import run_demo

    config = "full" if args.full else "tiny" if args.tiny else "default"
    result = run_demo(
        args.output, config=config, seed=args.seed, n_jobs=args.jobs, log=None if quiet_requested() else print
    )
    if quiet_requested():
        print(result.table)
    return 0


def _bench_scenes(args) -> int:
    out = args.output or Path(f"benchmarks/results/scenes_{args.dataset}.json")
    check_outputs([out])
    if args.dataset == "synth":
        from scenelabel.experiments.synth_bench import BENCH_SEED, run_synth_benchmark

        result = run_synth_benchmark(
            model=args.model,
            counts=args.scenes,
            out=out,
            log=stage,
            seed=BENCH_SEED if args.seed is None else args.seed,
            other_objects=args.other_objects,
            sensor_artifacts=args.sensor_artifacts,
            floor=args.floor,
            n_jobs=args.jobs,
        )
    elif args.dataset == "office":
        from scenelabel.experiments.office import run_office_benchmark

        result = run_office_benchmark(
            args.root or _BENCH_ROOTS["office"], model=args.model, out=out, other_objects=args.other_objects, log=stage
        )
    else:
        from scenelabel.experiments.mosd import run_mosd_benchmark

        result = run_mosd_benchmark(
            args.root or _BENCH_ROOTS["mosd"],
            model=args.model,
            out=out,
            use_mrf=not args.no_mrf,
            other_objects=args.other_objects,
            n_jobs=args.jobs,
            log=stage,
        )
    print(result["table"])
    print(f"results: {out}")
    return 0
