"""`t2m run` end to end on one synthetic scene: no prior, clean, light and heavy noise, and no gating.

Writes a 320×256 `tool` + `intermittent` sequence (cached under ``--out``),
perturbs its ground truth with `t2m perturb`'s model, runs the online loop for
each setting, evaluates it (ATE / RPE / PSNR / SSIM, `t2m eval`'s code) and
prints a table with seconds per frame by stage; writes JSON. Asserts nothing.

``--variant NAME=KEY=VALUE,KEY=VALUE`` (repeatable) runs every setting once per
variant, side by side in the same process and on the same scene, e.g. the
synchronous loop against async mapping (``run.mapping_mode``). ``s/frame`` is the
median per-frame time of the loop (for async: the front end's critical path,
waits for the mapper included); ``wall s/fr`` is the loop's wall time over the
frames (first frame, drain of the worker included; exports not). Timings on a
shared machine are noisy: compare variants of one run, and read the load
(printed, from ``os.getloadavg``).

    python tools/bench_run.py --frames 60 --seed 0 --out bench_out
    python tools/bench_run.py --only "no prior" --variant sync= --variant async=run.mapping_mode=async
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path


SETTINGS = {
    "no prior": (None, []),
    "clean prior": ("clean", []),
    "light noise": ("light", []),
    "heavy noise": ("heavy", []),
    "no prior, no gating": (None, ["mapping.no_gating=true", "odometry.use_gate=false"]),
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="320x256")
    p.add_argument("--only", default=None, help="comma-separated subset of: " + ", ".join(SETTINGS))
    p.add_argument("--set", dest="overrides", action="append", default=[], help="extra config overrides")
    p.add_argument("--variant", action="append", default=[], metavar="NAME=KEY=VALUE,...",
                   help="run every setting once per variant with these extra overrides (default: one, none)")
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    from t2m.config import DEFAULT_CONFIG, load_config
    from t2m.eval.evaluate import evaluate_workspace
    from t2m.eval.noise import perturb_poses
    from t2m.io.sources import open_sequence
    from t2m.io.trajectory import write_tum
    from t2m.pipeline import Pipeline
    from t2m.synthetic import write_sequence

    synth_yaml = DEFAULT_CONFIG.parent / "synthetic.yaml"
    w, h = map(int, args.size.lower().split("x"))
    out = Path(args.out) / (f"run_s{args.seed}_n{args.frames}" + ("" if (w, h) == (320, 256) else f"_{w}x{h}"))
    seq = out / "scene"
    if not (seq / "groundtruth.txt").is_file():
        c = load_config(synth_yaml)
        c.synth.frames, c.synth.seed, c.synth.width, c.synth.height, c.synth.pngs = args.frames, args.seed, w, h, True
        write_sequence(c.synth, seq, overwrite=True, progress=False)
    with open_sequence(seq) as src:
        gt = src.poses
    priors = {"clean": seq / "groundtruth.txt"}
    for level in ("light", "heavy"):
        noisy, _ = perturb_poses(gt, level, seed=args.seed)
        priors[level] = out / f"prior_{level}.txt"
        write_tum(priors[level], noisy)
    wanted = [s.strip() for s in args.only.split(",")] if args.only else list(SETTINGS)
    variants = [_variant(v) for v in args.variant] or [("", [])]
    rows = []
    for name in wanted:
        for vname, vsets in variants:
            prior_key, overrides = SETTINGS[name]
            cfg = load_config(synth_yaml, overrides + args.overrides + vsets)
            ws = out / (name.replace(" ", "_").replace(",", "") + (f"_{vname}" if vname else ""))
            load = os.getloadavg()[0]
            loop: dict = {}

            def on_frame(rec, loop=loop) -> None:
                loop["t_last"] = time.perf_counter()  # the last record: the loop's end (drain included)

            t0 = time.perf_counter()
            summary = Pipeline(seq, ws, cfg, prior=priors.get(prior_key) if prior_key else None, overwrite=True
                               ).run(on_frame=on_frame)
            wall = time.perf_counter() - t0
            ev = evaluate_workspace(ws, seq)
            prior_ev = None
            if prior_key:
                from t2m.eval.trajectory_metrics import trajectory_errors
                from t2m.io.trajectory import read_tum

                prior_ev = trajectory_errors(read_tum(priors[prior_key])[1], gt).as_dict()
            rows.append({"setting": name, "variant": vname, "overrides": vsets, "summary": summary, "eval": ev,
                         "prior": prior_ev, "wall_s": wall, "loop_s": loop.get("t_last", t0) - t0,
                         "load_before": load, "load_after": os.getloadavg()[0]})
            print(f"done: {name} {vname} ({wall:.0f} s, load {load:.1f})", file=sys.stderr)
    _table(rows, args)
    path = out / "bench_run.json"
    path.write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1, default=float))
    print(f"\nwrote {path}")
    return 0


def _variant(text: str) -> tuple[str, list[str]]:
    """``NAME=KEY=VALUE,KEY=VALUE`` -> (NAME, ["KEY=VALUE", ...])."""
    name, _, sets = text.partition("=")
    return name.strip(), [x.strip() for x in sets.split(",") if x.strip()]


def _table(rows: list[dict], args: argparse.Namespace) -> None:
    print(f"\nt2m run on a synthetic tool/intermittent scene, {args.frames} frames {args.size}, seed {args.seed}")
    print(f"{'setting':<22} {'variant':<10} {'ATE mm':>7} {'unal mm':>8} {'RPE mm':>7} {'PSNR':>6} {'SSIM':>6} "
          f"{'prior ATE unal':>14} {'s/frame':>8} {'wall s/fr':>9} {'mapping':>8} {'front':>6} {'depth':>6} "
          f"{'mapped':>6} {'load':>5}")
    for r in rows:
        t, im, s = r["eval"]["trajectory"], r["eval"].get("images") or {}, r["summary"]["seconds_median"]
        pa = "-" if r["prior"] is None else f"{r['prior']['ate_rmse_unaligned_mm']:.3f}"
        n = max(1, r["summary"]["frames"])
        mapped = r["summary"].get("async", {}).get("keyframes", n)
        print(f"{r['setting']:<22} {r['variant']:<10} {t['ate_rmse_mm']:7.3f} {t['ate_rmse_unaligned_mm']:8.3f} "
              f"{t['rpe_trans_rmse_mm']:7.3f} {im.get('psnr_mean_db', float('nan')):6.2f} "
              f"{im.get('ssim_mean', float('nan')):6.3f} {pa:>14} {s.get('total', 0):8.3f} {r['loop_s'] / n:9.3f} "
              f"{s.get('mapping', 0):8.3f} {s.get('frontend', 0):6.3f} {s.get('depth', 0):6.3f} {mapped:6d} "
              f"{r['load_before']:5.1f}")


if __name__ == "__main__":
    sys.exit(main())
