"""Output and input paths fail as one line before any work (docs/reliability.md): --rerun, render --video,
a full disk at the lock or the run log, a folder that cannot be listed.

Permissions cannot be taken from root (these tests may run as root), so a read-only file system,
a full disk and an unreadable folder are the OS errors themselves, raised where t2m meets them.
"""

from __future__ import annotations

import errno
import logging
import os
import tempfile
from pathlib import Path

import pytest

from t2m.cli.main import main
from t2m.config import SynthConfig
from t2m.errors import InputError, SequenceError, T2MError
from t2m.io.runlog import workspace_log
from t2m.io.workspace import WorkspaceLock
from t2m.synthetic import write_sequence


def _os_error(code: int):
    def fail(*args, **kwargs):
        raise OSError(code, os.strerror(code))

    return fail


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("t2m: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("paths") / "seq"
    write_sequence(SynthConfig(frames=2, width=64, height=48, pngs=True), out, progress=False)
    return out


def test_check_output_file(tmp_path, monkeypatch):
    from t2m.io.workspace import check_output_file

    (tmp_path / "afile").write_text("x")
    f = tmp_path / "afile"
    with pytest.raises(InputError, match=rf"^--rerun {f}/x.rrd: {f} is a file, not a folder$"):
        check_output_file(tmp_path / "afile" / "x.rrd", "--rerun")
    with pytest.raises(InputError, match=r"is a folder; name a file"):
        check_output_file(tmp_path, "--video")
    assert check_output_file(tmp_path / "new" / "deep" / "v.mp4", "--video") == tmp_path / "new" / "deep" / "v.mp4"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing created, the probe removed
    monkeypatch.setattr(tempfile, "mkstemp", _os_error(errno.EROFS))
    with pytest.raises(InputError, match=rf"--video {tmp_path}/v.mp4: cannot write in {tmp_path} \(Read-only file"):
        check_output_file(tmp_path / "v.mp4", "--video")


def test_a_bad_rerun_target_fails_before_the_workspace_is_made(sequence, tmp_path, monkeypatch, capsys):
    pytest.importorskip("rerun")
    (tmp_path / "afile").write_text("x")
    ws = tmp_path / "ws"
    assert main(["run", str(sequence), "--out", str(ws), "-q", "--rerun", str(tmp_path / "afile" / "r.rrd")]) == 2
    assert "afile is a file, not a folder" in _one_error(capsys)
    assert not ws.exists()


def test_spawn_without_a_viewer_on_path_records_into_the_workspace(tmp_path, monkeypatch, caplog):
    pytest.importorskip("rerun")
    from types import SimpleNamespace

    from t2m.viz.rerun import FALLBACK_RECORDING, RerunLogger

    monkeypatch.setattr("t2m.viz.rerun.display_available", lambda: True)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))  # no viewer to spawn: a message and a file, no traceback
    viz = RerunLogger(SimpleNamespace(ws=SimpleNamespace(root=tmp_path)), "spawn")
    assert viz.target == str(tmp_path / FALLBACK_RECORDING)
    assert any("no Rerun viewer (`rerun`) on PATH" in r.getMessage() for r in caplog.records)
    viz.close()


def test_render_checks_its_video_before_rendering(tmp_path, capsys):
    ws = tmp_path / "ws"
    ws.mkdir()
    (tmp_path / "afile").write_text("x")
    assert main(["render", str(ws), "--video", str(tmp_path / "afile" / "v.mp4"), "-q"]) == 2
    assert "--video" in (err := _one_error(capsys)) and "afile is a file, not a folder" in err, err
    assert list(ws.iterdir()) == []


def test_a_full_disk_at_the_lock_is_one_line(sequence, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(os, "fsync", _os_error(errno.ENOSPC))
    with pytest.raises(InputError, match=r"\.t2m\.lock: cannot write \(No space left on device\)"):
        WorkspaceLock(tmp_path).acquire()
    assert not (tmp_path / ".t2m.lock").exists()  # released
    assert main(["odometry", str(sequence), "--out", str(tmp_path / "ws"), "-q"]) == 2
    assert "No space left on device" in _one_error(capsys)


def test_a_full_disk_at_closing_the_run_log(tmp_path, monkeypatch):
    monkeypatch.setattr(logging.FileHandler, "close", _os_error(errno.ENOSPC))
    with pytest.raises(InputError, match=r"run.log: cannot write the run log \(No space left on device\)"):
        with workspace_log(tmp_path, "t2m odometry"):
            pass
    with pytest.raises(SequenceError, match="the first error"):  # the error already on its way wins
        with workspace_log(tmp_path, "t2m odometry"):
            raise SequenceError("the first error")


def test_a_folder_that_cannot_be_listed_is_named(sequence, tmp_path, monkeypatch):
    from t2m.io.sources import open_sequence

    real = Path.iterdir

    def iterdir(self):
        if self.name == "left":
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self))
        return real(self)

    monkeypatch.setattr(Path, "iterdir", iterdir)
    seq = tmp_path / "seq"
    (seq / "left").mkdir(parents=True)
    (seq / "right").mkdir()
    (seq / "StereoCalibration.ini").write_bytes((sequence / "StereoCalibration.ini").read_bytes())
    with pytest.raises(T2MError, match=rf"^{seq / 'left'}: cannot list this folder \(Permission denied\)$"):
        open_sequence(seq)
