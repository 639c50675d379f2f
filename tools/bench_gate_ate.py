"""The odometry ATE of each gate mode on the Table 2 suite (issue 12: the new gate must not make it worse).

The sequences and seeds of ``tools/reproduce.py``'s Table 2 (rigid moving, breathing
intermittent, tool intermittent, tool long static; 320×256, 60 frames, seeds 0 and 1
by default), no pose prior. Per sequence the front end (rectify, SGBM depth, LK tracks,
gate, RANSAC + Umeyama, pose graph) runs once per gate variant; the depth maps are
estimated once and reused, so the variants differ only in the gate. Prints the median
[min–max] over seeds of the aligned ATE (mm), the RPE (mm / deg) and the gate's frames
right, static frames opened, moving frames closed; writes JSON. Asserts nothing.

    python tools/bench_gate_ate.py --out bench_out            # -> bench_out/bench_gate_ate.json
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: gate variants: name -> config overrides on top of the default configuration
VARIANTS = {
    "default (rigid + hysteresis + tissue return)": [],
    "rigid + hysteresis, no tissue return": ["gate.return_window=0"],
    "sigma_theta, tau 1.1 magnitude (configs/synthetic.yaml, Table 2 before)": [
        "gate.mode=sigma_theta", "gate.tau=1.1", "gate.weighting=magnitude"],
    "sigma_theta, paper (tau 0.38, uniform)": ["gate.mode=sigma_theta", "gate.tau=0.38", "gate.weighting=uniform"],
}


def run_sequence(seq: Path, overrides: list[str], depths: list[np.ndarray] | None) -> tuple[dict, list]:
    """Front end over ``seq`` under ``overrides``; (errors + gate counts, the depth maps used)."""
    from t2m.chain import FrontEnd
    from t2m.config import load_config
    from t2m.eval.trajectory_metrics import trajectory_errors
    from t2m.synthetic.motion import camera_moving_flags

    cfg = load_config(None, overrides)
    with FrontEnd.open(seq, cfg) as fe:
        steps = [fe.step(t, depth=None if depths is None else depths[t]) for t in range(len(fe))]
        gt = fe.raw.poses
        err = trajectory_errors(fe.trajectory("raw").T_w_c, gt).as_dict()
    opened = np.array([s.result.status == "moving" for s in steps[1:]], bool)
    moving = camera_moving_flags(gt)  # as bench_gate's ground truth: the pose differs from the previous one
    err.update(gate_right=int((opened == moving[1:]).sum()), gate_frames=int(len(opened)),
               static_opened=int((opened & ~moving[1:]).sum()), moving_closed=int((~opened & moving[1:]).sum()))
    return err, [s.depth for s in steps]


def _cell(values: list[float], fmt: str = ".3f") -> str:
    v = np.asarray(values, float)
    m = float(np.median(v))
    return f"{m:{fmt}}" if v.min() == v.max() else f"{m:{fmt}} [{v.min():{fmt}}–{v.max():{fmt}}]"


def main(argv=None) -> int:
    from reproduce import SUITE, _sequence  # the Table 2 sequences, written as the tables write them

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--size", default="320x256")
    p.add_argument("--out", default="bench_out")
    p.add_argument("--json", default=None, help="default: OUT/bench_gate_ate.json")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    size = tuple(int(x) for x in args.size.split("x"))
    out = Path(args.out)
    rows: dict[str, dict[str, list[dict]]] = {}
    t0 = time.perf_counter()
    for name in SUITE:
        for seed in args.seeds:
            seq = _sequence(out, name, seed, args.frames, size)
            depths = None
            for variant, overrides in VARIANTS.items():
                err, depths = run_sequence(seq, overrides, depths)
                rows.setdefault(name, {}).setdefault(variant, []).append({"seed": seed, **err})
                print(f"{name} s{seed} {variant}: ATE {err['ate_rmse_mm']:.3f} mm "
                      f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    print(f"\nodometry without a prior, {args.size}, {args.frames} frames, seeds {args.seeds}: "
          "ATE mm (aligned) / RPE mm / RPE deg; gate frames right, static opened, moving closed")
    for name, variants in rows.items():
        print(f"\n{name}")
        for variant, errs in variants.items():
            gate = ""
            if "gate_right" in errs[0]:
                gate = (f"   gate {sum(e['gate_right'] for e in errs)}/{sum(e['gate_frames'] for e in errs)}, "
                        f"static opened {sum(e['static_opened'] for e in errs)}, "
                        f"moving closed {sum(e['moving_closed'] for e in errs)}")
            print(f"  {variant:<74} {_cell([e['ate_rmse_mm'] for e in errs])} / "
                  f"{_cell([e['rpe_trans_rmse_mm'] for e in errs])} / "
                  f"{_cell([e['rpe_rot_rmse_deg'] for e in errs])}{gate}")
    path = Path(args.json) if args.json else out / "bench_gate_ate.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"args": vars(args), "variants": VARIANTS, "results": rows}, indent=1,
                               default=float))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
