"""Digest of a ``t2m demo`` run: proves a refactor left the outputs bitwise unchanged.

    python tools/demo_digest.py --out /tmp/demo_a --save before.json        # on the old tree
    python tools/demo_digest.py --out /tmp/demo_b --compare before.json     # on the new tree

Runs ``t2m demo`` (in a subprocess, fixed thread count) and hashes the files a
run leaves: trajectory.tum, odometry.tum, gate.csv, posegraph.g2o, tracks.npz,
gaussians.ply, mesh.ply (up to vertex order, which Open3D's parallel TSDF
extraction does not fix), every render and depth map, and the per-frame PSNR
of metrics.json. ``--compare`` prints each file that differs and exits 1 if any
does. Digests depend on the machine and the thread count (float reduction
order), so compare runs made on the same machine with the same ``--threads``.
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

FILES = ("trajectory.tum", "odometry.tum", "gate.csv", "posegraph.g2o", "tracks.npz", "gaussians.ply")
FOLDERS = ("renders", "depth")


def mesh_digest(path: Path) -> str:
    """sha256 of a mesh independent of its vertex order.

    Open3D's TSDF extraction emits the same vertices in a thread-dependent order, so
    the file's bytes differ between identical runs; vertices (with their colours) are
    sorted, and triangles renumbered and sorted, before hashing.
    """
    import numpy as np
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(path))
    v = np.asarray(mesh.vertices)
    c = np.asarray(mesh.vertex_colors)
    order = np.lexsort(v.T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    tri = rank[np.asarray(mesh.triangles)]
    tri = tri[np.lexsort(tri.T[::-1])]
    h = hashlib.sha256()
    for a in (v[order], c[order] if len(c) else c, tri):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def digest(ws: Path) -> dict[str, str]:
    """sha256 of each output file of a workspace (relative path -> hex)."""
    out = {}
    for name in FILES:
        p = ws / name
        if p.is_file():
            out[name] = hashlib.sha256(p.read_bytes()).hexdigest()
    if (ws / "mesh.ply").is_file():
        out["mesh.ply (vertex order ignored)"] = mesh_digest(ws / "mesh.ply")
    for folder in FOLDERS:
        for p in sorted((ws / folder).glob("*")):
            out[f"{folder}/{p.name}"] = hashlib.sha256(p.read_bytes()).hexdigest()
    metrics = json.loads((ws / "metrics.json").read_text())
    psnr = [f["psnr"] for f in metrics["frames"]]
    out["metrics.json:psnr"] = hashlib.sha256(json.dumps(psnr).encode()).hexdigest()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="demo output folder (overwritten)")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-run", action="store_true", help="hash an existing --out instead of running the demo")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", metavar="JSON")
    g.add_argument("--compare", metavar="JSON")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if not args.no_run:
        env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", OMP_NUM_THREADS=str(args.threads))
        code = ("import sys, torch; torch.set_num_threads(%d); from t2m.cli.main import main; "
                "sys.exit(main(sys.argv[1:]))" % args.threads)
        subprocess.run([sys.executable, "-c", code, "demo", "--out", str(out), "--frames", str(args.frames), "-q"],
                       env=env, check=True, stdout=subprocess.DEVNULL)
    d = digest(out / "ws")
    if args.save:
        Path(args.save).write_text(json.dumps(d, indent=1, sort_keys=True) + "\n")
        print(f"demo_digest: {len(d)} files hashed -> {args.save}")
        return 0
    ref = json.loads(Path(args.compare).read_text())
    bad = sorted(k for k in set(ref) | set(d) if ref.get(k) != d.get(k))
    for k in bad:
        print(f"differs: {k}")
    print(f"demo_digest: {len(d) - len(bad)} of {len(set(ref) | set(d))} files identical"
          + ("" if bad else " (bitwise unchanged)"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
