"""Benchmark of the whole front end per frame, with a stage breakdown, beside Open3D's RGB-D odometry.

Renders (or reuses) synthetic sequences, runs t2m's online odometry (rectify →
SGBM depth → LK tracks → gate → RANSAC + robust Umeyama → iSAM2) and, on the
same rectified frames and the same SGBM depth, Open3D's RGB-D odometry
(``compute_rgbd_odometry``, hybrid Jacobian, frame-to-frame, chained). Prints a
table and writes JSON. Timings are medians over frames; the machine is shared
and noisy, so compare the two methods within one run only. Never asserts.

    python tools/bench_frontend.py --sizes 320x256 640x512 --frames 40 --seeds 0 1 --config configs/synthetic.yaml
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import platform
import sys
from pathlib import Path

import numpy as np


def _sequence(root: Path, w: int, h: int, frames: int, seed: int, deform: str, motion: str) -> Path:
    from t2m.config import SynthConfig
    from t2m.synthetic import write_sequence

    out = root / f"seq_{w}x{h}_{deform}_{motion}_s{seed}_n{frames}"
    if not (out / "groundtruth.txt").is_file():
        cfg = SynthConfig(frames=frames, width=w, height=h, seed=seed, deform=deform, motion=motion, pngs=True)
        write_sequence(cfg, out, overwrite=True, progress=False)
    return out


def run_one(seq: Path, use_gate: bool = True, config: str | None = None) -> dict:
    from t2m.config import load_config
    from t2m.eval.baselines import open3d_rgbd_odometry
    from t2m.eval.trajectory_metrics import trajectory_errors
    from t2m.chain import FrontEnd

    cfg = load_config(config)
    with FrontEnd.open(seq, cfg, use_gate=use_gate) as fe:
        odo, rect = fe.odometry, fe.rectifier
        t_rect, t_depth, t_total, rgbs, depths = [], [], [], [], []
        for i in range(len(fe)):
            step = fe.step(i)
            t_rect.append(step.seconds["read"])
            t_depth.append(step.seconds["depth"])
            t_total.append(sum(step.seconds.values()))
            rgbs.append(step.frame.left)
            depths.append(step.depth)
        gt = fe.raw.poses
        T = fe.trajectory("raw").T_w_c
    err = trajectory_errors(T, gt)
    stages = {"read+rectify": float(np.median(t_rect)) * 1e3, "depth": float(np.median(t_depth)) * 1e3}
    for k in ("track", "gate", "align", "graph"):
        v = [r.seconds[k] for r in odo.results if k in r.seconds]
        stages[k] = 1e3 * float(np.median(v)) if v else 0.0
    T_o3d, o3d_ms = open3d_rgbd_odometry(rgbs, depths, rect.K, rect.T_rect_raw)
    err_o3d = trajectory_errors(T_o3d, gt)
    return {"sequence": seq.name, "frames": len(gt), "gate": use_gate,
            "t2m_ms_per_frame": 1e3 * float(np.median(t_total)), "t2m_stage_ms": stages,
            "t2m": err.as_dict(), "open3d_ms_per_frame": o3d_ms, "open3d": err_o3d.as_dict()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", nargs="+", default=["320x256", "640x512"])
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--deform", default="tool")
    p.add_argument("--motion", default="intermittent")
    p.add_argument("--config", default=None, help="YAML configuration, e.g. configs/synthetic.yaml")
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    import open3d as o3d
    import cv2

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for size in args.sizes:
        w, h = map(int, size.lower().split("x"))
        for seed in args.seeds:
            seq = _sequence(out / "sequences", w, h, args.frames, seed, args.deform, args.motion)
            for gate in (True, False):
                r = run_one(seq, use_gate=gate, config=args.config)
                r["size"] = size
                r["seed"] = seed
                rows.append(r)
                print(f"done {size} seed {seed} gate {gate}", file=sys.stderr)
    print(f"\nfront end per frame, {args.deform}/{args.motion}, {args.frames} frames, config "
          f"{args.config or 'default'}; medians over frames")
    print(f"{'size':>8} {'seed':>4} {'gate':>5} | {'t2m ms':>7} {'depth':>6} {'track':>6} {'align':>6} {'graph':>6} "
          f"{'ATE mm':>7} {'ATE unal':>8} {'RPE mm':>7} {'RPE deg':>7} | {'o3d ms':>7} {'ATE mm':>7} {'RPE mm':>7}")
    for r in rows:
        s, a, b = r["t2m_stage_ms"], r["t2m"], r["open3d"]
        print(f"{r['size']:>8} {r['seed']:>4} {str(r['gate']):>5} | {r['t2m_ms_per_frame']:7.1f} {s['depth']:6.1f} "
              f"{s['track']:6.1f} {s['align']:6.1f} {s['graph']:6.1f} {a['ate_rmse_mm']:7.3f} "
              f"{a['ate_rmse_unaligned_mm']:8.3f} {a['rpe_trans_rmse_mm']:7.3f} {a['rpe_rot_rmse_deg']:7.3f} | "
              f"{r['open3d_ms_per_frame']:7.1f} {b['ate_rmse_mm']:7.3f} {b['rpe_trans_rmse_mm']:7.3f}")
    meta = {"machine": platform.platform(), "processor": platform.processor(), "python": platform.python_version(),
            "open3d": o3d.__version__, "opencv": cv2.__version__, "numpy": np.__version__,
            "args": vars(args)}
    path = out / "bench_frontend.json"
    path.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
