"""Scene labelling commands: ``train``, ``label``, ``evaluate``, ``demo`` and ``bench scenes``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from scenelabel.cli._options import int_pair
from scenelabel.errors import InvalidInputError


def register(commands, group) -> None:
    """Add the scene-labelling subcommands."""
    p = commands.add_parser("train", help="learn HMP3D dictionaries and voxel classifiers from a samples folder",
                            description="Learn HMP3D dictionaries (unsupervised, on the windows) and one calibrated "
                                        "linear SVM per class from the windows `scenelabel synth samples` wrote.")
    p.add_argument("--samples", required=True, type=Path, help="samples folder")
    p.add_argument("-o", "--output", required=True, type=Path, help="model folder to write")
    p.add_argument("--atoms", type=int_pair, default=(150, 1000), help="dictionary sizes M1,M2 (default 150,1000)")
    p.add_argument("--sparsity", type=int_pair, default=(5, 10), help="OMP non-zeros T1,T2 (default 5,10)")
    p.add_argument("--patches", type=int_pair, default=(100_000, 50_000), help="training patches per layer")
    p.add_argument("--ksvd-iter", type=int_pair, default=(10, 10), help="K-SVD iterations per layer")
    p.add_argument("--pool-size", type=int, default=5, help="layer-1 pooling cell in voxels (default 5)")
    p.add_argument("--layer2-patch", type=int, default=4, help="layer-2 patch in pooled cells (default 4)")
    p.add_argument("--dictionary-windows", type=int, default=None, help="windows per class for the dictionaries")
    p.add_argument("--classes", type=lambda s: s.split(","), default=None, help="comma-separated classes (default all)")
    p.add_argument("-C", type=float, default=1.0, help="SVM regularisation (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-j", "--jobs", type=int, default=1, help="worker processes")
    p.set_defaults(handler=_train)

    p = commands.add_parser("label", help="label every point of a scene (.pcd or .ply) with a trained model",
                            description="Label every point of a scene. Writes OUT/<name>.labelled.ply, "
                                        "<name>.summary.json, <name>.png and <name>.html.")
    p.add_argument("scene", type=Path, help="the scene cloud (.pcd or .ply)")
    p.add_argument("--model", required=True, type=Path, help="model folder from `scenelabel train` or the demo")
    p.add_argument("-o", "--output", required=True, type=Path, help="output folder")
    p.add_argument("--mode", choices=("auto", "floor", "tabletop"), default="auto",
                   help="floor: a room; tabletop: a table-top view without floor; auto: tabletop for organised "
                        "(single-frame) clouds, floor otherwise")
    p.add_argument("--ground", choices=("auto", "min-z"), default="auto",
                   help="auto: RANSAC plane; min-z: the cloud is level and the ground is its lowest z")
    p.add_argument("--up", type=_vector, default=None, help="rough up direction x,y,z of the input (default 0,0,1; "
                                                             "for a Kinect camera frame 0,-1,0)")
    p.add_argument("--voxel-size", type=float, default=None, help="scene grid in metres (default 0.02 floor, 0.01 tabletop)")
    p.add_argument("--no-mrf", action="store_true", help="keep the classifiers' labels (no MRF)")
    p.add_argument("--lambda", dest="lam", type=float, default=None,
                   help="MRF smoothness lambda (default: the model's, chosen on validation scenes; the paper's is 50)")
    p.add_argument("--normals", choices=("auto", "knn", "image"), default="auto",
                   help="normal estimator: auto (image-space for organised clouds, else k nearest neighbours), "
                        "knn or image")
    p.add_argument("--probabilities", action="store_true",
                   help="also write each point's class probabilities into the PLY (prob_<class>, float32)")
    p.set_defaults(handler=_label)

    p = commands.add_parser("evaluate", help="per-point precision/recall of a labelled cloud against ground truth",
                            description="Compare the label fields of two clouds with the same points in the same order "
                                        "(or the prediction holding the truth's finite points, in order): "
                                        "per-class precision and recall, their macro average (equal class weight, as "
                                        "Table I), the confusion matrix.")
    p.add_argument("prediction", type=Path)
    p.add_argument("truth", type=Path)
    p.add_argument("--names", type=lambda s: s.split(","), default=None,
                   help="comma-separated class names by id (default: those a labelled PLY names in its header, "
                        "else the built-in label set when the ids fit)")
    p.add_argument("--field", default="label", help="label field of both clouds (default label)")
    p.add_argument("--confusion", type=Path, default=None, help="write a confusion-matrix PNG here")
    p.add_argument("--json", type=Path, default=None, help="write the figures as JSON here")
    p.set_defaults(handler=_evaluate)

    p = commands.add_parser("demo", help="train on procedural data, label held-out scenes, print Table I",
                            description="The whole system on built-in procedural data: training windows, HMP3D and "
                                        "classifiers, held-out test scenes, per-point evaluation with and without the "
                                        "MRF, and a report folder.")
    p.add_argument("-o", "--output", type=Path, default=Path("scenelabel-demo"), help="report folder (default scenelabel-demo)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--full", action="store_true", help="the paper's settings (80 voxels, M1=150, M2=1000; hours)")
    size.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-j", "--jobs", type=int, default=1, help="worker processes")
    p.set_defaults(handler=_demo)

    bench = group("bench", "benchmarks that reproduce the papers' tables")
    p = bench.add_parser("scenes", help="label real scenes with the synthetic-only model and score them",
                         description="Label the real Kinect table-top scenes of mOSD with a model trained on synthetic "
                                     "data only (tabletop mode) and score per point how well table and objects are told apart.")
    p.add_argument("--dataset", choices=("mosd",), default="mosd")
    p.add_argument("--root", type=Path, default=Path("../shared/data/pcl-mosd"), help="dataset folder")
    p.add_argument("--model", type=Path, default=None,
                   help="model folder (default: the demo's model in scenelabel-demo/model, trained when absent)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/scenes_mosd.json"), help="JSON of the results")
    p.add_argument("--no-mrf", action="store_true")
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
    from scenelabel.scene.training import train_scene_model

    hmp = HMP3D(n_atoms=args.atoms, n_nonzero_coefs=args.sparsity, n_patches=args.patches, ksvd_iter=args.ksvd_iter,
                pool_size=args.pool_size, layer2_patch=args.layer2_patch, random_state=args.seed, n_jobs=args.jobs)
    model = train_scene_model(args.samples, classes=args.classes, hmp=hmp, dictionary_windows=args.dictionary_windows,
                              C=args.C, random_state=args.seed, log=_err)
    model.save(args.output)
    print(f"model with {len(model.classes)} classes ({', '.join(model.classes)}) written to {args.output}")
    return 0


def _label(args) -> int:
    from scenelabel.io.clouds import read_cloud
    from scenelabel.learn.model import SceneModel
    from scenelabel.scene.pipeline import label_scene

    cloud = read_cloud(args.scene)
    model = SceneModel.load(args.model)
    mode = args.mode
    if mode == "auto":
        mode = "tabletop" if cloud.is_organized else "floor"
    up = args.up
    if up is None:
        up = (0.0, -1.0, 0.0) if mode == "tabletop" and cloud.is_organized else (0.0, 0.0, 1.0)
    _err(f"labelling {args.scene} ({len(cloud)} points) in {mode} mode")
    labeling = label_scene(cloud, model, mode=mode, ground=args.ground, up_hint=up, voxel_size=args.voxel_size,
                           use_mrf=not args.no_mrf, lam=args.lam, normals_method=args.normals, log=_err)
    paths = labeling.write(args.output, args.scene.name.split(".")[0], cloud, probabilities=args.probabilities)
    for kind, path in paths.items():
        print(f"{kind}: {path}")
    counts = {k: v for k, v in labeling.points_per_class().items() if v}
    print("points per class: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _evaluate(args) -> int:
    from scenelabel.eval.metrics import evaluate_labels
    from scenelabel.eval.report import format_table, plot_confusion_matrix, write_json
    from scenelabel.io.clouds import read_cloud

    pred_cloud, true_cloud = read_cloud(args.prediction), read_cloud(args.truth)
    for path, cloud in ((args.prediction, pred_cloud), (args.truth, true_cloud)):
        if args.field not in cloud.fields:
            raise InvalidInputError(f"{path}: no {args.field!r} field (fields: {', '.join(cloud.fields) or 'none'})")
    if len(pred_cloud) != len(true_cloud) and len(pred_cloud) == int(true_cloud.finite_mask().sum()):
        # A labelled PLY holds the finite points of an organised truth cloud, in order.
        true_cloud = true_cloud.select(true_cloud.finite_mask())
    if len(pred_cloud) != len(true_cloud):
        raise InvalidInputError(f"{args.prediction} has {len(pred_cloud)} points but {args.truth} has {len(true_cloud)}; "
                                "the clouds must hold the same points in the same order")
    y_pred = np.asarray(pred_cloud.fields[args.field]).astype(np.int64).ravel()
    y_true = np.asarray(true_cloud.fields[args.field]).astype(np.int64).ravel()
    names = _names(args.names, max(int(y_pred.max(initial=0)), int(y_true.max(initial=0))) + 1, args.prediction)
    for path, y in ((args.prediction, y_pred), (args.truth, y_true)):
        if y.min(initial=0) < 0 or y.max(initial=0) >= len(names):
            raise InvalidInputError(f"{path}: label ids must lie in 0..{len(names) - 1} for {len(names)} names")
    report = evaluate_labels(y_true, y_pred, names)
    rows = [[n, _pct(report.precision[i]), _pct(report.recall[i]), int(report.support[i])]
            for i, n in enumerate(names) if report.support[i] or report.confusion[:, i].sum()]
    rows.append(["macro average", _pct(report.macro_precision), _pct(report.macro_recall), int(report.support.sum())])
    print(format_table(rows, ["class", "precision %", "recall %", "points"]))
    print(f"accuracy {_pct(report.accuracy)} %")
    if args.confusion is not None:
        plot_confusion_matrix(report.confusion, names, args.confusion, title=f"{args.prediction.name} vs {args.truth.name}")
        print(f"confusion matrix: {args.confusion}")
    if args.json is not None:
        write_json(args.json, report.to_dict())
        print(f"figures: {args.json}")
    return 0


def _names(given, n_ids: int, prediction: Path) -> list[str]:
    if given is not None:
        return list(given)
    if prediction.suffix.lower() == ".ply":
        from scenelabel.io.ply import read_ply_label_set

        named = read_ply_label_set(prediction)
        if named is not None:
            return list(named.names)
    from scenelabel.synth.scenes import LABELS

    if n_ids <= len(LABELS):
        return list(LABELS.names)
    return [str(i) for i in range(n_ids)]


def _pct(value) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{100 * value:.1f}"


def _demo(args) -> int:
    from scenelabel.experiments.demo import run_demo

    config = "full" if args.full else "tiny" if args.tiny else "default"
    run_demo(args.output, config=config, seed=args.seed, n_jobs=args.jobs, log=print)
    return 0


def _bench_scenes(args) -> int:
    from scenelabel.experiments.mosd import run_mosd_benchmark

    run_mosd_benchmark(args.root, model=args.model, out=args.out, use_mrf=not args.no_mrf, log=print)
    return 0


def _err(message: str) -> None:
    print(message, file=sys.stderr)
