"""``t2m rectify DATA --out WS``: build the rectification of a sequence and record it in the workspace."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from t2m.cli.common import check_sequence, locked_workspace, parse_size
from t2m.config import load_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``rectify`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "rectify",
        help="stereo rectification of a sequence (writes WS/rectification.json)",
        description=(
            "Compute the stereo rectification of a sequence (cv2.stereoRectify; maps are rebuilt from the record "
            "by later stages), optionally at another size (--size 640x512 for StereoMIS), and write "
            "WS/rectification.json and WS/config.yaml. Prints the rectified focal length, baseline, f*B and a "
            "vertical-offset check of SIFT matches on the first rectified frame. See docs/frontend-stereo.md."
        ),
    )
    p.add_argument("data", metavar="DATA", help="sequence folder (or a stacked stereo video)")
    p.add_argument("--out", required=True, metavar="WS", help="workspace folder (created)")
    p.add_argument("--size", default=None, metavar="WxH", help="processing size, e.g. 640x512 (default: native)")
    p.add_argument("--alpha", type=float, default=None, help="free scaling 0..1 (rectify.alpha; 0 = only valid pixels)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the outputs of an earlier run in WS (without it a workspace holding any is refused)")
    return p


def run(args: argparse.Namespace) -> int:
    """Parse, call :func:`t2m.stages.rectify_sequence`, print; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.stages import rectify_sequence

    cfg = load_config(getattr(args, "config", None), getattr(args, "overrides", []) or [])
    if args.alpha is not None:
        cfg.rectify.alpha = float(args.alpha)
        cfg.validate()
    size = parse_size(args.size) if args.size is not None else None
    inputs = {"DATA": args.data, "--config": args.config}
    check_sequence(args.data, cfg, size)  # before --overwrite removes anything
    with locked_workspace(args.out, fresh=True, overwrite=args.overwrite, inputs=inputs):
        s = rectify_sequence(args.data, args.out, cfg, size=size)
    offset = s["offset"]
    check = (
        f"vertical offset of {offset['matches']} SIFT matches on frame 0: median {offset['median_px']:.3f} px, "
        f"90th percentile {offset['p90_px']:.3f} px"
        if offset["median_px"] is not None
        else f"vertical offset: too few SIFT matches on frame 0 ({offset['matches']}) to check"
    )
    print(
        f"t2m rectify: {s['frames']} frames {s['width']}x{s['height']}"
        f"{' (identity: already rectified)' if s['identity'] else ''}; "
        f"rectified fx {s['fx']:.2f} px, cx {s['cx']:.2f}, cy {s['cy']:.2f}, baseline {s['baseline_mm']:.3f} mm, "
        f"fB {s['fB_px_m']:.4f} px*m, valid area {100 * s['valid_fraction']:.1f} %\n"
        f"t2m rectify: {check}\n"
        f"t2m rectify: wrote {s['record']} and {Path(args.out) / 'config.yaml'}"
    )
    return 0
