"""``t2m graph WS``: inspect the pose graph — factors per frame, totals, a PNG plot."""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import require_workspace, workspace_config

log = logging.getLogger(__name__)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``graph`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "graph",
        help="inspect WS/posegraph.g2o: factor residuals per frame, totals, plot",
        description=(
            "Read WS/posegraph.g2o (and WS/gate.csv, WS/odometry.tum when present) and print one row per frame: "
            "the factors ending at it (odometry, static, prior), their largest residuals and chi2, sigma_theta and "
            "the gate; then totals per factor kind. Writes WS/posegraph.png: camera position over time (with the "
            "sequence's ground truth when it has one) and the gate's statistics (rigid mode: the fitted motion's "
            "flow, the residual flow and the threshold, px; sigma_theta with tau) with the gate shaded."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace written by `t2m odometry`")
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument("--no-plot", action="store_true", help="do not write WS/posegraph.png")
    return p


def _ground_truth(ws: Path) -> np.ndarray | None:
    """GT poses of the sequence recorded in WS/rectification.json, if it has any."""
    from t2m.io.rectification import read_rectification
    from t2m.io.sources import open_sequence

    try:
        src = read_rectification(ws).get("source")
        if not src:
            return None
        with open_sequence(src) as seq:
            return seq.poses
    except Exception as exc:  # the plot is a convenience: never fail the report on it
        log.warning("no ground truth for the plot (%s)", exc)
        return None


def _fmt(x: float, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def run(args: argparse.Namespace) -> int:
    """Print the report and write the plot; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.frontend.graph_report import factor_residuals, per_frame_table, report_figure, totals
    from t2m.io.figures import save_figure
    from t2m.io.g2o import read_g2o
    from t2m.io.gate import read_gate_csv, read_gate_table
    from t2m.io.trajectory import read_tum

    ws = require_workspace(Path(args.ws), f"t2m odometry DATA --out {args.ws}")
    cfg = workspace_config(args, ws)
    graph = read_g2o(ws / "posegraph.g2o")
    gate_rows = read_gate_csv(ws / "gate.csv") if (ws / "gate.csv").is_file() else []
    gate_table = read_gate_table(ws / "gate.csv") if gate_rows else None
    gate = {f: (s, g) for f, s, g in gate_rows}
    res = factor_residuals(graph)
    rows = per_frame_table(res, gate)
    tot = totals(res)
    if args.json:
        print(json.dumps({"frames": rows, "totals": tot}, indent=1, default=float))
    else:
        print(f"{'frame':>6} {'factors':<16} {'trans mm':>9} {'rot deg':>8} {'chi2':>10} {'sigma_th':>8} {'gate':>4}")
        for r in rows:
            print(f"{r['frame']:>6} {r['factors']:<16} {_fmt(r['trans_mm'], '9.4f')} {_fmt(r['rot_deg'], '8.4f')} "
                  f"{_fmt(r['chi2'], '10.3g')} {_fmt(r['sigma_theta'], '8.3f')} "
                  f"{r['gate'] if r['gate'] >= 0 else '-':>4}")
        print()
        print(f"{'factor':<10} {'count':>6} {'sum chi2':>10} {'max trans mm':>13} {'max rot deg':>12}")
        for kind, t in tot.items():
            print(f"{kind:<10} {t['count']:>6} {t['chi2']:>10.3g} {t['max_trans_mm']:>13.4f} {t['max_rot_deg']:>12.4f}")
        n_open = sum(g for _, _, g in gate_rows)
        print(f"\n{len(graph.poses)} poses; gate open on {n_open} of {len(gate_rows)} frames (mode {cfg.gate.mode})")
    if not args.no_plot:
        traj = ws / "trajectory.tum" if (ws / "trajectory.tum").is_file() else ws / "odometry.tum"
        if traj.is_file():
            ts, T = read_tum(traj)
            frames = np.rint(ts).astype(int)
        else:  # fall back on the graph's own (rectified-camera) poses: same positions
            frames = np.array(sorted(graph.poses))
            T = np.stack([graph.poses[f] for f in frames])
        save_figure(ws / "posegraph.png", report_figure(frames, T, gate_rows, cfg.gate.tau, _ground_truth(ws),
                                                            gate_table=gate_table))
        if not args.json:
            print(f"wrote {ws / 'posegraph.png'}")
    return 0
