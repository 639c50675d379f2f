"""Fast motion: the front end on strided synthetic scenes and on hamlyn6, with and without relocalisation.

Synthetic scenes ``t2m synth --stride K`` (every K-th frame of a K-times longer
sequence: K times the camera and tissue motion between frames) for K in
``--strides``, deformations none / breathing / tool, camera moving and
intermittent, seeds given; per scene the front end (``t2m odometry``) runs with the
default configuration and with ``odometry.relocalise=false``, the depth maps
estimated once and reused. Reports the aligned ATE and the RPE (mm), the frames
per status (relocalised, held, lost) and the median front-end time per frame (ms,
both variants measured in turn in one process). With ``--data``, also hamlyn6:
statuses, the camera path and the tracks alive per frame. Prints tables, writes
JSON, asserts nothing.

    python tools/bench_stride.py --strides 1 3 6 --seeds 0 1 --data ../shared/data --out bench_out
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import itertools
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

VARIANTS = {"default (relocalise)": [], "no relocalisation": ["odometry.relocalise=false"]}
KINDS = [(d, m) for d in ("none", "breathing", "tool") for m in ("moving", "intermittent")]


def scene(out: Path, deform: str, motion: str, seed: int, frames: int, stride: int) -> Path:
    from t2m.config import SynthConfig
    from t2m.synthetic import write_sequence

    seq = out / "stride_cache" / f"{deform}_{motion}_s{seed}_k{stride}_{frames}"
    if not (seq / "groundtruth.txt").is_file():
        write_sequence(SynthConfig(frames=frames, seed=seed, deform=deform, motion=motion, stride=stride, pngs=True),
                       seq, progress=False, overwrite=True)
    return seq


def run(seq: Path, overrides: list[str], depths: list | None) -> tuple[dict, list]:
    from t2m.chain import FrontEnd
    from t2m.config import load_config
    from t2m.eval.trajectory_metrics import trajectory_errors

    cfg = load_config(None, overrides)
    with FrontEnd.open(seq, cfg) as fe:
        steps = [fe.step(t, depth=None if depths is None else depths[t]) for t in range(len(fe))]
        traj = fe.trajectory("raw").T_w_c
        gt = fe.raw.poses
        res = fe.odometry.results
    statuses = [str(r.status) for r in res]
    row = {"statuses": {s: statuses.count(s) for s in dict.fromkeys(statuses)},
           "frontend_ms": 1e3 * float(np.median([s.seconds["frontend"] for s in steps[1:]])),
           "pairs_per_frame": [int(len(r.correspondences)) for r in res]}
    if gt is not None:
        e = trajectory_errors(traj, gt)
        row.update(ate_mm=1e3 * e.ate_rmse, rpe_mm=1e3 * e.rpe_trans_rmse)
    d = np.linalg.norm(traj[:, :3, 3] - traj[0, :3, 3], axis=1).max() * 1e3
    row["path_mm"] = float(d)
    return row, [s.depth for s in steps]


def held(row: dict) -> int:
    return sum(n for s, n in row["statuses"].items() if s.startswith("held") or s == "lost")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--strides", type=int, nargs="+", default=[1, 3, 6])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--data", default=None, help="folder holding hamlyn6/ (skipped when absent)")
    p.add_argument("--out", default="bench_out")
    p.add_argument("--json", default=None, help="default: OUT/bench_stride.json")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    out = Path(args.out)
    results: dict[str, dict] = {}
    t0 = time.perf_counter()
    jobs = [(f"{d}/{m} k{k} s{s}", scene(out, d, m, s, args.frames, k))
            for k, (d, m), s in itertools.product(args.strides, KINDS, args.seeds)]
    if args.data and (Path(args.data) / "hamlyn6").is_dir():
        jobs.append(("hamlyn6", Path(args.data) / "hamlyn6"))
    for name, seq in jobs:
        depths = None
        for variant, overrides in VARIANTS.items():
            row, depths = run(seq, overrides, depths)
            results.setdefault(name, {})[variant] = row
            print(f"{name} | {variant}: {row['statuses']} ATE {row.get('ate_mm', float('nan')):.3f} mm "
                  f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    print(f"\n{'scene':<28} {'variant':<22} {'ATE mm':>8} {'RPE mm':>8} {'relocal.':>8} {'held/lost':>9} "
          f"{'front ms':>9}  statuses")
    for name, variants in results.items():
        for variant, r in variants.items():
            ate, rpe = r.get("ate_mm", float("nan")), r.get("rpe_mm", float("nan"))
            print(f"{name:<28} {variant:<22} {ate:>8.3f} {rpe:>8.3f} {r['statuses'].get('relocalised', 0):>8} "
                  f"{held(r):>9} {r['frontend_ms']:>9.1f}  {r['statuses']}")
    print("\nmedian over seeds, per stride x kind (default / no relocalisation): ATE mm, held+lost frames")
    for k, (d, m) in itertools.product(args.strides, KINDS):
        rows = [results[f"{d}/{m} k{k} s{s}"] for s in args.seeds]
        cells = []
        for variant in VARIANTS:
            ate = np.median([r[variant]["ate_mm"] for r in rows])
            cells.append(f"{ate:.3f} mm, {sum(held(r[variant]) for r in rows)} held")
        print(f"  k{k} {d}/{m:<14} " + "  |  ".join(cells))
    path = Path(args.json) if args.json else out / "bench_stride.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"args": vars(args), "variants": VARIANTS, "results": results}, indent=1,
                               default=float))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
