"""The scene commands: train, label, evaluate (demo and bench have their own tests)."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scenelabel.cli import main
from scenelabel.io.clouds import read_cloud, write_cloud
from scenelabel.synth.capture import capture
from scenelabel.synth.models import ModelLibrary
from scenelabel.synth.samples import generate_samples
from scenelabel.synth.scenes import make_scene
from scenelabel.types import PointCloud

TINY_TRAIN = [
    "--atoms",
    "8,16",
    "--sparsity",
    "2,3",
    "--patches",
    "2000,500",
    "--ksvd-iter",
    "2,2",
    "--pool-size",
    "3",
    "--layer2-patch",
    "2",
    "--dictionary-windows",
    "6",
    "--detector-scenes",
    "3,1",
]


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    generate_samples(
        ["soda_can", "cereal_box", "table"], 4, root / "samples", library=ModelLibrary.builtin(0), resolution=16, seed=0
    )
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
    assert (model_dir / "image_detectors" / "hmp2d" / "manifest.json").is_file()


def test_train_codes_the_attributes_asked_for_and_labels_clouds_with_and_without_colour(model_dir, scene_ply, tmp_path):
    tiny = [a for a in TINY_TRAIN if a not in ("--detector-scenes", "3,1")]
    model = tmp_path / "coloured"
    args = ["-q", "train", "--samples", str(model_dir.parent / "samples"), "-o", str(model), *tiny]
    assert main([*args, "--attributes", "normal,gray+rgb", "--detector-scenes", "0,0"]) == 0
    manifest = json.loads((model / "manifest.json").read_text())
    assert manifest["params"]["voxel_attributes"] == ["normal", "gray", "rgb"]
    assert manifest["params"]["params"]["hmp3d"]["attributes"] == [["normal"], ["gray", "rgb"]]
    assert "shape_classifier0.coef" in manifest["arrays"]

    colourless = tmp_path / "scan.ply"
    write_cloud(colourless, PointCloud(read_cloud(scene_ply).xyz))
    for cloud in (colourless, scene_ply):
        assert main(["-q", "label", str(cloud), "--model", str(model), "-o", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "scan.labelled.ply").is_file() and (tmp_path / "out" / "room.labelled.ply").is_file()


def test_train_refuses_an_unknown_attribute(model_dir, tmp_path, capsys):
    args = ["-q", "train", "--samples", str(model_dir.parent / "samples"), "-o", str(tmp_path / "m"), *TINY_TRAIN]
    assert main([*args, "--attributes", "normal,depth"]) == 2
    assert "depth" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()
    with pytest.raises(SystemExit):
        main([*args, "--attributes", "normal,"])


def test_label_uses_the_image_detectors_on_the_scene_frames(model_dir, tmp_path):
    from scenelabel.synth.capture import write_capture
    from scenelabel.synth.scenes import LABELS

    rng = np.random.default_rng(11)
    shot = capture(
        make_scene("tabletop", ModelLibrary.builtin(5), rng), n_views=2, stride=8, random_state=1, return_frames=True
    )
    folder = write_capture(shot, tmp_path / "capture", LABELS)
    out = tmp_path / "out"
    scene = str(folder / "cloud.ply")
    assert main(["-q", "label", scene, "--model", str(model_dir), "-o", str(out), "--frames", str(folder)]) == 0
    summary = json.loads((out / "cloud.summary.json").read_text())
    assert summary["image_evidence"]["frames"] == 2 and summary["image_evidence"]["points_seen"] > 0
    assert "image detectors" in summary["seconds"]
    plain = tmp_path / "plain"
    assert (
        main(
            ["-q", "label", scene, "--model", str(model_dir), "-o", str(plain), "--frames", str(folder), "--no-images"]
        )
        == 0
    )
    assert json.loads((plain / "cloud.summary.json").read_text())["image_evidence"] is None
    other = tmp_path / "other.ply"
    other.write_bytes((folder / "cloud.ply").read_bytes())
    two = ["-q", "label", scene, str(other), "--model", str(model_dir), "-o", str(plain), "--frames", str(folder)]
    assert main(two) == 2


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
    assert (
        main(
            [
                "-q",
                "label",
                str(scene_ply),
                "--model",
                str(model_dir),
                "-o",
                str(out),
                "--voxel-size",
                "0.03",
                "--probabilities",
            ]
        )
        == 0
    )
    labelled = read_cloud(out / "room.labelled.ply")
    names = read_ply_label_set(out / "room.labelled.ply").names
    assert names == ("background", "soda_can", "cereal_box", "table", "object")  # the model's classes and "object"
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
    code = main(
        [
            "evaluate",
            str(tmp_path / "pred.ply"),
            str(tmp_path / "gt.ply"),
            "--names",
            "bg,mug,bowl",
            "--confusion",
            str(tmp_path / "cm.png"),
            "--json",
            str(tmp_path / "figures.json"),
        ]
    )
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


@pytest.mark.parametrize("case", ["one point", "identical points", "all NaN", "1e30 coordinates"])
def test_label_refuses_degenerate_clouds_quietly_naming_the_file(model_dir, tmp_path, capsys, case):
    rng = np.random.default_rng(0)
    xyz = {
        "one point": np.zeros((1, 3)),
        "identical points": np.full((300, 3), 0.5),
        "all NaN": np.full((300, 3), np.nan),
        "1e30 coordinates": rng.normal(size=(300, 3)) * 1e30,
    }[case]
    scene = tmp_path / "degenerate.pcd"
    write_cloud(scene, PointCloud(xyz))
    assert main(["-q", "label", str(scene), "--model", str(model_dir), "-o", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert len(captured.err.splitlines()) == 1  # no stage lines under -q, one error line
    assert captured.err.startswith(f"scenelabel: error: {scene}: ")
    assert "degenerate  failed" in captured.out  # the summary table's row
    assert not (tmp_path / "out").exists()
    if case == "all NaN":
        assert "none of its 300 points has finite x y z" in captured.err


@pytest.mark.parametrize("case", ["output is a file", "png is a folder", "parent is a file"])
def test_label_checks_its_outputs_before_working(model_dir, scene_ply, tmp_path, capsys, case):
    out = tmp_path / "out"
    if case == "output is a file":
        out.write_text("x")
    elif case == "png is a folder":
        (out / "room.png").mkdir(parents=True)
    else:
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "out"
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main(["-q", "label", str(scene_ply), "--model", str(model_dir), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and ("is a file" in err or "is a folder" in err)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_evaluate_writes_its_figures_together(tmp_path, capsys):
    truth = PointCloud(np.random.default_rng(0).random((20, 3)), fields={"label": np.repeat([0, 1], 10)})
    write_cloud(tmp_path / "t.ply", truth)
    (tmp_path / "fig.png").mkdir()
    args = ["evaluate", str(tmp_path / "t.ply"), str(tmp_path / "t.ply"), "--json", str(tmp_path / "fig.json")]
    assert main([*args, "--confusion", str(tmp_path / "fig.png")]) == 2
    assert not (tmp_path / "fig.json").exists()
    assert main([*args, "--confusion", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "fig.json").is_file() and (tmp_path / "c.png").is_file()


def _killed_at_random_moments(command: list[str], outputs: list[Path], folder: Path, trials: int, seed: int) -> dict:
    """SIGKILL ``command`` at random moments: half the trials anywhere in its run time, half once
    it has begun writing (its first temporary entry exists). After each kill the outputs must all
    exist or none (or a commit record must be waiting for the next run); after the next, complete
    run no temporary may remain and every output must exist."""
    from scenelabel.io.atomic import TMP_SUFFIX

    def temps() -> list[Path]:
        return list(folder.rglob(f"*{TMP_SUFFIX}"))

    start = time.monotonic()
    subprocess.run(command, check=True, capture_output=True)
    duration = time.monotonic() - start
    rng = random.Random(seed)
    seen = {"none": 0, "all": 0, "committing": 0, "left temporaries": 0}
    for trial in range(trials):
        for path in outputs:
            path.unlink(missing_ok=True)
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if trial % 2:
            while not temps() and process.poll() is None:
                time.sleep(0.002)
            time.sleep(rng.uniform(0.0, 0.3))
        else:
            time.sleep(rng.uniform(0.0, duration))
        process.send_signal(signal.SIGKILL)
        process.wait()
        present = sum(p.exists() for p in outputs)
        if present in (0, len(outputs)):
            seen["none" if present == 0 else "all"] += 1
        else:
            assert any(t.joinpath("commit.json").is_file() for t in temps()), f"{present} of {len(outputs)} outputs"
            seen["committing"] += 1
        seen["left temporaries"] += bool(temps())
        subprocess.run(command, check=True, capture_output=True)
        assert temps() == [] and all(p.exists() for p in outputs)
    return seen


@pytest.mark.slow
def test_killed_label_and_convert_leave_all_outputs_or_none(model_dir, tmp_path):
    from scenelabel.scene.pipeline import SceneLabeling

    rng = np.random.default_rng(0)
    big = tmp_path / "big.ply"
    write_cloud(big, PointCloud(rng.random((1_000_000, 3)), rgb=rng.integers(0, 256, (1_000_000, 3))))
    scenelabel = [sys.executable, "-m", "scenelabel.cli", "-q"]
    seen = _killed_at_random_moments(
        [*scenelabel, "convert", str(big), str(tmp_path / "big.pcd")],
        [tmp_path / "big.pcd"],
        tmp_path,
        trials=8,
        seed=1,
    )
    print("convert", seen)
    scene = tmp_path / "scene" / "room.ply"
    scene.parent.mkdir()
    write_cloud(scene, PointCloud(rng.random((20_000, 3)) * [3, 3, 1]))
    out = tmp_path / "scene" / "out"
    seen = _killed_at_random_moments(
        [*scenelabel, "label", str(scene), "--model", str(model_dir), "-o", str(out), "--ground", "min-z"],
        list(SceneLabeling.output_paths(out, "room").values()),
        scene.parent,
        trials=8,
        seed=2,
    )
    print("label", seen)


def test_label_many_scenes_loads_the_model_once_and_skips_finished_ones(
    model_dir, scene_ply, tmp_path, monkeypatch, capsys
):
    import shutil

    from scenelabel.learn.model import SceneModel

    folder = tmp_path / "more"
    folder.mkdir()
    shutil.copy(scene_ply, folder / "second.ply")
    (folder / "README.txt").write_text("Scans of the lab, May.\n")  # notes beside the scans: no scene
    # Time-stamped frames a fraction of a second apart keep apart.
    for stamp in ("142256.068683", "142256.332395"):
        shutil.copy(scene_ply, folder / f"frame_{stamp}.ply")
    loads = []
    real_load = SceneModel.load
    monkeypatch.setattr(SceneModel, "load", classmethod(lambda cls, path: loads.append(path) or real_load(path)))
    argv = [
        "label",
        str(scene_ply),
        str(folder),
        "--model",
        str(model_dir),
        "-o",
        str(tmp_path / "out"),
        "--voxel-size",
        "0.03",
        "-q",
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert len(loads) == 1 and out.count("points per class") == 1  # one model load, one table
    assert "room" in out and "second" in out and out.count("labelled") >= 4 and "README" not in out
    assert (tmp_path / "out" / "frame_142256.332395.labelled.ply").is_file()
    assert main(argv) == 0  # a rerun finds every output there: nothing to load or label
    out = capsys.readouterr().out
    assert len(loads) == 1 and out.count("skipped") == 4
    # Two at a time in worker processes: the same labels.
    assert main([str(tmp_path / "two") if a == str(tmp_path / "out") else a for a in argv] + ["-j", "2"]) == 0
    for name in ("room", "second", "frame_142256.068683", "frame_142256.332395"):
        one, two = (json.loads((tmp_path / d / f"{name}.summary.json").read_text()) for d in ("out", "two"))
        assert one["points_per_class"] == two["points_per_class"], name


def test_label_without_a_model_builds_the_default_one_once(model_dir, scene_ply, tmp_path, monkeypatch, capsys):
    from scenelabel.experiments import demo
    from scenelabel.learn.model import SceneModel

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("SCENELABEL_DEFAULT_MODEL", "tiny")
    builds = []  # stands in for the demo's training, so the test trains nothing
    monkeypatch.setattr(demo, "build_demo_model", lambda *a, **k: builds.append(k) or SceneModel.load(model_dir))
    for _ in range(2):
        argv = ["-q", "label", str(scene_ply), "-o", str(tmp_path / "out"), "--voxel-size", "0.03", "--force"]
        assert main([*argv, "-j", "2"]) == 0
    # Built with the demo's workers, whatever -j (the scenes labelled at once) says.
    assert len(builds) == 1 and builds[0]["n_jobs"] is None
    from scenelabel.experiments.default_model import MODEL_REVISION

    where = tmp_path / "cache" / "scenelabel" / "models" / f"tiny-r{MODEL_REVISION}"
    assert (where / "manifest.json").is_file() and not list(where.parent.glob(".tiny-build-*"))
    capsys.readouterr()
    assert main(["model", "--where"]) == 0 and capsys.readouterr().out.strip() == str(where)


def test_label_of_files_it_cannot_read_fails_before_building_a_model(scene_ply, tmp_path, monkeypatch, capsys):
    from scenelabel.experiments import demo

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    builds = []  # a fresh machine would train the default model here, minutes for nothing
    monkeypatch.setattr(demo, "build_demo_model", lambda *a, **k: builds.append(a))
    (tmp_path / "scan.obj").write_text("v 0 0 0\n")
    argv = ["-q", "label", str(tmp_path / "scna.ply"), str(tmp_path / "scan.obj"), "-o", str(tmp_path / "out")]
    assert main(argv) == 2
    captured = capsys.readouterr()
    errors = captured.err.strip().splitlines()
    assert builds == [] and not (tmp_path / "out").exists()
    assert "scna.ply: no such file" in errors[0] and "scan.obj: unknown point-cloud suffix" in errors[1]
    assert captured.out.strip().splitlines()[-1] == "0 of 2 scenes labelled or already done"


def test_evaluate_maps_segment_ids_and_refuses_another_scheme_without_a_map(tmp_path, capsys):
    xyz = np.random.default_rng(0).normal(size=(6, 3))
    write_cloud(tmp_path / "gt.ply", PointCloud(xyz, fields={"label": np.array([1, 1, 20, 30, 0, 2], np.int32)}))
    write_cloud(tmp_path / "pred.ply", PointCloud(xyz, fields={"label": np.array([3, 3, 1, 2, 0, 0], np.int32)}))
    argv = ["evaluate", str(tmp_path / "pred.ply"), str(tmp_path / "gt.ply"), "--names", "background,bowl,cap,table"]
    assert main(argv) == 2
    assert "another id scheme" in capsys.readouterr().err
    assert main(argv + ["--map", "mosd", "--json", str(tmp_path / "f.json")]) == 0
    out = capsys.readouterr().out
    assert "table" in out and "object" in out and "1 with truth ids the mapping leaves out" in out
    figures = json.loads((tmp_path / "f.json").read_text())
    # Table: points 0, 1, 5 (5 predicted background = table side); objects: points 2, 3.
    assert figures["per_class"]["precision"] == [1.0, 1.0] and figures["per_class"]["recall"] == [1.0, 1.0]


def test_bench_scenes_synth_passes_its_options_on(tmp_path, monkeypatch, capsys):
    import scenelabel.experiments.synth_bench as synth_bench

    seen = {}

    def fake(**kwargs):
        seen.update(kwargs)
        return {"table": "the table"}

    monkeypatch.setattr(synth_bench, "run_synth_benchmark", fake)
    out = tmp_path / "synth.json"
    args = ["-q", "bench", "scenes", "--dataset", "synth", "--scenes", "2,1", "--seed", "5", "-o", str(out)]
    assert main(args + ["--sensor-artifacts", "--without-floor", "-j", "2"]) == 0
    assert seen["counts"] == (2, 1) and seen["seed"] == 5 and seen["sensor_artifacts"] is True
    assert seen["out"] == out and "the table" in capsys.readouterr().out and seen["n_jobs"] == 2
    assert seen["floor"] is False
    assert main(args) == 0 and seen["sensor_artifacts"] is False and seen["n_jobs"] == 1 and seen["floor"] is True


def test_a_pair_option_names_what_it_wanted(capsys):
    with pytest.raises(SystemExit):
        main(["-q", "bench", "scenes", "--dataset", "synth", "--scenes", "20"])
    err = capsys.readouterr().err
    assert "--scenes" in err and "two integers joined by a comma" in err and "layer" not in err
