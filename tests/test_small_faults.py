"""Smaller faults of the third catalogue (docs/reliability.md): a 1-frame video, a temporary file at a
signal, an invalid T2M_THREADS, the wording of a few refusals."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import cv2
import numpy as np
import pytest

from t2m import _env
from t2m.geometry.rig import make_calibration
from t2m.io.calibration import write_stereomis_ini
from t2m.io.sources import open_sequence
from t2m.io.workspace import TEMP_PATTERN, atomic_write_text


def _stacked_video(folder: Path, frames: int) -> list[np.ndarray]:
    """A StereoMIS-like stacked video (left over right) of ``frames`` distinct frames, with its calibration."""
    folder.mkdir(parents=True)
    write_stereomis_ini(folder / "StereoCalibration.ini", make_calibration((64, 48), fx=60.0, baseline=0.005))
    w = cv2.VideoWriter(str(folder / "video.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 96))
    out = []
    for i in range(frames):
        img = np.full((96, 64, 3), 40 + 60 * i, np.uint8)
        w.write(img)
        out.append(img)
    w.release()
    return out


@pytest.mark.parametrize("frames", [1, 3])
def test_short_videos_read_every_frame_in_any_order(tmp_path, frames):
    _stacked_video(tmp_path / "seq", frames)
    with open_sequence(tmp_path / "seq" / "video.avi") as src:
        assert len(src) == frames
        first = [src.frame(i).left.copy() for i in range(frames)]
        # back to the start and out of order, as the border mask and a resume's fingerprint read them
        for i in [0, frames - 1, 0, *range(frames)]:
            np.testing.assert_array_equal(src.frame(i).left, first[i])
    assert len({float(f.mean()) for f in first}) == frames  # distinct frames, not one read again


def test_a_signal_as_a_temporary_is_created_leaves_no_file(tmp_path, monkeypatch):
    real = os.open

    def open_then_interrupted(name, *args, **kwargs):
        fd = real(name, *args, **kwargs)
        if str(name).endswith(".tmp"):
            os.kill(os.getpid(), signal.SIGINT)  # lands as the file is made, before its creator returns
        return fd

    monkeypatch.setattr(os, "open", open_then_interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(tmp_path / "a.txt", "x")
    assert [p.name for p in tmp_path.iterdir() if TEMP_PATTERN.match(p.name) or p.name == "a.txt"] == []
    monkeypatch.undo()
    atomic_write_text(tmp_path / "a.txt", "x")  # the mask is back: a write after it works
    assert (tmp_path / "a.txt").read_text() == "x"


@pytest.mark.parametrize("value, warned", [("abc", True), ("0", True), ("-2", True), (" 3 ", False), ("4", False)])
def test_an_invalid_t2m_threads_is_said(value, warned):
    env = {"T2M_THREADS": value}
    got = _env.configure_openmp(env)
    assert ("warning" in got) == warned
    if warned:
        assert got["warning"].startswith(f"T2M_THREADS={value!r}: not a positive integer, ignored (threads: ")
        assert got["source"] == "auto"


def test_the_cli_logs_the_threads_warning(monkeypatch, capsys):
    from t2m import cli
    from t2m.cli import main as cli_main

    monkeypatch.setattr(cli, "OPENMP", {"warning": "T2M_THREADS='x': not a positive integer, ignored (...)"})
    assert cli_main.main(["graph", "/nonexistent/ws", "-q"]) == 2
    assert "W t2m.cli: T2M_THREADS='x': not a positive integer" in capsys.readouterr().err


def test_a_run_log_under_a_file_is_named_as_such(tmp_path):
    from t2m.errors import InputError
    from t2m.io.runlog import workspace_log

    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(InputError, match=rf"^{f}: is a file, not a workspace folder$"):
        with workspace_log(f, "t2m odometry"):
            pass


def test_the_same_prior_file_with_other_poses_is_worded_so():
    from t2m.pipeline import fingerprint_mismatch

    base = {"sequence": "s", "content": "c", "config": {}, "prior_path": "pri30.txt"}
    why = fingerprint_mismatch({**base, "prior": "a"}, {**base, "prior": "b"})
    assert why == "the poses in the prior pri30.txt differ from those the checkpointed run read"
    why = fingerprint_mismatch({**base, "prior": None, "prior_path": None}, {**base, "prior": "b"})
    assert why == "the pose prior differs (checkpointed run: no prior; now: prior pri30.txt)"
