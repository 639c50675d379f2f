"""``t2m export WS``: re-export the map of a run from its checkpoint (PLY, mesh, point cloud, COLMAP)."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

from t2m.cli.common import inside, locked_workspace, require_workspace, show_progress, workspace_config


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
            "frames; colmap/sparse/0: their refined poses and the Gaussian centres) for other 3DGS trainers; "
            "per frame: --endonerf DIR (EndoNeRF / Deform3DGS layout), --nerfstudio DIR (transforms.json), "
            "--depth-png, --pointclouds; --frame T (repeatable) or --frames A:B[:STEP]: gaussians_NNNNNN.ply as at "
            "those frames. With no flag: --ply --mesh --pointcloud. See docs/exports.md."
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
    p.add_argument("--frame", type=int, action="append", default=None, metavar="T",
                   help="only gaussians_TTTTTT.ply: the map as at mapped frame T (Gaussians added up to T, "
                        "deformed as then); repeatable: one PLY per frame")
    p.add_argument("--frames", default=None, metavar="A:B[:STEP]",
                   help="a gaussians_NNNNNN.ply sequence (4D viewers): the mapped frames A, A+STEP, ... below B")
    g = p.add_argument_group("per-frame exports (docs/exports.md)")
    g.add_argument("--endonerf", default=None, metavar="DIR",
                   help="an EndoNeRF folder (images/, depth/, masks/, poses_bounds.npy) for EndoNeRF, Deform3DGS, "
                        "EndoGaussian, ...")
    g.add_argument("--nerfstudio", default=None, metavar="DIR",
                   help="a nerfstudio data folder (transforms.json, images/, depth/, masks/)")
    g.add_argument("--depth-png", action="store_true",
                   help="OUT/depth_png/NNNNNN.png: the depth of each frame, 16-bit, 1 count = 1 mm, 0 = none")
    g.add_argument("--pointclouds", action="store_true",
                   help="OUT/pointclouds/NNNNNN.ply: each frame's depth on tissue as a coloured point cloud, world "
                        "frame, metres")
    g.add_argument("--depth-source", choices=("stereo", "render"), default="stereo",
                   help="the depth of these exports: stereo (WS/depth, the front end's) or render (the map at "
                        "each frame); default stereo")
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

    progress = show_progress(cfg, args)
    if args.frame is not None or args.frames is not None:
        return _gaussian_sequence(args, ws, cfg, out, progress)
    per_frame = args.endonerf or args.nerfstudio or args.depth_png or args.pointclouds
    if per_frame:
        _per_frame(args, ws, cfg, out, progress)
        if not (args.ply or args.mesh or args.pointcloud or args.colmap):
            return 0
    want_any = args.ply or args.mesh or args.pointcloud or args.colmap
    ply, mesh, pc = (args.ply, args.mesh, args.pointcloud) if want_any else (True, True, True)
    done = export_workspace(ws, cfg, out, ply=ply, mesh=mesh, pointcloud=pc, colmap=args.colmap,
                            colmap_text=args.colmap_text, data=args.data, progress=progress)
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


def _gaussian_sequence(args: argparse.Namespace, ws: Path, cfg: Any, out: Path, progress: bool) -> int:
    """``--frame T`` (repeatable) / ``--frames A:B[:STEP]``: gaussians_NNNNNN.ply per frame."""
    from t2m.errors import InputError
    from t2m.exports import export_gaussian_sequence, parse_frames

    if args.mesh or args.pointcloud or args.colmap or args.endonerf or args.nerfstudio or args.depth_png \
            or args.pointclouds:
        raise InputError("--frame / --frames: write only the PLYs of those frames; export the rest in another call")
    if args.frame is not None and args.frames is not None:
        raise InputError("--frame and --frames: pass one (single frames, or a range)")
    frames = parse_frames(args.frames) if args.frames is not None else list(dict.fromkeys(args.frame))
    done = export_gaussian_sequence(ws, cfg, out, frames, progress=progress)
    n = len(done["frames"])
    if n == 1:
        print(f"t2m export: map as at frame {done['frames'][0]} -> {done['paths'][0]} ({done['gaussians'][0]} "
              "Gaussians)")
    else:
        print(f"t2m export: {n} frames ({done['frames'][0]}..{done['frames'][-1]}) -> {out}/gaussians_NNNNNN.ply "
              f"({min(done['gaussians'])}..{max(done['gaussians'])} Gaussians)")
    return 0


def _per_frame(args: argparse.Namespace, ws: Path, cfg: Any, out: Path, progress: bool) -> None:
    """--endonerf / --nerfstudio / --depth-png / --pointclouds, and their report line."""
    from t2m.exports import export_frames

    done = export_frames(ws, cfg, out, endonerf=args.endonerf, nerfstudio=args.nerfstudio,
                         depth_png=args.depth_png, pointclouds=args.pointclouds, depth_source=args.depth_source,
                         data=args.data, progress=progress)
    parts = [f"{k} {done[k]}" for k in ("endonerf", "nerfstudio", "depth_png", "pointclouds") if k in done]
    print(f"t2m export: {done['frames']} frames, {done['depth_source']} depth: " + ", ".join(parts))
