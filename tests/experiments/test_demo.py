"""``scenelabel demo`` in its tiny configuration, end to end."""

from __future__ import annotations

import json

import pytest

from scenelabel.cli import main
from scenelabel.errors import InvalidInputError
from scenelabel.experiments.demo import PAPER_TABLE_I, run_demo


def test_tiny_demo_trains_labels_evaluates_and_reports(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--tiny", "-o", str(out), "--seed", "3"]) == 0  # without -q: stage lines too
    printed = capsys.readouterr().out
    for stage in ("[1/7]", "[2/7]", "[3/7]", "[4/7]", "[5/7]", "[6/7]", "[7/7]"):
        assert stage in printed
    for title in ("Det3DMRF", "HMP2D", "HMP3D alone", "HMP2D+3D", "overall (macro)", "The paper's Table I"):
        assert title in printed
    assert "Image evidence (HMP2D+3D against HMP3D" in printed
    assert printed.count("<- chosen") == 2  # lambda and alpha
    report = json.loads((out / "report.json").read_text())
    for key in ("det3dmrf", "hmp2d_mrf", "hmp3d", "hmp3d_mrf", "hmp2d3d_mrf", "hmp3d_mrf_paper_lambda"):
        macro = report["evaluation"][key]["macro"]
        assert 0.0 <= macro["precision"] <= 1.0 and 0.0 <= macro["recall"] <= 1.0
    assert report["evaluation"]["paper_table_i"]["HMP3D"]["overall"] == {"precision": 89.8, "recall": 94.9}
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
    assert saved.mrf_alpha == report["evaluation"]["alpha"] and len(saved.mrf_selection["alpha_sweep"]) == 6
    assert "mrf" not in saved.params
    assert saved.detectors is not None and saved.detectors.kind == "hmp2d"


@pytest.mark.parametrize("row", ["Det3DMRF", "HMP2D", "HMP3D", "HMP2D+3D"])
def test_paper_rows_are_consistent_with_their_macro_average(row):
    # Within the rounding of the paper's one-decimal figures (its HMP2D+3D classes average 92.89).
    figures = PAPER_TABLE_I[row]
    classes = [v for k, v in figures.items() if k != "overall"]
    assert sum(p for p, _ in classes) / len(classes) == pytest.approx(figures["overall"][0], abs=0.1)
    assert sum(r for _, r in classes) / len(classes) == pytest.approx(figures["overall"][1], abs=0.1)


def test_unknown_configuration_is_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="configuration"):
        run_demo(tmp_path, config="huge", log=None)
