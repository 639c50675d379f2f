"""``t2m export WS``: re-export the map of a run from its checkpoint (PLY, mesh, point cloud, COLMAP)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import require_workspace, workspace_config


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
    p.add_argument("--colmap", action="store_true", help="COLMAP model under colmap/")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: WS)")
    return p


def run(args: argparse.Namespace) -> int:
    """Export; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.errors import InputError
    from t2m.frontend.rectify import open_rectified
    from t2m.imageops import sh_to_rgb, to_uint8
    from t2m.io.colmap import write_colmap_model
    from t2m.io.trajectory import read_tum
    from t2m.io.workspace import Workspace, atomic_write_image
    from t2m.mapping.mapper import Mapper
    from t2m.pipeline import export_map, load_checkpoint

    ws = require_workspace(Path(args.ws), f"t2m run DATA --out {args.ws}")
    cfg = workspace_config(args, ws)
    out = Workspace(args.out if args.out else ws)
    state = load_checkpoint(ws)
    m = state["mapper"]
    mapper = Mapper(np.asarray(m["K"]), int(m["width"]), int(m["height"]), cfg)
    mapper.load_state_dict(m)
    if not (ws / "trajectory.tum").is_file():
        raise InputError(f"{ws / 'trajectory.tum'}: not found (written by `t2m run`)")
    ts, T_raw = read_tum(ws / "trajectory.tum")
    frames = np.rint(ts).astype(int)
    # only the poses the checkpointed map has seen
    keep = frames <= int(state["last_frame"])
    frames, T_raw = frames[keep], T_raw[keep]
    with open_rectified(ws) as source:
        T_rect_raw = source.rectifier.T_rect_raw
        T_rect = [T @ np.linalg.inv(T_rect_raw) for T in T_raw]
        want_any = args.ply or args.mesh or args.pointcloud or args.colmap
        ply, mesh, pc = (args.ply, args.mesh, args.pointcloud) if want_any else (True, True, True)
        done = export_map(mapper, out.root, T_rect, cfg, ply=ply, mesh=mesh, pointcloud=pc)
        if args.colmap:
            names = []
            for f in frames:
                name = f"{f:06d}.png"
                left = source.frame(int(f)).left
                atomic_write_image(out.path("colmap", "images", name), to_uint8(left, "half_even"))
                names.append(name)
            g = mapper.gaussian_arrays()
            write_colmap_model(out.path("colmap", "sparse", "0"), mapper.K, mapper.width, mapper.height,
                               np.stack(T_rect), names, g["means"].astype(np.float64),
                               np.clip(sh_to_rgb(g["f_dc"]), 0, 1))
            done["colmap"] = {"images": len(names), "points": int(len(g["means"]))}
    parts = []
    if "gaussians" in done:
        parts.append(f"gaussians.ply ({done['gaussians']} Gaussians)")
    if "mesh" in done:
        parts.append(f"mesh.ply ({done['mesh'].get('vertices', 0)} vertices)")
    if "pointcloud" in done:
        parts.append(f"pointcloud.ply + qa.json ({done['pointcloud'].get('points_out', 0)} points)")
    if "colmap" in done:
        parts.append(f"colmap/ ({done['colmap']['images']} images, {done['colmap']['points']} points)")
    parts = ", ".join(parts)
    print(f"t2m export: map after frame {state['last_frame']} -> {out.root}: {parts}")
    return 0
