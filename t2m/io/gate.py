"""``WS/gate.csv``: the motion gate of every frame (paper eq. 1), written and read back.

Header ``frame,sigma_theta,gate,median_flow_px``, one row per frame; σθ and the
median flow with 6 significant digits, an undefined σθ (no flow, too few
tracks) as ``nan``, the gate as 0/1. Written by ``t2m gate``, ``t2m odometry``
and ``t2m run``; read by ``t2m graph``, ``t2m map`` and ``t2m demo``.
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

__all__ = ["GATE_CSV_COLUMNS", "write_gate_csv", "read_gate_csv"]

#: The header of ``gate.csv``.
GATE_CSV_COLUMNS = ("frame", "sigma_theta", "gate", "median_flow_px")


def _gate_csv_text(results: Iterable["GateResult"]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(GATE_CSV_COLUMNS)
    for r in results:
        row = r.row()
        w.writerow([row["frame"], f"{row['sigma_theta']:.6g}", row["gate"], f"{row['median_flow_px']:.6g}"])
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
