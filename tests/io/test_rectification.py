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
    # the file is the rectifier's record as indented JSON, byte for byte
    assert path.read_text() == json.dumps(rect.to_dict(tmp_path / "seq"), indent=2) + "\n"
    rec = json.loads((tmp_path / "ws" / RECTIFICATION_FILE).read_text())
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
    ini.write_text(ini.read_text().replace("fc_x=", "fc_x=1", 1))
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
