"""Re-export the map of a finished run: a surface mesh (and the 3DGS PLY) from its checkpoint.

    python examples/export_mesh.py WS [--out DIR]

The same as ``t2m export WS --mesh --ply``: the map saved in WS/checkpoint/ is restored,
rendered at every refined pose of WS/trajectory.tum and fused into a TSDF mesh.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import open3d as o3d

from t2m.config import load_config
from t2m.stages import export_workspace


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ws", help="workspace of `t2m run` (or of examples/run_sequence.py)")
    ap.add_argument("--out", default=None, help="output folder (default: WS)")
    args = ap.parse_args(argv)

    ws = Path(args.ws)
    cfg = load_config(ws / "config.yaml")  # the run's own configuration
    done = export_workspace(ws, cfg, args.out, ply=True, mesh=True, pointcloud=False)
    out = Path(args.out) if args.out else ws
    mesh = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    print(f"map after frame {done['last_frame']}: {done['gaussians']} Gaussians -> {out / 'gaussians.ply'}")
    print(f"mesh: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles, "
          f"watertight={mesh.is_watertight()} -> {out / 'mesh.ply'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
