"""``scenelabel segments evaluate``: the segment paper's cross-validated classification tables."""

from __future__ import annotations

import sys
from pathlib import Path

from scenelabel.cli._options import add_jobs, add_scheduler, given
from scenelabel.errors import InvalidInputError
from scenelabel.eval.folds import SPLITS
from scenelabel.eval.report import format_table, plot_confusion_matrix, write_json
from scenelabel.experiments.segments import (
    CLASSIFIERS,
    CONTROLS,
    DEFAULT_FEATURES,
    FEATURES,
    SCALINGS,
    RawFeatures,
    evaluate_segments,
    parse_features,
)
from scenelabel.io.cornell import SETTINGS
from scenelabel.io.segments import DATASETS, MOSD_TASKS, load_segment_dataset

# The options that reach the dataset loaders (each loader takes those that concern it).
_DATASET_OPTIONS = ("setting", "labelmaps", "mosd_task", "segment_field", "label_field", "min_points")


def register(commands, group) -> None:
    segments = group("segments")
    p = segments.add_parser(
        "evaluate",
        help="cross-validate segment classifiers and print P/R/F beside the controls",
        description="Extract segment features, cross-validate the classifier(s) and print support-weighted "
        "precision, recall and F in the form of the segment paper's Tables 2-6, beside the controls "
        "(random, all 0) and, for the Cornell data, the paper's own figures. Each --features gives one row.",
    )
    p.add_argument(
        "--data",
        action="append",
        required=True,
        metavar="DIR|FILE",
        help="a cloud file or folder of clouds (repeatable)",
    )
    p.add_argument("--dataset", choices=sorted(DATASETS), required=True, help="how to read the data")
    p.add_argument("--setting", choices=SETTINGS, default="office", help="Cornell: office or home classes")
    p.add_argument("--labelmaps", metavar="DIR", help="Cornell: folder with labels.txt and the label maps")
    p.add_argument(
        "--mosd-task",
        choices=sorted(MOSD_TASKS),
        default="table-object",
        help="mOSD: table vs object, or table / box / cylinder from the scene's sub-category",
    )
    p.add_argument("--segment-field", default="segment", help="generic: the per-point segment field")
    p.add_argument("--label-field", default="label", help="generic: the per-point label field")
    p.add_argument("--min-points", type=int, help="skip smaller segments (default 1 for Cornell, else 10)")
    p.add_argument(
        "--features",
        action="append",
        metavar="LIST",
        help=f"comma-separated families, one table row each time given (default {','.join(DEFAULT_FEATURES)}; "
        f"known: {', '.join(FEATURES)})",
    )
    p.add_argument(
        "--classifier",
        default="svm-rbf",
        metavar="LIST",
        help=f"comma-separated: {', '.join(CLASSIFIERS)} (default svm-rbf)",
    )
    p.add_argument("--k", default="1", metavar="LIST", help="neighbours of knn-chi2, comma-separated (default 1)")
    p.add_argument("--folds", type=int, default=4, help="cross-validation folds (default 4, as the paper)")
    p.add_argument("--split", choices=sorted(SPLITS), default="segment", help="folds over segments or whole scenes")
    p.add_argument("--words", type=int, default=50, help="bag-of-words codebook size K (default 50)")
    p.add_argument(
        "--scaling",
        choices=SCALINGS,
        default="block",
        help="SVM inputs: scale every feature family as one block (default) or standardise every feature",
    )
    add_jobs(p, "feature-extraction worker processes")
    add_scheduler(p)
    p.add_argument("--seed", type=int, default=0, help="random seed (folds, keypoints, k-means, controls)")
    p.add_argument("-o", "--output", type=Path, metavar="JSON", help="write every figure as JSON")
    p.add_argument("--confusion", type=Path, metavar="PNG", help="confusion-matrix PNG of the last row")
    p.set_defaults(handler=_evaluate)


def _percent(value) -> float:
    return float("nan") if value is None else 100.0 * value


