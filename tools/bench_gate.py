"""Motion-gate accuracy per frame over every scene kind ``t2m synth`` makes, for each gate mode.

Scenes: deform none / breathing / tool × motion static / moving / intermittent ×
seeds × sizes (320×256, 640×512) × lens distortion off / on. Each scene is
written once under ``--out/sequences`` and its front end run once (rectify,
SGBM depth, LK tracks); the per-frame correspondences and their depth-lifted
points are cached in ``--out/gate_cache/*.npz``, so every gate variant below
re-evaluates in seconds. Ground truth: ``SyntheticScene.camera_moving()``
(the pose of frame t differs from frame t−1).

Prints, per gate variant, the accuracy per scene kind, overall, and the two
error kinds separately (static frames opened, moving frames closed); writes
JSON. Asserts nothing.

    python tools/bench_gate.py --seeds 0 1 2 3 --frames 30 --out bench_out
    python tools/bench_gate.py --hamlyn /work/shared/data/hamlyn6 ...   # adds a real sequence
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

DEFORMS = ("none", "breathing", "tool")
MOTIONS = ("static", "moving", "intermittent")
SIZES = ((320, 256), (640, 512))

#: gate variants: name -> config overrides (on top of the default configuration)
VARIANTS = {
    "default": [],
    "rigid (no hysteresis)": ["gate.mode=rigid", "gate.hysteresis=1.0"],
    "sigma_theta paper (tau 0.38, uniform)": ["gate.mode=sigma_theta", "gate.tau=0.38", "gate.weighting=uniform"],
    "sigma_theta synthetic (tau 1.1, magnitude)": ["gate.mode=sigma_theta", "gate.tau=1.1",
                                                   "gate.weighting=magnitude"],
}


def scene_name(deform: str, motion: str, seed: int, size: tuple[int, int], distort: bool, frames: int) -> str:
    return f"{deform}_{motion}_s{seed}_{size[0]}x{size[1]}{'_dist' if distort else ''}_n{frames}"


def cache_scene(out: Path, deform: str, motion: str, seed: int, size: tuple[int, int], distort: bool,
                frames: int) -> Path:
    """Write the scene and run tracker + depth once; cache correspondences and depth maps' lifts."""
    from t2m.chain import FrontEnd
    from t2m.config import load_config
    from t2m.synthetic import SyntheticScene, write_sequence

    name = scene_name(deform, motion, seed, size, distort, frames)
    path = out / "gate_cache" / f"{name}.npz"
    if path.is_file():
        return path
    cfg = load_config()
    s = cfg.synth
    s.frames, s.seed, s.deform, s.motion, s.distort, s.pngs = frames, seed, deform, motion, distort, True
    s.width, s.height = size
    seq = out / "sequences" / name
    if not (seq / "groundtruth.txt").is_file():
        write_sequence(cfg.synth, seq, overwrite=True, progress=False)
    moving = SyntheticScene(cfg.synth).camera_moving()
    arrays = {"moving": moving}
    with FrontEnd.open(seq, cfg) as fe:
        odo = fe.odometry
        prev_depth = None
        for t in range(len(fe)):
            frame = fe.frame(t)
            depth = fe.depth(frame)
            corr = odo.tracker.step(t, frame.left, frame.mask)
            if prev_depth is not None:
                P_prev, P_cur = lift_pair(corr, prev_depth, depth, fe.K, fe.cfg)  # the scene's resolved range
                arrays[f"f{t}_prev"], arrays[f"f{t}_cur"] = corr.prev, corr.cur
                arrays[f"f{t}_conf"] = corr.confidence
                arrays[f"f{t}_P_prev"], arrays[f"f{t}_P_cur"] = P_prev, P_cur
            prev_depth = depth
        arrays["K"] = fe.K
        arrays["align_threshold"] = np.float64(fe.cfg.align.threshold)  # `auto` resolved for the scene
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def lift_pair(corr, depth_prev: np.ndarray, depth_cur: np.ndarray, K: np.ndarray, cfg) -> tuple:
    """(M, 3) lifted points of both frames (NaN rows where either depth is invalid), as the odometry lifts."""
    from t2m.geometry.align import lift_correspondences

    a = cfg.align
    P_prev, P_cur, _, valid = lift_correspondences(corr.prev, corr.cur, depth_prev, depth_cur, K, corr.confidence,
                                                   min_depth=a.min_depth, max_depth=a.max_depth,
                                                   max_depth_jump=a.max_depth_jump)
    P_prev, P_cur = np.array(P_prev, np.float64), np.array(P_cur, np.float64)
    P_prev[~valid] = np.nan
    P_cur[~valid] = np.nan
    return P_prev, P_cur


