"""``scenelabel demo`` in its tiny configuration, end to end, and resumed from its checkpoints."""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from scenelabel.cli import main
from scenelabel.errors import InvalidInputError
from scenelabel.experiments import demo
from scenelabel.experiments.demo import CONFIGS, PAPER_TABLE_I, run_demo


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[Path, str]:
    """One uninterrupted tiny demo (seed 3) through the CLI: its report folder and what it printed."""
    out = tmp_path_factory.mktemp("tiny") / "demo"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["demo", "--tiny", "-o", str(out), "--seed", "3"]) == 0  # without -q: stage lines too
    return out, printed.getvalue()


def test_tiny_demo_trains_labels_evaluates_and_reports(tiny_run):
    out, printed = tiny_run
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


def _arrays(folder: Path) -> dict[str, np.ndarray]:
    """Every array of a model folder and its sub-models, by relative path and name."""
    found = {}
    for npz in sorted(folder.rglob("arrays.npz")):
        with np.load(npz, allow_pickle=False) as data:
            found.update({f"{npz.parent.relative_to(folder)}:{k}": data[k] for k in data.files})
    return found


def test_interrupted_demo_resumes_from_its_checkpoints_to_the_same_model(tiny_run, tmp_path, monkeypatch):
    reference, _ = tiny_run
    out = tmp_path / "demo"

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt  # as a user's Ctrl-C during step 3

    with monkeypatch.context() as patch:
        patch.setattr(demo, "train_demo_detectors", interrupt)
        with pytest.raises(KeyboardInterrupt):
            run_demo(out, config="tiny", seed=3, log=None)
    assert (out / "checkpoints" / "voxel-model" / "manifest.json").is_file()
    assert not (out / "checkpoints" / "training").exists()  # the steps of step 2 go once its model is kept

    def redone(*args, **kwargs):
        raise AssertionError("a step done before was done again")

    monkeypatch.setattr(demo, "generate_training_windows", redone)
    monkeypatch.setattr(demo, "train_demo_model", redone)
    lines = []
    run_demo(out, config="tiny", seed=3, log=lines.append)
    skipped = [line for line in lines if line.endswith("done in an earlier run (checkpoint), skipped")]
    assert [line[:5] for line in skipped] == ["[1/7]", "[2/7]"]
    assert any(line.startswith("[3/7]") and line not in skipped for line in lines)

    resumed, uninterrupted = _arrays(out / "model"), _arrays(reference / "model")
    assert resumed.keys() == uninterrupted.keys() and len(resumed) > 10
    for key, value in uninterrupted.items():
        np.testing.assert_array_equal(resumed[key], value, err_msg=key)
    saved = [json.loads((folder / "report.json").read_text())["evaluation"] for folder in (out, reference)]
    assert saved[0]["lambda"] == saved[1]["lambda"] and saved[0]["alpha"] == saved[1]["alpha"]

    # Another seed or another configuration does not take this run's checkpoints (nor its report).
    with pytest.raises(InvalidInputError, match="another run .*seed: 3 there, 4 here"):
        run_demo(out, config="tiny", seed=4, log=None)
    with pytest.raises(InvalidInputError, match="config.per_class: 4 there, 5 here"):
        run_demo(out, config=replace(CONFIGS["tiny"], per_class=5), seed=3, log=None)


def test_scenes_label_the_same_in_worker_processes_as_inline(tiny_run):
    from scenelabel.experiments.synth_bench import label_bench_scenes
    from scenelabel.learn.model import SceneModel

    out, _ = tiny_run
    model = SceneModel.load(out / "model")
    scenes = demo.make_test_scenes(CONFIGS["tiny"], seed=3)
    voxel_size = CONFIGS["tiny"].voxel_size
    inline, kept = label_bench_scenes(model, scenes, voxel_size=voxel_size, n_jobs=1)
    workers, dropped = label_bench_scenes(model, scenes, voxel_size=voxel_size, n_jobs=2, keep_labelings=False)
    assert len(kept) == len(scenes) and dropped == []
    assert inline.keys() == workers.keys() and len(inline["hmp3d_mrf"]) == len(scenes)
    for method, labels in inline.items():
        for a, b in zip(labels, workers[method]):
            np.testing.assert_array_equal(a, b, err_msg=method)
    alone, parallel = (demo.label_validation_scenes(model, scenes, voxel_size, n_jobs=n) for n in (1, 2))
    for a, b in zip(alone, parallel):
        np.testing.assert_array_equal(a.voxel_probabilities, b.voxel_probabilities)
        np.testing.assert_array_equal(a.voxel_unary, b.voxel_unary)
