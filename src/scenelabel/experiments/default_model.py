"""The default model: what ``scenelabel label`` uses without ``--model``.

It is the demo's model (:func:`~scenelabel.experiments.demo.build_demo_model`: procedural
training windows, HMP3D, calibrated voxel classifiers, HMP2D image detectors, lambda and alpha
chosen on validation scenes), built once on first use and kept in the user's cache folder:
``$XDG_CACHE_HOME/scenelabel/models/<config>-<revision>`` (``~/.cache/...`` when the variable
is unset). The revision (:data:`MODEL_REVISION`) changes whenever the default model's training
does, so that an older cached model is not taken for the current one. ``scenelabel model
--where`` prints the folder, ``scenelabel model --rebuild`` builds it again. The environment
variable ``SCENELABEL_DEFAULT_MODEL`` picks the demo configuration (``default``, or ``tiny`` for
a seconds-long build in tests).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Callable

from scenelabel.learn.model import SceneModel

CONFIG_VARIABLE = "SCENELABEL_DEFAULT_MODEL"
# Bumped when the default model's training changes (2: image detectors and alpha; 3: drawn
# sensor noise in the training captures, detectors trained a frame at a time; 4: the gray level
# coded beside the normal, with shape classifiers for clouds without colour; 5: swivel office
# chairs among the training library's chairs, chairs drawn up to tables and floorless captures
# in the furniture scenes, no other-object negatives under something taller).
MODEL_REVISION = 5


def default_config() -> str:
    """The demo configuration of the default model (``$SCENELABEL_DEFAULT_MODEL``, else ``default``)."""
    return os.environ.get(CONFIG_VARIABLE) or "default"


def default_model_dir(config: str | None = None) -> Path:
    """The cache folder of the default model built with ``config`` (it may not exist yet)."""
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "scenelabel" / "models" / f"{config or default_config()}-r{MODEL_REVISION}"


def is_built(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds a saved model (its manifest)."""
    return (Path(folder) / "manifest.json").is_file()


def build_default_model(
    config: str | None = None, *, n_jobs: int | None = None, log: Callable[[str], None] | None = None
) -> Path:
    """Build (or rebuild) the default model in its cache folder and return the folder.

    ``n_jobs``: the workers of every stage; None, the demo's split
    (:func:`~scenelabel.experiments.demo.demo_workers`), under which the model is the demo's.

    The training windows go to a temporary folder, deleted after; the model folder is written
    atomically, so an interrupted build leaves the previous model (or none).
    """
    from scenelabel.experiments.demo import build_demo_model

    config = config or default_config()
    target = default_model_dir(config)
    target.parent.mkdir(parents=True, exist_ok=True)
    say = log or (lambda message: None)
    say(f"building the default model ({config} demo configuration) in {target}; it is built once and reused")
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=target.parent, prefix=f".{config}-build-") as work:
        build_demo_model(Path(work) / "samples", config, n_jobs=n_jobs, log=say).save(target)
    say(f"default model ready: {target} ({time.perf_counter() - started:.0f} s)")
    return target


def load_default_model(
    config: str | None = None, *, n_jobs: int | None = None, log: Callable[[str], None] | None = None
) -> tuple[SceneModel, Path]:
    """The default model, built first when its cache folder holds none; and its folder."""
    folder = default_model_dir(config)
    if not is_built(folder):
        folder = build_default_model(config, n_jobs=n_jobs, log=log)
    return SceneModel.load(folder), folder


def load_model(
    folder: str | os.PathLike | None, *, log: Callable[[str], None] | None = None
) -> tuple[SceneModel, Path]:
    """The model saved in ``folder``, or the default model (:func:`load_default_model`) when
    ``folder`` is None; and its folder."""
    if folder is None:
        return load_default_model(log=log)
    return SceneModel.load(folder), Path(folder)
