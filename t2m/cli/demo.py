"""``t2m demo``: the whole loop on the embedded synthetic default, with a summary and plots."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import parse_size, show_progress
from t2m.config import DEFAULT_CONFIG, load_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``demo`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "demo",
        help="generate the embedded synthetic scene, run t2m on it, print a summary, plot",
        description=(
            "Write the embedded synthetic default (`t2m synth`: tool dent, intermittent camera, exact ground truth) "
            "into OUT/scene, run `t2m run` on it without a pose prior (configs/synthetic.yaml: the gate calibrated "
            "on these scenes) into OUT/ws, and print ATE/RPE of the refined and the front-end trajectories, mean "
            "PSNR and seconds per frame by stage. Plots: OUT/ws/summary.png (trajectory vs ground truth, "
            "sigma_theta with tau and the gate, PSNR per frame)."
        ),
    )
    p.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    p.add_argument("--frames", type=int, default=40, help="number of frames (default 40)")
    p.add_argument("--size", default="320x256", metavar="WxH", help="image size (default 320x256)")
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    return p


def _f(x: float, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def run(args: argparse.Namespace) -> int:
    """Synthesise, run, evaluate, plot; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.eval.trajectory_metrics import trajectory_errors
    from t2m.frontend.graph_report import report_figure
    from t2m.io.figures import save_figure
    from t2m.io.gate import read_gate_csv, read_gate_table
    from t2m.io.metrics import read_frame_records
    from t2m.io.sources import open_sequence
    from t2m.io.trajectory import load_trajectory
    from t2m.pipeline import Pipeline
    from t2m.synthetic import write_sequence

    synthetic_yaml = DEFAULT_CONFIG.parent / "synthetic.yaml"
    cfg = load_config(getattr(args, "config", None) or synthetic_yaml, getattr(args, "overrides", []) or [])
    cfg.synth.frames, cfg.synth.seed = int(args.frames), int(args.seed)
    cfg.synth.width, cfg.synth.height = parse_size(args.size)
    cfg.synth.pngs = True
    cfg.validate()
    out = Path(args.out)
    scene, ws = out / "scene", out / "ws"
    print(f"t2m demo: writing the synthetic scene ({cfg.synth.frames} frames {cfg.synth.width}x{cfg.synth.height}, "
          f"deform={cfg.synth.deform}, motion={cfg.synth.motion}, seed {cfg.synth.seed}) to {scene}")
    write_sequence(cfg.synth, scene, overwrite=True, progress=show_progress(cfg, args))
    print(f"t2m demo: running t2m on it (no pose prior) into {ws}")
    summary = Pipeline(scene, ws, cfg, overwrite=True,
                       log_command=f"t2m demo: t2m run {scene} --out {ws}").run(progress=show_progress(cfg, args))

    with open_sequence(scene) as src:
        gt = src.poses
    rows = []
    for name, file in (("t2m (refined)", "trajectory.tum"), ("front end only", "odometry.tum")):
        traj = load_trajectory(ws / file)
        e = trajectory_errors(traj.T_w_c, gt[traj.frames]).as_dict()
        rows.append((name, e))
    print()
    print(f"{'trajectory':<16} {'ATE mm':>8} {'ATE unaligned mm':>17} {'RPE mm':>8} {'RPE deg':>8}")
    for name, e in rows:
        print(f"{name:<16} {e['ate_rmse_mm']:8.3f} {e['ate_rmse_unaligned_mm']:17.3f} {e['rpe_trans_rmse_mm']:8.3f} "
              f"{e['rpe_rot_rmse_deg']:8.3f}")
    sec = summary.get("seconds_median", {})
    print(f"\nframes {summary['frames']}, gate open on {summary.get('gate_open', 0)}, "
          f"Gaussians {summary.get('n_gaussians', 0)}, mean PSNR on tissue {_f(summary.get('psnr_mean'), '.2f')} dB")
    print("median seconds per frame: " + ", ".join(f"{k} {v:.3f}" for k, v in sec.items() if k != "total")
          + f"; total {sec.get('total', float('nan')):.3f}")
    traj = load_trajectory(ws / "trajectory.tum")
    frames = read_frame_records(ws)
    psnr = (np.array([f["frame"] for f in frames]), np.array([f["psnr"] for f in frames], float))
    save_figure(ws / "summary.png",
                report_figure(traj.frames, traj.T_w_c, read_gate_csv(ws / "gate.csv"), cfg.gate.tau, gt, psnr,
                              gate_table=read_gate_table(ws / "gate.csv")))
    print(f"\nt2m demo: plots in {ws / 'summary.png'}; the workspace is {ws}")
    return 0
