"""Atomic writes: a file, a folder or a set of files appears complete under its final names, or not at all.

Every temporary entry is named ``.<name>.<random>.scenelabel-tmp`` beside its destination and is
held under an exclusive ``flock`` by the process writing it, for as long as that process lives.
The first write into a folder in a process reclaims the entries there whose lock is free (their
writer was killed): it removes them, or finishes the move of an output set whose commit had
begun, or puts back a folder that a killed replacement had moved aside. So a killed run leaves
no temporary file behind once the next run has written into the same folder.

:func:`output_unit` stages all outputs of one command in a temporary folder beside them and
moves them into place together: a commit record is written first, then the files are renamed
(microseconds); a run killed during those renames is completed by the next run.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from scenelabel.errors import InvalidInputError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: writes stay atomic, leftovers are not reclaimed
    fcntl = None

TMP_SUFFIX = ".scenelabel-tmp"
_OLD = ".old"
# In an output unit's stage folder: the staged outputs, and the moves to make, recorded just
# before making them.
_STAGED = "out"
_COMMIT = "commit.json"
# In a secondary stage folder (outputs in another folder): the path of the unit's primary one.
_PRIMARY = "primary.txt"

# Folders whose leftovers this process has reclaimed (each is scanned once).
_reclaimed: set[str] = set()


def check_outputs(paths: Iterable[str | os.PathLike], *, directory: bool = False) -> list[Path]:
    """Refuse output paths that cannot be written, before any work starts.

    Parameters
    ----------
    paths : iterable of path-like
        The files (or, with ``directory=True``, folders) a command will write.
    directory : bool, default False
        Whether the outputs are folders (replaced whole) rather than files.

    Returns
    -------
    list of Path

    Raises
    ------
    InvalidInputError
        One line naming the path: an output that is a folder (or, for a folder output, a
        file), two outputs with one path, a parent that is a file, or a folder not writable.
    """
    out = [Path(p) for p in paths]
    seen: set[Path] = set()
    for path in out:
        if path in seen:
            raise InvalidInputError(f"{path}: named twice as an output")
        seen.add(path)
        if directory and path.exists() and not path.is_dir():
            raise InvalidInputError(f"{path}: is a file, expected a folder to write")
        if not directory and path.is_dir():
            raise InvalidInputError(f"{path}: is a folder, expected a file to write")
        ancestor = path.parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise InvalidInputError(f"{ancestor}: is a file, not a folder to write {path.name} in")
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise InvalidInputError(f"{ancestor}: folder is not writable (permission denied), cannot write {path.name}")
    return out


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    On an exception the temporary file (or folder, with ``directory=True``) is removed, with
    any parent folders this call made, and ``path`` is left as it was, so a failed write never
    leaves a half-written output.
    """
    path = Path(path)
    made = _make_parents(path.parent)
    tmp, lock = _new_temp(path.parent, path.name, directory)
    try:
        yield tmp
        if directory and path.is_dir():
            # Move the old folder aside under a name tied to tmp's, so that a run killed between
            # the two renames is rolled back by the next one (see _reclaim).
            old = tmp.with_name(tmp.name[: -len(TMP_SUFFIX)] + _OLD + TMP_SUFFIX)
            path.rename(old)
            tmp.rename(path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        _remove(tmp)
        _remove_made(made)
        raise
    finally:
        _unlock(lock)


@contextlib.contextmanager
def output_unit(paths: Iterable[str | os.PathLike]) -> Iterator[dict[Path, Path]]:
    """Stage several output files and move them into place together when the block ends.

    Yields a dict from each destination to the path to write it at (inside a temporary folder
    beside it). When the block ends without an exception the staged files are renamed onto
    their destinations; on an exception, or for a destination left unwritten, nothing is
    moved. Temporary folders are removed on every path out.

    Parameters
    ----------
    paths : iterable of path-like
        The output files, checked with :func:`check_outputs` first.

    Notes
    -----
    Renames are atomic one file at a time; the set's atomicity comes from the commit record
    written (atomically) before the first rename: a run killed after it is completed by the
    next run that writes in the folder, one killed before it leaves no output at all.
    """
    dests = check_outputs(paths)
    if not dests:
        yield {}
        return
    parents = list(dict.fromkeys(d.parent for d in dests))
    made: list[Path] = []
    stages: list[tuple[Path, int | None]] = []
    done = False
    try:
        for parent in parents:
            made += _make_parents(parent)
            stages.append(_new_temp(parent, next(d.name for d in dests if d.parent == parent), True))
            (stages[-1][0] / _STAGED).mkdir()
        primary = stages[0][0]
        for stage, _ in stages[1:]:
            (stage / _PRIMARY).write_text(str(primary.resolve()), encoding="utf-8")
        stage_of = {parent: stage for parent, (stage, _) in zip(parents, stages)}
        staged = {d: stage_of[d.parent] / _STAGED / d.name for d in dests}
        yield staged
        moves = [(str(s.resolve()), str(d.resolve())) for d, s in staged.items() if s.exists()]
        record = primary / (_COMMIT + ".part")
        record.write_text(json.dumps(moves), encoding="utf-8")
        os.replace(record, primary / _COMMIT)
        _move(moves)
        done = True
    finally:
        # Secondary stages go first: one whose primary is gone is known to be finished with.
        for stage, lock in reversed(stages):
            _remove(stage)
            _unlock(lock)
        if not done:
            _remove_made(made)


def _move(moves: list[tuple[str, str]]) -> None:
    for src, dst in moves:
        if os.path.lexists(src):
            os.replace(src, dst)


def reclaim_leftovers(folder: str | os.PathLike) -> None:
    """Clean the temporary entries of killed runs in ``folder`` (once per process and folder)."""
    folder = Path(folder)
    key = str(folder.resolve())
    if fcntl is None or key in _reclaimed:
        return
    _reclaimed.add(key)
    try:
        entries = [e.name for e in os.scandir(folder) if e.name.startswith(".") and e.name.endswith(TMP_SUFFIX)]
    except OSError:
        return
    for name in entries:
        _reclaim(folder / name)


def _reclaim(entry: Path) -> None:
    """Remove, complete or roll back one temporary entry if its writer is dead."""
    base = entry.name[: -len(TMP_SUFFIX)]
    if base.endswith(_OLD):
        # A folder moved aside by atomic_path: its writer still works while its twin is locked.
        twin = entry.with_name(base[: -len(_OLD)] + TMP_SUFFIX)
        twin_lock = _try_lock(twin) if twin.exists() else None
        if twin.exists() and twin_lock is None:
            return
        try:
            dest = entry.with_name(base[1:].rsplit(".", 2)[0])
            if dest.exists():
                _remove(entry)
            else:
                entry.rename(dest)  # killed between the renames: put the old folder back
            if twin_lock is not None:
                _remove(twin)
        finally:
            _unlock(twin_lock)
        return
    lock = _try_lock(entry)
    if lock is None:
        return
    try:
        primary_file = entry / _PRIMARY
        if primary_file.is_file():
            primary = Path(primary_file.read_text(encoding="utf-8"))
            if primary.exists():
                _reclaim(primary)
            if primary.exists():
                return  # its unit is still being written
        elif (entry / _COMMIT).is_file():
            _move([tuple(m) for m in json.loads((entry / _COMMIT).read_text(encoding="utf-8"))])
        _remove(entry)
    except (OSError, ValueError, TypeError):
        return  # not ours to understand: left alone
    finally:
        _unlock(lock)


def _new_temp(parent: Path, name: str, directory: bool) -> tuple[Path, int | None]:
    """A new temporary file or folder in ``parent``, locked; returns it and the lock's fd."""
    reclaim_leftovers(parent)
    while True:
        if directory:
            tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=TMP_SUFFIX, dir=parent))
            fd = os.open(tmp, os.O_RDONLY)
        else:
            fd, raw = tempfile.mkstemp(prefix=f".{name}.", suffix=TMP_SUFFIX, dir=parent)
            tmp = Path(raw)
        # mkstemp/mkdtemp make private (0600/0700) entries; outputs get the usual umask permissions.
        os.chmod(fd, (0o777 if directory else 0o666) & ~_umask())
        if fcntl is None:
            return tmp, fd
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            # Another run's reclaim may have taken the entry between its creation and the lock.
            if os.stat(tmp).st_ino == os.fstat(fd).st_ino:
                return tmp, fd
        except OSError:
            pass
        os.close(fd)


def _try_lock(entry: Path) -> int | None:
    """A locked fd on ``entry`` if no live process holds it, else None."""
    try:
        fd = os.open(entry, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _unlock(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)


def _remove(entry: Path) -> None:
    if entry.is_dir() and not entry.is_symlink():
        shutil.rmtree(entry, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            entry.unlink()


def _make_parents(folder: Path) -> list[Path]:
    """Make ``folder`` and its missing parents; returns those made, outermost first."""
    missing = []
    while not folder.exists() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    for path in reversed(missing):
        path.mkdir(exist_ok=True)
    return missing[::-1]


def _remove_made(made: list[Path]) -> None:
    for path in reversed(made):
        with contextlib.suppress(OSError):
            path.rmdir()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))
