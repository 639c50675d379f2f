"""``t2m eval WS --gt DATA``: ATE / RPE against ground truth and PSNR / SSIM of the renders, into WS/metrics.json."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from t2m.cli.common import require_workspace, show_progress, workspace_config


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
    p.add_argument("--gt", default=None, metavar="DATA",
                   help="sequence folder with groundtruth.txt, a TUM / KITTI trajectory file, or a SCARED "
                        "frame_data folder (camera-pose, mm); needed unless --gt-depth is given")
    p.add_argument("--gt-depth", default=None, metavar="DIR",
                   help="ground-truth depth of the raw left camera, one file per frame named by its index: 16-bit "
                        "PNG (mm), .npy (m) or SCARED scene_points / depth_map TIFF (X, Y, Z in mm)")
    p.add_argument("--depth-unit", choices=("mm", "m"), default=None,
                   help="unit of --gt-depth values (default: mm for PNG / TIFF, m for .npy)")
    p.add_argument("--depth-scale", type=float, default=1.0, metavar="S",
                   help="--gt-depth value x S = depth in --depth-unit (e.g. C3VD's 16-bit 0..100 mm: 100/65535)")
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
    if args.gt is None and args.gt_depth is None:
        raise InputError("--gt or --gt-depth: give the ground truth to compare with")
    ws = require_workspace(Path(args.ws), f"t2m run DATA --out {args.ws}")
    cfg = workspace_config(args, ws)  # --config / --set (or WS/config.yaml) must load and validate
    gt_depth = None
    if args.gt_depth is not None:
        from t2m.io.groundtruth import GTDepthFolder

        gt_depth = GTDepthFolder(args.gt_depth, unit=args.depth_unit, scale=args.depth_scale)
    elif args.depth_unit is not None or args.depth_scale != 1.0:
        raise InputError("--depth-unit / --depth-scale: only with --gt-depth")
    report = evaluate_workspace(ws, args.gt, delta=args.delta, max_diff=args.max_diff, images=not args.no_images,
                                depth=not args.no_depth, data=args.data, gt_depth=gt_depth,
                                progress=show_progress(cfg, args))
    path = merge_metrics(ws, "eval", report)
    print(format_table(report))
    from t2m.eval.summary import workspace_summary_figure
    from t2m.io.figures import save_figure

    save_figure(ws / "summary.png", workspace_summary_figure(ws, report))
    print(f"t2m eval: wrote {path} (key \"eval\") and {ws / 'summary.png'}")
    return 0
