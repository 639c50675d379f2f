"""``t2m gate WS``: the motion gate (paper eq. 1) of every frame from ``WS/tracks.npz`` into ``WS/gate.csv``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from t2m.cli.common import require_workspace, workspace_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``gate`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "gate",
        help="motion gate per frame from WS/tracks.npz (writes WS/gate.csv)",
        description=(
            "Compute the circular standard deviation sigma_theta of the flow directions of consecutive tracked "
            "frames (paper eq. 1) and the gate g = [sigma_theta <= tau] (`gate` section: tau 0.38, weighting, "
            "min_flow_px: a median flow below it means a static camera; min_tracks). Writes WS/gate.csv "
            "(frame, sigma_theta, gate, median_flow_px)."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace with WS/tracks.npz (from `t2m track` or `t2m odometry`)")
    p.add_argument("--tau", type=float, default=None, help="gate threshold, rad (gate.tau)")
    return p


def run(args: argparse.Namespace) -> int:
    """Parse, call :func:`t2m.stages.gate_workspace`, print; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.stages import gate_workspace

    ws = require_workspace(Path(args.ws), f"t2m rectify DATA --out {args.ws}")
    cfg = workspace_config(args, ws)
    if args.tau is not None:
        cfg.gate.tau = float(args.tau)
    results = gate_workspace(ws, cfg)
    n_open = sum(r.gate for r in results)
    reasons: dict[str, int] = {}
    for r in results:
        reasons[r.reason] = reasons.get(r.reason, 0) + 1
    print(f"t2m gate: {len(results)} frames, gate open (camera moving) on {n_open}; "
          + ", ".join(f"{k} {v}" for k, v in reasons.items()) + f" (tau = {cfg.gate.tau:g})")
    print(f"t2m gate: wrote {ws / 'gate.csv'}")
    return 0
