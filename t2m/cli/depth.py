"""``t2m depth WS``: metric depth of every rectified frame (SGBM, or precomputed maps) into ``WS/depth/``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import locked_workspace, require_workspace, show_progress, workspace_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``depth`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "depth",
        help="metric depth maps of a rectified workspace (writes WS/depth/NNNNNN.npy)",
        description=(
            "Estimate the depth of every frame of the sequence recorded by `t2m rectify` (SGBM with a left-right "
            "check and the WLS filter; `depth` section of the configuration), or import precomputed maps with "
            "--precomputed DIR (NNNNNN.npy in metres or 16-bit NNNNNN.png in millimetres, rectified left camera, "
            "processed size). Writes WS/depth/NNNNNN.npy (float32 m, 0 = invalid) and prints a coverage summary. "
            "The configuration is WS/config.yaml unless --config is given; --set applies on top."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace folder written by `t2m rectify`")
    p.add_argument("--precomputed", default=None, metavar="DIR", help="folder of precomputed depth maps")
    return p


def run(args: argparse.Namespace) -> int:
    """Parse, call :func:`t2m.stages.depth_workspace`, print; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.stages import depth_workspace

    root = Path(args.ws)
    require_workspace(root, f"t2m rectify DATA --out {root}")
    cfg = workspace_config(args, root)
    with locked_workspace(root):
        r = depth_workspace(root, cfg, precomputed=args.precomputed, progress=show_progress(cfg, args))
    coverage, empty, seconds = r["coverage"], r["empty"], r["seconds"]
    cov = np.asarray(coverage)
    kind = (
        f"precomputed maps from {args.precomputed}"
        if args.precomputed
        else f"SGBM ({cfg.depth.mode}, lr_check={cfg.depth.lr_check}, wls={cfg.depth.wls})"
    )
    print(
        f"t2m depth: {len(cov)} frames, {kind}, "
        f"range {r['min_depth'] * 100:.3g}-{r['max_depth'] * 100:.3g} cm\n"
        f"t2m depth: coverage of usable (tissue) pixels: median {100 * np.median(cov):.1f} %, "
        f"min {100 * cov.min():.1f} %; {len(empty)} frame(s) with no valid depth"
        f"{' (' + ', '.join(map(str, empty[:10])) + (', ...' if len(empty) > 10 else '') + ')' if empty else ''}; "
        f"{1e3 * float(np.median(seconds)):.1f} ms/frame\n"
        f"t2m depth: wrote {root / 'depth'}/NNNNNN.npy"
    )
    return 0
