"""Inspect the pose graph of a run: which factor tied each frame to the previous one, and how hard.

    python examples/inspect_pose_graph.py WS

Reads WS/posegraph.g2o (written by ``t2m run`` / ``t2m odometry``; it also loads in g2o and
GTSAM's ``readG2o``) and WS/gate.csv, and prints per frame the factor kind (``odometry``:
odometry from the aligned tracks; ``static``: the camera rested, the pose is frozen;
``refined`` priors: the mapper's pose refinement fed back), its translation and rotation, and the
motion gate's sigma_theta. ``t2m graph WS`` is the full report with residuals and a plot.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np

from t2m.io.gate import read_gate_csv
from t2m.io.g2o import read_g2o
from t2m.geometry.se3 import so3_log


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ws", help="workspace of `t2m run` or `t2m odometry`")
    args = ap.parse_args(argv)

    ws = Path(args.ws)
    graph = read_g2o(ws / "posegraph.g2o")
    gate = {f: (s, g) for f, s, g in read_gate_csv(ws / "gate.csv")}
    print(f"{'frame':>5} {'factor':<8} {'move mm':>8} {'turn deg':>8} {'sigma_theta':>11} {'gate':>4}")
    for kind, i, j, T_i_j, info, kernel in graph.edges:
        s, g = gate.get(j, (float("nan"), -1))
        print(f"{j:>5} {kind:<8} {1e3 * np.linalg.norm(T_i_j[:3, 3]):8.3f} "
              f"{np.degrees(np.linalg.norm(so3_log(T_i_j[:3, :3]))):8.4f} {s:11.3f} {g:>4}")
    kinds = Counter(kind for kind, *_ in graph.edges) + Counter(kind for kind, *_ in graph.priors)
    print(f"\n{len(graph.poses)} poses; factors: " + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())))
    first, last = min(graph.poses), max(graph.poses)
    print(f"camera moved {1e3 * np.linalg.norm(graph.poses[last][:3, 3] - graph.poses[first][:3, 3]):.2f} mm "
          f"from frame {first} to {last} (rectified left camera)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
