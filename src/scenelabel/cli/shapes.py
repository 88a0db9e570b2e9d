"""``scenelabel bench shapes``: HMP3D shape recognition on PSB or ModelNet beside the paper's Table II."""

from __future__ import annotations

import argparse
from pathlib import Path

from scenelabel.cli._options import add_jobs, add_library_option, add_scheduler, given
from scenelabel.errors import InvalidInputError
from scenelabel.eval.report import format_table, write_json

# Dataset name -> its folder under the shared data.
_DATA_FOLDERS = {"psb": "psb", "modelnet": "modelnet10-subset"}
# Where the defaults of the options below live: the benchmark's own, else HMP3D's.
_BENCHMARK = "scenelabel.experiments.shapes:run_shape_benchmark"
_HMP3D = "scenelabel.features.hmp:HMP3D"


def register(commands, group) -> None:
    bench = group("bench")
    p = bench.add_parser(
        "shapes",
        help="HMP3D shape recognition (PSB leave-one-out or ModelNet train/test) beside the paper's Table II",
        description="Learn HMP3D dictionaries on the training meshes, extract features, and report linear-SVM and "
        "1-NN accuracy beside Table II of the HMP3D paper. Features are cached, so a rerun resumes.",
    )
    p.add_argument("--dataset", required=True, choices=sorted(_DATA_FOLDERS))
    p.add_argument("--root", type=Path, help="dataset folder (default: ../shared/data/<psb|modelnet10-subset>)")
    add_library_option(
        p, "--resolution", "resolution", _BENCHMARK, "voxels along the longest side", type=int, note=", the paper's"
    )
    add_library_option(
        p, "--atoms", "n_atoms", _HMP3D, "dictionary sizes M1,M2", note="; the paper's PSB run: 144,2000"
    )
    add_library_option(p, "--sparsity", "n_nonzero_coefs", _HMP3D, "OMP non-zeros per layer")
    add_library_option(p, "--patches", "n_patches", _BENCHMARK, "training patches per layer")
    add_library_option(p, "--ksvd-iter", "ksvd_iter", _BENCHMARK, "K-SVD iterations per layer")
    p.add_argument("--density", type=float, help="surface samples per unit area (default 4 * resolution^2)")
    add_library_option(p, "--svm-c", "svm_c", _BENCHMARK, "LinearSVC C", type=float)
    p.add_argument("--sign-split", action="store_true", help="pool positive and negative code parts separately")
    p.add_argument("--absolute", action="store_true", help="pool absolute code values")
    add_jobs(p)
    add_scheduler(p)
    p.add_argument("--cache", type=Path, help="cache folder (default .scenelabel-cache/shapes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", type=Path, help="results JSON (default shapes-<dataset>.json)")
    p.set_defaults(handler=_run)


def default_root(dataset: str, cwd: Path | None = None) -> Path:
    """``../shared/data/<folder>`` from the current folder, else beside this repository, else an error."""
    folder = _DATA_FOLDERS[dataset]
    candidates = [(cwd or Path.cwd()) / ".." / "shared" / "data" / folder]
    candidates.append(Path(__file__).resolve().parents[4] / "shared" / "data" / folder)
    for candidate in candidates:
        if candidate.is_dir():
            return candidate.resolve()
    raise InvalidInputError(f"no {dataset} data found at {candidates[0]} or {candidates[1]}; pass --root DIR")


def accuracy_table(result: dict) -> str:
    """Our NN / SVM accuracy beside the published figures that belong to the data set, if any."""
    counts = result["counts"]
    acc = result["accuracy"]
    s = result["settings"]
    full = result["full_test_set"]
    rows = [[f"{name} (paper)", v["nn"], v["svm"]] for name, v in result["anchors"].items()]
    rows.append(["HMP3D (ours)", acc["nn"], acc["svm"]])
    note = (
        f"ours: {s['dataset']}, {acc['protocol']}, {counts['test']['models']} test models in "
        f"{counts['test']['classes']} classes, dictionaries from {counts['train']['models']} training models; "
        f"M={s['n_atoms'][0]},{s['n_atoms'][1]}, {s['resolution']} voxels."
    )
    if result["anchors"]:
        note += (
            f"\nThe paper's figures are over the complete test set ({full['models']} models, "
            f"{full['classes']} classes)."
        )
    if counts["test"]["models"] < full["models"]:
        note += (
            f"\nOurs is on the subset present: {counts['test']['models']} of the {full['models']} test models, "
            f"{counts['test']['classes']} of {full['classes']} classes."
        )
    return format_table(rows, ["feature", "NN %", "SVM %"], decimals=1) + "\n" + note


def _run(args: argparse.Namespace) -> int:
    from scenelabel.experiments.shapes import run_shape_benchmark

    root = args.root if args.root is not None else default_root(args.dataset)
    options = {"sign_split": args.sign_split, "absolute": args.absolute}
    result = run_shape_benchmark(
        args.dataset,
        root,
        **given(args, "resolution", "n_atoms", "n_nonzero_coefs", "n_patches", "ksvd_iter", "svm_c"),
        density=args.density,
        cache_dir=args.cache,
        n_jobs=args.jobs,
        scheduler=args.scheduler,
        random_state=args.seed,
        hmp_options=options,
    )
    print(accuracy_table(result))
    output = args.output if args.output is not None else Path(f"shapes-{args.dataset}.json")
    write_json(output, result)
    print(f"results written to {output}")
    return 0
