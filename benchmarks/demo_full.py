"""The training stages of ``scenelabel demo --full``, measured at a few window counts and projected.

Runs the full configuration's training (80 voxels, M1 = 150, M2 = 1000, T = 5 / 10, HMP3D's
patches and pooling) at a few small numbers of positive windows per class, each stage in a
child process of its own so that its peak memory is its own (``resource.getrusage`` in the
child): the training windows; the HMP3D dictionaries; the features and the voxel classifiers
(one child: the demo computes them class by class, so they share their memory; their seconds
are told apart); the HMP2D and HOG image detectors. The stages hand their results on through
the demo's checkpoints, as a resumed run does. Then it fits how each stage grows and projects
the real ``--full`` run:

- windows, features, classifiers: linear in the number of training windows;
- dictionaries: patch sampling linear in the windows they learn from (100 per class at full,
  all of a run's windows here), K-SVD linear in patches times iterations. Each run samples as
  many patches per window as the full run (its ``n_patches`` scaled to its windows) and runs
  ``--ksvd-iter`` iterations instead of 10, so K-SVD's seconds per iteration are measured and
  multiplied out;
- image detectors: linear in the frames they train on (three per scene).

The totals are projections from these runs, not a measured full run, and cover the training
stages only: the validation and test scenes (stages 4-7) are not measured here.

    python benchmarks/demo_full.py [--per-class 4 8 16] [--detector-scenes 1 1 2] [--ksvd-iter 1]
                                   [--jobs 1] [--config full] [--out benchmarks/results/demo_full.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from scenelabel.eval.report import format_table, write_json
from scenelabel.experiments import demo
from scenelabel.io.checkpoints import CheckpointStore
from scenelabel.synth.models import CLASSES

REPO = Path(__file__).resolve().parents[1]
TARGET_SECONDS, TARGET_BYTES = 2 * 3600.0, 8 * 2**30
SEED = 0
VIEWS_PER_SCENE = 3  # the image detectors' frames per training scene (annotated_frames' default)
STAGES = ("windows", "dictionaries", "features", "detectors")


class _Stop(Exception):
    """Ends a child once its stage is done (the next stages run in children of their own)."""


def run_config(base: demo.DemoConfig, per_class: int, detector_scenes: int, ksvd_iter: int) -> demo.DemoConfig:
    """``base`` at ``per_class`` positives per class, with as many dictionary patches per window as
    ``base`` samples, ``ksvd_iter`` K-SVD iterations and ``detector_scenes`` scenes of each kind."""
    pool = len(CLASSES) * min(2 * per_class, base.dictionary_windows)
    quota = [math.ceil(n / _pool_windows(base)) for n in base.n_patches]
    return replace(
        base,
        per_class=per_class,
        n_patches=tuple(q * pool for q in quota),
        ksvd_iter=(ksvd_iter, ksvd_iter),
        detector_scenes=(detector_scenes, detector_scenes),
    )


def _pool_windows(cfg: demo.DemoConfig) -> int:
    """Windows the dictionaries learn from: ``dictionary_windows`` of each class's ``2 per_class``."""
    return len(CLASSES) * min(2 * cfg.per_class, cfg.dictionary_windows)


def _timed(record: list, func):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return func(*args, **kwargs)
        finally:
            record.append(time.perf_counter() - start)

    return wrapper


# --------------------------------------------------------------------------- one stage, in a child