def load_pairs(path: Path) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    z = np.load(path)
    moving, K = z["moving"], z["K"]
    # caches written before the scale-aware defaults: the old fixed threshold
    pairs_threshold = float(z["align_threshold"]) if "align_threshold" in z else 0.002
    pairs = [{"frame": t, "prev": z[f"f{t}_prev"], "cur": z[f"f{t}_cur"], "conf": z[f"f{t}_conf"],
              "P_prev": z[f"f{t}_P_prev"], "P_cur": z[f"f{t}_P_cur"]}
             for t in range(1, len(moving))]
    for p in pairs:
        p["threshold"] = pairs_threshold
    return moving, K, pairs


def evaluate(pairs: list[dict], K: np.ndarray, overrides: list[str]) -> list:
    """GateResults of one scene under a configuration (the gate of StereoOdometry.step, run alone)."""
    from t2m.config import load_config
    from t2m.frontend.gate import MotionGate

    from t2m.config import AUTO

    cfg = load_config(None, overrides)
    if cfg.align.threshold == AUTO and pairs:  # the scene's resolved value (t2m/geometry/scale.py)
        cfg.align.threshold = pairs[0]["threshold"]
    gate = MotionGate(cfg.gate, cfg.align, K)
    return [gate.decide(p["prev"], p["cur"], p["conf"], p["P_prev"], p["P_cur"], frame=p["frame"])
            for p in pairs]


def summarise(decisions: dict[str, list[tuple[bool, bool]]]) -> dict:
    """Accuracy, static opened (false positives) and moving closed (misses) per group."""
    out = {}
    for key, dm in decisions.items():
        d = np.array([x[0] for x in dm], bool)
        m = np.array([x[1] for x in dm], bool)
        out[key] = {"frames": int(len(d)), "accuracy": float(np.mean(d == m)) if len(d) else float("nan"),
                    "static_frames": int((~m).sum()), "static_opened": int((d & ~m).sum()),
                    "moving_frames": int(m.sum()), "moving_closed": int((~d & m).sum())}
    return out


def hamlyn_pairs(root: Path, labels: Path | None, size: tuple[int, int] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, list[dict]] | None:
    """The real sequence's correspondences (front end once) and the by-eye labels (frame,moving csv)."""
    from t2m.chain import FrontEnd
    from t2m.config import load_config

    cfg = load_config()
    pairs, prev_depth = [], None
    with FrontEnd.open(root, cfg, size=size) as fe:
        odo = fe.odometry
        for t in range(len(fe)):
            frame = fe.frame(t)
            depth = fe.depth(frame)
            corr = odo.tracker.step(t, frame.left, frame.mask)
            if prev_depth is not None:
                P_prev, P_cur = lift_pair(corr, prev_depth, depth, fe.K, fe.cfg)
                pairs.append({"frame": t, "prev": corr.prev, "cur": corr.cur, "conf": corr.confidence,
                              "P_prev": P_prev, "P_cur": P_cur, "threshold": fe.cfg.align.threshold})
            prev_depth = depth
        K = fe.K
    if labels is None or not labels.is_file():
        return None
    moving = np.full(len(pairs) + 1, -1)
    for line in labels.read_text().splitlines()[1:]:
        f, m = line.split(",")[:2]
        moving[int(f)] = int(m)
    # -1: a pair a person could not call by eye; gated (the gate's state runs on) but not scored
    return moving, K, pairs


