"""``gate.csv``: the written text, write → read round trip, malformed files named with their line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.frontend.gate import motion_gate
from t2m.io.gate import GATE_CSV_COLUMNS, read_gate_csv, write_gate_csv


def test_gate_csv_text_and_round_trip(tmp_path: Path):
    prev = np.random.default_rng(3).uniform(0, 100, (20, 2))
    rows = [motion_gate(prev, prev + [1.0, 0.0], frame=1), motion_gate(prev, prev, frame=2)]
    path = tmp_path / "gate.csv"
    write_gate_csv(path, rows)
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(GATE_CSV_COLUMNS)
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
