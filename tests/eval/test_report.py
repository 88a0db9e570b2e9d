import json

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.eval.report import format_percent, format_table, plot_confusion_matrix, write_json


def test_format_table_aligns_columns():
    text = format_table([["rgb16", 48.923, 50.0], ["all features", float("nan"), 7]], ["features", "P", "R"])
    lines = text.splitlines()
    assert lines[0].split() == ["features", "P", "R"]
    assert set(lines[1].replace(" ", "")) == {"-"}
    assert lines[2].split() == ["rgb16", "48.92", "50.00"]
    assert lines[3].split() == ["all", "features", "-", "7"]
    assert len({len(line) for line in lines[:2]}) == 1
    # numeric columns are right-aligned: their last characters line up
    assert lines[2].rstrip().endswith("50.00") and lines[3].rstrip().endswith("    7")
    with pytest.raises(InvalidInputError):
        format_table([[1, 2]], ["only"])


def test_format_table_decimals():
    text = format_table([["ours", 65.43, 7]], ["feature", "NN %", "n"], decimals=1)
    assert text.splitlines()[2].split() == ["ours", "65.4", "7"]


@pytest.mark.parametrize(
    ("value", "width", "text"),
    [
        (0.91234, 0, "91.2"),
        (1.0, 0, "100.0"),
        (0.05, 5, "  5.0"),
        (None, 0, "-"),
        (float("nan"), 5, "  -  "),
        (np.float32(np.inf), 0, "-"),
        (np.float64(0.5), 0, "50.0"),
    ],
)
def test_format_percent(value, width, text):
    assert format_percent(value, width) == text


def test_confusion_png_is_written(tmp_path):
    cm = np.array([[5, 1, 0], [2, 3, 0], [0, 0, 0]])
    path = plot_confusion_matrix(cm, ["a", "b", "c"], tmp_path / "cm.png", title="test")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    assert [p.name for p in tmp_path.iterdir()] == ["cm.png"]  # no temporary left behind
    with pytest.raises(InvalidInputError):
        plot_confusion_matrix(cm, ["a", "b"], tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_write_json_handles_numpy_and_nan(tmp_path):
    path = write_json(
        tmp_path / "r.json",
        {
            "a": np.arange(3),
            "b": np.float32(0.5),
            "c": float("nan"),
            "d": np.int64(4),
            "e": [np.nan, 1.0],
            "f": np.bool_(True),
        },
    )
    assert json.loads(path.read_text()) == {"a": [0, 1, 2], "b": 0.5, "c": None, "d": 4, "e": [None, 1.0], "f": True}
