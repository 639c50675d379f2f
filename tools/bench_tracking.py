"""LK tracker accuracy against ground-truth tracks and ms/frame, at 320×256 and 640×512.

Each 8-frame window of a synthetic `tool` scene (moving camera, image noise
2/255) is seeded with the ground-truth grid at its first frame and tracked;
reports the median error of visible points, the fraction of GT-visible points
still tracked, the fraction of tool-covered points flagged not visible, and the
median time of ``LKTracker.step``. Never asserts timings.

    .venv/bin/python tools/bench_tracking.py [--seeds 0 1] [--out DIR]
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from t2m.config import SynthConfig, TrackingConfig
from t2m.frontend.tracking import LKTracker
from t2m.synthetic import SyntheticScene

WINDOW = 8


def bench(seed: int, width: int, height: int, windows: int = 3) -> dict:
    sc = SyntheticScene(SynthConfig(frames=WINDOW * windows, width=width, height=height, seed=seed,
                                    motion="moving", deform="tool"))
    rng = np.random.default_rng(seed)
    tracker = LKTracker(TrackingConfig(window=WINDOW))
    errs, tracked, flagged, times = [], [], [], []
    for w in range(windows):
        tracker.reset()
        frames = [sc.render(w * WINDOW + k, tracks=True) for k in range(WINDOW)]
        for k, f in enumerate(frames):
            img = np.clip(f.left + rng.normal(scale=2 / 255, size=f.left.shape).astype(np.float32), 0, 1)
            t0 = time.perf_counter()
            tracker.step(w * WINDOW + k, img, f.mask_left)
            times.append(time.perf_counter() - t0)
            if k == 0:
                g0 = f.tracks
                ids = tracker.add_queries(np.clip(g0["points"], 0, [width - 1, height - 1]))
        tk = tracker.window()
        col = {int(i): j for j, i in enumerate(tk.track_id)}
        for k in range(1, WINDOW):
            g = frames[k].tracks
            inside = ((g["points"] >= 0) & (g["points"] <= [width - 1, height - 1])).all(1)
            for n in range(len(ids)):
                vis = ids[n] >= 0 and bool(tk.visible[k, col[int(ids[n])]])
                if g["visible"][n] and g0["visible"][n]:
                    tracked.append(vis)
                    if vis:
                        errs.append(float(np.linalg.norm(tk.points[k, col[int(ids[n])]] - g["points"][n])))
                elif inside[n] and not g["visible"][n]:
                    flagged.append(not vis)
    return {"seed": seed, "size": f"{width}x{height}", "median_err_px": float(np.median(errs)),
            "p90_err_px": float(np.percentile(errs, 90)), "tracked": float(np.mean(tracked)),
            "tool_flagged": float(np.mean(flagged)) if flagged else float("nan"),
            "ms_per_frame_median": float(np.median(times) * 1e3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    rows = [bench(s, w, h) for (w, h) in ((320, 256), (640, 512)) for s in args.seeds]
    lines = ["| size | seed | median err px | p90 err px | tracked | tool flagged | ms/frame |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['size']} | {r['seed']} | {r['median_err_px']:.3f} | {r['p90_err_px']:.3f} | "
                     f"{r['tracked']:.3f} | {r['tool_flagged']:.3f} | {r['ms_per_frame_median']:.1f} |")
    print("\n".join(lines))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bench_tracking.json").write_text(json.dumps(rows, indent=1))
        (args.out / "bench_tracking.md").write_text("\n".join(lines) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
