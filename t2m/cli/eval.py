"""``t2m eval WS --gt DATA``: ATE / RPE against ground truth and PSNR / SSIM of the renders, into WS/metrics.json."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from t2m.cli.common import require_workspace, workspace_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``eval`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "eval",
        help="ATE / RPE and masked PSNR / SSIM of a workspace (merged into WS/metrics.json)",
        description=(
            "Evaluate WS/trajectory.tum (or WS/odometry.tum) against ground truth: ATE RMSE with SE(3) Umeyama "
            "alignment, without alignment and with the first poses aligned, RPE translation and rotation at "
            "--delta frames (as evo computes them); and, when WS/renders/ exists, PSNR and SSIM over tissue "
            "pixels of each render against the rectified left frame; and, when WS/renders/depth/ exists, RMSE, "
            "abs-rel and delta < 1.25 of the rendered depth over tissue against the sequence's gt/depth/ (else "
            "WS/depth/). Prints a table and merges the figures into WS/metrics.json under \"eval\". "
            "See docs/evaluation.md."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace (from `t2m run` or `t2m odometry`)")
    p.add_argument("--gt", required=True, metavar="DATA",
                   help="sequence folder with groundtruth.txt, or a TUM / KITTI trajectory file")
    p.add_argument("--delta", type=int, default=1, help="RPE frame offset (default 1)")
    p.add_argument("--max-diff", type=float, default=0.01,
                   help="timestamp association tolerance (default 0.01, as evo; timestamps are frame indices)")
    p.add_argument("--no-images", action="store_true", help="skip PSNR / SSIM")
    p.add_argument("--no-depth", action="store_true", help="skip the rendered-depth metrics")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the sequence's new place, when it moved since the run (also $T2M_DATA)")
    return p


def run(args: argparse.Namespace) -> int:
    """Evaluate, print the table, merge into metrics.json; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.errors import InputError
    from t2m.eval.evaluate import evaluate_workspace, format_table
    from t2m.io.metrics import merge_metrics

    if args.delta < 1:
        raise InputError(f"--delta {args.delta}: must be >= 1")
    ws = require_workspace(Path(args.ws), f"t2m run DATA --out {args.ws}")
    workspace_config(args, ws)  # --config / --set (or WS/config.yaml) must load and validate
    report = evaluate_workspace(ws, args.gt, delta=args.delta, max_diff=args.max_diff, images=not args.no_images,
                                depth=not args.no_depth, data=args.data)
    path = merge_metrics(ws, "eval", report)
    print(format_table(report))
    print(f"t2m eval: wrote {path} (key \"eval\")")
    return 0
