"""Odometry accuracy on synthetic scenes: the gate against no gate, and pose priors.

For each seed, renders a 320×256 `tool` + `intermittent` sequence (cached under
``--out``), estimates SGBM depth once, then runs the online odometry with the
gate settings given and without the gate, and with clean / light / heavy priors
(`t2m perturb`'s model, :func:`t2m.eval.noise.perturb_poses`). Prints a table
and writes JSON; asserts nothing.

    python tools/bench_odometry.py --seeds 0 1 2 --frames 60 --out bench_out
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

GATES = {"rigid (default)": [],
         "synthetic (tau 1.1, magnitude)": ["gate.mode=sigma_theta", "gate.tau=1.1", "gate.weighting=magnitude"],
         "paper (tau 0.38, uniform)": ["gate.mode=sigma_theta"],
         "off": ["odometry.use_gate=false"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--breathing-period", type=float, default=None, help="override synth.breathing_period")
    p.add_argument("--no-priors", action="store_true", help="only the runs without pose priors")
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    from t2m.config import load_config
    from t2m.eval.noise import perturb_poses
    from t2m.eval.trajectory_metrics import trajectory_errors
    from t2m.chain import FrontEnd
    from t2m.synthetic import write_sequence

    out = Path(args.out)
    rows = []
    for seed in args.seeds:
        base = load_config()
        base.synth.frames, base.synth.seed, base.synth.pngs = args.frames, seed, True
        if args.breathing_period:
            base.synth.breathing_period = args.breathing_period
        seq = out / "sequences" / f"odo_s{seed}_n{args.frames}_p{int(base.synth.breathing_period)}"
        if not (seq / "groundtruth.txt").is_file():
            write_sequence(base.synth, seq, overwrite=True, progress=False)
        shared = FrontEnd.open(seq, base)  # frames and depth once; one odometry per run below
        depths = [shared.depth(shared.frame(t)) for t in range(len(shared))]
        gt = shared.raw.poses
        moving = np.r_[False, np.any(gt[1:] != gt[:-1], axis=(1, 2))]
        runs = [(g, "none", ov) for g, ov in GATES.items()]
        runs += [] if args.no_priors else [("rigid (default)", level, GATES["rigid (default)"])
                                           for level in ("clean", "light", "heavy")]
        for gate_name, prior_name, overrides in runs:
            cfg = load_config(None, overrides)
            prior = (None if prior_name == "none" else gt if prior_name == "clean"
                     else perturb_poses(gt, prior_name, seed=seed)[0])
            fe = FrontEnd(shared.raw, shared.rectifier, cfg)
            for t, d in enumerate(depths):
                fe.step(t, None if prior is None else prior[t], depth=d)
            odo, T = fe.odometry, fe.trajectory("raw").T_w_c
            e = trajectory_errors(T, gt)
            gate_ok = [(r.gate.gate == m) for r, m in zip(odo.results[1:], moving[1:])]
            steps = np.linalg.norm(T[1:, :3, 3] - T[:-1, :3, 3], axis=1)[~moving[1:]]
            rows.append({"seed": seed, "gate": gate_name, "prior": prior_name, **e.as_dict(),
                         "prior_ate_unaligned_mm": None if prior is None else
                         1e3 * trajectory_errors(prior, gt, align=False).ate_rmse_unaligned,
                         "gate_accuracy": float(np.mean(gate_ok)) if odo.use_gate else None,
                         "static_drift_mm": 1e3 * float(steps.sum()), "static_max_step_mm": 1e3 * float(steps.max())})
            print(f"seed {seed} {gate_name} prior {prior_name}: done", file=sys.stderr)
        shared.close()
    print(f"\nodometry on synthetic tool/intermittent scenes, {args.frames} frames, SGBM depth")
    print(f"{'seed':>4} {'gate':<31} {'prior':<6} {'ATE mm':>7} {'unal mm':>8} {'RPE mm':>7} {'gate acc':>8} "
          f"{'static drift mm':>15} {'prior alone mm':>14}")
    for r in rows:
        acc = "-" if r["gate_accuracy"] is None else f"{100 * r['gate_accuracy']:.1f} %"
        pa = "-" if r["prior_ate_unaligned_mm"] is None else f"{r['prior_ate_unaligned_mm']:.3f}"
        print(f"{r['seed']:>4} {r['gate']:<31} {r['prior']:<6} {r['ate_rmse_mm']:7.3f} "
              f"{r['ate_rmse_unaligned_mm']:8.3f} "
              f"{r['rpe_trans_rmse_mm']:7.3f} {acc:>8} {r['static_drift_mm']:15.4f} {pa:>14}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_odometry.json").write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1))
    print(f"\nwrote {out / 'bench_odometry.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