def child(stage: str, work: Path, cfg: demo.DemoConfig, n_jobs: int) -> dict:
    """Run one training stage of ``cfg`` in ``work`` (resuming from the earlier stages' checkpoints)."""
    from scenelabel.features.hmp import HMP3D
    from scenelabel.features.ksvd import KSVD
    from scenelabel.learn.model import SceneModel
    from scenelabel.learn.voxel_classifier import VoxelClassifier
    from scenelabel.scene import training

    store = CheckpointStore(work / "checkpoints", demo.demo_fingerprint(cfg, SEED)).open()
    samples = work / "samples"
    result: dict = {}
    start = time.perf_counter()
    if stage == "windows":
        demo.generate_training_windows(samples, cfg, seed=SEED, n_jobs=n_jobs)
        result["windows"] = sum(
            c["count"] for c in json.loads((samples / "manifest.json").read_text())["classes"].values()
        )
    elif stage == "dictionaries":
        fits, ksvd = [], []
        real_ksvd = KSVD.fit

        def ksvd_fit(self, X, y=None):
            t = time.perf_counter()
            out = real_ksvd(self, X, y)
            ksvd.append(
                {
                    "patches": int(len(X)),
                    "dims": int(X.shape[1]),
                    "iterations": int(self.n_iter_),
                    "seconds": time.perf_counter() - t,
                }
            )
            return out

        def stop(*args, **kwargs):
            raise _Stop

        KSVD.fit = ksvd_fit
        HMP3D.fit = _timed(fits, HMP3D.fit)
        training.window_features = stop
        try:
            demo.train_demo_model(samples, cfg, seed=SEED, n_jobs=n_jobs, checkpoints=store.sub("training"))
        except _Stop:
            pass
        result.update(seconds=fits[0], ksvd=ksvd, pool=_pool_windows(cfg))
    elif stage == "features":
        features, classifiers = [], []
        training.window_features = _timed(features, training.window_features)
        VoxelClassifier.fit = _timed(classifiers, VoxelClassifier.fit)
        model = demo.train_demo_model(samples, cfg, seed=SEED, n_jobs=n_jobs, checkpoints=store.sub("training"))
        store.save("voxel-model", part=model)
        result.update(seconds=sum(features), classifier_seconds=sum(classifiers))
    elif stage == "detectors":
        model = store.load_part("voxel-model", SceneModel.load)
        seconds = {}
        for kind in ("hmp2d", "hog"):
            t = time.perf_counter()
            demo.train_demo_detectors(cfg, model, seed=SEED, kind=kind)
            seconds[kind] = time.perf_counter() - t
        result.update(seconds=sum(seconds.values()), by_kind=seconds, frames=VIEWS_PER_SCENE * sum(cfg.detector_scenes))
    result.setdefault("seconds", time.perf_counter() - start)
    result["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux
    return result


# --------------------------------------------------------------------------- the runs and the fits


def measure(base: demo.DemoConfig, per_class: int, scenes: int, args) -> dict:
    """Every stage of one run, each in its own child process."""
    cfg = run_config(base, per_class, scenes, args.ksvd_iter)
    run = {"per_class": per_class, "detector_scenes": scenes, "config": asdict(cfg), "stages": {}}
    with tempfile.TemporaryDirectory(prefix="demo-full-") as work:
        for stage in STAGES:
            command = [
                sys.executable,
                __file__,
                "--child",
                stage,
                "--work",
                work,
                "--per-class",
                str(per_class),
                "--detector-scenes",
                str(scenes),
                "--ksvd-iter",
                str(args.ksvd_iter),
                "--jobs",
                str(args.jobs),
                "--config",
                args.config,
            ]
            done = subprocess.run(command, capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"stage {stage} of the run at {per_class} per class failed:\n{done.stderr}")
            run["stages"][stage] = json.loads(done.stdout.strip().splitlines()[-1])
            print(
                f"  {per_class:>3} per class, {stage:<12} {run['stages'][stage]['seconds']:8.1f} s "
                f"{run['stages'][stage]['peak_rss_bytes'] / 2**30:6.2f} GiB",
                flush=True,
            )
    return run


def _line(x, y) -> tuple[float, float]:
    """Least-squares intercept and slope of y over x (a constant where every run had the same x)."""
    if len(set(x)) == 1:
        return float(np.mean(y)), 0.0
    slope, intercept = np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)
    return float(intercept), float(slope)


