import json

import numpy as np

from scenelabel.cli import main
from scenelabel.io.clouds import write_cloud
from scenelabel.types import PointCloud


def _write_scenes(folder, n_scenes=3):
    rng = np.random.default_rng(0)
    for s in range(n_scenes):
        parts = []
        for instance in range(8):
            label = instance % 2
            n = 120
            pts = rng.uniform(0, 1, (n, 3)) * ([0.5, 0.5, 0.01] if label else [0.05, 0.05, 0.6]) + instance
            rgb = np.tile([[200, 30, 30]] if label else [[30, 30, 200]], (n, 1)) + rng.integers(0, 30, (n, 3))
            parts.append(
                PointCloud(
                    pts,
                    rgb=rgb.astype(np.uint8),
                    fields={"label": np.full(n, label + 1, np.int32), "instance": np.full(n, instance, np.int32)},
                )
            )
        write_cloud(folder / f"scene{s}.ply", PointCloud.concatenate(parts))
    (folder / "labels.json").write_text(json.dumps({"names": ["background", "pole", "plate"]}))


def test_evaluate_prints_the_table_and_writes_json_and_png(tmp_path, capsys):
    _write_scenes(tmp_path)
    out = tmp_path / "results.json"
    png = tmp_path / "cm.png"
    code = main(
        [
            "--quiet",
            "segments",
            "evaluate",
            "--dataset",
            "synthetic",
            "--data",
            str(tmp_path),
            "--features",
            "rgb4",
            "--features",
            "rgb4,shape,context",
            "--classifier",
            "knn-chi2",
            "--k",
            "1,3",
            "-o",
            str(out),
            "--confusion",
            str(png),
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "synthetic: 24 segments in 3 scenes (12 pole, 12 plate)" in text
    assert "control: random" in text and "control: all 0" in text and "knn-chi2 k=3" in text
    row = next(line for line in text.splitlines() if line.startswith("rgb4,shape,context") and "k=1" in line)
    assert row.split()[-3:] == ["100.00", "100.00", "100.00"]
    data = json.loads(out.read_text())
    assert len(data["runs"]) == 4 and data["runs"][0]["classes"] == ["pole", "plate"]
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_user_mistakes_are_one_line_errors(tmp_path, capsys):
    _write_scenes(tmp_path, n_scenes=1)
    assert main(["segments", "evaluate", "--dataset", "cornell", "--data", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "label maps" in err
    assert main(["segments", "evaluate", "--dataset", "synthetic", "--data", str(tmp_path), "--features", "nope"]) == 2
    assert "unknown feature families" in capsys.readouterr().err
    assert main(["segments", "evaluate", "--dataset", "mosd", "--data", str(tmp_path / "missing")]) == 2
    assert "no such file" in capsys.readouterr().err
