"""``WS/gate.csv``: the motion gate of every frame, written and read back.

Header ``frame,sigma_theta,gate,median_flow_px`` followed by the statistics
behind each decision (``GATE_CSV_EXTRA``: ``n_tracks``, ``rigid_flow_px``,
``residual_flow_px``, ``motion_chi2``, ``threshold_px``, ``gate_online`` — the
decision when the frame was processed, where ``gate`` is the final one —
``return_px``, ``envelope_px`` and ``status`` — where the frame's pose came
from, the index of its status in :data:`t2m.frontend.odometry.STATUSES`: 0
first, 1 moving (tracks), 2 static, 3 held_no_depth, 4 held_no_tracks, 5
held_degenerate, 6 relocalised, 7 lost, 8 map_tracked; -1 from ``t2m gate``
alone; see
:class:`t2m.frontend.gate.GateResult`), one row per frame; all numeric
(``np.loadtxt`` reads the file), floats with 6 significant digits, an undefined
value (no flow, too few tracks, a statistic the mode does not compute) as
``nan``, the gate as 0/1. Written by ``t2m gate``, ``t2m odometry`` and
``t2m run``; read by ``t2m graph``, ``t2m map`` and ``t2m demo``. Files with
only the first four columns (older runs) still read.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

from t2m.errors import InputError
from t2m.io.workspace import atomic_write_text

if TYPE_CHECKING:
    from t2m.frontend.gate import GateResult

__all__ = ["GATE_CSV_COLUMNS", "GATE_CSV_EXTRA", "write_gate_csv", "read_gate_csv", "read_gate_table"]

#: The first columns of ``gate.csv`` (every version of the file has them).
GATE_CSV_COLUMNS = ("frame", "sigma_theta", "gate", "median_flow_px")
#: The statistics behind each decision, after GATE_CSV_COLUMNS.
GATE_CSV_EXTRA = ("n_tracks", "rigid_flow_px", "residual_flow_px", "motion_chi2", "threshold_px", "gate_online",
                  "return_px", "envelope_px", "status")
_INT = ("frame", "gate", "n_tracks", "gate_online", "status")


def _cell(key: str, value) -> str:
    if key in _INT:
        return str(value)
    return f"{float(value):.6g}"


def _gate_csv_text(results: Iterable["GateResult"]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = GATE_CSV_COLUMNS + GATE_CSV_EXTRA
    w.writerow(cols)
    for r in results:
        row = r.row()
        w.writerow([_cell(k, row[k]) for k in cols])
    return buf.getvalue()


def write_gate_csv(path: str | Path, results: Iterable["GateResult"]) -> None:
    """Write ``gate.csv`` atomically: one row per :class:`~t2m.frontend.gate.GateResult` (its ``row()``).

    Args:
        path: the ``.csv`` file.
        results: the gate of each frame, in order (``frame`` set).
    """
    atomic_write_text(path, _gate_csv_text(results))


def read_gate_csv(path: str | Path) -> list[tuple[int, float, int]]:
    """``(frame, sigma_theta, gate)`` rows of ``gate.csv``.

    Raises:
        InputError: a missing column or a malformed row (names the file and line).
    """
    path = Path(path)
    rows = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = {"frame", "sigma_theta", "gate"} - set(reader.fieldnames or [])
        if missing:
            raise InputError(f"{path}: missing columns {', '.join(sorted(missing))}")
        for n, r in enumerate(reader, 2):
            try:
                rows.append((int(r["frame"]), float(r["sigma_theta"]), int(r["gate"])))
            except (TypeError, ValueError):
                raise InputError(f"{path}:{n}: malformed row") from None
    return rows


def read_gate_table(path: str | Path) -> list[dict]:
    """Every column of ``gate.csv`` per row, typed (int frame/gate/n_tracks, float the others).

    Columns an older file lacks are absent from its dicts.

    Raises:
        InputError: a missing first column or a malformed row (names the file and line).
    """
    path = Path(path)
    rows = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = set(GATE_CSV_COLUMNS[:3]) - set(reader.fieldnames or [])
        if missing:
            raise InputError(f"{path}: missing columns {', '.join(sorted(missing))}")
        for n, r in enumerate(reader, 2):
            try:
                rows.append({k: (int(v) if k in _INT else float(v))
                             for k, v in r.items() if k is not None})
            except (TypeError, ValueError):
                raise InputError(f"{path}:{n}: malformed row") from None
    return rows