def project(base: demo.DemoConfig, runs: list[dict]) -> dict:
    """Each stage's seconds and peak memory at ``base``'s sizes, from linear fits over the runs."""
    windows = [r["stages"]["windows"]["windows"] for r in runs]
    full_windows = 2 * len(CLASSES) * base.per_class
    pools = [r["stages"]["dictionaries"]["pool"] for r in runs]
    frames = [r["stages"]["detectors"]["frames"] for r in runs]
    full_frames = VIEWS_PER_SCENE * sum(base.detector_scenes)

    def at(x, values, target):
        a, b = _line(x, values)
        return {"intercept": a, "slope": b, "at": target, "value": a + b * target}

    def peak(stage, x, target):
        return at(x, [r["stages"][stage]["peak_rss_bytes"] for r in runs], target)

    out = {}
    for stage, key, x, target in (
        ("windows", "seconds", windows, full_windows),
        ("features", "seconds", windows, full_windows),
        ("classifiers", "classifier_seconds", windows, full_windows),
        ("detectors", "seconds", frames, full_frames),
    ):
        source = "features" if stage == "classifiers" else stage
        out[stage] = {
            "seconds": at(x, [r["stages"][source][key] for r in runs], target),
            "peak_rss_bytes": peak(source, x, target),
        }
    # Dictionaries: patch sampling in the pool's windows, K-SVD per iteration in its patches.
    full_pool = _pool_windows(base)
    sampling = [
        r["stages"]["dictionaries"]["seconds"] - sum(k["seconds"] for k in r["stages"]["dictionaries"]["ksvd"])
        for r in runs
    ]
    layers = []
    for layer in range(2):
        fits = [r["stages"]["dictionaries"]["ksvd"][layer] for r in runs]
        patches = fits[-1]["patches"] / pools[-1] * full_pool  # as many patches per window as the largest run gave
        per_iteration = at([f["patches"] for f in fits], [f["seconds"] / f["iterations"] for f in fits], patches)
        layers.append(
            {
                **per_iteration,
                "iterations": base.ksvd_iter[layer],
                "seconds": per_iteration["value"] * base.ksvd_iter[layer],
            }
        )
    sample_fit = at(pools, sampling, full_pool)
    # Its memory: the patches grow with the pool, the loaded samples with all the windows (at the
    # features stage's growth per window, which holds them too). A run's windows are all in its
    # pool; the full run's are ten times its pool.
    per_window = out["features"]["peak_rss_bytes"]["slope"]
    patches = [
        r["stages"]["dictionaries"]["peak_rss_bytes"] - per_window * (w - p) for r, w, p in zip(runs, windows, pools)
    ]
    memory = at(pools, patches, full_pool)
    memory.update(samples_per_window=per_window, value=memory["value"] + per_window * (full_windows - full_pool))
    out["dictionaries"] = {
        "seconds": {
            "value": sample_fit["value"] + sum(layer["seconds"] for layer in layers),
            "sampling": sample_fit,
            "ksvd_layers": layers,
        },
        "peak_rss_bytes": memory,
    }
    return out


