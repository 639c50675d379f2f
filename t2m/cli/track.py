"""``t2m track WS``: sliding-window point tracks of the rectified left view into ``WS/tracks.npz``."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import require_workspace, show_progress, workspace_config

log = logging.getLogger(__name__)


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
    """Track and write the tracks; T2MErrors propagate to ``t2m.cli.main``."""
    from tqdm import tqdm

    from t2m.frontend.odometry import lift_pixels
    from t2m.io.rectification import open_rectified
    from t2m.frontend.tracking import LKTracker, TrackLog
    from t2m.io.tracks import write_tracks
    from t2m.io.workspace import Workspace

    root = require_workspace(Path(args.ws), f"t2m rectify DATA --out {args.ws}")
    cfg = workspace_config(args, root)
    ws = Workspace(root)
    tracker = LKTracker(cfg.tracking)
    recorder = TrackLog()
    frames, lifted, n_pairs = [], 0, []
    with open_rectified(ws) as source:
        for frame in tqdm(source, total=len(source), desc="track", unit="frame", disable=not show_progress(cfg, args)):
            corr = tracker.step(frame.index, frame.left, frame.mask)
            n_pairs.append(len(corr))
            ids, uv, conf = tracker.live()
            depth_file = ws.root / "depth" / f"{frame.index:06d}.npy"
            P = None
            if depth_file.is_file():
                P = lift_pixels(uv, np.load(depth_file), source.K, cfg.align)
                lifted += 1
            recorder.add(frame.index, ids, uv, conf, P)
            frames.append(frame.index)
        K = source.K
    write_tracks(ws.path("tracks.npz"), recorder.arrays(), K)
    pairs = np.asarray(n_pairs[1:] or [0])
    print(f"t2m track: {len(frames)} frames, median {int(np.median(pairs))} correspondences per frame "
          f"(min {int(pairs.min())}); {'lifted with WS/depth' if lifted else 'not lifted (no WS/depth: run `t2m depth WS`)'}")
    print(f"t2m track: wrote {ws.root / 'tracks.npz'}")
    return 0
