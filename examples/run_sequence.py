"""Run t2m on a stereo sequence from Python and read the results back.

    python examples/run_sequence.py                       # a small synthetic scene, written first
    python examples/run_sequence.py --data SEQ --out WS   # your own sequence (StereoMIS, left/ + right/)

The same as ``t2m run DATA --out WS``: the online loop (front end -> mapper -> refined pose back
into the pose graph), then the trajectory, the per-frame figures and the exports.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from t2m.config import DEFAULT_CONFIG, load_config
from t2m.io.metrics import read_frame_records
from t2m.io.trajectory import load_trajectory
from t2m.pipeline import Pipeline
from t2m.synthetic import write_sequence


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="a sequence folder (default: write a synthetic one)")
    ap.add_argument("--out", default="example_out/run")
    ap.add_argument("--frames", type=int, default=12, help="frames of the synthetic scene")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="SECTION.KEY=VALUE")
    args = ap.parse_args(argv)

    out = Path(args.out)
    cfg = load_config(DEFAULT_CONFIG.parent / "synthetic.yaml", args.overrides)
    data = Path(args.data) if args.data else out / "scene"
    if args.data is None:
        cfg.synth.frames, cfg.synth.width, cfg.synth.height, cfg.synth.pngs = args.frames, 160, 128, True
        write_sequence(cfg.synth, data, overwrite=True, progress=False)

    summary = Pipeline(data, out / "ws", cfg, overwrite=True).run()
    trajectory = load_trajectory(out / "ws" / "trajectory.tum")  # raw left camera, camera-to-world
    frames = read_frame_records(out / "ws")  # metrics.json's per-frame records, null figures as nan
    print(f"{summary['frames']} frames, mean PSNR {summary['psnr_mean']:.2f} dB, "
          f"{summary['n_gaussians']} Gaussians, gate open on {summary['gate_open']}")
    print(f"camera travelled {1e3 * abs(trajectory.T_w_c[-1, :3, 3] - trajectory.T_w_c[0, :3, 3]).sum():.1f} mm "
          f"(L1) over frames {trajectory.frames[0]}..{trajectory.frames[-1]}")
    for f in frames[:3]:
        print(f"  frame {f['frame']}: {f['status']}, PSNR {f['psnr']:.2f} dB, {f['n_gaussians']} Gaussians")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
