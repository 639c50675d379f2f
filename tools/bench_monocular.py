"""Monocular against stereo on the synthetic intermittent tool scene: ATE (SE(3) and Sim(3)) and PSNR.

Writes a `tool` + `intermittent` scene with its monocular copy (``t2m synth --mono``, cached under
``--out``), then for each setting

* ``stereo``: the stereo front end (SGBM depth) on the stereo sequence;
* ``mono metric``: the left view with the "learned" metric maps (``mono/depth_metric``);
* ``mono relative``: the left view with per-frame affine maps of depth (``mono/depth_relative``);
* ``mono inverse``: the same in inverse depth (``mono/depth_inverse``, Depth Anything-like);

runs ``t2m odometry`` (the front end alone: ATE of ``odometry.tum``) and, unless ``--odometry-only``,
``t2m run`` (refined trajectory and PSNR of the renders), evaluates both with ``t2m eval``'s code,
prints a table and writes JSON (after each run, so an interrupted benchmark keeps what it measured).
Asserts nothing.

    python tools/bench_monocular.py --frames 60 --seed 0 --out bench_out
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import logging
import sys
import time
from pathlib import Path

SETTINGS = {
    "stereo": None,
    "mono metric": ("metric", "depth_metric"),
    "mono relative": ("relative", "depth_relative"),
    "mono inverse": ("inverse-relative", "depth_inverse"),
}


def _config(synth_yaml: Path, setting: tuple | None, seq: Path, overrides: list[str]):
    from t2m.config import load_config

    cfg = load_config(synth_yaml, overrides)
    if setting is not None:
        kind, folder = setting
        cfg.monocular.enabled, cfg.monocular.depth_kind = True, kind
        cfg.monocular.depth_dir = str(seq / "mono" / folder)
    return cfg.validate()


def _eval(ws: Path, gt: Path, estimate: str, images: bool) -> dict:
    from t2m.eval.evaluate import image_report, trajectory_report
    from t2m.io.trajectory import read_tum

    _, T_est = read_tum(ws / estimate)
    _, T_gt = read_tum(gt / "groundtruth.txt")
    out = {"trajectory": trajectory_report(T_est, T_gt[: len(T_est)], sim3=True)}
    if images:
        out["images"] = image_report(ws)
    return out


def _row(name: str, kind: str, r: dict) -> str:
    t = r["eval"]["trajectory"]
    im = r["eval"].get("images") or {}
    return (f"{name:<15} {kind:<9} {t['ate_rmse_mm']:9.3f} {t['ate_rmse_sim3_mm']:9.3f} {t['sim3_scale']:7.3f} "
            f"{t['rpe_trans_rmse_mm']:7.3f} {im.get('psnr_mean_db', float('nan')):7.2f} {r['wall_s']:7.0f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="320x256")
    p.add_argument("--only", default=None, help="comma-separated subset of: " + ", ".join(SETTINGS))
    p.add_argument("--odometry-only", action="store_true", help="the front end alone (no mapper, no PSNR)")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="extra config overrides")
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    from t2m.config import DEFAULT_CONFIG, load_config
    from t2m.pipeline import Pipeline
    from t2m.stages import run_odometry
    from t2m.synthetic import write_sequence

    synth_yaml = DEFAULT_CONFIG.parent / "synthetic.yaml"
    out = Path(args.out) / f"mono_s{args.seed}_n{args.frames}"
    w, h = map(int, args.size.lower().split("x"))
    seq = out / "scene"
    if not (seq / "mono" / "depth_affine.json").is_file():
        c = load_config(synth_yaml)
        c.synth.frames, c.synth.seed, c.synth.width, c.synth.height = args.frames, args.seed, w, h
        c.synth.pngs, c.synth.mono = True, True
        write_sequence(c.synth, seq, overwrite=True, progress=False)
    wanted = [s.strip() for s in args.only.split(",")] if args.only else list(SETTINGS)
    stages = ["odometry"] + ([] if args.odometry_only else ["run"])
    rows: list[dict] = []
    path = out / "bench_monocular.json"
    for stage in stages:
        for name in wanted:
            setting = SETTINGS[name]
            data = seq if setting is None else seq / "mono"
            cfg = _config(synth_yaml, setting, seq, args.overrides)
            ws = out / f"{stage}_{name.replace(' ', '_')}"
            t0 = time.perf_counter()
            if stage == "odometry":
                run_odometry(data, ws, cfg)
                summary = None
            else:
                summary = Pipeline(data, ws, cfg, overwrite=True).run()
            wall = time.perf_counter() - t0
            ev = _eval(ws, seq, "odometry.tum" if stage == "odometry" else "trajectory.tum", stage == "run")
            rows.append({"stage": stage, "setting": name, "summary": summary, "eval": ev, "wall_s": wall})
            print(f"done: {stage} {name} ({wall:.0f} s)", file=sys.stderr)
            path.write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1, default=float))
    print(f"\nmonocular vs stereo, synthetic tool/intermittent scene, {args.frames} frames {args.size}, "
          f"seed {args.seed}")
    print(f"{'setting':<15} {'stage':<9} {'ATE SE3':>9} {'ATE Sim3':>9} {'scale':>7} {'RPE mm':>7} {'PSNR':>7} "
          f"{'wall s':>7}")
    for r in rows:
        print(_row(r["setting"], r["stage"], r))
    print(f"\n(ATE / RPE in mm; scale: the Sim(3) alignment's ground-truth metres per estimated metre)\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
