"""Acceptance figures of the online mapper (issue 5) on synthetic scenes; writes JSON + markdown.

    python tools/bench_mapper.py --out DIR [--frames 40] [--long-frames 200] [--only rigid,tool,init,pose,long]

Cases (320×256 unless --size):

- ``rigid``: deform none, moving camera, ground-truth poses, gate closed: mean PSNR.
- ``tool``: tool deformation (intermittent camera), GT poses: mean PSNR with the
  deformation vs ``no_deformation``.
- ``init``: the same tool sequence with track-anchored vs zero deformation
  initialisation, PSNR curves per iteration (mean over frames) and the
  iterations each needs to reach a PSNR target.
- ``pose``: rigid scene, every 2nd frame's pose perturbed by 1 mm and 0.5°
  (random directions), gate open, GT tracks: pose error before/after.
- ``long``: tool + intermittent over ``--long-frames`` frames with the gate
  from the camera motion: ms/frame per block of 20 frames, Gaussian count,
  peak RSS.

Tracks are the scene's exact GT tracks (the mapper's input contract, without
the LK tracker's noise). Timings are wall clock on whatever machine runs it:
report the load with them; never assert them.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: idle OpenMP threads must not spin

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from t2m.config import MappingConfig, SynthConfig  # noqa: E402
from t2m.geometry.se3 import pose_distance, se3_exp  # noqa: E402
from t2m.mapping.mapper import Mapper  # noqa: E402
from t2m.synthetic import SyntheticScene  # noqa: E402


def _corr(fa, fb):
    vis = fa.tracks["visible"] & fb.tracks["visible"]
    return fa.tracks["points"][vis], fb.tracks["points"][vis], np.ones(int(vis.sum()), np.float32)


def run_sequence(sc, cfg, frames, *, gate=None, perturb=None, record_curve=False, frames_cache=None):
    m = Mapper(sc.K, sc.width, sc.height, cfg, record_curve=record_curve)
    out, prev = [], None
    for t in range(frames):
        f = frames_cache[t] if frames_cache is not None else sc.render(t, tracks=True)
        T_init = f.T_w_c if perturb is None or t not in perturb else f.T_w_c @ perturb[t]
        g = bool(gate[t]) if gate is not None else False
        r = m.process(t, f.left, f.depth_left, f.mask_left, T_init, g, None if prev is None else _corr(prev, f))
        err0 = pose_distance(T_init, f.T_w_c)
        err1 = pose_distance(r.T_w_c, f.T_w_c)
        out.append({"t": t, "psnr": r.psnr, "n": r.n_gaussians, "anchors": r.n_anchors, "added": r.n_added,
                    "seconds": r.seconds, "iterations": r.iterations, "status": r.status,
                    "err_t0_mm": 1e3 * float(err0[0]), "err_r0_deg": float(np.rad2deg(err0[1])),
                    "err_t1_mm": 1e3 * float(err1[0]), "err_r1_deg": float(np.rad2deg(err1[1])),
                    "curve": r.psnr_curve})
        prev = f
    return out


def _perturbations(frames, seed=0, trans=1e-3, rot_deg=0.5, every=2):
    rng = np.random.default_rng(seed)
    out = {}
    for t in range(1, frames, every):
        a, b = rng.normal(size=3), rng.normal(size=3)
        out[t] = se3_exp(np.concatenate([trans * a / np.linalg.norm(a), np.deg2rad(rot_deg) * b / np.linalg.norm(b)]))
    return out


def _parse_args() -> argparse.Namespace:
    """The command line (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--long-frames", type=int, default=200)
    ap.add_argument("--size", default="320x256")
    ap.add_argument("--only", default="rigid,tool,init,pose,long")
    ap.add_argument("--iterations", type=int, default=None, help="override mapping.iterations")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a mapping.* value (repeatable), e.g. --set anchor_subsample=32")
    return ap.parse_args()


def _base_config(args: argparse.Namespace) -> MappingConfig:
    """The default MappingConfig with ``--iterations`` and every ``--set KEY=VALUE`` applied, validated."""
    base = MappingConfig()
    if args.iterations is not None:
        base.iterations = args.iterations
    for item in args.overrides:
        key, val = item.split("=", 1)
        cur = getattr(base, key)
        setattr(base, key, (val.lower() in ("1", "true")) if isinstance(cur, bool) else type(cur)(val))
    base.validate()
    return base


def _derived_config(base: MappingConfig, **kw) -> MappingConfig:
    """A copy of ``base`` with the fields ``kw`` replaced."""
    c = MappingConfig(**{**base.__dict__, **kw})
    return c


def _mean_psnr(rows) -> float:
    """Mean of the ``psnr`` column of ``rows``."""
    return float(np.mean([r["psnr"] for r in rows]))


def _bench_rigid(args, W: int, H: int, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``rigid``: deform none, moving camera, GT poses; fills ``res["rigid"]`` and a markdown line."""
    sc = SyntheticScene(SynthConfig(frames=args.frames, width=W, height=H, deform="none", motion="moving"))
    rows = run_sequence(sc, _derived_config(base), args.frames)
    res["rigid"] = {"mean_psnr": _mean_psnr(rows), "min_psnr": float(min(r["psnr"] for r in rows)), "rows": rows}
    md.append(f"- rigid, GT poses, {args.frames} frames: mean PSNR {res['rigid']['mean_psnr']:.2f} dB "
              f"(min {res['rigid']['min_psnr']:.2f})")


def _bench_tool(args, sc, cache, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``tool``: PSNR with the deformation vs ``no_deformation`` on the cached tool sequence."""
    rows_d = run_sequence(sc, _derived_config(base), args.frames, frames_cache=cache)
    rows_n = run_sequence(sc, _derived_config(base, no_deformation=True), args.frames, frames_cache=cache)
    res["tool"] = {"deformation": _mean_psnr(rows_d), "no_deformation": _mean_psnr(rows_n),
                   "rows_deformation": rows_d, "rows_no_deformation": rows_n}
    md.append(f"- tool, GT poses, {args.frames} frames: mean PSNR deformation {_mean_psnr(rows_d):.2f} dB vs "
              f"no_deformation {_mean_psnr(rows_n):.2f} dB "
              f"(+{_mean_psnr(rows_d) - _mean_psnr(rows_n):.2f} dB)")


def _bench_init(args, sc, cache, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``init``: track-anchored vs zero deformation init, PSNR curves and iterations to a target."""
    rows_t = run_sequence(sc, _derived_config(base), args.frames, record_curve=True, frames_cache=cache)
    rows_z = run_sequence(sc, _derived_config(base, deform_init="zero"), args.frames, record_curve=True,
                          frames_cache=cache)
    ct = np.array([r["curve"] for r in rows_t[1:]])
    cz = np.array([r["curve"] for r in rows_z[1:]])
    mt, mz = ct.mean(0), cz.mean(0)
    # per frame: iterations to reach the zero init's final PSNR − 0.1 dB (the frame's target)
    need_t, need_z = [], []
    for a, b in zip(ct, cz):
        target = min(a[-1], b[-1]) - 0.1
        need_t.append(int(np.argmax(a >= target)))
        need_z.append(int(np.argmax(b >= target)))
    res["init"] = {"mean_curve_tracks": mt.tolist(), "mean_curve_zero": mz.tolist(),
                   "iters_to_target_tracks": float(np.mean(need_t)),
                   "iters_to_target_zero": float(np.mean(need_z)),
                   "mean_psnr_tracks": _mean_psnr(rows_t), "mean_psnr_zero": _mean_psnr(rows_z)}
    steps = list(range(0, len(mt), 5)) + ([len(mt) - 1] if (len(mt) - 1) % 5 else [])
    md.append("- track-anchored vs zero init (tool, GT poses), mean PSNR over frames 1.. after k iterations:")
    md.append("  | k | " + " | ".join(str(k) for k in steps) + " |")
    md.append("  |---|" + "---|" * len(steps))
    md.append("  | tracks | " + " | ".join(f"{mt[k]:.2f}" for k in steps) + " |")
    md.append("  | zero | " + " | ".join(f"{mz[k]:.2f}" for k in steps) + " |")
    md.append(f"  iterations to reach min(final) − 0.1 dB per frame, mean: tracks "
              f"{np.mean(need_t):.1f}, zero {np.mean(need_z):.1f}; mean PSNR tracks {_mean_psnr(rows_t):.2f}, "
              f"zero {_mean_psnr(rows_z):.2f}")


def _bench_pose(args, W: int, H: int, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``pose``: every 2nd frame's pose perturbed, gate open; pose error before/after refinement."""
    n = min(args.frames, 20)
    sc = SyntheticScene(SynthConfig(frames=n, width=W, height=H, deform="none", motion="moving"))
    pert = _perturbations(n)
    gate = [t in pert for t in range(n)]
    rows = run_sequence(sc, _derived_config(base), n, gate=gate, perturb=pert)
    sel = [r for r in rows if r["t"] in pert]
    e0t = np.mean([r["err_t0_mm"] for r in sel])
    e1t = np.mean([r["err_t1_mm"] for r in sel])
    e0r = np.mean([r["err_r0_deg"] for r in sel])
    e1r = np.mean([r["err_r1_deg"] for r in sel])
    res["pose"] = {"trans_mm_before": e0t, "trans_mm_after": e1t, "rot_deg_before": e0r, "rot_deg_after": e1r,
                   "reduction_trans": 1 - e1t / e0t, "reduction_rot": 1 - e1r / e0r, "rows": rows}
    md.append(f"- pose refinement (rigid, {len(sel)} perturbed frames of {n}): translation {e0t:.3f} → {e1t:.3f} mm "
              f"(−{100 * (1 - e1t / e0t):.0f} %), rotation {e0r:.3f} → {e1r:.3f}° (−{100 * (1 - e1r / e0r):.0f} %)")


def _bench_long(args, W: int, H: int, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``long``: tool + intermittent over ``--long-frames``, ms/frame per 20-frame block, peak RSS."""
    n = args.long_frames
    sc = SyntheticScene(SynthConfig(frames=n, width=W, height=H, deform="tool", motion="intermittent"))
    gate = sc.camera_moving()
    t0 = time.perf_counter()
    rows = run_sequence(sc, _derived_config(base), n, gate=gate)
    wall = time.perf_counter() - t0
    blocks = []
    for b in range(1, n, 20):
        blk = rows[b:b + 20]
        blocks.append({"frames": f"{b}-{b + len(blk) - 1}",
                       "ms_per_frame": 1e3 * float(np.mean([r["seconds"] for r in blk])),
                       "n_gaussians_end": blk[-1]["n"], "anchors_end": blk[-1]["anchors"],
                       "mean_psnr": float(np.mean([r["psnr"] for r in blk]))})
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    res["long"] = {"blocks": blocks, "first_frame_s": rows[0]["seconds"], "peak_rss_mb": peak_mb,
                   "wall_s": wall, "median_ms": 1e3 * float(np.median([r["seconds"] for r in rows[1:]])),
                   "max_gaussians": int(max(r["n"] for r in rows)), "rows": rows}
    md.append(f"- long run, tool + intermittent, {n} frames (gate = camera moving): first frame "
              f"{rows[0]['seconds']:.1f} s, median {res['long']['median_ms']:.0f} ms/frame, "
              f"peak RSS {peak_mb:.0f} MB "
              f"(whole process, scene generator included), max {res['long']['max_gaussians']} Gaussians")
    md.append("  | frames | ms/frame | Gaussians | anchors | mean PSNR |")
    md.append("  |---|---|---|---|---|")
    for b in blocks:
        md.append(f"  | {b['frames']} | {b['ms_per_frame']:.0f} | {b['n_gaussians_end']} | {b['anchors_end']} | "
                  f"{b['mean_psnr']:.2f} |")


def main() -> int:
    args = _parse_args()
    logging.basicConfig(level=logging.WARNING)
    W, H = (int(v) for v in args.size.split("x"))
    only = set(args.only.split(","))
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    res: dict = {"size": args.size, "threads": torch.get_num_threads(), "load_before": os.getloadavg()}
    base = _base_config(args)
    res["config"] = base.__dict__.copy()
    md = [f"# bench_mapper ({args.size}, {torch.get_num_threads()} threads, load {os.getloadavg()[0]:.2f})", ""]

    if "rigid" in only:
        _bench_rigid(args, W, H, base, res, md)
    if "tool" in only or "init" in only:
        sc = SyntheticScene(SynthConfig(frames=args.frames, width=W, height=H, deform="tool", motion="intermittent"))
        cache = [sc.render(t, tracks=True) for t in range(args.frames)]
        if "tool" in only:
            _bench_tool(args, sc, cache, base, res, md)
        if "init" in only:
            _bench_init(args, sc, cache, base, res, md)
    if "pose" in only:
        _bench_pose(args, W, H, base, res, md)
    if "long" in only:
        _bench_long(args, W, H, base, res, md)
    res["load_after"] = os.getloadavg()
    (out_dir / "bench_mapper.json").write_text(json.dumps(res, indent=1, default=float))
    (out_dir / "bench_mapper.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
