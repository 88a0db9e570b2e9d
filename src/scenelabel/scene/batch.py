"""Label many scene files with one model: the work behind ``scenelabel label A.pcd B.ply DIR/``.

The model is loaded once by the caller; the scenes run in parallel worker processes
(:func:`scenelabel.parallel.parallel_map`), and a scene whose outputs are all there is skipped,
so that an interrupted batch resumes where it stopped.
"""

from __future__ import annotations

import glob
import json
import os
import time
from functools import partial
from pathlib import Path
from typing import Callable, Sequence

from scenelabel.errors import InvalidInputError, ScenelabelError
from scenelabel.io.atomic import check_outputs
from scenelabel.io.clouds import SUFFIXES, check_cloud_path, holds_points, read_cloud
from scenelabel.learn.model import SceneModel
from scenelabel.parallel import parallel_map
from scenelabel.scene.pipeline import SceneLabeling, label_scene, resolve_mode


def scene_name(path: str | os.PathLike) -> str:
    """The name a scene's outputs take: the file name without its suffix (``test0.pcd`` ->
    ``test0``; a recorder's time-stamped ``frame_20121214T142255.814212.pcd`` keeps its
    fraction of a second, which tells it from the next frame)."""
    return Path(path).stem


def find_scenes(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """The scene files named by ``inputs``: files, folders (their cloud files, sorted, without the
    text files that hold words: :func:`~scenelabel.io.clouds.holds_points`) and glob patterns.

    Raises
    ------
    InvalidInputError
        An input that names nothing, or two scenes whose outputs would share a name.
    """
    found: list[Path] = []
    for item in map(str, inputs):
        path = Path(item)
        if path.is_dir():
            matches = sorted(p for p in path.iterdir() if p.is_file() and holds_points(p))
            if not matches:
                raise InvalidInputError(f"{path}: no scene files ({', '.join(SUFFIXES)}) in this folder")
        elif glob.has_magic(item):
            matches = sorted(Path(p) for p in glob.glob(item) if Path(p).is_file())
            if not matches:
                raise InvalidInputError(f"{item}: the pattern matches no file")
        else:
            matches = [path]  # a missing file is the reader's one-line error, per scene
        found.extend(m for m in matches if m not in found)
    names: dict[str, Path] = {}
    for path in found:
        other = names.setdefault(scene_name(path), path)
        if other != path:
            raise InvalidInputError(
                f"{other} and {path} would write the same outputs ({scene_name(path)}.*); "
                "label them into different folders"
            )
    return found


def label_files(
    paths: Sequence[str | os.PathLike],
    model: SceneModel | Callable[[], SceneModel],
    out_dir: str | os.PathLike,
    *,
    mode: str = "auto",
    up: Sequence[float] | None = None,
    n_jobs: int = 1,
    scheduler: str | None = None,
    skip_done: bool = True,
    probabilities: bool = False,
    log: Callable[[str], None] | None = None,
    **options,
) -> list[dict]:
    """Label every scene file and write its outputs into ``out_dir``.

    Parameters
    ----------
    paths : sequence of path-like
        Scene files (see :func:`find_scenes` for folders and patterns).
    model : SceneModel or callable
        Shared by every scene; a function returning it is called once, and only when some scene
        is left to label: a rerun over finished outputs loads nothing, and neither does a call
        whose files are all missing or of an unknown suffix (their rows fail first).
    out_dir : path-like
        Receives each scene's ``<name>.labelled.ply``, ``.summary.json``, ``.png`` and ``.html``.
    mode, up
        The labelling mode and up hint of every scene (see
        :func:`~scenelabel.scene.pipeline.resolve_mode`: ``"auto"`` chooses per scene).
    n_jobs : int, default 1
        Scenes labelled at once (worker processes; ``-1`` all cores), the largest files first.
    scheduler : str, optional
        A dask.distributed scheduler to run the scenes on instead.
    skip_done : bool, default True
        Leave a scene whose four outputs exist (a rerun resumes); False labels it again.
    probabilities : bool, default False
        Also write each point's class probabilities into the PLY (see :meth:`SceneLabeling.write`).
    log : callable, optional
        Stage lines; used only when the scenes run one at a time in this process.
    **options
        Passed to :func:`~scenelabel.scene.pipeline.label_scene` (``ground``, ``voxel_size``,
        ``use_mrf``, ``lam``).

    Returns
    -------
    list of dict
        One row per scene, in input order: ``scene``, ``path``, ``status`` (``labelled``,
        ``skipped`` or ``failed``), ``mode``, ``points``, ``invalid_points``, ``seconds``,
        ``points_per_class`` and, for a failure, ``error`` (one line). A failed scene does not
        stop the others.
    """
    out_dir = Path(out_dir)
    rows = [_finished_row(Path(p), out_dir) if skip_done else None for p in paths]
    # A missing file or an unknown suffix fails before the model is loaded (or first built).
    rows = [_unreadable_row(Path(p)) if row is None else row for p, row in zip(paths, rows)]
    todo = [Path(p) for p, row in zip(paths, rows) if row is None]
    # Every output path is checked before any work, so a bad one costs no labelling time.
    check_outputs([p for path in todo for p in SceneLabeling.output_paths(out_dir, scene_name(path)).values()])
    if todo and not isinstance(model, SceneModel):
        model = model()
    inline = scheduler is None and (n_jobs == 1 or len(todo) <= 1)
    work = partial(
        _label_one,
        model=model,
        out_dir=out_dir,
        mode=mode,
        up=up,
        log=log if inline else None,
        probabilities=probabilities,
        options=options,
    )
    # The largest files first, so that no long scene is left to run alone at the end.
    done = iter(parallel_map(work, todo, n_jobs=n_jobs, scheduler=scheduler, desc="scenes", cost=file_size))
    return [row if row is not None else next(done) for row in rows]


def file_size(path: Path) -> int:
    """The bytes of a scene file: what its labelling's time is taken to grow with when scenes are
    handed to workers largest first."""
    return path.stat().st_size


def _unreadable_row(path: Path) -> dict | None:
    """The failed row of a scene file that cannot be read whatever it holds; else None."""
    try:
        check_cloud_path(path)
    except ScenelabelError as exc:
        return {**_row(path), "status": "failed", "error": _one_line(exc, path)}
    return None


def _row(path: Path) -> dict:
    """The head of a scene's table row: its output name and its file."""
    return {"scene": scene_name(path), "path": os.fspath(path)}


def _one_line(exc: ScenelabelError, path: Path) -> str:
    error = str(exc).splitlines()[0]
    return error if error.startswith(os.fspath(path)) else f"{path}: {error}"


def _label_one(
    path: Path, *, model: SceneModel, out_dir: Path, mode: str, up, log, probabilities: bool, options
) -> dict:
    name = scene_name(path)
    row = _row(path)
    say = log or (lambda message: None)
    try:
        cloud = read_cloud(path)
        scene_mode, scene_up = resolve_mode(cloud, mode, up)
        say(f"labelling {path} ({len(cloud)} points) in {scene_mode} mode")
        started = time.perf_counter()
        labeling = label_scene(cloud, model, mode=scene_mode, up_hint=scene_up, log=log, **options)
        labeling.write(out_dir, name, cloud, probabilities=probabilities)
    except ScenelabelError as exc:
        return {**row, "status": "failed", "error": _one_line(exc, path)}
    summary = labeling.summary()
    return {
        **row,
        "status": "labelled",
        "mode": scene_mode,
        "points": summary["n_points"],
        "invalid_points": summary["n_invalid_points"],
        "seconds": round(time.perf_counter() - started, 2),
        "points_per_class": summary["points_per_class"],
    }


def _finished_row(path: Path, out_dir: Path) -> dict | None:
    """The table row of a scene whose outputs are all in ``out_dir``, from its summary; else None."""
    outputs = SceneLabeling.output_paths(out_dir, scene_name(path))
    if not all(p.is_file() for p in outputs.values()):
        return None
    try:
        summary = json.loads(outputs["summary"].read_text(encoding="utf-8"))
        return {
            **_row(path),
            "status": "skipped",
            "mode": summary["mode"],
            "points": summary["n_points"],
            "invalid_points": summary.get("n_invalid_points", 0),
            "seconds": summary["seconds"]["total"],
            "points_per_class": summary["points_per_class"],
        }
    except (OSError, ValueError, KeyError, TypeError):
        return None  # unreadable: label it again
