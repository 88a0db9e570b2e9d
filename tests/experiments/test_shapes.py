import json

import numpy as np
import pytest
import trimesh

from scenelabel.cli import main
from scenelabel.errors import FormatError, InvalidInputError
from scenelabel.experiments.shapes import DATASETS, mesh_to_grid, read_cla, run_shape_benchmark
from tests.conftest import data_path

# Tiny settings: 24 voxels, 8 + 16 atoms, a few K-SVD iterations.
TINY = dict(resolution=24, n_atoms=(8, 16), n_nonzero_coefs=(2, 3), n_patches=(3000, 300), ksvd_iter=(2, 2))


def _primitive(kind: str, seed: int) -> trimesh.Trimesh:
    rng = np.random.default_rng(seed)
    if kind == "box":
        mesh = trimesh.creation.box(extents=rng.uniform(0.5, 1.0, 3))
    elif kind == "ball":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=rng.uniform(0.5, 1.0))
    else:
        mesh = trimesh.creation.cylinder(radius=0.15, height=rng.uniform(1.5, 2.0), sections=16)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(0, 0.3), [0, 0, 1]))
    return mesh


def _write(mesh: trimesh.Trimesh, path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(trimesh.exchange.off.export_off(mesh))


@pytest.fixture(scope="module")
def modelnet(tmp_path_factory):
    root = tmp_path_factory.mktemp("modelnet")
    for c, kind in enumerate(("box", "ball", "rod")):
        for split, n in (("train", 3), ("test", 2)):
            for i in range(n):
                _write(
                    _primitive(kind, 100 * c + 10 * (split == "test") + i), root / kind / split / f"{kind}_{i:04d}.off"
                )
    return root


@pytest.fixture(scope="module")
def psb(tmp_path_factory):
    root = tmp_path_factory.mktemp("psb")
    cla = root / "benchmark" / "classification" / "v1" / "base"
    cla.mkdir(parents=True)
    next_id = 0
    for split, n in (("train", 2), ("test", 3)):
        lines = ["PSB 1", f"4 {3 * n}", ""]
        for c, kind in enumerate(("box", "ball", "rod")):
            lines += ["", f"{kind} 0 {n}"]
            for i in range(n):
                lines.append(str(next_id))
                _write(_primitive(kind, next_id), root / "benchmark" / "db" / "0" / f"m{next_id}" / f"m{next_id}.off")
                next_id += 1
        lines += ["", "absent 0 1", "99"]  # listed but not on disk: skipped
        (cla / f"{split}.cla").write_text("\n".join(lines) + "\n")
    return root


def test_mesh_to_grid_is_a_centred_cube_of_outward_normals(tmp_path):
    _write(trimesh.creation.box(extents=(2.0, 1.0, 0.5)), tmp_path / "box.off")
    grid = mesh_to_grid(tmp_path / "box.off", resolution=20)
    assert grid.shape == (20, 20, 20)
    assert grid.coords[:, 0].min() == 0 and grid.coords[:, 0].max() == 19  # the longest edge spans the cube
    centres = grid.centers()
    normals = grid.attributes["normal"]
    assert (np.einsum("ij,ij->i", centres, normals) > 0).mean() > 0.95


def test_modelnet_end_to_end_with_cache_resume(modelnet, tmp_path):
    first = run_shape_benchmark("modelnet", modelnet, cache_dir=tmp_path / "cache", **TINY)
    assert first["counts"] == {"train": {"models": 9, "classes": 3}, "test": {"models": 6, "classes": 3}}
    assert first["cache"] == {"model_cached": False, "features_computed": 15, "features_cached": 0}
    assert 0 <= first["accuracy"]["svm"] <= 100 and first["accuracy"]["nn"] >= 50  # boxes, balls and rods differ
    assert first["settings"]["n_atoms"] == (8, 16) and first["anchors"] == {}  # no published ModelNet figures
    second = run_shape_benchmark("modelnet", modelnet, cache_dir=tmp_path / "cache", **TINY)
    assert second["cache"] == {"model_cached": True, "features_computed": 0, "features_cached": 15}
    assert second["accuracy"] == first["accuracy"]


def test_psb_leave_one_out_and_dask(psb, tmp_path):
    pytest.importorskip("dask.distributed")
    from dask.distributed import LocalCluster

    local = run_shape_benchmark("psb", psb, cache_dir=tmp_path / "local", **TINY)
    assert local["counts"] == {"train": {"models": 6, "classes": 3}, "test": {"models": 9, "classes": 3}}
    assert local["accuracy"]["protocol"] == "leave-one-out over test"
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        remote = run_shape_benchmark(
            "psb", psb, cache_dir=tmp_path / "dask", scheduler=cluster.scheduler_address, **TINY
        )
    assert remote["cache"]["features_computed"] == 9
    assert remote["accuracy"] == local["accuracy"]


def test_cli_prints_the_table_and_writes_json(modelnet, tmp_path, capsys):
    out = tmp_path / "r.json"
    code = main(
        [
            "--quiet",
            "bench",
            "shapes",
            "--dataset",
            "modelnet",
            "--root",
            str(modelnet),
            "--resolution",
            "24",
            "--atoms",
            "8,16",
            "--sparsity",
            "2,3",
            "--patches",
            "3000,300",
            "--ksvd-iter",
            "2,2",
            "--cache",
            str(tmp_path / "cache"),
            "-o",
            str(out),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "(paper)" not in printed and "HMP3D (ours)" in printed  # the PSB paper's rows are not ModelNet's
    assert "subset present: 6 of the 908 test models, 3 of 10 classes" in printed
    result = json.loads(out.read_text())
    assert result["settings"]["resolution"] == 24 and set(result["accuracy"]) == {"nn", "svm", "protocol"}


def test_bad_roots_are_clear_errors(tmp_path, capsys):
    assert main(["bench", "shapes", "--dataset", "psb", "--root", str(tmp_path)]) == 2
    assert "not a PSB folder" in capsys.readouterr().err
    with pytest.raises(InvalidInputError, match="unknown shape dataset"):
        run_shape_benchmark("shrec", tmp_path)
    (tmp_path / "bad.cla").write_text("hello\n")
    with pytest.raises(FormatError, match="not a PSB .cla file"):
        read_cla(tmp_path / "bad.cla")


def test_real_psb_subset_is_listed():
    root = data_path("psb")
    items = DATASETS["psb"][0](root)
    test = [it for it in items if it.split == "test"]
    assert len(test) == 264 and len({it.label for it in test}) == 88
    assert len([it for it in items if it.split == "train"]) == 176


def test_table_prints_the_anchors_of_the_data_set_and_says_subset_only_when_true():
    from scenelabel.cli.shapes import accuracy_table
    from scenelabel.experiments.shapes import ANCHORS, FULL_TEST_SETS

    def result(models, classes):
        return {
            "counts": {"train": {"models": 907, "classes": 92}, "test": {"models": models, "classes": classes}},
            "accuracy": {"nn": 60.0, "svm": 70.0, "protocol": "leave-one-out"},
            "settings": {"dataset": "psb", "n_atoms": (150, 1000), "resolution": 80},
            "anchors": {n: {"nn": a, "svm": b} for n, (a, b) in ANCHORS["psb"].items()},
            "full_test_set": dict(zip(("models", "classes"), FULL_TEST_SETS["psb"])),
        }

    complete = accuracy_table(result(907, 92))
    assert "HMP3D (paper)" in complete and "65.4" in complete and "subset" not in complete
    assert "subset present: 264 of the 907 test models" in accuracy_table(result(264, 88))
