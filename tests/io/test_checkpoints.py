"""Checkpoint stores: one run's checkpoints, refused to another run, redone when damaged."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.io.checkpoints import CheckpointStore

RUN = {"config": {"per_class": 4, "resolution": 16}, "seed": 3, "version": 1}


def _features(data):
    return data.array("features", (2, 3), np.float32)


def test_arrays_and_a_model_come_back_to_the_same_run(tmp_path):
    store = CheckpointStore(tmp_path / "ck", RUN).open()
    assert store.load("chunk", _features) is None  # nothing kept yet
    x = np.arange(6, dtype=np.float32).reshape(2, 3)
    store.save("chunk", arrays={"features": x}, note="first")
    again = CheckpointStore(tmp_path / "ck", json.loads(json.dumps(RUN))).open()
    np.testing.assert_array_equal(again.load("chunk", _features), x)
    assert again.load("chunk", lambda data: data.params["note"]) == "first"
    store.discard("chunk")
    assert again.load("chunk", _features) is None


def test_another_runs_folder_or_checkpoint_is_refused_naming_what_differs(tmp_path):
    CheckpointStore(tmp_path / "ck", RUN).open().save("chunk", arrays={"features": np.zeros((2, 3), np.float32)})
    other = {**RUN, "seed": 4, "config": {**RUN["config"], "resolution": 80}}
    with pytest.raises(InvalidInputError, match="config.resolution: 16 there, 80 here; seed: 3 there, 4 here"):
        CheckpointStore(tmp_path / "ck", other).open()
    # A checkpoint carried into another run's folder is refused too, by its own fingerprint.
    foreign = CheckpointStore(tmp_path / "other", other).open()
    (tmp_path / "ck" / "chunk").rename(tmp_path / "other" / "chunk")
    with pytest.raises(InvalidInputError, match="chunk/ was written by another run"):
        foreign.load("chunk", _features)


def test_a_damaged_checkpoint_is_logged_and_done_again(tmp_path):
    lines = []
    store = CheckpointStore(tmp_path / "ck", RUN, log=lines.append).open()
    store.save("chunk", arrays={"features": np.ones((2, 3), np.float32)})
    (tmp_path / "ck" / "chunk" / "arrays.npz").write_bytes(b"not an npz")
    assert store.load("chunk", _features) is None
    assert len(lines) == 1 and "unusable checkpoint" in lines[0] and "corrupt" in lines[0]