def _runs(args) -> list[tuple[tuple[str, ...], str, int]]:
    feature_sets = [parse_features(f) for f in (args.features or [",".join(DEFAULT_FEATURES)])]
    classifiers = [c.strip() for c in args.classifier.split(",") if c.strip()]
    for c in classifiers:
        if c not in CLASSIFIERS:
            raise InvalidInputError(f"unknown classifier {c!r}; known: {', '.join(CLASSIFIERS)}")
    try:
        ks = [int(k) for k in args.k.split(",") if k.strip()]
    except ValueError:
        raise InvalidInputError(f"--k must be comma-separated integers, got {args.k!r}") from None
    runs = []
    for features in feature_sets:
        for c in classifiers:
            runs.extend((features, c, k) for k in (ks if c == "knn-chi2" else [1]))
    return runs


def _evaluate(args) -> int:
    runs = _runs(args)
    dataset = load_segment_dataset(args.dataset, args.data, **given(args, *_DATASET_OPTIONS))
    print(dataset.summary())
    raw = RawFeatures()
    results = []
    for features, classifier, k in runs:
        results.append(
            evaluate_segments(
                dataset,
                features=features,
                classifier=classifier,
                k=k,
                folds=args.folds,
                split=args.split,
                n_words=args.words,
                scaling=args.scaling,
                n_jobs=args.jobs,
                scheduler=args.scheduler,
                random_state=args.seed,
                raw=raw,
            )
        )
    paper = results[0]["paper"] is not None
    header = ["features", "classifier", "P", "R", "F"] + (
        ["paper P", "paper R", "paper F", "paper row"] if paper else []
    )
    rows = []
    for control in CONTROLS:
        w = results[0]["controls"][control]["weighted"]
        label = f"control: {control}" + (" (most frequent class)" if control == "all 0" else "")
        row = [label, "-", _percent(w["precision"]), _percent(w["recall"]), _percent(w["f"])]
        if paper:
            fig = results[0]["paper"][control]
            row += [fig["precision"], fig["recall"], fig["f"], fig["table"]]
        rows.append(row)
    for result in results:
        w = result["result"]["weighted"]
        name = result["classifier"] + (f" k={result['k']}" if result["k"] else "")
        row = [",".join(result["features"]), name, _percent(w["precision"]), _percent(w["recall"]), _percent(w["f"])]
        if paper:
            fig = result["paper"]["result"]
            label = fig["table"] + ("" if fig["exact"] else " (all features)")
            row += [fig["precision"], fig["recall"], fig["f"], label]
        rows.append(row)
    print(f"\n{args.folds}-fold cross-validation by {args.split}; support-weighted precision, recall, F (%)")
    print(format_table(rows, header))
    if paper:
        print("paper: the segment paper's published figures (Cornell stitched clouds, 4-fold CV by segment, RBF SVM)")
    last = results[-1]["result"]
    per_class = [
        [name, int(s), _percent(p), _percent(r), _percent(f)]
        for name, s, p, r, f in zip(
            last["names"],
            last["per_class"]["support"],
            last["per_class"]["precision"],
            last["per_class"]["recall"],
            last["per_class"]["f1"],
        )
    ]
    print(f"\nper class, {','.join(results[-1]['features'])} with {results[-1]['classifier']}:")
    print(format_table(per_class, ["class", "segments", "P", "R", "F"]))
    times = results[-1]["timings"]
    cpu = ", ".join(f"{r} {s:.1f}" for r, s in times["extract_cpu_s"].items())
    print(f"\nfeature extraction CPU seconds: {cpu}; last row fit + predict {times['fit_predict_s']:.1f} s")
    if args.output:
        write_json(args.output, {"dataset": dataset.summary(), "runs": results})
        print(f"wrote {args.output}")
    if args.confusion:
        plot_confusion_matrix(
            last["confusion"],
            last["names"],
            args.confusion,
            title=f"{dataset.name}: {','.join(results[-1]['features'])} ({results[-1]['classifier']})",
        )
        print(f"wrote {args.confusion}")
    sys.stdout.flush()
    return 0
