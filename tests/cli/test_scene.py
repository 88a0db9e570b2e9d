"""The scene commands: train, label, evaluate (demo and bench have their own tests)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scenelabel.cli import main
from scenelabel.io.clouds import read_cloud, write_cloud
from scenelabel.synth.capture import capture
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.samples import generate_samples
from scenelabel.synth.scenes import make_scene
from scenelabel.types import PointCloud

TINY_TRAIN = ["--atoms", "8,16", "--sparsity", "2,3", "--patches", "2000,500", "--ksvd-iter", "2,2",
              "--pool-size", "3", "--layer2-patch", "2", "--dictionary-windows", "6"]


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    generate_samples(["soda_can", "cereal_box", "table"], 4, root / "samples", library=ModelLibrary.builtin(0),
                     resolution=16, seed=0)
    assert main(["-q", "train", "--samples", str(root / "samples"), "-o", str(root / "model"), *TINY_TRAIN]) == 0
    return root / "model"


@pytest.fixture(scope="module")
def scene_ply(tmp_path_factory):
    rng = np.random.default_rng(11)
    scene = make_scene("tabletop", ModelLibrary.builtin(5), rng)
    cloud = capture(scene, n_views=2, stride=8, random_state=1).cloud
    path = tmp_path_factory.mktemp("scene") / "room.ply"
    write_cloud(path, PointCloud(cloud.xyz, rgb=cloud.rgb, fields={"label": cloud.fields["label"]}))
    return path


def test_train_writes_a_model(model_dir):
    manifest = json.loads((model_dir / "manifest.json").read_text())
    assert manifest["kind"] == "SceneModel"
    assert manifest["params"]["label_set"]["names"] == ["background", "soda_can", "cereal_box", "table"]
    assert (model_dir / "hmp3d" / "manifest.json").is_file()


def test_label_writes_ply_summary_png_and_html(model_dir, scene_ply, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["-q", "label", str(scene_ply), "--model", str(model_dir), "-o", str(out), "--voxel-size", "0.03"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["room.html", "room.labelled.ply", "room.png", "room.summary.json"]
    labelled = read_cloud(out / "room.labelled.ply")
    original = read_cloud(scene_ply)
    assert len(labelled) == len(original) and "label" in labelled.fields
    np.testing.assert_array_equal(labelled.rgb, original.rgb)  # the scan colours come back as rgb
    summary = json.loads((out / "room.summary.json").read_text())
    assert summary["mode"] == "floor" and sum(summary["points_per_class"].values()) == len(original)
    assert {"level", "segment", "classify", "mrf", "total"} <= set(summary["seconds"])
    assert (out / "room.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "<html" in (out / "room.html").read_text()[:2000].lower()
    assert "points per class" in capsys.readouterr().out



def test_labelled_ply_carries_probabilities_blobs_and_class_names(model_dir, scene_ply, tmp_path, capsys):
    from scenelabel.io.ply import read_ply_label_set

    out = tmp_path / "out"
    assert main(["-q", "label", str(scene_ply), "--model", str(model_dir), "-o", str(out), "--voxel-size", "0.03",
                 "--probabilities"]) == 0
    labelled = read_cloud(out / "room.labelled.ply")
    names = read_ply_label_set(out / "room.labelled.ply").names
    assert names == ("background", "soda_can", "cereal_box", "table")
    probs = np.stack([labelled.fields[f"prob_{n}"] for n in names], axis=1)
    assert probs.dtype == np.float32
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-5)
    blob = labelled.fields["blob"]
    summary = json.loads((out / "room.summary.json").read_text())
    assert blob.min() == -1 and blob.max() == len(summary["blobs"]) - 1  # ground points are in no blob
    assert "alpha" not in labelled.fields
    html = (out / "room.html").read_text()
    assert '"rgb":null' not in html  # the page can show the scan's colours
    capsys.readouterr()
    assert main(["evaluate", str(out / "room.labelled.ply"), str(out / "room.labelled.ply")]) == 0
    table = capsys.readouterr().out
    assert all(names[i] in table for i in np.unique(labelled.fields["label"]))  # the header's names, not bowl, cap


def test_label_refuses_a_bad_scene_and_writes_nothing(model_dir, tmp_path, capsys):
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat nonsense\n")
    out = tmp_path / "out"
    assert main(["-q", "label", str(bad), "--model", str(model_dir), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("scenelabel: error:") and "broken.ply" in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_label_refuses_a_foreign_model(scene_ply, tmp_path, capsys):
    assert main(["-q", "label", str(scene_ply), "--model", str(tmp_path), "-o", str(tmp_path / "out")]) == 2
    assert "not a scenelabel model" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_evaluate_reports_per_class_and_macro(tmp_path, capsys):
    xyz = np.random.default_rng(0).normal(size=(8, 3))
    truth = np.array([0, 0, 1, 1, 2, 2, 2, 0])
    pred = np.array([0, 1, 1, 1, 2, 2, 0, 0])
    write_cloud(tmp_path / "gt.ply", PointCloud(xyz, fields={"label": truth.astype(np.int32)}))
    write_cloud(tmp_path / "pred.ply", PointCloud(xyz, fields={"label": pred.astype(np.int32)}))
    code = main(["evaluate", str(tmp_path / "pred.ply"), str(tmp_path / "gt.ply"), "--names", "bg,mug,bowl",
                 "--confusion", str(tmp_path / "cm.png"), "--json", str(tmp_path / "figures.json")])
    assert code == 0
    out = capsys.readouterr().out
    assert "macro average" in out and "mug" in out
    figures = json.loads((tmp_path / "figures.json").read_text())
    # bg: P 2/3, R 2/3; mug: P 2/3, R 1; bowl: P 1, R 2/3.
    assert figures["macro"]["precision"] == pytest.approx((2 / 3 + 2 / 3 + 1) / 3)
    assert figures["macro"]["recall"] == pytest.approx((2 / 3 + 1 + 2 / 3) / 3)
    assert (tmp_path / "cm.png").is_file()


def test_evaluate_refuses_mismatched_clouds(tmp_path, capsys):
    write_cloud(tmp_path / "a.ply", PointCloud(np.zeros((4, 3)), fields={"label": np.zeros(4, np.int32)}))
    write_cloud(tmp_path / "b.ply", PointCloud(np.zeros((5, 3)), fields={"label": np.zeros(5, np.int32)}))
    write_cloud(tmp_path / "c.ply", PointCloud(np.zeros((4, 3))))
    assert main(["evaluate", str(tmp_path / "a.ply"), str(tmp_path / "b.ply")]) == 2
    assert "same points" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "a.ply"), str(tmp_path / "c.ply")]) == 2
    assert "no 'label' field" in capsys.readouterr().err
