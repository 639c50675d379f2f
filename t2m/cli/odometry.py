"""``t2m odometry DATA --out WS``: the whole front end online, frame by frame."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import parse_size, show_progress
from t2m.config import load_config, save_config

log = logging.getLogger(__name__)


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
    p.add_argument("data", metavar="DATA", help="sequence folder (or a stacked stereo video)")
    p.add_argument("--out", required=True, metavar="WS", help="workspace folder (created)")
    p.add_argument("--prior", default=None, metavar="FILE",
                   help="pose prior, TUM-like lines `frame tx ty tz qx qy qz qw` (e.g. groundtruth.txt)")
    p.add_argument("--no-gate", action="store_true", help="ablation: no motion gate (align on every frame)")
    p.add_argument("--size", default=None, metavar="WxH", help="processing size, e.g. 640x512 (default: native)")
    p.add_argument("--no-depth-files", action="store_true", help="do not keep WS/depth/NNNNNN.npy")
    return p


def run(args: argparse.Namespace) -> int:
    """Run the odometry and write its outputs; T2MErrors propagate to ``t2m.cli.main``."""
    from tqdm import tqdm

    from t2m.frontend.depth import make_estimator
    from t2m.frontend.odometry import StereoOdometry
    from t2m.frontend.rectify import RectifiedSource, StereoRectifier
    from t2m.io.g2o import write_g2o
    from t2m.io.gate import write_gate_csv
    from t2m.io.rectification import write_rectification
    from t2m.io.sources import open_sequence
    from t2m.io.tracks import write_tracks
    from t2m.io.trajectory import read_pose_prior, write_tum
    from t2m.io.workspace import Workspace, atomic_save_npy

    cfg = load_config(getattr(args, "config", None), getattr(args, "overrides", []) or [])
    if args.no_gate:
        cfg.odometry.use_gate = False
    size = parse_size(args.size) if args.size is not None else None
    ws = Workspace(args.out)
    with open_sequence(args.data, size=size) as raw:
        priors = read_pose_prior(args.prior, range(len(raw)), len(raw)) if args.prior else {}
        rect = StereoRectifier(raw.calibration, alpha=cfg.rectify.alpha)
        write_rectification(ws, rect, source=Path(args.data).resolve())
        save_config(cfg, ws.path("config.yaml"))
        source = RectifiedSource(raw, rect)
        estimator = make_estimator(cfg.depth, rect.fB)
        odo = StereoOdometry(rect.K, rect.T_rect_raw, cfg)
        bar = tqdm(total=len(source), desc="odometry", unit="frame", disable=not show_progress(cfg, args))
        depth_s = []
        for frame in source:
            t0 = time.perf_counter()
            depth = estimator.estimate_frame(frame).depth
            depth_s.append(time.perf_counter() - t0)
            if not args.no_depth_files:
                atomic_save_npy(ws.frame_path("depth", frame.index, "npy"), depth)
            r = odo.step(frame.index, frame.left, depth, frame.mask, priors.get(frame.index))
            bar.update(1)
            if r.gate is not None:
                bar.set_postfix_str(f"σθ={r.gate.sigma_theta:.2f} gate={int(r.gate.gate)} {r.status}")
        bar.close()
    frames, T_w_c = odo.trajectory()
    write_tum(ws.path("odometry.tum"), T_w_c, frames.astype(np.float64))
    write_gate_csv(ws.path("gate.csv"), [r.gate for r in odo.results if r.gate is not None])
    write_tracks(ws.path("tracks.npz"), odo.tracks.arrays(), rect.K)
    write_g2o(ws.path("posegraph.g2o"), odo.graph)

    statuses = [r.status for r in odo.results]
    counts = ", ".join(f"{s} {statuses.count(s)}" for s in dict.fromkeys(statuses))
    # median over the frames where the stage ran (align runs only while the gate is open)
    per_stage = {k: 1e3 * float(np.median([r.seconds[k] for r in odo.results if k in r.seconds] or [0.0]))
                 for k in ("track", "gate", "align", "graph")}
    timing = ", ".join(f"{k} {v:.1f}" for k, v in [("depth", 1e3 * float(np.median(depth_s)))] + list(per_stage.items()))
    print(f"t2m odometry: {len(frames)} frames ({counts}); gate {'on' if odo.use_gate else 'off'}, "
          f"prior {'from ' + args.prior if priors else 'none'}")
    print(f"t2m odometry: median ms/frame: {timing}")
    print(f"t2m odometry: wrote {ws.root}/odometry.tum, gate.csv, tracks.npz, posegraph.g2o")
    return 0
