"""``t2m map WS``: the online deformable Gaussian mapper over what the front end left in WS."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import require_workspace, show_progress, workspace_config
from t2m.errors import InputError

log = logging.getLogger(__name__)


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


def _gates(path: Path) -> dict[int, bool]:
    from t2m.io.gate import read_gate_csv

    if not path.is_file():
        log.warning("%s not found: the gate is taken as closed on every frame (pose never refined)", path)
        return {}
    return {f: bool(g) for f, _, g in read_gate_csv(path)}


def run(args: argparse.Namespace) -> int:
    """Map every frame of WS/odometry.tum; T2MErrors propagate to ``t2m.cli.main``."""
    from tqdm import tqdm

    from t2m.io.rectification import open_rectified
    from t2m.io.tracks import consecutive_pairs, read_tracks
    from t2m.io.trajectory import read_tum, write_tum
    from t2m.io.workspace import Workspace, atomic_write_image, atomic_write_text
    from t2m.mapping.mapper import Mapper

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
    ws = Workspace(ws_path)
    odo_path = ws_path / "odometry.tum"
    if not odo_path.is_file():
        raise InputError(f"{odo_path}: not found: run `t2m odometry DATA --out {ws_path}` first")
    stamps, T_w_craw = read_tum(odo_path)
    frames = np.rint(stamps).astype(np.int64)
    if args.frames is not None:
        frames, T_w_craw = frames[:args.frames], T_w_craw[:args.frames]
    gates = _gates(ws_path / "gate.csv")
    pairs = {}
    if (ws_path / "tracks.npz").is_file():
        pairs = {f: (q0, q1, w) for _, f, q0, q1, w in consecutive_pairs(read_tracks(ws_path / "tracks.npz"))}
    else:
        log.warning("%s not found: no track-anchored deformation init and no L_trk", ws_path / "tracks.npz")

    rows, refined = [], []
    with open_rectified(ws_path) as source:
        W, H = source.size
        T_rect_raw = source.rectifier.T_rect_raw
        T_raw_rect = np.linalg.inv(T_rect_raw)
        mapper = Mapper(source.K, W, H, cfg)
        bar = tqdm(total=len(frames), desc="map", unit="frame", disable=not show_progress(cfg, args))
        for i, T_raw in zip(frames, T_w_craw):
            if not 0 <= i < len(source):
                raise InputError(f"{odo_path}: frame {i} is outside the sequence (0..{len(source) - 1})")
            dpath = ws.frame_path("depth", int(i), "npy")
            if not dpath.is_file():
                raise InputError(f"{dpath}: depth not found: rerun `t2m odometry` without --no-depth-files")
            depth = np.load(dpath)
            frame = source.frame(int(i))
            T_init = T_raw @ T_raw_rect  # T_w_crect = T_w_craw · inv(T_rect_raw)
            r = mapper.process(int(i), frame.left, depth, frame.mask, T_init, gates.get(int(i), False),
                               pairs.get(int(i)))
            refined.append(r.T_w_c @ T_rect_raw)  # back to the raw left camera, as odometry.tum
            rows.append({"frame": int(i), "status": r.status, "psnr": r.psnr, "n_gaussians": r.n_gaussians,
                         "n_anchors": r.n_anchors, "n_added": r.n_added, "n_pruned": r.n_pruned,
                         "iterations": r.iterations, "pose_optimised": r.pose_optimised, "seconds": r.seconds,
                         "losses": r.losses})
            if r.render is not None and not args.no_renders:
                atomic_write_image(ws.frame_path("renders", int(i), "png"),
                                   (np.clip(r.render, 0, 1) * 255 + 0.5).astype(np.uint8))
            bar.update(1)
            bar.set_postfix_str(f"PSNR {r.psnr:.1f} N {r.n_gaussians}")
        bar.close()
    write_tum(ws.path("trajectory.tum"), np.stack(refined), frames.astype(np.float64))
    psnr = [r["psnr"] for r in rows if np.isfinite(r["psnr"])]
    secs = [r["seconds"] for r in rows[1:]] or [0.0]
    summary = {"frames": len(rows), "mean_psnr": float(np.mean(psnr)) if psnr else None,
               "median_ms_per_frame": 1e3 * float(np.median(secs)),
               "n_gaussians": rows[-1]["n_gaussians"] if rows else 0,
               "pose_refined_frames": int(sum(r["pose_optimised"] for r in rows)),
               "statuses": {s: sum(r["status"] == s for r in rows) for s in dict.fromkeys(r["status"] for r in rows)},
               "ablation": {"no_pose_opt": m.no_pose_opt, "no_gating": m.no_gating, "no_deformation": m.no_deformation}}
    atomic_write_text(ws.path("mapping.json"), json.dumps({"summary": summary, "frames": rows}, indent=1,
                                                          default=float) + "\n")
    mp = f"{summary['mean_psnr']:.2f} dB" if summary["mean_psnr"] is not None else "n/a"
    print(f"t2m map: {len(rows)} frames, mean PSNR {mp}, {summary['n_gaussians']} Gaussians, "
          f"pose refined on {summary['pose_refined_frames']}, median {summary['median_ms_per_frame']:.0f} ms/frame")
    print(f"t2m map: wrote {ws_path}/trajectory.tum, mapping.json" + ("" if args.no_renders else ", renders/"))
    return 0
