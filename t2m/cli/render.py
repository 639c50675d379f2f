"""``t2m render WS``: the map of a run as it was at any mapped frame (colour, depth, an mp4 beside the inputs)."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

from t2m.cli.common import inside, locked_workspace, require_workspace, show_progress, workspace_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``render`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "render",
        help="render a run's map as deformed at mapped frames: colour, depth, an mp4 beside the inputs",
        description=(
            "Restore the map of WS/checkpoint/state.pt and render it at mapped frames as it was then: the "
            "Gaussians added up to frame T, deformed with the anchor state recorded after T (mapping."
            "record_deformation), at T's refined pose of WS/trajectory.tum or at --pose. Writes OUT/NNNNNN.png "
            "(colour) and OUT/depth/NNNNNN.npy (float32 m, 0 = empty) per frame (OUT default WS/render; `t2m eval` "
            "reads its depth); --video a .webm (VP9) or .mp4 with the rectified input on the left and the render on "
            "the right. Without --frame "
            "every mapped frame. See docs/exports.md."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace of `t2m run`")
    p.add_argument("--frame", type=int, action="append", default=None, metavar="T",
                   help="a mapped frame to render (repeatable; default: all)")
    p.add_argument("--pose", default=None, metavar="FILE",
                   help="render at this raw-left-camera pose instead (TUM / KITTI file; the pose stamped T, "
                        "or its only pose)")
    p.add_argument("--video", nargs="?", const="", default=None, metavar="FILE.webm|FILE.mp4",
                   help="also write a video of input | render: .webm is VP9 (browsers play it), .mp4 is mp4v "
                        "(default OUT/video.mp4)")
    p.add_argument("--depth-png", action="store_true",
                   help="also OUT/depth/NNNNNN.png: the rendered depth as 16-bit, 1 count = 1 mm, 0 = nothing rendered")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default WS/render)")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the sequence's new place, when it moved since the run (also $T2M_DATA; --video reads it)")
    return p


def run(args: argparse.Namespace) -> int:
    """Parse, call :func:`t2m.stages.render_workspace`, print; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.stages import render_workspace

    ws = require_workspace(Path(args.ws), f"t2m run DATA --out {args.ws}")
    cfg = workspace_config(args, ws)
    out = Path(args.out) if args.out else ws / "render"
    video = None if args.video is None else (Path(args.video) if args.video else out / "video.mp4")
    if video is not None:
        from t2m.io.workspace import check_output_file

        check_output_file(video, "--video")  # before the frames are rendered, not after
    with locked_workspace(ws) if inside(out, ws) else contextlib.nullcontext():
        done = render_workspace(ws, cfg, frames=args.frame, pose=args.pose, out=out, video=video, data=args.data,
                                progress=show_progress(cfg, args), depth_png=args.depth_png)
    n = len(done["frames"])
    first, last = (done["frames"][0], done["frames"][-1]) if n else ("-", "-")
    print(f"t2m render: {n} frames ({first}..{last}) -> {done['out']} (NNNNNN.png, depth/NNNNNN.npy"
          + (", depth/NNNNNN.png" if args.depth_png else "") + ")"
          + (f", {done['video']}" if done["video"] else ""))
    return 0
