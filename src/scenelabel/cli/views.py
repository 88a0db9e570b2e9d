"""``scenelabel bench views``: HMP2D against HMP3D on single object views beside the paper's Table III."""

from __future__ import annotations

import argparse
from pathlib import Path

from scenelabel.cli._options import add_jobs
from scenelabel.errors import InvalidInputError


def register(commands, group) -> None:
    bench = group("bench")
    p = bench.add_parser(
        "views",
        help="HMP2D vs HMP3D on single RGB-D object views (RGB / depth / RGB-D) beside the paper's Table III",
        description="Learn HMP2D and HMP3D dictionaries per attribute, code single-object RGB-D views, and report "
        "linear-SVM category accuracy over random splits that each leave one instance per category out, beside "
        "Table III of the HMP3D paper. synth: views of procedural CAD models; rgbd-object: the RGB-D Object "
        "Dataset in its own category/instance layout.",
    )
    p.add_argument("--dataset", choices=("synth", "rgbd-object"), default="synth")
    p.add_argument("--root", type=Path, help="rgbd-object: the folder holding the category folders")
    p.add_argument("--splits", type=int, default=None, help="random instance splits (default 10; 2 with --quick)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="tiny views and dictionaries: a check that runs in seconds")
    size.add_argument(
        "--paper-size",
        action="store_true",
        help="the paper's dictionaries (M1=150, M2=1000), 64 px images, 32^3 voxels, more views (slow)",
    )
    p.add_argument("--frame-step", type=int, default=5, help="rgbd-object: every N-th frame of each video (default 5)")
    p.add_argument(
        "--dictionary-views", type=int, default=500, help="rgbd-object: views the dictionaries learn from (default 500)"
    )
    p.add_argument("--svm-c", type=float, default=1.0, help="LinearSVC C (default 1)")
    p.add_argument("--seed", type=int, default=0)
    add_jobs(p, "worker processes, one attribute's dictionaries each")
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        metavar="JSON",
        help="results JSON (default benchmarks/results/table3_<dataset>.json)",
    )
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from scenelabel.eval.report import write_json
    from scenelabel.experiments.object_views import run_object_views, table3_text
    from scenelabel.io.atomic import check_outputs

    if args.dataset == "rgbd-object" and args.root is None:
        raise InvalidInputError("--dataset rgbd-object needs --root DIR, the folder holding the category folders")
    output = args.output or Path(f"benchmarks/results/table3_{args.dataset.replace('-', '_')}.json")
    check_outputs([output])
    result = run_object_views(
        args.dataset,
        args.root,
        size="quick" if args.quick else "paper" if args.paper_size else "default",
        n_splits=args.splits,
        frame_step=args.frame_step,
        dictionary_views=args.dictionary_views,
        svm_c=args.svm_c,
        seed=args.seed,
        n_jobs=args.jobs,
    )
    print(table3_text(result))
    write_json(output, result)
    print(f"results written to {output}")
    return 0
