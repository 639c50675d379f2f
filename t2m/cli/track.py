"""``t2m track WS``: sliding-window point tracks of the rectified left view into ``WS/tracks.npz``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import locked_workspace, require_workspace, show_progress, workspace_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``track`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "track",
        help="point tracks of a rectified workspace (writes WS/tracks.npz)",
        description=(
            "Track points through the rectified left view of the sequence recorded by `t2m rectify` with the "
            "sliding-window pyramidal Lucas-Kanade tracker (forward-backward check, grid + corner seeding on "
            "tissue, tool points rejected; `tracking` section of the configuration). When WS/depth/ holds the "
            "depth maps of `t2m depth`, each observation is also lifted to 3D. Writes WS/tracks.npz "
            "(see docs/formats.md)."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace folder written by `t2m rectify`")
    return p


def run(args: argparse.Namespace) -> int:
    """Parse, call :func:`t2m.stages.track_workspace`, print; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.stages import track_workspace

    root = require_workspace(Path(args.ws), f"t2m rectify DATA --out {args.ws}")
    cfg = workspace_config(args, root)
    with locked_workspace(root):
        r = track_workspace(root, cfg, progress=show_progress(cfg, args))
    pairs = np.asarray(r["pairs"][1:] or [0])
    lifted = "lifted with WS/depth" if r["lifted"] else "not lifted (no WS/depth: run `t2m depth WS`)"
    print(f"t2m track: {len(r['frames'])} frames, median {int(np.median(pairs))} correspondences per frame "
          f"(min {int(pairs.min())}); {lifted}")
    print(f"t2m track: wrote {root / 'tracks.npz'}")
    return 0
