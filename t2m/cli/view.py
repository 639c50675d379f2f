"""``t2m view WS``: a local web viewer of a run's deformable map, its trajectory and gate (viser; t2m[viz])."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from t2m.errors import InputError


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``view`` on the ``t2m`` sub-command parser and return its parser."""
    from t2m.viz.viewer import DEFAULT_HOST, DEFAULT_PORT

    p = subparsers.add_parser(
        "view",
        help="local web viewer: the map as Gaussians at any frame, frustums coloured by the gate, GT (t2m[viz])",
        description=(
            "Serve a web page (viser) that shows the run's map as Gaussian splats as it was at frame T (a time "
            "slider over the mapped frames: the per-frame deformation history of WS/checkpoint/state.pt that "
            "`t2m render --frame` uses), the trajectory with one frustum per frame coloured by the motion gate "
            "(green open, grey closed, red held), the ground truth when the sequence has one, optionally the mesh "
            "and the point cloud, and the input frame and the render of T side by side. It follows a workspace "
            "that a run is still writing. Listens on 127.0.0.1 only by default; from another machine use "
            "`ssh -L PORT:localhost:PORT HOST` (docs/viewer.md). Ctrl-C stops it."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace of `t2m run` (it may still be being written)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT}; the next "
                                                                   "free one when it is busy)")
    p.add_argument("--host", default=DEFAULT_HOST,
                   help=f"interface to listen on (default {DEFAULT_HOST}: this machine only; 0.0.0.0: every "
                        "interface, anyone who can reach the machine sees the data)")
    p.add_argument("--poll", type=float, default=2.0, metavar="S", help="seconds between two looks at WS (default 2)")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the sequence's new place, when it moved since the run (also $T2M_DATA)")
    return p


def run(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C / SIGTERM; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.viz.viewer import MapViewer

    ws = Path(args.ws)
    if ws.exists() and not ws.is_dir():
        raise InputError(f"{ws}: is not a folder (expected the workspace of `t2m run`)")
    if not ws.exists():
        raise InputError(f"{ws}: workspace not found: run `t2m run DATA --out {ws}` first (or `t2m run ... --view`)")
    if not 0 < args.port < 65536:
        raise InputError(f"--port {args.port}: expected 1..65535")
    if not args.poll > 0:
        raise InputError(f"--poll {args.poll}: expected a positive number of seconds")
    viewer = MapViewer(ws, host=args.host, port=args.port, data=args.data, poll_s=args.poll)
    try:
        print(f"t2m view: {viewer.url}  (workspace {ws}; Ctrl-C stops)", flush=True)
        if args.host in ("127.0.0.1", "localhost", "::1"):
            print(f"t2m view: from another machine: ssh -L {viewer.server.get_port()}:localhost:"
                  f"{viewer.server.get_port()} THIS_HOST, then open {viewer.url}", flush=True)
        print(viewer.view.status(), flush=True)
        viewer.serve()
    finally:
        viewer.close()
    return 0
