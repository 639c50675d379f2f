"""``t2m map WS``: the online deformable Gaussian mapper over what the front end left in WS."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import locked_workspace, require_workspace, show_progress, workspace_config
from t2m.errors import InputError

def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``map`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "map",
        help="deformable Gaussian mapping with motion-gated pose refinement (writes WS/trajectory.tum, WS/renders/)",
        description=(
            "Run the online mapper (paper §2.2-2.3) frame by frame over a workspace of `t2m odometry`: the "
            "rectified sequence (WS/rectification.json), WS/depth/NNNNNN.npy, WS/odometry.tum (pose init), "
            "WS/gate.csv (g_t) and WS/tracks.npz (track-anchored deformation init, L_trk). Writes "
            "WS/trajectory.tum (refined raw-left-camera camera-to-world poses), WS/renders/NNNNNN.png and "
            "WS/mapping.json (per-frame PSNR, Gaussians, time). See docs/mapper.md."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace from `t2m odometry DATA --out WS`")
    p.add_argument("--iterations", type=int, default=None, help="Adam iterations per frame (mapping.iterations)")
    p.add_argument("--frames", type=int, default=None, help="map only the first N frames of odometry.tum")
    p.add_argument("--no-pose-opt", action="store_true", help="ablation: never refine the pose")
    p.add_argument("--no-gating", action="store_true", help="ablation: refine the pose whatever the gate")
    p.add_argument("--no-deformation", action="store_true", help="ablation: rigid scene")
    p.add_argument("--no-renders", action="store_true", help="do not write WS/renders/")
    return p


def run(args: argparse.Namespace) -> int:
    """Parse, call :func:`t2m.stages.map_workspace`, print; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.stages import map_workspace

    ws_path = require_workspace(Path(args.ws), f"t2m odometry DATA --out {args.ws}")
    cfg = workspace_config(args, ws_path)
    m = cfg.mapping
    if args.iterations is not None:
        if args.iterations < 0:
            raise InputError(f"--iterations {args.iterations}: must be >= 0")
        m.iterations = int(args.iterations)
    m.no_pose_opt |= bool(args.no_pose_opt)
    m.no_gating |= bool(args.no_gating)
    m.no_deformation |= bool(args.no_deformation)
    cfg.run.save_renders &= not args.no_renders
    from t2m.io.runlog import workspace_log

    # the log is appended to the one of `t2m odometry`
    with locked_workspace(ws_path), workspace_log(ws_path, f"t2m map {ws_path}"):
        summary = map_workspace(ws_path, cfg, frames=args.frames, progress=show_progress(cfg, args))
        _print(args, ws_path, summary)
    return 0


def _print(args: argparse.Namespace, ws_path: Path, summary: dict) -> None:
    mp = f"{summary['psnr_mean']:.2f} dB" if np.isfinite(summary.get("psnr_mean", np.nan)) else "n/a"
    ms = 1e3 * summary.get("seconds_median", {}).get("mapping", 0.0)
    print(f"t2m map: {summary['frames']} frames, mean PSNR {mp}, {summary.get('n_gaussians', 0)} Gaussians, "
          f"pose refined on {summary.get('pose_refined_frames', 0)}, median {ms:.0f} ms/frame")
    print(f"t2m map: wrote {ws_path}/trajectory.tum, mapping.json" + ("" if args.no_renders else ", renders/"))
