"""``scenelabel demo`` in its tiny configuration, end to end."""

from __future__ import annotations

import json

import pytest

from scenelabel.cli import main
from scenelabel.errors import InvalidInputError
from scenelabel.experiments.demo import PAPER_HMP3D, run_demo


def test_tiny_demo_trains_labels_evaluates_and_reports(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--tiny", "-o", str(out), "--seed", "3"]) == 0  # without -q: stage lines too
    printed = capsys.readouterr().out
    for stage in ("[1/6]", "[2/6]", "[3/6]", "[4/6]", "[5/6]", "[6/6]"):
        assert stage in printed
    assert "HMP3D + MRF (lambda" in printed and "overall (macro)" in printed and "paper HMP3D" in printed
    assert "<- chosen" in printed
    report = json.loads((out / "report.json").read_text())
    for key in ("hmp3d", "hmp3d_mrf", "hmp3d_mrf_paper_lambda"):
        macro = report["evaluation"][key]["macro"]
        assert 0.0 <= macro["precision"] <= 1.0 and 0.0 <= macro["recall"] <= 1.0
    assert report["evaluation"]["paper_hmp3d_table_i"]["overall"] == {"precision": 89.8, "recall": 94.9}
    assert report["seed"] == 3 and len(report["scenes"]) == 2
    for scene in report["scenes"]:
        assert scene["energy_final"] <= scene["energy_initial"] + 1e-6
        for suffix in (".png", ".truth.png", ".html", ".labelled.ply"):
            assert (out / "scenes" / f"{scene['name']}{suffix}").is_file()
    assert (out / "confusion.png").is_file() and (out / "table.txt").is_file()
    assert (out / "model" / "manifest.json").is_file()
    # The lambda chosen on the validation scenes is stored with the model and used by `label`.
    from scenelabel.learn.model import SceneModel

    saved = SceneModel.load(out / "model")
    assert saved.mrf_lambda == report["evaluation"]["lambda"] and len(saved.mrf_selection["sweep"]) == 8
    assert "mrf" not in saved.params


def test_paper_row_is_consistent_with_its_macro_average():
    classes = [v for k, v in PAPER_HMP3D.items() if k != "overall"]
    assert sum(p for p, _ in classes) / len(classes) == pytest.approx(PAPER_HMP3D["overall"][0], abs=0.05)
    assert sum(r for _, r in classes) / len(classes) == pytest.approx(PAPER_HMP3D["overall"][1], abs=0.05)


def test_unknown_configuration_is_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="configuration"):
        run_demo(tmp_path, config="huge", log=None)
