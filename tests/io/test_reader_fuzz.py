"""Property: every reader, given a mutated file, returns or raises a ScenelabelError, nothing else.

Seeds are small valid files written here (and, when ``../shared/data`` is present, a few small
real ones); hypothesis overwrites bytes with interesting integers, replaces header numbers,
cuts and repeats slices. The budget is fixed and derandomised so that CI runs the same inputs
in a few seconds; ``benchmarks/fuzz.py`` runs the long campaign under a memory limit.
"""

from __future__ import annotations

import re
import tempfile
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scenelabel.errors import ScenelabelError
from scenelabel.io import rgbd
from scenelabel.io.clouds import write_cloud
from scenelabel.io.info import file_info
from scenelabel.io.pcd import write_pcd
from scenelabel.types import CameraIntrinsics, PointCloud
from tests.conftest import DATA_ROOT

_INTEGERS = [0, 1, -1, 255, 65535, 2**31 - 1, 2**31, 2**32 - 1, 2**63, 2**64]
_TEXT = [str(v).encode() for v in _INTEGERS] + [b"1e400", b"nan", b"-0", b"9" * 30, b""]
_NUMBER = re.compile(rb"-?\d+")
_SETTINGS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _file(write, suffix: str) -> bytes:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"seed{suffix}"
        write(path)
        return path.read_bytes()


@lru_cache(maxsize=None)
def _generated(target: str) -> tuple[tuple[str, bytes], ...]:
    """Small valid files of a target, made with scenelabel's writers and trimesh."""
    rng = np.random.default_rng(0)
    cloud = PointCloud(
        xyz=rng.normal(size=(6, 3)).astype(np.float32),
        rgb=rng.integers(0, 256, (6, 3), dtype=np.uint8),
        fields={"label": np.arange(6, dtype=np.uint32), "big": np.arange(6, dtype=np.int64) << 20},
    )
    box = trimesh.creation.box()
    depth = np.linspace(0.5, 4.0, 48).reshape(6, 8)
    seeds = {
        "pcd": [
            (".pcd", _file(lambda p, d=d: write_pcd(p, cloud, data=d), ".pcd"))
            for d in ("ascii", "binary", "binary_compressed")
        ],
        "ply": [(".ply", _file(lambda p, b=b: write_cloud(p, cloud, binary=b), ".ply")) for b in (True, False)]
        + [(".ply", box.export(file_type="ply", encoding=e)) for e in ("binary", "ascii")],
        "text": [(".xyz", _file(lambda p: write_cloud(p, cloud), ".xyz")), (".pts", b"2\n0 0 0 5\n1 0 0 6\n")],
        "mesh": [
            (".obj", box.export(file_type="obj").encode()),
            (".off", box.export(file_type="off").encode()),
            (".stl", box.export(file_type="stl")),
            (".glb", box.export(file_type="glb")),
        ],
        "camera": [
            (
                ".json",
                _file(lambda p: rgbd.write_intrinsics(p, CameraIntrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)), ".json"),
            )
        ],
        "trajectory": [(".log", _file(lambda p: rgbd.write_trajectory(p, [np.eye(4)] * 2), ".log"))],
        "depth": [
            (".png", _file(lambda p: rgbd.write_depth(p, depth), ".png")),
            (".tiff", _file(lambda p: cv2.imwrite(str(p), depth.astype(np.float32)), ".tiff")),
        ],
        "color": [
            (s, _file(lambda p, s=s: rgbd.write_color(p, rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)), s))
            for s in (".png", ".jpg", ".bmp")
        ],
    }
    return tuple(seeds[target])


_REAL = {
    "pcd": "pcl-test/*.pcd",
    "ply": "pcl-test/*.ply",
    "mesh": "modelnet40-samples/**/*.off",
    "camera": "open3d-testdata/camera*.json",
    "trajectory": "open3d-testdata/**/*.log",
    "depth": "open3d-testdata/RGBD/depth/*.png",
    "color": "open3d-testdata/RGBD/color/*.jpg",
}


@lru_cache(maxsize=None)
def _real(target: str) -> tuple[tuple[str, bytes], ...]:
    """The three smallest real files of a target under ../shared/data (none when it is absent)."""
    files = sorted(DATA_ROOT.glob(_REAL[target]), key=lambda p: p.stat().st_size)[:3] if DATA_ROOT.is_dir() else []
    return tuple((p.suffix.lower(), p.read_bytes()) for p in files)


_READERS = {
    "pcd": file_info,
    "ply": file_info,
    "text": file_info,
    "mesh": file_info,  # what `scenelabel info` does
    "camera": rgbd.read_intrinsics,
    "trajectory": rgbd.read_trajectory,
    "depth": rgbd.read_depth,
    "color": rgbd.read_color,
}

_edit = st.tuples(
    st.sampled_from(["integer", "number", "cut", "repeat"]),
    st.integers(0, 1 << 16),
    st.integers(0, len(_INTEGERS) - 1),
    st.sampled_from([1, 2, 4, 8]),
    st.booleans(),
)


def _mutate(data: bytes, edits) -> bytes:
    """Apply edits: an interesting integer over some bytes, a header number replaced, a slice cut or repeated."""
    data = bytearray(data)
    for op, where, which, size, big in edits:
        pos = where % (len(data) + 1)
        if op == "integer":
            data[pos : pos + size] = (_INTEGERS[which] % (1 << 8 * size)).to_bytes(size, "big" if big else "little")
        elif op == "number":
            numbers = list(_NUMBER.finditer(bytes(data[:2048])))
            if numbers:
                m = numbers[where % len(numbers)]
                data[m.start() : m.end()] = _TEXT[which % len(_TEXT)]
        elif op == "cut":
            del data[pos : pos + size * (64 if big else 1)]
        else:
            data[pos:pos] = data[pos : pos + size * 8] * (16 if big else 1)
    return bytes(data)


def _check(target: str, seeds) -> None:
    if not seeds:
        pytest.skip(f"no real {target} files under {DATA_ROOT}")

    @_SETTINGS
    @given(seed=st.sampled_from(seeds), edits=st.lists(_edit, min_size=1, max_size=4))
    def run(seed, edits):
        suffix, data = seed
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / f"input{suffix}"
            path.write_bytes(_mutate(data, edits))
            try:
                _READERS[target](path)
            except ScenelabelError:
                pass

    run()


@pytest.mark.filterwarnings("ignore")
@pytest.mark.parametrize("target", sorted(_READERS))
def test_mutated_files_give_only_project_errors(target):
    _check(target, _generated(target))


@pytest.mark.filterwarnings("ignore")
@pytest.mark.parametrize("target", sorted(_REAL))
def test_mutated_real_files_give_only_project_errors(target):
    _check(target, _real(target))
