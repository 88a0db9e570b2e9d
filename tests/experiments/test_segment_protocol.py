import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.experiments import segments as protocol
from scenelabel.experiments.segments import evaluate_segments, extract_raw_features, paper_figures
from scenelabel.io.segments import Segment, SegmentDataset

SMALL_GRID = {"C_grid": [1.0, 32.0], "gamma_grid": [2.0**-9, 2.0**-5]}


def _dataset(n_per_class=12, seed=0):
    """Red flat plates (class 0, the most common), blue rods (1) and green blobs (2) in 4 scenes."""
    rng = np.random.default_rng(seed)
    segments = []
    for i in range(3 * n_per_class + 6):
        label = 0 if i >= 3 * n_per_class else i % 3
        n = int(rng.integers(200, 400))
        if label == 0:
            pts = rng.uniform(0, 1, (n, 3)) * [0.5, 0.4, 0.01]
        elif label == 1:
            pts = rng.uniform(0, 1, (n, 3)) * [0.6, 0.03, 0.03]
        else:
            pts = rng.normal(0, 0.1, (n, 3))
        colour = np.eye(3)[[0, 2, 1][label]] * 200 + rng.integers(0, 40, (n, 3))
        pts = pts + rng.uniform(0, 3, 3)
        segments.append(Segment(pts, colour.astype(np.uint8), label, f"scene{i % 4}", i))
    bounds = {f"scene{s}": np.array([[-0.5, -0.5, -0.5], [4.0, 4.0, 4.0]]) for s in range(4)}
    return SegmentDataset(segments, ["plate", "rod", "blob"], bounds, name="toy")


def test_knn_on_colour_separates_the_classes_and_controls_are_the_papers():
    data = _dataset()
    result = evaluate_segments(data, features="rgb4", classifier="knn-chi2", k=1)
    assert result["result"]["weighted"]["f"] > 0.95
    assert np.array(result["result"]["confusion"]).sum() == len(data)  # every segment predicted once
    share = np.mean(data.labels == 0)
    all0 = result["controls"]["all 0"]["weighted"]
    assert all0["recall"] == pytest.approx(share) and all0["precision"] == pytest.approx(share**2)
    assert result["controls"]["random"]["weighted"]["recall"] < 0.7
    assert result["paper"] is None and result["timings"]["extract_cpu_s"]["rgb4"] >= 0


def test_svm_on_shape_and_context_by_scene():
    data = _dataset()
    result = evaluate_segments(
        data, features=("shape", "context"), classifier="svm-rbf", split="scene", classifier_options=SMALL_GRID
    )
    assert result["result"]["weighted"]["f"] > 0.8
    assert len(result["fold_details"]) == 4
    assert all(d["best_params"]["C"] in SMALL_GRID["C_grid"] for d in result["fold_details"])
    assert result["fold_details"][0]["n_features"] == 12


def test_codebooks_see_only_the_training_fold(monkeypatch):
    data = _dataset(n_per_class=6)
    raw = extract_raw_features(data, ["sift3d"])
    assert len(raw.values["sift3d"]) == len(data) and raw.values["sift3d"][0].shape[1] == 640
    seen = []
    original = protocol.BagOfWords.fit

    def recording_fit(self, X, y=None):
        seen.append(len(X))
        return original(self, X, y)

    monkeypatch.setattr(protocol.BagOfWords, "fit", recording_fit)
    result = evaluate_segments(data, features="sift3d", classifier="knn-chi2", n_words=5, raw=raw)
    assert seen == [d["n_train"] for d in result["fold_details"]]
    assert raw.values.keys() == {"sift3d"}  # reused, not extracted again


def test_paper_figures_for_cornell_settings():
    assert paper_figures("office", ["sift3d", "rgb16", "context", "shape"])["precision"] == 59.59
    home = paper_figures("home", ["rgb16", "shape", "context", "sift2d", "sift3d"])
    assert (home["f"], home["exact"]) == (57.64, False)  # no row of its own: Table 6 shown
    assert paper_figures(None, ["rgb16"]) is None
    data = _dataset(n_per_class=6)
    data.paper = "home"
    result = evaluate_segments(data, features="rgb4", classifier="knn-chi2")
    assert result["paper"]["all 0"]["recall"] == 44.92


def test_bad_settings_are_refused():
    data = _dataset(n_per_class=6)
    with pytest.raises(InvalidInputError, match="feature"):
        evaluate_segments(data, features="rgb5")
    with pytest.raises(InvalidInputError, match="classifier"):
        evaluate_segments(data, features="rgb4", classifier="tree")
    with pytest.raises(InvalidInputError):
        evaluate_segments(data, features="rgb4", split="scene", folds=5)


def test_block_scaling_keeps_wide_histograms_from_drowning_shape():
    data = _dataset()
    result = evaluate_segments(
        data, features=("rgb16", "shape"), classifier="svm-rbf", scaling="block", classifier_options=SMALL_GRID
    )
    assert result["scaling"] == "block" and result["result"]["weighted"]["f"] > 0.9
    with pytest.raises(InvalidInputError, match="scaling"):
        evaluate_segments(data, features="rgb4", scaling="bins")
