"""Relocalisation descriptors: SIFT, ORB and AKAZE on the frame pairs where tracking is hardest.

For each pair (frame t against frame t-k) of the given sequences the front end's depth maps are
estimated once; each detector's matches (Lowe's ratio 0.8 both ways and mutual nearest
neighbours, L2 for SIFT, Hamming for ORB / AKAZE) are lifted with both depth maps and solved by
the relocalisation's RANSAC + Umeyama fit. Reports per detector the pairs located (at least
``align.min_inliers`` inliers), the median inliers and the median milliseconds per pair (detection
in both frames + matching + fit, measured in turn in one process); with ground truth (synthetic)
also the median translation error of the located pairs. Prints a table, writes JSON, asserts nothing.

    python tools/bench_relocalise.py ../shared/data/hamlyn6 SYNTH_SEQ ... --gap 1 2 --out bench_out
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import cv2
import numpy as np

#: OpenCV 5 moved AKAZE into the contrib module xfeatures2d
_AKAZE = getattr(cv2, "AKAZE_create", None) or cv2.xfeatures2d.AKAZE_create
DETECTORS = {"sift": lambda: cv2.SIFT_create(nfeatures=2000), "orb": lambda: cv2.ORB_create(nfeatures=2000),
             "akaze": _AKAZE}


def matches(desc_a: np.ndarray, desc_b: np.ndarray, norm: int) -> tuple[np.ndarray, np.ndarray]:
    from t2m.frontend.relocalise import RATIO

    bf = cv2.BFMatcher(norm)

    def one_way(q, t):
        return {p[0].queryIdx: p[0].trainIdx for p in bf.knnMatch(q, t, k=2)
                if len(p) == 2 and p[0].distance < RATIO * p[1].distance}

    ab, ba = one_way(desc_a, desc_b), one_way(desc_b, desc_a)
    pairs = [(i, j) for i, j in ab.items() if ba.get(j) == i]
    return (np.array(pairs).T if pairs else (np.zeros(0, int), np.zeros(0, int)))


def locate(det, frame_a, frame_b, depth_a, depth_b, K, a, rng):
    """(inliers, T_a_b or None) of one detector on one pair."""
    from t2m.errors import DegenerateError
    from t2m.frontend.relocalise import _grey
    from t2m.geometry.align import estimate_rigid_robust, lift_correspondences

    feats = []
    for f in (frame_a, frame_b):
        m = None if f.mask is None else np.asarray(f.mask, np.uint8) * 255
        kp, desc = det.detectAndCompute(_grey(f.left), m)
        feats.append((np.array([k.pt for k in kp], np.float32).reshape(-1, 2), desc))
    (uv_a, d_a), (uv_b, d_b) = feats
    if d_a is None or d_b is None or len(uv_a) < 2 or len(uv_b) < 2:
        return 0, None
    norm = cv2.NORM_L2 if d_a.dtype == np.float32 else cv2.NORM_HAMMING
    ia, ib = matches(d_a, d_b, norm)
    if len(ia) < a.min_inliers:
        return 0, None
    P_a, P_b, _, valid = lift_correspondences(uv_a[ia], uv_b[ib], depth_a, depth_b, K, None, min_depth=a.min_depth,
                                              max_depth=a.max_depth, max_depth_jump=a.max_depth_jump)
    try:
        fit = estimate_rigid_robust(P_b, P_a, valid.astype(np.float64), threshold=a.threshold,
                                    min_inliers=a.min_inliers, sampler=a.sampler, seed=rng)
    except DegenerateError:
        return 0, None
    return int(fit.inliers.sum()), fit.T_dst_src


def main(argv=None) -> int:
    from t2m.chain import FrontEnd
    from t2m.config import load_config

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sequences", nargs="+")
    p.add_argument("--gap", type=int, nargs="+", default=[1], help="frame t against t - gap")
    p.add_argument("--frames", type=int, default=None, help="at most this many frames of each sequence")
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    rows: dict[str, dict[str, list]] = {}
    for seq in args.sequences:
        with FrontEnd.open(seq, load_config()) as fe:
            n = len(fe) if args.frames is None else min(len(fe), args.frames)
            frames = [fe.frame(t) for t in range(n)]
            depths = [fe.depth(f) for f in frames]
            gt = fe.raw.poses
            T_rect = [fe.rectifier.to_rect(T) for T in gt[:n]] if gt is not None else None
            K, a = fe.K, fe.cfg.align
        for gap in args.gap:
            key = f"{Path(seq).name} gap {gap}"
            for name, make in DETECTORS.items():
                det, rng = make(), np.random.default_rng(0)
                out = rows.setdefault(key, {}).setdefault(name, [])
                for t in range(gap, n):
                    t0 = time.perf_counter()
                    inl, T = locate(det, frames[t - gap], frames[t], depths[t - gap], depths[t], K, a, rng)
                    ms = 1e3 * (time.perf_counter() - t0)
                    err = float("nan")
                    if T is not None and T_rect is not None:
                        T_true = np.linalg.inv(T_rect[t - gap]) @ T_rect[t]
                        err = float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
                    out.append({"t": t, "inliers": inl, "located": bool(inl >= a.min_inliers), "ms": ms,
                                "err_m": err})
            print(f"{key} done", file=sys.stderr)
    print(f"\n{'pairs':<26} {'detector':<8} {'located':>9} {'inliers (median)':>17} {'ms (median)':>12} "
          f"{'err mm (median)':>16}")
    for key, dets in rows.items():
        for name, r in dets.items():
            loc = [x for x in r if x["located"]]
            err = [x["err_m"] for x in loc if np.isfinite(x["err_m"])]
            print(f"{key:<26} {name:<8} {len(loc):>4}/{len(r):<4} {np.median([x['inliers'] for x in r]):>17.0f} "
                  f"{np.median([x['ms'] for x in r]):>12.1f} "
                  f"{(1e3 * np.median(err) if err else float('nan')):>16.3f}")
    path = Path(args.out) / "bench_relocalise.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"args": vars(args), "results": rows}, indent=1))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
