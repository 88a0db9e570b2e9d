"""``scenelabel bench views``: the Table III command at its quick size."""

from __future__ import annotations

import json

from scenelabel.cli import main
from tests.io.test_rgbd_objects import write_fake_dataset


def test_bench_views_quick_prints_the_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "table3.json"
    assert main(["-q", "bench", "views", "--quick", "--splits", "2", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "HMP2D (ours)" in printed and "HMP3D (paper)  77.8 ± 2.5" in printed
    assert f"results written to {out}" in printed
    result = json.loads(out.read_text())
    assert result["settings"]["size"] == "quick" and result["settings"]["n_splits"] == 2
    assert f"{result['accuracy']['HMP2D']['rgbd']['mean']:.1f} ± " in printed
    assert result["seconds"]["total"] > 0


def test_bench_views_on_the_rgbd_object_layout(tmp_path, capsys):
    root = write_fake_dataset(tmp_path / "rgbd-dataset")
    out = tmp_path / "real.json"
    args = ["-q", "bench", "views", "--dataset", "rgbd-object", "--root", str(root), "--quick", "--frame-step", "1"]
    assert main([*args, "--dictionary-views", "6", "-o", str(out)]) == 0
    assert "RGB-D Object Dataset at" in capsys.readouterr().out
    assert json.loads(out.read_text())["counts"]["views"] == 16


def test_bench_views_needs_a_root_for_the_real_dataset(capsys):
    assert main(["bench", "views", "--dataset", "rgbd-object"]) == 2
    assert "needs --root DIR" in capsys.readouterr().err
