"""Atomic outputs: single files, folders and output units land whole or not at all, and the
temporary entries of killed runs are reclaimed by the next run."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.io import atomic
from scenelabel.io.atomic import TMP_SUFFIX, atomic_path, check_outputs, output_unit, write_text_atomic

NAMES = ("a.ply", "a.json", "a.png", "a.html")


@pytest.fixture(autouse=True)
def fresh_process(monkeypatch):
    """Each test acts as a new run: no folder has been reclaimed yet."""
    monkeypatch.setattr(atomic, "_reclaimed", set())


def _temps(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob(f"*{TMP_SUFFIX}"))


def _run(script: str, *args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(script), *map(str, args)])


def test_unit_lands_whole_or_not_at_all(tmp_path):
    out = tmp_path / "new" / "out"
    with output_unit([out / n for n in NAMES]) as staged:
        for dest, path in staged.items():
            path.write_text(dest.name)
    assert sorted(p.name for p in out.iterdir()) == sorted(NAMES)
    assert (out / "a.png").read_text() == "a.png"

    failed = tmp_path / "failed" / "out"
    with pytest.raises(RuntimeError):
        with output_unit([failed / n for n in NAMES]) as staged:
            staged[failed / "a.ply"].write_text("x")
            raise RuntimeError("the third writer fails")
    assert not (tmp_path / "failed").exists()  # no output, no temporary, no folder made for it
    assert _temps(tmp_path) == []


def test_unit_across_folders(tmp_path):
    a, b = tmp_path / "x" / "fig.png", tmp_path / "y" / "fig.json"
    with output_unit([a, b]) as staged:
        staged[a].write_text("a")
        staged[b].write_text("b")
    assert a.read_text() == "a" and b.read_text() == "b" and _temps(tmp_path) == []


def test_outputs_are_checked_before_work(tmp_path):
    (tmp_path / "file").write_text("x")
    (tmp_path / "a.png").mkdir()
    with pytest.raises(InvalidInputError, match="is a file, not a folder"):
        check_outputs([tmp_path / "file" / "sub" / "a.ply"])
    with pytest.raises(InvalidInputError, match="a.png: is a folder"):
        check_outputs([tmp_path / "a.png"])
    with pytest.raises(InvalidInputError, match="is a file, expected a folder"):
        check_outputs([tmp_path / "file"], directory=True)
    with pytest.raises(InvalidInputError, match="named twice"):
        check_outputs([tmp_path / "b", tmp_path / "b"])


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="needs POSIX permissions and a non-root user")
def test_unwritable_folder_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    with pytest.raises(InvalidInputError, match="not writable"):
        check_outputs([locked / "sub" / "a.ply"])


_KILLED_WRITER = """
    import os, signal, sys
    from pathlib import Path
    from scenelabel.io.atomic import atomic_path, output_unit
    folder = Path(sys.argv[1])
    with atomic_path(folder / "big.pcd") as tmp:
        tmp.write_bytes(b"x" * 1000)
        with output_unit([folder / n for n in ("a.ply", "a.json")]) as staged:
            staged[folder / "a.ply"].write_text("half")
            os.kill(os.getpid(), signal.SIGKILL)
"""


def test_leftovers_of_a_killed_run_are_reclaimed_by_the_next(tmp_path):
    assert _run(_KILLED_WRITER, tmp_path).wait() == -signal.SIGKILL
    assert len(_temps(tmp_path)) >= 2 and not (tmp_path / "a.ply").exists()
    write_text_atomic(tmp_path / "other.txt", "next run")
    assert _temps(tmp_path) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["other.txt"]


def test_a_live_writer_is_left_alone(tmp_path):
    script = """
        import sys, time
        from pathlib import Path
        from scenelabel.io.atomic import atomic_path
        with atomic_path(Path(sys.argv[1]) / "slow.ply") as tmp:
            tmp.write_text("working")
            time.sleep(60)
    """
    writer = _run(script, tmp_path)
    try:
        deadline = time.monotonic() + 30
        while not _temps(tmp_path) and time.monotonic() < deadline:
            time.sleep(0.05)
        write_text_atomic(tmp_path / "other.txt", "x")
        assert len(_temps(tmp_path)) == 1  # still locked by its writer
    finally:
        writer.kill()
        writer.wait()


def test_a_unit_killed_during_its_renames_is_completed(tmp_path):
    script = """
        import os, signal, sys
        from pathlib import Path
        from scenelabel.io import atomic
        def one_then_die(moves):
            os.replace(*moves[0])
            os.kill(os.getpid(), signal.SIGKILL)
        atomic._move = one_then_die
        folder = Path(sys.argv[1])
        with atomic.output_unit([folder / n for n in ("a.ply", "a.json", "a.png")]) as staged:
            for dest, path in staged.items():
                path.write_text(dest.name)
    """
    assert _run(script, tmp_path).wait() == -signal.SIGKILL
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(TMP_SUFFIX)) == ["a.ply"]
    write_text_atomic(tmp_path / "other.txt", "next run")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "a.ply", "a.png", "other.txt"]
    assert (tmp_path / "a.png").read_text() == "a.png"


def test_a_folder_replacement_killed_between_its_renames_is_rolled_back(tmp_path):
    with atomic_path(tmp_path / "model", directory=True) as tmp:
        (tmp / "manifest.json").write_text("old")
    # What a run killed between moving the old folder aside and moving the new one in leaves.
    new = tmp_path / f".model.abcd1234{TMP_SUFFIX}"
    new.mkdir()
    (new / "manifest.json").write_text("new")
    (tmp_path / "model").rename(tmp_path / f".model.abcd1234.old{TMP_SUFFIX}")
    atomic._reclaimed.clear()  # the next run
    write_text_atomic(tmp_path / "other.txt", "next run")
    assert (tmp_path / "model" / "manifest.json").read_text() == "old" and _temps(tmp_path) == []


_SLOW_UNIT = """
    import sys, time
    from pathlib import Path
    from scenelabel.io.atomic import output_unit
    folder = Path(sys.argv[1])
    print("ready", flush=True)
    with output_unit([folder / n for n in sys.argv[2:]]) as staged:
        for path in staged.values():
            path.write_bytes(b"x" * 100_000)
            time.sleep(0.03)
"""


def _all_or_none(folder: Path, names) -> bool:
    present = [n for n in names if (folder / n).exists()]
    return len(present) in (0, len(names))


def test_random_kills_leave_all_outputs_or_none(tmp_path):
    rng = random.Random(0)
    for trial in range(6):
        folder = tmp_path / f"t{trial}"
        writer = subprocess.Popen(
            [sys.executable, "-c", textwrap.dedent(_SLOW_UNIT), str(folder), *NAMES], stdout=subprocess.PIPE, text=True
        )
        writer.stdout.readline()
        time.sleep(rng.uniform(0.0, 0.15))
        writer.kill()
        writer.wait()
        writer.stdout.close()
        assert _all_or_none(folder, NAMES) or list(folder.glob(f"*{TMP_SUFFIX}/commit.json"))
        write_text_atomic(folder / "next.txt", "next run")
        assert _all_or_none(folder, NAMES) and _temps(folder) == []
