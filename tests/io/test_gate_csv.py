"""``gate.csv``: the written text, write → read round trip, malformed files named with their line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.frontend.gate import motion_gate
from t2m.io.gate import GATE_CSV_COLUMNS, GATE_CSV_EXTRA, read_gate_csv, read_gate_table, write_gate_csv


def test_gate_csv_text_and_round_trip(tmp_path: Path):
    prev = np.random.default_rng(3).uniform(0, 100, (20, 2))
    rows = [motion_gate(prev, prev + [1.0, 0.0], frame=1), motion_gate(prev, prev, frame=2)]
    path = tmp_path / "gate.csv"
    write_gate_csv(path, rows)
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(GATE_CSV_COLUMNS + GATE_CSV_EXTRA)
    assert lines[0].startswith("frame,sigma_theta,gate,median_flow_px,")  # the original columns stay first
    assert lines[1].startswith("1,0,1,") and lines[2].startswith("2,nan,0,0")
    back = read_gate_csv(path)
    assert [(f, g) for f, _, g in back] == [(1, 1), (2, 0)]
    assert back[0][1] == 0.0 and np.isnan(back[1][1])


def test_gate_csv_malformed(tmp_path: Path):
    path = tmp_path / "gate.csv"
    path.write_text("frame,gate\n1,1\n")
    with pytest.raises(InputError, match="gate.csv: missing columns sigma_theta"):
        read_gate_csv(path)
    path.write_text("frame,sigma_theta,gate,median_flow_px\n1,0.1,1,2\n2,x,0,1\n")
    with pytest.raises(InputError, match=r"gate.csv:3: malformed row"):
        read_gate_csv(path)


def test_gate_csv_statistics_columns(tmp_path: Path):
    """The rigid gate's statistics round-trip; the file stays numeric; old 4-column files still read."""
    from t2m.config import Config
    from t2m.frontend.gate import rigid_motion_gate

    rng = np.random.default_rng(0)
    K = np.array([[200.0, 0, 160], [0, 200.0, 128], [0, 0, 1]])
    P = np.c_[rng.uniform(-0.02, 0.02, (60, 2)), rng.uniform(0.05, 0.07, 60)]
    P_prev = P + [0.0006, 0, 0]
    uv, uv_prev = (Q[:, :2] / Q[:, 2:] * 200.0 + [160, 128] for Q in (P, P_prev))
    cfg = Config()
    r = rigid_motion_gate(uv_prev, uv, None, P_prev, P, K, cfg.gate, cfg.align, frame=3)
    assert r.gate and r.residual_flow_px < 1e-6 * r.rigid_flow_px
    path = tmp_path / "gate.csv"
    write_gate_csv(path, [r])
    table = read_gate_table(path)
    assert set(table[0]) == set(GATE_CSV_COLUMNS + GATE_CSV_EXTRA)
    assert table[0]["rigid_flow_px"] == pytest.approx(r.rigid_flow_px, rel=1e-5)
    assert table[0]["threshold_px"] == pytest.approx(0.002 * 200.0)
    assert np.loadtxt(path, delimiter=",", skiprows=1).shape == (len(GATE_CSV_COLUMNS + GATE_CSV_EXTRA),)
    path.write_text("frame,sigma_theta,gate,median_flow_px\n1,0.1,1,2\n")
    assert read_gate_table(path) == [{"frame": 1, "sigma_theta": 0.1, "gate": 1, "median_flow_px": 2.0}]
