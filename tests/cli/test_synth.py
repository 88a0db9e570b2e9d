"""``scenelabel synth``: the must-shows (labelled scenes, gallery sheets) and the samples summary."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from scenelabel.cli import main
from scenelabel.io.ply import read_ply
from scenelabel.synth.scenes import LABELS


def test_synth_scenes_writes_labelled_ply_with_four_classes(tmp_path, capsys):
    assert (
        main(
            [
                "--quiet",
                "synth",
                "scenes",
                "--kind",
                "tabletop",
                "--n",
                "2",
                "-o",
                str(tmp_path),
                "--stride",
                "2",
                "--seed",
                "0",
            ]
        )
        == 0
    )
    folders = sorted(p for p in tmp_path.iterdir() if p.is_dir())
    assert [p.name for p in folders] == ["tabletop_000", "tabletop_001"]
    for folder in folders:
        cloud = read_ply(folder / "cloud.ply")
        classes = set(np.unique(cloud.fields["label"]).tolist()) - {LABELS.background}
        assert len(classes) >= 4, [LABELS.names[c] for c in classes]
        record = json.loads((folder / "scene.json").read_text())
        assert record["kind"] == "tabletop" and record["objects"][0]["class"] in ("table", "coffee_table")
    out = capsys.readouterr().out
    assert "wrote 2 tabletop scenes" in out


def test_synth_scenes_with_frames(tmp_path):
    assert (
        main(
            [
                "--quiet",
                "synth",
                "scenes",
                "--kind",
                "furniture",
                "--n",
                "1",
                "-o",
                str(tmp_path),
                "--frames",
                "--views",
                "3",
                "--stride",
                "8",
            ]
        )
        == 0
    )
    folder = tmp_path / "furniture_000"
    assert len(list((folder / "color").glob("*.png"))) == 3 and len(list((folder / "depth").glob("*.png"))) == 3
    assert (folder / "intrinsics.json").is_file() and (folder / "trajectory.log").is_file()


def test_synth_scenes_with_sensor_artifacts_lose_points_and_their_pixels(tmp_path):
    from scenelabel.io.rgbd import read_depth

    points = {}
    for flags in ([], ["--sensor-artifacts"]):
        out = tmp_path / ("sensed" if flags else "plain")
        args = ["--quiet", "synth", "scenes", "--kind", "tabletop", "-o", str(out), "--frames", "--views", "2"]
        assert main([*args, "--stride", "4", *flags]) == 0
        folder = out / "tabletop_000"
        points[bool(flags)] = len(read_ply(folder / "cloud.ply"))
        pixels = sum(int((read_depth(path) > 0).sum()) for path in (folder / "depth").glob("*.png"))
        assert pixels == points[bool(flags)]  # a pixel for every point, none for a lost return
    assert points[True] < points[False]


def test_synth_gallery_writes_a_png_per_class(tmp_path, capsys):
    assert (
        main(["--quiet", "synth", "gallery", "-o", str(tmp_path), "--per-class", "2", "--classes", "coffee_mug,sofa"])
        == 0
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["coffee_mug.png", "sofa.png"]
    image = np.asarray(Image.open(tmp_path / "coffee_mug.png").convert("RGB"))
    assert image.shape[0] > 100 and (image < 200).any(axis=2).mean() > 0.02  # something was drawn
    assert "2 gallery sheets" in capsys.readouterr().out


def test_synth_samples_prints_a_summary(tmp_path, capsys):
    assert (
        main(
            [
                "--quiet",
                "synth",
                "samples",
                "--classes",
                "soda_can,chair",
                "--per-class",
                "2",
                "-o",
                str(tmp_path),
                "--resolution",
                "10",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "soda_can" in out and "chair" in out and "wrote 8 windows" in out
    assert set(json.loads((tmp_path / "manifest.json").read_text())["classes"]) == {"soda_can", "chair"}


def test_synth_user_errors_are_one_line(tmp_path, capsys):
    assert main(["synth", "samples", "--classes", "unicorn", "--per-class", "1", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unicorn" in err and len(err.strip().splitlines()) == 1
    assert main(["synth", "samples", "--per-class", "1", "-o", str(tmp_path)]) == 2
    assert "--all" in capsys.readouterr().err
    assert main(["synth", "scenes", "--kind", "tabletop", "-o", str(tmp_path), "--models", str(tmp_path / "none")]) == 2
    assert "none" in capsys.readouterr().err