def print_table(results: dict) -> None:
    kinds = [f"{d}/{m}" for d, m in itertools.product(DEFORMS, MOTIONS)]
    extra = [k for k in next(iter(results.values())) if k not in kinds + ["overall"]]
    cols = kinds + extra + ["overall"]
    print(f"{'variant':<44}" + "".join(f"{c.replace('breathing', 'breath'):>19}" for c in cols))
    for name, groups in results.items():
        print(f"{name:<44}" + "".join(f"{100 * groups[c]['accuracy']:>18.1f}%" if c in groups else f"{'-':>19}"
                                       for c in cols))
    print("\nerror kinds, overall (synthetic scenes):")
    for name, groups in results.items():
        o = groups["overall"]
        print(f"  {name:<44} static opened {o['static_opened']:>4} / {o['static_frames']:<5} "
              f"({100 * o['static_opened'] / max(o['static_frames'], 1):.2f} %)   moving closed "
              f"{o['moving_closed']:>4} / {o['moving_frames']:<5} "
              f"({100 * o['moving_closed'] / max(o['moving_frames'], 1):.2f} %)")
        for k in extra:
            g = groups[k]
            print(f"  {'':<44} {k}: static opened {g['static_opened']} / {g['static_frames']}, "
                  f"moving closed {g['moving_closed']} / {g['moving_frames']}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--sizes", nargs="+", default=[f"{w}x{h}" for w, h in SIZES])
    p.add_argument("--distort", nargs="+", default=["0", "1"], help="0 and/or 1")
    p.add_argument("--hamlyn", default=None, help="a real sequence folder to add (needs --hamlyn-labels)")
    p.add_argument("--hamlyn-labels", default=str(Path(__file__).with_name("hamlyn6_labels.csv")),
                   help="csv frame,moving (1 / 0 by eye, -1 unsure: not scored)")
    p.add_argument("--variant", action="append", default=None, help="extra variant NAME=k=v,k=v")
    p.add_argument("--cache-only", action="store_true", help="write the scene caches and stop")
    p.add_argument("--cached-only", action="store_true", help="evaluate only the scenes already cached")
    p.add_argument("--hamlyn-size", default=None, help="WxH to read the real sequence at (default: its own)")
    p.add_argument("--out", default="bench_out")
    p.add_argument("--json", default=None, help="default: OUT/bench_gate.json")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    out = Path(args.out)
    variants = dict(VARIANTS)
    for v in args.variant or []:
        name, _, ov = v.partition("=")
        variants[name] = [x for x in ov.split(",") if x]
    sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes]
    # seed-major: an interrupted caching run leaves whole seeds, every kind in each
    scenes = [(d, m, seed, size, dist) for seed, dist, size, d, m in
              itertools.product(args.seeds, [d == "1" for d in args.distort], sizes, DEFORMS, MOTIONS)]
    t0 = time.perf_counter()
    cached = []
    for i, (deform, motion, seed, size, distort) in enumerate(scenes):
        name = scene_name(deform, motion, seed, size, distort, args.frames)
        if args.cached_only and not (out / "gate_cache" / f"{name}.npz").is_file():
            continue
        cached.append(((deform, motion, seed, size, distort),
                       cache_scene(out, deform, motion, seed, size, distort, args.frames)))
        print(f"[{i + 1}/{len(scenes)}] {cached[-1][1].name} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    if args.cache_only:
        return 0
    real = None
    if args.hamlyn:
        hsize = tuple(int(x) for x in args.hamlyn_size.split("x")) if args.hamlyn_size else None
        real = hamlyn_pairs(Path(args.hamlyn), Path(args.hamlyn_labels) if args.hamlyn_labels else None, hsize)
    results, per_frame = {}, {}
    loaded = [(key, load_pairs(path)) for key, path in cached]
    for name, overrides in variants.items():
        t1 = time.perf_counter()
        dec: dict[str, list] = {"overall": []}
        for (deform, motion, seed, size, distort), (moving, K, pairs) in loaded:
            res = evaluate(pairs, K, overrides)
            dm = [(r.gate, bool(moving[r.frame])) for r in res]
            dec.setdefault(f"{deform}/{motion}", []).extend(dm)
            dec.setdefault(f"{size[0]}x{size[1]}", []).extend(dm)
            dec.setdefault("distorted" if distort else "undistorted", []).extend(dm)
            dec["overall"].extend(dm)
        if real is not None:
            moving, K, pairs = real
            res = evaluate(pairs, K, overrides)
            dec["hamlyn6"] = [(r.gate, bool(moving[r.frame])) for r in res if moving[r.frame] >= 0]
            per_frame[name] = [r.row() for r in res]
        results[name] = summarise(dec)
        print(f"{name}: {time.perf_counter() - t1:.1f} s", file=sys.stderr)
    print(f"\nmotion gate, frames right per scene kind ({len(cached)} scenes of {len(scenes)}: seeds {args.seeds}, "
          f"sizes {args.sizes}, distort {args.distort}; {args.frames} frames each)")
    print_table(results)
    path = Path(args.json) if args.json else out / "bench_gate.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"args": vars(args), "variants": variants, "results": results,
                                "hamlyn_frames": per_frame}, indent=1, default=float))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