def report(base: demo.DemoConfig, runs: list[dict], projection: dict, args) -> None:
    names = ("windows", "dictionaries", "features", "classifiers", "detectors")
    print()
    print(f"Measured: each stage in its own process, n_jobs {args.jobs}, K-SVD {args.ksvd_iter} iterations per layer")
    header = ["stage", *(f"{r['per_class']} per class: s / GiB" for r in runs)]
    rows = []
    for stage in names:
        source, key = ("features", "classifier_seconds") if stage == "classifiers" else (stage, "seconds")
        memory = "(with features)" if stage == "classifiers" else None
        rows.append(
            [
                stage,
                *(
                    f"{r['stages'][source][key]:.1f} / "
                    f"{memory or format(r['stages'][source]['peak_rss_bytes'] / 2**30, '.2f')}"
                    for r in runs
                ),
            ]
        )
    rows.append(["training windows", *(str(r["stages"]["windows"]["windows"]) for r in runs)])
    rows.append(["dictionary windows", *(str(r["stages"]["dictionaries"]["pool"]) for r in runs)])
    rows.append(
        [
            "K-SVD patches (layers)",
            *("/".join(str(k["patches"]) for k in r["stages"]["dictionaries"]["ksvd"]) for r in runs),
        ]
    )
    rows.append(["detector frames", *(str(r["stages"]["detectors"]["frames"]) for r in runs)])
    print(format_table(rows, header))
    full_windows = 2 * len(CLASSES) * base.per_class
    layers = projection["dictionaries"]["seconds"]["ksvd_layers"]
    print()
    print(
        f"PROJECTED for `scenelabel demo --{args.config}` ({base.per_class} per class: {full_windows} windows; "
        f"dictionaries on {_pool_windows(base)} windows, about {layers[0]['at']:.0f} / {layers[1]['at']:.0f} "
        f"patches x {base.ksvd_iter[0]} / {base.ksvd_iter[1]} K-SVD iterations; detectors on "
        f"{VIEWS_PER_SCENE * sum(base.detector_scenes)} frames), from linear fits over the runs above:"
    )
    rows, total, top = [], 0.0, 0.0
    for stage in names:
        seconds = projection[stage]["seconds"]["value"]
        memory = projection[stage]["peak_rss_bytes"]["value"]
        total += seconds
        top = max(top, memory)
        rows.append([stage, f"{seconds:.0f}", f"{seconds / 60:.1f}", f"{memory / 2**30:.2f}"])
    rows.append(["training, total", f"{total:.0f}", f"{total / 60:.1f}", f"{top / 2**30:.2f} (largest stage)"])
    print(format_table(rows, ["stage", "projected s", "min", "projected peak GiB"]))
    share = {stage: projection[stage]["seconds"]["value"] / total for stage in names}
    first = max(share, key=share.get)
    print(
        f"largest share: {first} ({100 * share[first]:.0f} % of the projected training time); K-SVD "
        f"{sum(layer['seconds'] for layer in layers) / 60:.1f} of the dictionaries' "
        f"{projection['dictionaries']['seconds']['value'] / 60:.1f} min"
    )
    for what, value, target, unit in (
        ("wall time", total / 3600, TARGET_SECONDS / 3600, "h"),
        ("peak memory", top / 2**30, TARGET_BYTES / 2**30, "GiB"),
    ):
        verdict = "within" if value <= target else "OVER"
        print(f"projected {what}: {value:.2f} {unit} against the target {target:.0f} {unit}: {verdict} the target")
    print(
        "These are PROJECTIONS from the measured runs above (linear fits, extrapolated "
        f"{full_windows / max(r['stages']['windows']['windows'] for r in runs):.0f}x in windows), not a measured "
        "full run; they cover the training stages only (validation and test scenes are not measured)."
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--per-class", type=int, nargs="+", default=[4, 8, 16], help="positives per class, per run")
    parser.add_argument(
        "--detector-scenes",
        type=int,
        nargs="+",
        default=[1, 1, 2],
        help="tabletop and furniture scenes of each run's image detectors (one per run)",
    )
    parser.add_argument("--ksvd-iter", type=int, default=1, help="K-SVD iterations per layer in the runs")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (the demo's -j)")
    parser.add_argument("--config", default="full", choices=sorted(demo.CONFIGS), help="the configuration projected")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "demo_full.json")
    parser.add_argument(
        "--from", dest="saved", type=Path, help="measure nothing: project the runs of this results file again"
    )
    parser.add_argument("--child", choices=STAGES, help=argparse.SUPPRESS)
    parser.add_argument("--work", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    base = demo.CONFIGS[args.config]
    if args.child:
        cfg = run_config(base, args.per_class[0], args.detector_scenes[0], args.ksvd_iter)
        print(json.dumps(child(args.child, args.work, cfg, args.jobs)))
        return 0
    if len(args.per_class) != len(args.detector_scenes) or len(args.per_class) < 2:
        parser.error("give at least two runs, as many --detector-scenes as --per-class")
    if args.saved is not None:
        results = json.loads(args.saved.read_text(encoding="utf-8"))
        args.config, args.ksvd_iter, args.jobs = results["config"], *results["settings"].values()
        base = demo.CONFIGS[args.config]
        print(f"the runs measured in {args.saved}, projected again")
    else:
        load = os.getloadavg()[0]
        started = time.perf_counter()
        print(
            f"scenelabel demo --{args.config}: training stages at {base.resolution} voxels, M1={base.n_atoms[0]}, "
            f"M2={base.n_atoms[1]}, T={base.n_nonzero_coefs[0]}/{base.n_nonzero_coefs[1]}; runs at "
            f"{', '.join(map(str, args.per_class))} positives per class"
        )
        runs = [measure(base, n, k, args) for n, k in zip(args.per_class, args.detector_scenes)]
        results = {
            "benchmark": "demo_full",
            "note": "projections from the measured runs (linear fits); training stages only",
            "config": args.config,
            "target": {"seconds": TARGET_SECONDS, "bytes": TARGET_BYTES},
            "settings": {"ksvd_iter": args.ksvd_iter, "jobs": args.jobs},
            "runs": runs,
            "benchmark_seconds": round(time.perf_counter() - started, 1),
            "machine": {
                "cpu_count": os.cpu_count(),
                "platform": platform.platform(),
                "load_average_1min": [load, os.getloadavg()[0]],
            },
        }
    results["projection"] = project(base, results["runs"])
    report(base, results["runs"], results["projection"], args)
    write_json(args.out, results)
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
