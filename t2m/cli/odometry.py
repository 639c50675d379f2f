"""``t2m odometry DATA --out WS``: the whole front end online, frame by frame."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from t2m.cli.common import check_sequence, locked_workspace, parse_size, show_progress
from t2m.cli.monocular import add_monocular_arguments, apply_monocular_arguments, monocular_note
from t2m.config import load_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``odometry`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "odometry",
        help="stereo visual odometry with the motion gate and a pose graph (writes WS/odometry.tum)",
        description=(
            "Run the classical front end online: rectify, SGBM depth, sliding-window LK tracks, the motion gate "
            "(paper eq. 1), RANSAC + robust Umeyama on the lifted tracks (eq. 2) and a GTSAM iSAM2 pose graph with "
            "static-camera constraints while the gate is closed. Writes WS/odometry.tum (raw left camera, "
            "camera-to-world), WS/gate.csv, WS/tracks.npz, WS/posegraph.g2o, WS/depth/, WS/rectification.json "
            "and WS/config.yaml. See docs/frontend-motion.md."
        ),
    )
    p.add_argument("data", metavar="DATA",
                   help="sequence folder (or a stacked stereo video); with --monocular also a left/ folder or a video")
    p.add_argument("--out", required=True, metavar="WS", help="workspace folder (created)")
    p.add_argument("--prior", default=None, metavar="FILE",
                   help="pose prior, TUM-like lines `frame tx ty tz qx qy qz qw` (e.g. groundtruth.txt)")
    p.add_argument("--no-gate", action="store_true", help="ablation: no motion gate (align on every frame)")
    p.add_argument("--size", default=None, metavar="WxH", help="processing size, e.g. 640x512 (default: native)")
    p.add_argument("--no-depth-files", action="store_true", help="do not keep WS/depth/NNNNNN.npy")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the outputs of an earlier run in WS (without it a workspace holding any is refused)")
    add_monocular_arguments(p)
    return p


def run(args: argparse.Namespace) -> int:
    """Parse, call :func:`t2m.stages.run_odometry`, print; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.stages import run_odometry

    from t2m.io.runlog import workspace_log

    cfg = load_config(getattr(args, "config", None), getattr(args, "overrides", []) or [])
    if args.no_gate:
        cfg.odometry.use_gate = False
    cfg.validate(apply_monocular_arguments(cfg, args))
    size = parse_size(args.size) if args.size is not None else None
    from t2m.pipeline import check_metric_config

    check_metric_config(cfg)  # metric maps out of the depth range: refused, not an empty run
    mono = cfg.monocular.depth_dir if cfg.monocular.enabled else None
    inputs = {"DATA": args.data, "--prior": args.prior, "--config": args.config, "--depth-dir": mono}
    check_sequence(args.data, cfg, size)  # before --overwrite removes anything
    with locked_workspace(args.out, fresh=True, overwrite=args.overwrite, inputs=inputs), \
            workspace_log(args.out, f"t2m odometry {args.data} --out {args.out}"):
        r = run_odometry(args.data, args.out, cfg, prior=args.prior, size=size, save_depth=not args.no_depth_files,
                         progress=show_progress(cfg, args))
        r["note"] = monocular_note(cfg)
        _print(args, r)
    return 0


def _print(args: argparse.Namespace, r: dict) -> None:
    counts = ", ".join(f"{s} {n}" for s, n in r["statuses"].items())
    timing = ", ".join(f"{k} {v:.1f}" for k, v in r["ms_median"].items())
    print(f"t2m odometry: {r['frames']} frames ({counts}); gate {'on' if r['use_gate'] else 'off'}, "
          f"prior {'from ' + args.prior if r['prior'] else 'none'}{r.get('note', '')}")
    print(f"t2m odometry: median ms/frame: {timing}")
    if r.get("held"):
        print("t2m odometry: held (pose kept for want of a measurement): "
              + ", ".join(f"{k} {n}" for k, n in r["held"].items()))
    print(f"t2m odometry: wrote {Path(args.out)}/odometry.tum, gate.csv, tracks.npz, posegraph.g2o, run.log")
