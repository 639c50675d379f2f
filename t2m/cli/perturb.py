"""``t2m perturb POSES --level light|heavy --seed S --out FILE``: a reproducible noisy pose prior."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from t2m.cli.common import check_out_file, stage_config
from t2m.errors import InputError
from t2m.options import NoiseLevel, NoiseModel, choices


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``perturb`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "perturb",
        help="add the paper's per-frame pose noise to a trajectory (noisy prior for `t2m run --prior`)",
        description=(
            "Perturb a TUM trajectory (or StereoMIS groundtruth.txt, or KITTI) as in the paper's robustness "
            "experiment: light (sigma_t 0.6 mm, sigma_r 0.6 deg) or heavy (6 mm, 0.6 deg), per frame, first frame "
            "clean. The default model is the public Track2Map code's: i.i.d. uniform per-axis translation in "
            "+-2 sigma_t and a rotation of uniform angle in +-1.8 sigma_r about a random axis, left-multiplied; "
            "sigma is a range scale there, not a standard deviation. --model gaussian uses N(0, sigma^2) per axis "
            "instead. Stationary frames repeat the previous noisy pose, pure rotations keep its translation. "
            "The same input and seed give the same file. See docs/evaluation.md."
        ),
    )
    p.add_argument("poses", metavar="POSES", help="clean camera-to-world poses (TUM, StereoMIS groundtruth.txt, KITTI)")
    p.add_argument("--level", choices=choices(NoiseLevel), default="light", help="noise level (default light)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--model", choices=choices(NoiseModel), default="uniform",
                   help="noise distribution (default uniform, as the public Track2Map code)")
    p.add_argument("--sigma-t-mm", type=float, default=None, metavar="MM", help="override the level's sigma_t, mm")
    p.add_argument("--sigma-r-deg", type=float, default=None, metavar="DEG",
                   help="override the level's sigma_r, degrees")
    p.add_argument("--out", required=True, metavar="FILE", help="noisy TUM trajectory to write")
    return p


def run(args: argparse.Namespace) -> int:
    """Read, perturb, write TUM, print a one-line summary; T2MErrors propagate to ``t2m.cli.main``."""
    import numpy as np

    from t2m.eval.noise import noise_spec, perturb_poses
    from t2m.io.trajectory import read_trajectory, write_tum

    stage_config(args)  # --config / --set must load and validate (no section is read here)
    src, out = Path(args.poses), Path(args.out)
    if out.exists() and src.exists() and out.resolve() == src.resolve():
        raise InputError(f"--out {out}: is the input file; write the noisy poses elsewhere")
    if out.exists() and out.is_dir():
        raise InputError(f"--out {out}: is a folder, expected a file name")
    check_out_file(out)
    spec = noise_spec(args.level, args.model,
                      sigma_t=None if args.sigma_t_mm is None else args.sigma_t_mm * 1e-3,
                      sigma_r_deg=args.sigma_r_deg)
    stamps, T_w_c = read_trajectory(src)
    noisy, info = perturb_poses(T_w_c, spec, seed=args.seed)
    try:
        write_tum(out, noisy, stamps)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write ({exc.strerror or exc})") from None
    mean_t = 1e3 * float(np.mean(info["trans_err_m"][1:])) if len(noisy) > 1 else 0.0
    mean_r = float(np.mean(info["rot_err_deg"][1:])) if len(noisy) > 1 else 0.0
    print(
        f"t2m perturb: {len(noisy)} poses, {args.level} ({spec.model}, sigma_t {spec.sigma_t * 1e3:g} mm, "
        f"sigma_r {spec.sigma_r_deg:g} deg), seed {args.seed}: mean error {mean_t:.3f} mm, {mean_r:.3f} deg; "
        f"{int(info['stationary'].sum())} stationary frames repeat the previous pose, "
        f"{int(info['pure_rotation'].sum())} pure rotations keep its translation\n"
        f"t2m perturb: wrote {out}"
    )
    return 0
