"""Camera or tissue: the whole front end per gate variant on real footage and on synthetic beats.

Each sequence runs through the front end (``t2m odometry``: rectify, SGBM depth, LK tracks,
gate, tissue-return rule, RANSAC + Umeyama, pose graph) once per gate variant; the depth maps
are estimated once per sequence and reused, so the variants differ only in the gate.

- real, with by-eye labels (``frame,moving`` CSV; ``-1`` = not callable, not scored):
  ``hamlyn6`` (``tools/hamlyn6_labels.csv``) and ``hamlyn_heart`` (``tools/hamlyn_heart_labels.csv``);
  per variant the frames right (final and online decision), static opened, moving closed,
  and the camera path: the largest distance (mm) and rotation (deg) from the first pose;
- synthetic (exact ground truth): ``heartbeat`` under a still and a moving camera and the
  issue-12 kinds (none / breathing / tool x static / moving / intermittent), seeds given;
  frames right against ``camera_moving`` and the aligned ATE.

Prints tables, writes JSON, asserts nothing. Deterministic for a thread count.

    python tools/bench_gate_real.py --data ../shared/data --seeds 0 1 2 --out bench_out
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

HERE = Path(__file__).resolve().parent
#: gate variants: name -> config overrides on top of the default configuration
VARIANTS = {
    "default (rigid + tissue return)": [],
    "rigid, no return (before)": ["gate.return_window=0"],
    "sigma_theta paper (tau 0.38), no return": ["gate.mode=sigma_theta", "gate.return_window=0"],
    "sigma_theta paper + tissue return": ["gate.mode=sigma_theta"],
}
REAL = {"hamlyn6": "hamlyn6_labels.csv", "hamlyn_heart": "hamlyn_heart_labels.csv"}
GRID = [(d, m) for d in ("none", "breathing", "tool") for m in ("static", "moving", "intermittent")]
BEATS = [("heartbeat", "static"), ("heartbeat", "moving")]


def read_labels(path: Path) -> dict[int, int]:
    """``{frame: 1 moving | 0 still | -1 not callable}`` of a ``frame,moving`` CSV (``#`` lines are comments)."""
    out = {}
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#") or line.startswith("frame"):
            continue
        f, m = line.split(",")[:2]
        out[int(f)] = int(m)
    return out


def run(seq: Path, overrides: list[str], depths: list | None) -> tuple[dict, list]:
    """The front end over ``seq``; (per-frame decisions, poses, seconds), and the depth maps used."""
    from t2m.chain import FrontEnd
    from t2m.config import load_config

    cfg = load_config(None, overrides)
    t0 = time.perf_counter()
    with FrontEnd.open(seq, cfg) as fe:
        steps = [fe.step(t, depth=None if depths is None else depths[t]) for t in range(len(fe))]
        traj = fe.trajectory("raw").T_w_c
        gt = fe.raw.poses
        res = fe.odometry.results
    wall = time.perf_counter() - t0
    final = {r.index: bool(r.gate.gate) for r in res if r.gate is not None}
    online = {r.index: bool(r.gate.gate if r.gate.gate_online is None else r.gate.gate_online)
              for r in res if r.gate is not None}
    front_ms = 1e3 * float(np.median([s.seconds["frontend"] for s in steps[1:]]))
    return {"final": final, "online": online, "poses": traj, "gt": gt, "frontend_ms": front_ms,
            "wall_s": wall}, [s.depth for s in steps]


def path_extent(poses: np.ndarray) -> tuple[float, float]:
    """Largest distance (mm) and rotation (deg) of any pose from the first."""
    from scipy.spatial.transform import Rotation

    d = np.linalg.norm(poses[:, :3, 3] - poses[0, :3, 3], axis=1).max() * 1e3
    R = poses[:, :3, :3] @ poses[0, :3, :3].T
    ang = np.rad2deg(Rotation.from_matrix(R).magnitude().max())
    return float(d), float(ang)


def score(decisions: dict[int, bool], labels: dict[int, int]) -> dict:
    scored = [(decisions[f], bool(m)) for f, m in labels.items() if m >= 0 and f in decisions]
    d = np.array([x[0] for x in scored], bool)
    m = np.array([x[1] for x in scored], bool)
    return {"frames": int(len(d)), "right": int((d == m).sum()), "static_opened": int((d & ~m).sum()),
            "static_frames": int((~m).sum()), "moving_closed": int((~d & m).sum()), "moving_frames": int(m.sum()),
            "opened": int(sum(decisions.values()))}


def synthetic(out: Path, deform: str, motion: str, seed: int, frames: int) -> Path:
    from t2m.config import SynthConfig
    from t2m.synthetic import write_sequence

    seq = out / "gate_real_cache" / f"{deform}_{motion}_s{seed}_{frames}"
    if not (seq / "groundtruth.txt").is_file():
        write_sequence(SynthConfig(frames=frames, seed=seed, deform=deform, motion=motion, pngs=True), seq,
                       progress=False, overwrite=True)
    return seq


def gt_labels(seq: Path) -> dict[int, int]:
    rows = np.loadtxt(seq / "gt" / "camera_moving.csv", delimiter=",", skiprows=1, ndmin=2)
    return {int(f): int(m) for f, m in rows}


def evaluate(name: str, seq: Path, labels: dict[int, int], synthetic_gt: bool) -> dict:
    from t2m.eval.trajectory_metrics import trajectory_errors

    out, depths = {}, None
    for variant, overrides in VARIANTS.items():
        r, depths = run(seq, overrides, depths)
        row = {"final": score(r["final"], labels), "online": score(r["online"], labels),
               "frontend_ms": r["frontend_ms"]}
        row["path_mm"], row["path_deg"] = path_extent(r["poses"])
        if synthetic_gt and r["gt"] is not None:
            row["ate_mm"] = 1e3 * trajectory_errors(r["poses"], r["gt"]).ate_rmse
        out[variant] = row
        print(f"{name} | {variant}: final {row['final']['right']}/{row['final']['frames']} "
              f"online {row['online']['right']}/{row['online']['frames']} path {row['path_mm']:.2f} mm "
              f"{row['path_deg']:.2f} deg" + (f" ATE {row['ate_mm']:.3f} mm" if "ate_mm" in row else ""),
              file=sys.stderr)
    return out


def print_tables(results: dict) -> None:
    for name, variants in results.items():
        print(f"\n{name}")
        print(f"  {'gate':<42} {'right (final)':>14} {'right (online)':>15} {'opened':>7} {'static opened':>14} "
              f"{'moving closed':>14} {'path mm':>8} {'path deg':>9} {'ATE mm':>7} {'front ms':>9}")
        for variant, r in variants.items():
            f, o = r["final"], r["online"]
            print(f"  {variant:<42} {f['right']:>6}/{f['frames']:<7} {o['right']:>7}/{o['frames']:<7} "
                  f"{f['opened']:>7} {f['static_opened']:>6}/{f['static_frames']:<7} "
                  f"{f['moving_closed']:>6}/{f['moving_frames']:<7} {r['path_mm']:>8.2f} {r['path_deg']:>9.2f} "
                  f"{r.get('ate_mm', float('nan')):>7.3f} {r['frontend_ms']:>9.1f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=None, help="folder holding hamlyn6/ and hamlyn_heart/ (skipped when absent)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--no-grid", action="store_true", help="only the real sequences and the heartbeat scenes")
    p.add_argument("--out", default="bench_out")
    p.add_argument("--json", default=None, help="default: OUT/bench_gate_real.json")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    out = Path(args.out)
    results: dict[str, dict] = {}
    t0 = time.perf_counter()
    if args.data:
        for name, labels in REAL.items():
            seq = Path(args.data) / name
            if seq.is_dir():
                results[name] = evaluate(name, seq, read_labels(HERE / labels), False)
    kinds = BEATS + ([] if args.no_grid else GRID)
    for (deform, motion), seed in itertools.product(kinds, args.seeds):
        frames = max(args.frames, 42) if deform == "heartbeat" else args.frames  # three beats
        seq = synthetic(out, deform, motion, seed, frames)
        results[f"{deform}/{motion} s{seed}"] = evaluate(f"{deform}/{motion} s{seed}", seq, gt_labels(seq), True)
        print(f"  ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    print_tables(results)
    grid = [k for k in results if any(k.startswith(f"{d}/{m} ") for d, m in GRID)]
    if grid:
        print("\nissue-12 grid over", len(grid), "scenes:")
        for variant in VARIANTS:
            rs = [results[k][variant]["final"] for k in grid]
            right, n = sum(r["right"] for r in rs), sum(r["frames"] for r in rs)
            so, sf = sum(r["static_opened"] for r in rs), sum(r["static_frames"] for r in rs)
            print(f"  {variant:<42} {100 * right / n:6.2f} % right, static opened {so}/{sf}")
    path = Path(args.json) if args.json else out / "bench_gate_real.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"args": vars(args), "variants": VARIANTS, "results": results}, indent=1,
                               default=float))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
