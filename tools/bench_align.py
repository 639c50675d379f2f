"""Robust rigid alignment: t2m (RANSAC + IRLS Umeyama) vs pycolmap.estimate_rigid3d_robust (LO-RANSAC).

Same points for both: endoscope-scale clouds (5–7 cm away, 4 cm wide), a small
camera motion, Gaussian noise per axis and 30 % tool-like outliers (a coherent
wrong 3–10 mm motion plus scatter). Reports median rotation / translation error
and median time per call; writes JSON + markdown when --out is given. Never
asserts timings.

    .venv/bin/python tools/bench_align.py [--trials 30] [--out DIR]
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pycolmap

from t2m.geometry.align import estimate_rigid_robust
from t2m.geometry.camera import transform_points
from t2m.geometry.se3 import pose_distance, se3_exp


def problem(rng, n, noise, outliers=0.3):
    P_src = rng.uniform([-0.02, -0.016, 0.05], [0.02, 0.016, 0.07], (n, 3))
    T = se3_exp(np.r_[rng.normal(scale=0.001, size=3), rng.normal(scale=0.02, size=3)])
    P_dst = transform_points(T, P_src) + rng.normal(scale=noise, size=(n, 3))
    bad = rng.random(n) < outliers
    P_dst[bad] += [0.004, -0.002, 0.003] + rng.normal(scale=0.003, size=(bad.sum(), 3))
    return P_src, P_dst, T


def colmap(P_src, P_dst, threshold, seed):
    o = pycolmap.RANSACOptions()
    o.max_error, o.confidence, o.random_seed = threshold, 0.999, seed
    out = pycolmap.estimate_rigid3d_robust(P_src, P_dst, o)
    M = np.eye(4)
    M[:3] = out["tgt_from_src"].matrix()
    return M


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    rows = []
    for n in (300, 1000):
        for noise in (0.05e-3, 0.2e-3):
            threshold = max(1e-3, 6 * noise)
            rng = np.random.default_rng(0)
            res = {k: ([], [], []) for k in ("t2m", "t2m+pycolmap-sampler", "pycolmap")}
            for trial in range(args.trials):
                P_src, P_dst, T = problem(rng, n, noise)
                for name in res:
                    t0 = time.perf_counter()
                    if name == "pycolmap":
                        M = colmap(P_src, P_dst, threshold, trial)
                    else:
                        sampler = "pycolmap" if "sampler" in name else "ransac"
                        M = estimate_rigid_robust(P_src, P_dst, threshold=threshold, sampler=sampler,
                                                  seed=trial).T_dst_src
                    dt = time.perf_counter() - t0
                    e_t, e_r = pose_distance(M, T)
                    res[name][0].append(np.degrees(e_r))
                    res[name][1].append(e_t * 1e3)
                    res[name][2].append(dt * 1e3)
            for name, (er, et, ms) in res.items():
                rows.append({"n": n, "noise_mm": noise * 1e3, "method": name,
                             "rot_err_deg_median": float(np.median(er)), "rot_err_deg_max": float(np.max(er)),
                             "trans_err_mm_median": float(np.median(et)), "trans_err_mm_max": float(np.max(et)),
                             "ms_median": float(np.median(ms))})
    hdr = "| n | noise mm | method | rot ° median / max | trans mm median / max | ms median |"
    lines = [hdr, "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['n']} | {r['noise_mm']:.2f} | {r['method']} | {r['rot_err_deg_median']:.4f} / "
                     f"{r['rot_err_deg_max']:.4f} | {r['trans_err_mm_median']:.4f} / {r['trans_err_mm_max']:.4f} | "
                     f"{r['ms_median']:.1f} |")
    print("\n".join(lines))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bench_align.json").write_text(json.dumps(rows, indent=1))
        (args.out / "bench_align.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
