"""``WS/rectification.json``: write, read back, re-open the sequence; missing, torn and stale records."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from t2m.config import SynthConfig
from t2m.errors import InputError
from t2m.frontend.rectify import RectifiedSource, StereoRectifier
from t2m.io.rectification import (
    RECTIFICATION_FILE,
    load_rectifier,
    open_rectified,
    read_rectification,
    write_rectification,
)
from t2m.io.sources import open_sequence
from t2m.io.workspace import Workspace
from t2m.synthetic import write_sequence


def test_save_load_and_open_rectified(tmp_path: Path):
    cfg = SynthConfig(width=160, height=128, frames=2, deform="tool", distort=True, pngs=True, seed=1)
    write_sequence(cfg, tmp_path / "seq", progress=False)

    src = open_sequence(tmp_path / "seq")
    rect = StereoRectifier(src.calibration)
    path = write_rectification(tmp_path / "ws", rect, source=tmp_path / "seq")
    assert path == tmp_path / "ws" / RECTIFICATION_FILE
    # the file is the rectifier's record, plus the paths relative to the workspace
    rec = json.loads((tmp_path / "ws" / RECTIFICATION_FILE).read_text())
    expected = rect.to_dict(tmp_path / "seq")
    expected["source_rel"] = "../seq"
    expected["calibration"]["file_rel"] = "../seq/StereoCalibration.ini"
    assert rec == expected
    assert rec["size"] == [160, 128] and rec["fB_px_m"] == pytest.approx(rect.fB)
    assert read_rectification(Workspace(tmp_path / "ws")) == rec
    back = load_rectifier(tmp_path / "ws")
    np.testing.assert_array_equal(back._map_left[0], rect._map_left[0])
    with open_rectified(tmp_path / "ws") as rs:
        assert isinstance(rs, RectifiedSource) and len(rs) == 2 and rs.size == (160, 128)
        f = rs.frame(1)
        ref = rect.rectify_pair(src.frame(1).left, src.frame(1).right)
        np.testing.assert_array_equal(f.left, ref[0])
        assert f.mask.dtype == bool and f.index == 1
        np.testing.assert_allclose(rs.poses, src.poses @ np.linalg.inv(rect.T_rect_raw))
        np.testing.assert_allclose(rs.poses[:, :3, 3], src.poses[:, :3, 3])  # same optical centre
        assert rs.calibration.looks_rectified
    # a stale workspace: the sequence's calibration changed since `t2m rectify`
    ini = tmp_path / "seq" / "StereoCalibration.ini"
    ini.write_text(ini.read_text().replace("cc_x=", "cc_x=1", 1))
    with pytest.raises(InputError, match="differs from the one recorded"):
        open_rectified(tmp_path / "ws")


def test_missing_record_names_file_and_stage(tmp_path: Path):
    with pytest.raises(InputError, match=r"ws/rectification\.json not found: run `t2m rectify DATA --out .*ws` first"):
        open_rectified(tmp_path / "ws")
    (tmp_path / "ws").mkdir()
    (tmp_path / "ws" / RECTIFICATION_FILE).write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_rectifier(tmp_path / "ws")
    (tmp_path / "ws" / RECTIFICATION_FILE).write_text("[1, 2]")
    with pytest.raises(InputError, match="rectification.json: expected a JSON object"):
        read_rectification(tmp_path / "ws")


def _run_in(cwd: Path, argv: list[str], monkeypatch) -> int:
    from t2m.cli.main import main

    monkeypatch.chdir(cwd)
    return main(argv)


def test_workspace_reads_from_any_directory_and_after_moving(tmp_path: Path, monkeypatch, capsys):
    """Made with relative paths in one folder; read from another, moved, and with the data moved."""
    import shutil

    cfg = SynthConfig(width=160, height=128, frames=2, pngs=True, seed=1)
    write_sequence(cfg, tmp_path / "proj" / "seq", progress=False)
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.delenv("T2M_DATA", raising=False)
    assert _run_in(tmp_path / "proj", ["rectify", "seq", "--out", "ws", "-q"], monkeypatch) == 0
    rec = read_rectification(tmp_path / "proj" / "ws")
    assert Path(rec["source"]).is_absolute() and Path(rec["calibration"]["file"]).is_absolute()
    assert rec["source_rel"] == "../seq"
    # another working directory (before: the calibration path was relative to the old one)
    monkeypatch.chdir(tmp_path / "elsewhere")
    with open_rectified(tmp_path / "proj" / "ws") as rs:
        assert len(rs) == 2
    # the whole project moved: the absolute paths are stale, the relative ones hold
    shutil.move(tmp_path / "proj", tmp_path / "moved")
    with open_rectified(tmp_path / "moved" / "ws") as rs:
        assert len(rs) == 2
    # the data moved away from the workspace: a one-line error naming the recorded paths ...
    shutil.move(tmp_path / "moved" / "seq", tmp_path / "data_here")
    with pytest.raises(InputError) as err:
        open_rectified(tmp_path / "moved" / "ws")
    msg = str(err.value)
    assert "\n" not in msg and str(tmp_path / "proj" / "seq") in msg and str(tmp_path / "moved" / "seq") in msg
    assert "--data" in msg and "T2M_DATA" in msg
    # ... and --data / $T2M_DATA point at the new place (the calibration inside it moved along)
    with open_rectified(tmp_path / "moved" / "ws", data=tmp_path / "data_here") as rs:
        assert len(rs) == 2
    monkeypatch.setenv("T2M_DATA", str(tmp_path / "data_here"))
    with open_rectified(tmp_path / "moved" / "ws") as rs:
        assert len(rs) == 2
    monkeypatch.setenv("T2M_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(InputError, match=r"\$T2M_DATA .*nowhere: no such file or folder"):
        open_rectified(tmp_path / "moved" / "ws")
