"""Atomic writes: a failed write leaves the old file intact and no temporary behind."""

from pathlib import Path

import numpy as np
import pytest

from t2m.io.workspace import Workspace, atomic_save_npy, atomic_write, atomic_write_text


def test_interrupted_write_keeps_old_content(tmp_path: Path):
    target = tmp_path / "trajectory.tum"
    atomic_write_text(target, "old\n")
    with pytest.raises(RuntimeError):
        with atomic_write(target, "w") as f:
            f.write("half a line")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trajectory.tum"]


def test_npy_round_trip_and_frame_paths(tmp_path: Path):
    ws = Workspace(tmp_path / "ws")
    p = ws.frame_path("depth", 7, "npy")
    assert p == tmp_path / "ws" / "depth" / "000007.npy"
    depth = np.random.default_rng(0).random((4, 5), dtype=np.float32)
    atomic_save_npy(p, depth)
    np.testing.assert_array_equal(np.load(p), depth)


def test_workspace_on_a_file_is_an_error(tmp_path: Path):
    f = tmp_path / "file"
    f.write_text("x")
    from t2m.errors import InputError

    with pytest.raises(InputError, match="not a folder"):
        Workspace(f)


# --------------------------------------------------------------------------- reliability (issue 16)
import errno  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

from t2m.errors import InputError  # noqa: E402
from t2m.io.workspace import (  # noqa: E402
    LOCK_FILE,
    WorkspaceBusy,
    atomic_write_bytes,
    deferred_renames,
    remove_orphaned_temporaries,
)


def fail_fsync_after(monkeypatch, n: int) -> None:
    """Every atomic write fsyncs once: the (n+1)-th write fails as on a full disk."""
    calls = {"n": 0}
    real = os.fsync

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] > n:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def test_a_full_disk_is_a_one_line_error_and_keeps_the_old_file(tmp_path: Path, monkeypatch):
    target = tmp_path / "gate.csv"
    atomic_write_text(target, "old\n")
    fail_fsync_after(monkeypatch, 0)
    with pytest.raises(InputError, match=r"gate\.csv: cannot write \(No space left on device\)"):
        atomic_write_text(target, "new\n")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gate.csv"]


def test_unwritable_places_are_one_line_errors(tmp_path: Path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(InputError, match=r"file/ws: cannot create this folder \(Not a directory\)"):
        Workspace(f / "ws")
    with pytest.raises(InputError, match=r"file/sub/a\.txt|file/sub: cannot"):
        atomic_write_text(f / "sub" / "a.txt", "x")
    with pytest.raises(InputError, match=r"/proc/t2m_ws_test"):
        Workspace("/proc/t2m_ws_test")
    ws = Workspace(tmp_path / "ws")
    (ws.root / "depth").write_text("a file where a folder should be")
    with pytest.raises(InputError, match=r"depth: cannot create this folder"):
        ws.frame_path("depth", 0, "npy")


def test_a_group_of_writes_is_all_or_nothing(tmp_path: Path, monkeypatch):
    a, b, c = tmp_path / "a.txt", tmp_path / "b.txt", tmp_path / "c.txt"
    for p in (a, b, c):
        atomic_write_text(p, "old\n")
    fail_fsync_after(monkeypatch, 2)  # a and b written, c fails
    with pytest.raises(InputError, match="No space left on device"):
        with deferred_renames():
            atomic_write_text(a, "new\n")
            atomic_write_text(b, "new\n")
            atomic_write_text(c, "new\n")
    assert [p.read_text() for p in (a, b, c)] == ["old\n"] * 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt", "c.txt"]
    monkeypatch.undo()
    with deferred_renames():
        atomic_write_text(a, "new\n")
        from t2m.io.workspace import current_version

        assert a.read_text() == "old\n" and current_version(a).read_text() == "new\n"
        atomic_write_text(a, "newer\n")  # the same file twice: the last content wins, one temporary
    assert a.read_text() == "newer\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt", "c.txt"]


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_writes_honour_the_umask(tmp_path: Path, umask: int, mode: int):
    old = os.umask(umask)
    try:
        atomic_write_bytes(tmp_path / "x.bin", b"1")
        from t2m.io.workspace import atomic_write_by_name

        atomic_write_by_name(tmp_path / "y.txt", lambda p: Path(p).write_text("y") is not None)
    finally:
        os.umask(old)
    assert (tmp_path / "x.bin").stat().st_mode & 0o777 == mode
    assert (tmp_path / "y.txt").stat().st_mode & 0o777 == mode


def test_orphaned_temporaries_are_removed_and_nothing_else(tmp_path: Path):
    (tmp_path / "depth").mkdir()
    orphans = [tmp_path / ".trajectory.tum.k2j_x9a1.tmp", tmp_path / "depth" / ".000003.npy.abcdefgh.tmp",
               tmp_path / ".mesh.ply.0a1b2c3d.tmp.ply"]
    kept = [tmp_path / "notes.tmp", tmp_path / ".hidden.tmp", tmp_path / "trajectory.tum",
            tmp_path / ".x.TOOLONG_9.tmp"]
    for p in orphans + kept:
        p.write_text("x")
    removed = remove_orphaned_temporaries(tmp_path)
    assert sorted(removed) == sorted(orphans)
    assert all(p.exists() for p in kept) and not any(p.exists() for p in orphans)


def test_a_temporary_is_named_by_the_orphan_pattern(tmp_path: Path, monkeypatch):
    """What a killed writer leaves is what remove_orphaned_temporaries removes."""
    seen = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (seen.append(Path(a)), real(a, b)))
    atomic_write_text(tmp_path / "gate.csv", "x")
    from t2m.io.workspace import TEMP_PATTERN, atomic_write_by_name

    atomic_write_by_name(tmp_path / "mesh.ply", lambda p: Path(p).write_text("m") is not None)
    assert len(seen) == 2 and all(TEMP_PATTERN.match(p.name) for p in seen)
    assert seen[1].suffix == ".ply"


HOLD = ("import sys, time; from t2m.io.workspace import Workspace; lock = Workspace(sys.argv[1]).lock().acquire(); "
        "print('locked', flush=True); time.sleep(60)")


def test_the_workspace_lock_names_the_holder_and_survives_a_dead_one(tmp_path: Path):
    ws = Workspace(tmp_path / "ws")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(ws.root)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(WorkspaceBusy, match=rf"in use by another t2m run \(pid {holder.pid} holds"):
            ws.lock().acquire()
    finally:
        holder.kill()
        holder.wait()
    assert (ws.root / LOCK_FILE).read_text().strip() == str(holder.pid)  # killed: its lock file stays (stale)
    with ws.lock():  # the dead holder's lock is taken over
        assert (ws.root / LOCK_FILE).read_text().strip() == str(os.getpid())
    assert not (ws.root / LOCK_FILE).exists()  # released on exit
