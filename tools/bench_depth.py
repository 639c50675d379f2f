"""Benchmark of the stereo depth front end (``t2m.frontend.depth.SGBMDepth``).

(a) Middlebury 2014 Motorcycle, quarter resolution, from ``skimage.data.stereo_motorcycle()``
    (741x500, GT disparity with NaN/inf where unknown): bad-2.0 over all GT pixels
    with holes counted as bad, MAE (px, on valid pixels) and coverage, for the
    validated output (what ``estimate`` keeps as depth) and for the dense WLS disparity.
(b) the synthetic ``tool`` scene (320x256 and 640x512, noise 2/255): median relative depth
    error and tissue coverage against the exact GT depth.
(c) time per frame at 320x256 and 640x512 (medians; never asserted), and the share of it taken
    by the degenerate-pair check (``depth.pair_check``, :func:`t2m.frontend.depth.stereo_pair_check`).

    .venv/bin/python tools/bench_depth.py [--out DIR] [--reps 5] [--set depth.KEY=VALUE ...]

Prints a markdown table and writes ``DIR/bench_depth.json`` + ``DIR/bench_depth.md``.
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import cv2
import numpy as np

from t2m.config import SynthConfig, load_config
from t2m.frontend.depth import SGBMDepth, stereo_pair_check
from t2m.imageops import rgb_to_grey, to_uint8
from t2m.frontend.rectify import StereoRectifier
from t2m.synthetic import SyntheticScene

BAD_THRESHOLD_PX = 2.0  # Middlebury bad-2.0
MOTORCYCLE_MAX_DISP = 63  # GT disparities of the quarter-size pair span 7..60 px
NOISE_SIGMA = 2.0 / 255.0


def _rig(scene):
    rig = scene.rig
    return rig.calibration() if hasattr(rig, "calibration") else rig


def middlebury(depth_cfg) -> dict:
    from skimage.data import stereo_motorcycle

    left, right, gt = stereo_motorcycle()
    # A disparity search of 0..63 px: "fB" 63 with depths >= 1 (units irrelevant here).
    est = SGBMDepth(float(MOTORCYCLE_MAX_DISP), dataclasses.replace(depth_cfg, min_depth=1.0, max_depth=1e9))
    t0 = time.perf_counter()
    disp, consistent = est.disparity(left, right)
    seconds = time.perf_counter() - t0
    g = np.isfinite(gt)
    out = {"size": [int(left.shape[1]), int(left.shape[0])], "gt_pixels": int(g.sum()),
           "disparity_range": est.disparity_range, "ms": seconds * 1e3}
    for name, valid in (("validated", consistent & (disp > 0)), ("dense_wls", disp > 0)):
        err = np.abs(disp - np.where(g, gt, 0.0))
        bad = ~valid[g] | (err[g] > BAD_THRESHOLD_PX)
        out[name] = {
            "bad2_percent": float(bad.mean() * 100),
            "mae_px": float(err[g & valid].mean()),
            "coverage_percent": float(valid[g].mean() * 100),
        }
    return out


def synthetic(depth_cfg, size: tuple[int, int], reps: int, frames=(0, 14, 29)) -> dict:
    scene = SyntheticScene(SynthConfig(width=size[0], height=size[1], frames=30, deform="tool", motion="moving",
                                       seed=0))
    rect = StereoRectifier(_rig(scene))
    est = SGBMDepth.from_rectifier(rect, depth_cfg)
    rng = np.random.default_rng(0)
    errs, covs, times, check_times = [], [], [], []
    for t in frames:
        f = scene.render(t)
        left, right = (np.clip(v + rng.normal(0, NOISE_SIGMA, v.shape), 0, 1).astype(np.float32)
                       for v in (f.left, f.right))
        for _ in range(reps):
            t0 = time.perf_counter()
            res = est.estimate(left, right, f.mask_left)
            times.append(time.perf_counter() - t0)
        gl, gr = (to_uint8(rgb_to_grey(v), "opencv") for v in (left, right))
        for _ in range(reps):
            t0 = time.perf_counter()
            stereo_pair_check(gl, gr, sum(est.disparity_range))
            check_times.append(time.perf_counter() - t0)
        v = res.valid
        errs.append(float(np.median(np.abs(res.depth[v] - f.depth_left[v]) / f.depth_left[v])))
        covs.append(float(v.sum() / f.mask_left.sum()))
    return {
        "size": list(size),
        "fB_px_m": rect.fB,
        "disparity_range": est.disparity_range,
        "median_rel_error_percent": float(np.mean(errs) * 100),
        "tissue_coverage_percent": float(np.mean(covs) * 100),
        "ms_per_frame_median": float(np.median(times) * 1e3),
        "pair_check_ms_median": float(np.median(check_times) * 1e3),
        "frames": list(frames),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="bench_out", help="output folder")
    ap.add_argument("--reps", type=int, default=5, help="timed repetitions per frame")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="depth.KEY=VALUE override")
    args = ap.parse_args()
    cfg = load_config(None, args.overrides).depth
    res = {
        "config": dataclasses.asdict(cfg),
        "machine": {"cpus": os.cpu_count(), "opencv_threads": cv2.getNumThreads(), "python": platform.python_version(),
                    "opencv": cv2.__version__},
        "middlebury_motorcycle": middlebury(cfg),
        "synthetic": [synthetic(cfg, s, args.reps) for s in ((320, 256), (640, 512))],
    }
    mb = res["middlebury_motorcycle"]
    lines = [
        "| benchmark | figure | value |",
        "|---|---|---|",
        f"| Middlebury Motorcycle (741x500, 0..63 px) | bad-2.0, holes = bad (validated depth) "
        f"| {mb['validated']['bad2_percent']:.2f} % |",
        f"| | MAE on valid / coverage | {mb['validated']['mae_px']:.3f} px "
        f"/ {mb['validated']['coverage_percent']:.1f} % |",
        f"| | bad-2.0 of the dense WLS disparity | {mb['dense_wls']['bad2_percent']:.2f} % "
        f"(MAE {mb['dense_wls']['mae_px']:.3f} px) |",
    ]
    for s in res["synthetic"]:
        lines += [
            f"| synthetic tool {s['size'][0]}x{s['size'][1]} (d {s['disparity_range'][0]}+{s['disparity_range'][1]}) "
            f"| median rel. depth error / tissue coverage | {s['median_rel_error_percent']:.3f} % "
            f"/ {s['tissue_coverage_percent']:.1f} % |",
            f"| | time per frame (median) | {s['ms_per_frame_median']:.1f} ms |",
            f"| | of which the degenerate-pair check (median) | {s['pair_check_ms_median']:.1f} ms |",
        ]
    table = "\n".join(lines)
    print(table)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_depth.json").write_text(json.dumps(res, indent=2) + "\n")
    (out / "bench_depth.md").write_text(table + "\n")
    print(f"wrote {out / 'bench_depth.json'} and {out / 'bench_depth.md'}")


if __name__ == "__main__":
    main()
