"""``t2m export WS``: re-export the map of a run from its checkpoint (PLY, mesh, point cloud, COLMAP)."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

from t2m.cli.common import inside, locked_workspace, require_workspace, workspace_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``export`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "export",
        help="re-export a run's map from WS/checkpoint: 3DGS PLY, mesh, point cloud, COLMAP model",
        description=(
            "Restore the map saved in WS/checkpoint/state.pt (written every run.checkpoint_every frames and at the "
            "end of `t2m run`) and write, into WS or --out: --ply gaussians.ply (standard 3DGS layout), --mesh "
            "mesh.ply (TSDF fusion of the map rendered at every pose of WS/trajectory.tum), --pointcloud "
            "pointcloud.ply + qa.json, --colmap a COLMAP model (colmap/images/NNNNNN.png: the rectified left "
            "frames; colmap/sparse/0: their refined poses and the Gaussian centres) for other 3DGS trainers. "
            "With no flag: --ply --mesh --pointcloud."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace of `t2m run`")
    p.add_argument("--ply", action="store_true", help="gaussians.ply")
    p.add_argument("--mesh", action="store_true", help="mesh.ply")
    p.add_argument("--pointcloud", action="store_true", help="pointcloud.ply + qa.json")
    p.add_argument("--colmap", action="store_true",
                   help="COLMAP model under colmap/ (sparse/0 .bin, images/, masks/ when the sequence has tool masks)")
    p.add_argument("--colmap-text", action="store_true",
                   help="with --colmap: also the text model (cameras.txt, images.txt, points3D.txt)")
    p.add_argument("--sh-degree", type=int, choices=range(4), default=None, metavar="D",
                   help="gaussians.ply SH degree 0..3 (3: zero f_rest_0..44, as Inria-derived loaders expect; "
                        "default: run.sh_degree)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: WS)")
    p.add_argument("--frame", type=int, default=None, metavar="T",
                   help="only gaussians_TTTTTT.ply: the map as at mapped frame T (Gaussians added up to T, "
                        "deformed as then)")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the sequence's new place, when it moved since the run (also $T2M_DATA)")
    return p


def run(args: argparse.Namespace) -> int:
    """Parse, call :func:`t2m.stages.export_workspace`, print; T2MErrors propagate to ``t2m.cli.main``."""
    ws = require_workspace(Path(args.ws), f"t2m run DATA --out {args.ws}")
    cfg = workspace_config(args, ws)
    if args.sh_degree is not None:
        cfg.run.sh_degree = args.sh_degree
    out = Path(args.out) if args.out else ws
    with locked_workspace(ws) if inside(out, ws) else contextlib.nullcontext():
        return _export(args, cfg, ws, out)


def _export(args: argparse.Namespace, cfg: Any, ws: Path, out: Path) -> int:
    from t2m.stages import export_workspace

    if args.frame is not None:
        if args.mesh or args.pointcloud or args.colmap:
            from t2m.errors import InputError

            raise InputError("--frame: writes only the PLY of that frame; drop --mesh / --pointcloud / --colmap")
        done = export_workspace(ws, cfg, out, frame=args.frame)
        print(f"t2m export: map as at frame {done['frame']} -> {done['path']} ({done['gaussians']} Gaussians)")
        return 0
    want_any = args.ply or args.mesh or args.pointcloud or args.colmap
    ply, mesh, pc = (args.ply, args.mesh, args.pointcloud) if want_any else (True, True, True)
    done = export_workspace(ws, cfg, out, ply=ply, mesh=mesh, pointcloud=pc, colmap=args.colmap,
                            colmap_text=args.colmap_text, data=args.data)
    parts = []
    if "gaussians" in done:
        parts.append(f"gaussians.ply ({done['gaussians']} Gaussians)")
    if "mesh" in done:
        parts.append(f"mesh.ply ({done['mesh'].get('vertices', 0)} vertices)")
    if "pointcloud" in done:
        parts.append(f"pointcloud.ply + qa.json ({done['pointcloud'].get('points_out', 0)} points)")
    if "colmap" in done:
        c = done["colmap"]
        parts.append(f"colmap/ ({c['images']} images, {c['masks']} masks, {c['points']} points)")
    parts = ", ".join(parts)
    print(f"t2m export: map after frame {done['last_frame']} -> {out}: {parts}")
    return 0
