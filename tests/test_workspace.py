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
