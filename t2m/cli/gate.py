"""``t2m gate WS``: the motion gate of every frame from ``WS/tracks.npz`` into ``WS/gate.csv``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from t2m.cli.common import locked_workspace, require_workspace, workspace_config
from t2m.options import GateMode, choices


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``gate`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "gate",
        help="motion gate per frame from WS/tracks.npz (writes WS/gate.csv)",
        description=(
            "Decide per pair of consecutive tracked frames whether the camera moved. gate.mode rigid (default): "
            "a robust rigid fit to the tracks lifted with depth; the gate opens when the fit is significant "
            "(chi-square against identity >= gate.significance) and its camera-induced flow exceeds "
            "gate.open_angle * f (hysteresis for the frame after a move); without lifted points the median flow "
            "stands in. gate.mode sigma_theta: paper eq. 1, g = [sigma_theta <= tau] (tau, weighting). Both: "
            "median flow below min_flow_px means a static camera, fewer than min_tracks closes the gate. Writes "
            "WS/gate.csv (frame, sigma_theta, gate, median_flow_px, then n_tracks, rigid_flow_px, "
            "residual_flow_px, motion_chi2, threshold_px)."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace with WS/tracks.npz (from `t2m track` or `t2m odometry`)")
    p.add_argument("--mode", choices=choices(GateMode), default=None, help="gate mode (gate.mode)")
    p.add_argument("--tau", type=float, default=None, help="sigma_theta threshold, rad (gate.tau)")
    return p


def run(args: argparse.Namespace) -> int:
    """Parse, call :func:`t2m.stages.gate_workspace`, print; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.stages import gate_workspace

    ws = require_workspace(Path(args.ws), f"t2m rectify DATA --out {args.ws}")
    cfg = workspace_config(args, ws)
    if args.tau is not None:
        cfg.gate.tau = float(args.tau)
    if args.mode is not None:
        cfg.gate.mode = args.mode
    cfg.validate({"gate.tau": f"--tau {args.tau}"} if args.tau is not None else None)
    with locked_workspace(ws):
        results = gate_workspace(ws, cfg)
    n_open = sum(r.gate for r in results)
    reasons: dict[str, int] = {}
    for r in results:
        reasons[r.reason] = reasons.get(r.reason, 0) + 1
    print(f"t2m gate: {len(results)} frames, gate open (camera moving) on {n_open}; "
          + ", ".join(f"{k} {v}" for k, v in reasons.items()) + f" ({_rule(cfg.gate)})")
    print(f"t2m gate: wrote {ws / 'gate.csv'}")
    return 0


def _rule(g: Any) -> str:
    if g.mode == "sigma_theta":
        return f"sigma_theta, tau = {g.tau:g}"
    return f"rigid, open_angle = {g.open_angle:g} rad, significance = {g.significance:g}"
