"""Mutation fuzzing of every reader and the model loader, each input in a memory-limited worker.

Seeds are small valid files made here with scenelabel's own writers (PCD in every DATA kind,
PLY clouds and meshes, text clouds, OBJ / OFF / STL / GLB meshes, images, camera JSON, ``.log``
trajectories, a tiny saved model) plus the small files of ``../shared/data`` when it is there.
Each input is one seed with one to four mutations (bit flips, interesting integers in text or
binary, cut, repeated or inserted bytes, header numbers replaced, for models JSON values
replaced) or, for PCD, PLY and OFF, a header generated from scratch. Each input runs in a
worker process under ``RLIMIT_AS`` = 1 GiB with a 10 s limit, through what ``scenelabel info``
does for clouds and meshes (read, then summarise), the RGB-D readers for the others and
``SceneModel.load`` for models.

A crash is any exception other than scenelabel's own errors (MemoryError and RecursionError
included), a signal, or a hang over 10 s. Crashing inputs are saved under ``--crashes``; a
table per target is printed and the figures written as JSON.

    python benchmarks/fuzz.py [--inputs 20000] [--targets pcd,ply,...] [--jobs 2] [--seed 0]
        [--out benchmarks/results/fuzz.json] [--crashes benchmarks/results/fuzz-crashes]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import queue
import random
import re
import shutil
import tempfile
import threading
import time
import traceback
import warnings
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
MEMORY_LIMIT = 1 << 30
TIMEOUT_S = 10.0
TARGETS = ("pcd", "ply", "text", "mesh", "camera", "trajectory", "depth", "color", "model")
_SEED_BYTES = 64 * 1024  # larger real files make slow inputs without finding more
_INTERESTING = [
    0,
    1,
    -1,
    2,
    3,
    7,
    8,
    127,
    128,
    255,
    256,
    65535,
    65536,
    2**31 - 1,
    2**31,
    2**32 - 1,
    2**32,
    2**63 - 1,
    2**63,
    2**64,
]
_TEXT_VALUES = [str(v) for v in _INTERESTING] + [
    "-2147483648",
    "1e400",
    "-1e400",
    "nan",
    "inf",
    "-0",
    "0.5",
    "1" * 400,
    "",
]
_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


# ------------------------------------------------------------------------------------- seeds


def _cloud(n: int = 12):
    import numpy as np

    from scenelabel.types import PointCloud

    rng = np.random.default_rng(n)
    return PointCloud(
        xyz=rng.normal(size=(n, 3)).astype(np.float32),
        rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8),
        normals=np.tile(np.float32([0, 0, 1]), (n, 1)),
        fields={"label": rng.integers(0, 4, n).astype(np.uint32), "intensity": rng.random(n).astype(np.float32)},
    )


def _written(write, suffix: str) -> bytes:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"seed{suffix}"
        write(path)
        return path.read_bytes()


def _real(patterns: tuple[str, ...], limit: int = 8) -> list[tuple[str, bytes]]:
    """Up to ``limit`` of the smallest real files matching the patterns, when ../shared/data is there."""
    if not DATA.is_dir():
        return []
    files = sorted(
        (p for pattern in patterns for p in DATA.rglob(pattern) if p.stat().st_size <= _SEED_BYTES),
        key=lambda p: p.stat().st_size,
    )
    step = max(1, len(files) // limit)
    return [(p.suffix.lower(), p.read_bytes()) for p in files[::step][:limit]]


def make_seeds(target: str, folder: Path) -> list[tuple[str, bytes]]:
    """(suffix, bytes) seeds of a target; for ``model``, one saved model folder as its files' bytes, JSON-encoded."""
    import cv2
    import numpy as np
    import trimesh

    from scenelabel.io import clouds, rgbd
    from scenelabel.io.pcd import write_pcd
    from scenelabel.types import CameraIntrinsics

    cloud = _cloud()
    if target == "pcd":
        seeds = [
            (".pcd", _written(lambda p, d=d: write_pcd(p, cloud, data=d), ".pcd"))
            for d in ("ascii", "binary", "binary_compressed")
        ]
        wide = cloud.with_fields(
            histogram=np.arange(36, dtype=np.float32).reshape(12, 3), big=np.arange(12, dtype=np.int64) << 40
        )
        seeds += [(".pcd", _written(lambda p: write_pcd(p, wide, data="ascii"), ".pcd"))]
        return seeds + _real(("*.pcd",))
    if target == "ply":
        seeds = [
            (".ply", _written(lambda p, b=b: clouds.write_cloud(p, cloud, binary=b), ".ply")) for b in (True, False)
        ]
        box = trimesh.creation.box()
        seeds += [(".ply", box.export(file_type="ply", encoding=e)) for e in ("binary", "ascii")]
        return seeds + _real(("*.ply",))
    if target == "text":
        seeds = [(s, _written(lambda p: clouds.write_cloud(p, cloud), s)) for s in (".xyz", ".txt")]
        return seeds + [
            (".pts", b"3\n0 0 0 5\n1 0 0 6\n0 1 0 7\n"),
            (".xyz", b"# x y z i r g b\n0 0 0 1 255 0 0\n1 2 3 0.5 0 255 0\n"),
        ]
    if target == "mesh":
        box = trimesh.creation.box()
        seeds = [
            (".obj", box.export(file_type="obj").encode()),
            (".off", box.export(file_type="off").encode()),
            (".stl", box.export(file_type="stl")),
            (".stl", box.export(file_type="stl_ascii").encode()),
            (".glb", box.export(file_type="glb")),
            (".ply", box.export(file_type="ply")),
        ]
        seeds += [(".off", b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n4 0 1 2 3 255 0 0\n3 0 2 3\n")]
        return seeds + _real(("*.off", "*.obj", "*.stl", "*.glb"), limit=6)
    if target == "camera":
        seeds = [
            (".json", _written(lambda p, k=k: rgbd.write_intrinsics(p, k), ".json"))
            for k in (CameraIntrinsics.kinect(), CameraIntrinsics(64, 48, 50.0, 51.0, 31.5, 23.5))
        ]
        return seeds + _real(("camera*.json",))
    if target == "trajectory":
        poses = [np.eye(4), np.diag([1.0, -1.0, -1.0, 1.0])]
        return [(".log", _written(lambda p: rgbd.write_trajectory(p, poses), ".log"))] + _real(("*.log",), limit=3)
    if target == "depth":
        depth = np.linspace(0.5, 4.0, 16 * 12).reshape(12, 16)
        seeds = [(".png", _written(lambda p: rgbd.write_depth(p, depth), ".png"))]
        seeds += [
            (s, _written(lambda p: cv2.imwrite(str(p), (depth * 1000).astype(np.uint16)), s)) for s in (".tiff", ".pgm")
        ]
        seeds += [(".tiff", _written(lambda p: cv2.imwrite(str(p), depth.astype(np.float32)), ".tiff"))]
        return seeds + _real(("depth*.png", "*depth*.png"), limit=2)
    if target == "color":
        image = np.random.default_rng(0).integers(0, 256, (12, 16, 3), dtype=np.uint8)
        seeds = [
            (s, _written(lambda p, s=s: rgbd.write_color(p, image), s))
            for s in (".png", ".jpg", ".bmp", ".ppm", ".tiff")
        ]
        return seeds + _real(("*.jpg",), limit=2)
    if target == "model":
        path = _tiny_model(folder / "model")
        files = {
            str(p.relative_to(path)): p.read_bytes().decode("latin-1") for p in sorted(path.rglob("*")) if p.is_file()
        }
        return [("", json.dumps(files).encode())]
    raise ValueError(f"unknown target {target!r}")


def _tiny_model(path: Path) -> Path:
    """A two-class model small enough to load in milliseconds."""
    import numpy as np

    from scenelabel.features.hmp import HMP3D
    from scenelabel.learn.model import SceneModel
    from scenelabel.learn.voxel_classifier import VoxelClassifier
    from scenelabel.types import LabelSet, VoxelGrid

    rng = np.random.default_rng(0)
    grids = []
    for k in range(8):
        coords = np.unique(rng.integers(2, 10, (120, 3)), axis=0)
        normals = rng.normal(size=(len(coords), 3))
        grids.append(
            VoxelGrid(
                np.zeros(3),
                0.01,
                (12, 12, 12),
                coords,
                {"normal": (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)},
            )
        )
    hmp = HMP3D(
        n_atoms=(6, 8),
        n_nonzero_coefs=(2, 2),
        patch_size=3,
        pool_size=3,
        layer2_patch=2,
        n_patches=(500, 100),
        ksvd_iter=(1, 1),
        random_state=0,
    ).fit(grids)
    X, y = hmp.transform(grids), np.arange(8) % 2
    with warnings.catch_warnings():  # random windows: the calibration falls back to the prior, as it should
        warnings.simplefilter("ignore", RuntimeWarning)
        classifiers = {
            "box": VoxelClassifier(random_state=0).fit(X, y),
            "slab": VoxelClassifier(random_state=0).fit(X, 1 - y),
        }
    model = SceneModel(
        hmp,
        classifiers,
        LabelSet.from_names(["box", "slab"]),
        {"box": [0.12] * 3, "slab": [0.5, 0.5, 0.1]},
        {"box": "tabletop", "slab": "furniture"},
        12,
        ("normal",),
    )
    return model.save(path)


# --------------------------------------------------------------------------------- mutations


def _mutate_bytes(rng: random.Random, data: bytes) -> bytes:
    data = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(8)
        pos = rng.randrange(len(data) + 1)
        if op == 0 and data:  # flip a bit
            i = min(pos, len(data) - 1)
            data[i] ^= 1 << rng.randrange(8)
        elif op == 1 and data:  # an interesting byte
            data[min(pos, len(data) - 1)] = rng.choice(
                [0, 1, 0x7F, 0x80, 0xFF, ord("-"), ord("9"), ord("\n"), ord(" ")]
            )
        elif op == 2:  # an interesting binary integer
            size = rng.choice([1, 2, 4, 8])
            value = rng.choice(_INTERESTING) % (1 << (8 * size))
            data[pos : pos + size] = value.to_bytes(size, rng.choice(["little", "big"]))
        elif op == 3:  # replace a number in the text (headers, counts, values)
            numbers = list(_NUMBER.finditer(bytes(data[:4096])))
            if numbers:
                m = rng.choice(numbers)
                data[m.start() : m.end()] = rng.choice(_TEXT_VALUES).encode()
        elif op == 4:  # cut
            del data[pos : pos + rng.choice([1, 4, 64, len(data)])]
        elif op == 5:  # repeat a chunk
            chunk = data[pos : pos + rng.choice([1, 8, 64, 512])]
            data[pos:pos] = chunk * rng.choice([1, 2, 16])
        elif op == 6:  # insert random bytes
            data[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.choice([1, 4, 16])))
        else:  # repeat a line
            lines = bytes(data).split(b"\n")
            i = rng.randrange(len(lines))
            lines.insert(i, lines[i])
            data = bytearray(b"\n".join(lines))
    return bytes(data)


def _generated_header(rng: random.Random, target: str) -> bytes | None:
    """A header made from scratch with interesting counts, and random data after it."""
    count = lambda: rng.choice(_TEXT_VALUES[:24] + [str(rng.randrange(100))])  # noqa: E731
    body = bytes(rng.randrange(256) for _ in range(rng.choice([0, 4, 60, 400])))
    if target == "pcd":
        n = rng.randint(1, 4)
        fields = " ".join(rng.choice(["x", "y", "z", "rgb", "label", "_", "normal_x"]) for _ in range(n))
        lines = [
            f"FIELDS {fields}",
            "SIZE " + " ".join(count() for _ in range(n)),
            "TYPE " + " ".join(rng.choice("IUFX") for _ in range(n)),
            "COUNT " + " ".join(count() for _ in range(n)),
            f"WIDTH {count()}",
            f"HEIGHT {count()}",
            f"POINTS {count()}",
            "DATA " + rng.choice(["ascii", "binary", "binary_compressed"]),
        ]
        rng.shuffle(lines[1:7])
        return ("\n".join(lines) + "\n").encode() + body
    if target == "ply":
        lines = ["ply", "format " + rng.choice(["ascii", "binary_little_endian", "binary_big_endian"]) + " 1.0"]
        for name in rng.sample(["vertex", "face", "edge"], rng.randint(1, 3)):
            lines.append(f"element {name} {count()}")
            for prop in rng.sample(["x", "y", "z", "red", "label"], rng.randint(0, 4)):
                lines.append(f"property {rng.choice(['float', 'uchar', 'int', 'double', 'short'])} {prop}")
            if name == "face" and rng.random() < 0.8:
                lines.append(
                    f"property list {rng.choice(['uchar', 'int', 'char'])} {rng.choice(['int', 'uint'])} vertex_indices"
                )
        return ("\n".join(lines + ["end_header"]) + "\n").encode() + body
    if target == "mesh":
        return (
            f"OFF\n{count()} {count()} 0\n".encode() + b"0 0 0\n1 0 0\n0 1 0\n" + f"3 0 1 {count()}\n".encode() + body
        )
    return None


def _mutate_model(rng: random.Random, files: dict[str, str]) -> dict[str, str]:
    files = dict(files)
    name = rng.choice(sorted(files))
    if name.endswith(".json") and rng.random() < 0.7:  # replace one JSON value by an odd one
        doc = json.loads(files[name])
        paths = list(_json_paths(doc))
        if paths:
            keys = rng.choice(paths)
            odd = rng.choice(
                [None, -1, 0, 5, 2**63, 1e308, "x", "", [], {}, [[[]]], True, "1e400", "../..", "/", [1, 2]]
            )
            target = doc
            for key in keys[:-1]:
                target = target[key]
            target[keys[-1]] = odd
            files[name] = json.dumps(doc)
            return files
    files[name] = _mutate_bytes(rng, files[name].encode("latin-1")).decode("latin-1")
    return files


def _json_paths(doc, prefix=()):
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for key, value in items:
        yield prefix + (key,)
        yield from _json_paths(value, prefix + (key,))


def make_input(target: str, seeds: list[tuple[str, bytes]], seed: int, index: int) -> tuple[str, bytes]:
    """The index-th input of a target: the same for the same seed, whatever the order of work."""
    rng = random.Random(f"{seed}/{target}/{index}")
    if target == "model":
        return "", json.dumps(_mutate_model(rng, json.loads(seeds[0][1]))).encode()
    if rng.random() < 0.15:
        generated = _generated_header(rng, target)
        if generated is not None:
            return (".pcd" if target == "pcd" else ".ply" if target == "ply" else ".off"), generated
    suffix, data = rng.choice(seeds)
    return suffix, _mutate_bytes(rng, data)


# ----------------------------------------------------------------------------------- workers


def _run_one(target: str, path: Path) -> None:
    from scenelabel.io import rgbd
    from scenelabel.io.info import file_info
    from scenelabel.learn.model import SceneModel

    if target in ("pcd", "ply", "text", "mesh"):
        file_info(path)  # what `scenelabel info` does: read, then summarise
    elif target == "camera":
        rgbd.read_intrinsics(path)
    elif target == "trajectory":
        rgbd.read_trajectory(path)
    elif target == "depth":
        rgbd.read_depth(path)
    elif target == "color":
        rgbd.read_color(path)
    else:
        SceneModel.load(path)


def _worker(conn, scratch: str) -> None:
    import resource

    import scenelabel.io.info  # noqa: F401  (imports before the limit: they are not the input's memory)
    import scenelabel.learn.model  # noqa: F401
    from scenelabel.errors import ScenelabelError

    warnings.simplefilter("ignore")
    # libpng and OpenCV print their complaints on fd 2: silence them, the outcome comes back by pipe
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    conn.send("ready")
    while True:
        job = conn.recv()
        if job is None:
            return
        target, suffix, data = job
        path = Path(scratch) / f"input{suffix}"
        if target == "model":
            shutil.rmtree(path, ignore_errors=True)
            for name, text in json.loads(data).items():
                (path / name).parent.mkdir(parents=True, exist_ok=True)
                (path / name).write_bytes(text.encode("latin-1"))
        else:
            path.write_bytes(data)
        try:
            _run_one(target, path)
            conn.send(("ok", ""))
        except ScenelabelError:
            conn.send(("refused", ""))
        except BaseException as exc:  # noqa: BLE001  (everything else is what we are looking for)
            frame = traceback.extract_tb(exc.__traceback__)[-1]
            conn.send(("crash", f"{type(exc).__name__} at {Path(frame.filename).name}:{frame.name}: {str(exc)[:120]}"))


class _Worker:
    def __init__(self, context, scratch: Path):
        self.scratch = scratch
        self.context = context
        self._start()

    def _start(self) -> None:
        self.conn, child = self.context.Pipe()
        self.process = self.context.Process(target=_worker, args=(child, str(self.scratch)), daemon=True)
        self.process.start()
        child.close()
        self.conn.recv()  # "ready"

    def run(self, job) -> tuple[str, str]:
        self.conn.send(job)
        if self.conn.poll(TIMEOUT_S):
            try:
                return self.conn.recv()
            except EOFError:
                pass
        else:
            self.process.kill()
            self.process.join()
            self._start()
            return "crash", f"hang over {TIMEOUT_S:.0f} s"
        self.process.join()
        code = self.process.exitcode
        self._start()
        return "crash", f"killed by signal {-code}" if code and code < 0 else f"worker exited with {code}"

    def close(self) -> None:
        self.conn.send(None)
        self.process.join(5)


def fuzz(targets: list[str], inputs: int, jobs: int, seed: int, crashes: Path) -> dict:
    """Run ``inputs`` mutated inputs per target over ``jobs`` workers; the figures per target."""
    work: queue.Queue = queue.Queue()
    results: dict[str, Counter] = {t: Counter() for t in targets}
    signatures: dict[str, Counter] = {t: Counter() for t in targets}
    lock = threading.Lock()
    with tempfile.TemporaryDirectory() as folder:
        seeds = {t: make_seeds(t, Path(folder)) for t in targets}
        for index in range(inputs):
            for t in targets:
                work.put((t, index))
        context = multiprocessing.get_context("spawn")

        def drive(k: int) -> None:
            scratch = Path(folder) / f"worker{k}"
            scratch.mkdir()
            worker = _Worker(context, scratch)
            while True:
                try:
                    target, index = work.get_nowait()
                except queue.Empty:
                    break
                suffix, data = make_input(target, seeds[target], seed, index)
                outcome, detail = worker.run((target, suffix, data))
                with lock:
                    results[target][outcome] += 1
                    if outcome == "crash":
                        signatures[target][detail] += 1
                        if signatures[target][detail] <= 3:
                            _save(crashes / target, index, suffix, data, detail)
            worker.close()

        threads = [threading.Thread(target=drive, args=(k,)) for k in range(jobs)]
        start = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        wall = time.perf_counter() - start
    return {
        "targets": {
            t: {
                "inputs": sum(results[t].values()),
                "accepted": results[t]["ok"],
                "refused": results[t]["refused"],
                "crashes": results[t]["crash"],
                "crash_kinds": dict(signatures[t].most_common()),
            }
            for t in targets
        },
        "seeds": {t: len(seeds[t]) for t in targets},
        "wall_s": round(wall, 1),
    }


def _save(folder: Path, index: int, suffix: str, data: bytes, detail: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    name = f"{index}-{re.sub(r'[^A-Za-z0-9]+', '_', detail)[:60]}"
    if suffix:
        (folder / f"{name}{suffix}").write_bytes(data)
    else:  # a model folder, kept as its files
        for file, text in json.loads(data).items():
            (folder / name / file).parent.mkdir(parents=True, exist_ok=True)
            (folder / name / file).write_bytes(text.encode("latin-1"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--inputs", type=int, default=20_000, help="inputs per target")
    parser.add_argument("--targets", default=",".join(TARGETS), help=f"comma-separated, of {', '.join(TARGETS)}")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "fuzz.json")
    parser.add_argument("--crashes", type=Path, default=REPO / "benchmarks" / "results" / "fuzz-crashes")
    args = parser.parse_args()
    targets = [t for t in args.targets.split(",") if t]
    unknown = set(targets) - set(TARGETS)
    if unknown:
        parser.error(f"unknown targets {', '.join(sorted(unknown))}; expected some of {', '.join(TARGETS)}")
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[name] = "1"  # one thread per worker: --jobs sets the parallelism
    report = fuzz(targets, args.inputs, args.jobs, args.seed, args.crashes)
    report.update(
        inputs_per_target=args.inputs,
        jobs=args.jobs,
        seed=args.seed,
        memory_limit_bytes=MEMORY_LIMIT,
        timeout_s=TIMEOUT_S,
        real_data=DATA.is_dir(),
    )
    print(f"{'target':<12}{'inputs':>9}{'accepted':>10}{'refused':>10}{'crashes':>9}  kinds of crash")
    for t, row in report["targets"].items():
        kinds = "; ".join(f"{n} x {k}" for k, n in list(row["crash_kinds"].items())[:3])
        print(f"{t:<12}{row['inputs']:>9}{row['accepted']:>10}{row['refused']:>10}{row['crashes']:>9}  {kinds}")
    total = sum(r["inputs"] for r in report["targets"].values())
    print(
        f"{total} inputs, {sum(r['crashes'] for r in report['targets'].values())} crashes, "
        f"{report['wall_s']} s on {args.jobs} workers"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
