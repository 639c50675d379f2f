"""The summary figure of a run (``WS/summary.png``, written by ``t2m run`` and, with the errors, ``t2m eval``).

Four panels: the trajectory seen from above (x-z of the world, the first frame's camera; the ground
truth aligned onto it when there is one), the ATE per frame, the PSNR on tissue and the rendered
depth error per frame, and the motion gate's timeline (open frames shaded, σθ). The figure is
built from arrays here; :func:`t2m.io.figures.save_figure` writes it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["summary_figure", "workspace_summary_figure"]


def summary_figure(frames: np.ndarray, xyz: np.ndarray, gate: list[tuple[int, float, int]] | None = None,
                   psnr: tuple[np.ndarray, np.ndarray] | None = None, xyz_gt: np.ndarray | None = None,
                   ate: tuple[np.ndarray, np.ndarray] | None = None,
                   depth_rmse: tuple[np.ndarray, np.ndarray] | None = None, title: str = "") -> Any:
    """A matplotlib figure of the panels in the module docstring.

    Args:
        frames: (N,) frame indices of ``xyz`` (N, 3) camera positions, metres.
        gate: ``(frame, sigma_theta, gate)`` rows of ``gate.csv``.
        psnr, ate, depth_rmse: (frames, values) per frame: dB, metres, millimetres.
        xyz_gt: (N, 3) ground-truth positions aligned onto ``xyz``'s frame, or None.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    a = ax[0, 0]
    a.plot(1e3 * xyz[:, 0], 1e3 * xyz[:, 2], "-", color="C0", label="t2m")
    if xyz_gt is not None:
        a.plot(1e3 * xyz_gt[:, 0], 1e3 * xyz_gt[:, 2], "--", color="k", label="ground truth")
    a.set_xlabel("x [mm]")
    a.set_ylabel("z [mm]")
    a.set_title("trajectory (top view)")
    a.axis("equal")
    a.legend(loc="best", fontsize=8)
    a = ax[0, 1]
    if ate is not None:
        a.plot(ate[0], 1e3 * np.asarray(ate[1]), color="C3")
        a.set_ylabel("ATE [mm]")
        a.set_title("position error per frame (aligned)")
    else:
        a.text(0.5, 0.5, "no ground truth (t2m eval --gt)", ha="center", va="center", transform=a.transAxes)
        a.set_title("position error per frame")
    a.set_xlabel("frame")
    a = ax[1, 0]
    if psnr is not None:
        a.plot(psnr[0], psnr[1], ".-", color="C2", label="PSNR [dB]")
    a.set_xlabel("frame")
    a.set_ylabel("PSNR on tissue [dB]")
    a.set_title("render quality per frame")
    if depth_rmse is not None:
        b = a.twinx()
        b.plot(depth_rmse[0], depth_rmse[1], ".-", color="C1")
        b.set_ylabel("depth RMSE [mm]", color="C1")
    a = ax[1, 1]
    if gate:
        f = np.array([r[0] for r in gate])
        s = np.array([r[1] for r in gate], float)
        g = np.array([r[2] for r in gate], bool)
        a.plot(f, s, ".-", color="C0", label="σθ")
        a.fill_between(f, 0, 1, where=g, transform=a.get_xaxis_transform(), color="C1", alpha=0.25,
                       step="mid", label="gate open")
        a.legend(loc="best", fontsize=8)
    a.set_xlabel("frame")
    a.set_ylabel("σθ")
    a.set_title("motion gate")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def workspace_summary_figure(ws: Any, report: dict[str, Any] | None = None, gt_T_w_c: np.ndarray | None = None,
                             title: str = "") -> Any:
    """:func:`summary_figure` of a workspace: its trajectory, gate.csv, per-frame PSNR, and ``t2m eval``'s errors.

    ``report``: :func:`t2m.eval.evaluate.evaluate_workspace`'s result (aligned ground truth, ATE and
    depth error per frame); ``gt_T_w_c``: (N, 4, 4) ground truth of every frame, used when there is no
    report, expressed in its first processed frame's camera (the world of a run).
    """
    from pathlib import Path

    from t2m.io.gate import read_gate_csv
    from t2m.io.trajectory import load_trajectory

    ws = Path(ws)
    name = "trajectory.tum" if (ws / "trajectory.tum").is_file() else "odometry.tum"
    traj = load_trajectory(ws / name)
    frames, xyz = traj.frames, traj.T_w_c[:, :3, 3]
    gate = read_gate_csv(ws / "gate.csv") if (ws / "gate.csv").is_file() else None
    psnr = _psnr_per_frame(ws)
    xyz_gt = ate = depth = None
    per = (report or {}).get("per_frame")
    if per:
        frames, xyz = np.asarray(per["frames"]), np.asarray(per["xyz_est"])
        xyz_gt, ate = np.asarray(per["xyz_gt"]), (np.asarray(per["frames"]), np.asarray(per["ate_m"]))
    elif gt_T_w_c is not None and len(gt_T_w_c) > int(frames.max()):
        from t2m.geometry.se3 import se3_inverse

        G = np.asarray(gt_T_w_c)[frames]
        xyz_gt = (se3_inverse(G[0]) @ G)[:, :3, 3]  # as the run's world: the first frame's camera
    d = (report or {}).get("depth") or {}
    if d.get("frames"):
        depth = (np.array([r["frame"] for r in d["frames"]]), np.array([r["rmse_mm"] for r in d["frames"]]))
    return summary_figure(frames, xyz, gate, psnr, xyz_gt, ate, depth, title=title or str(ws))


def _psnr_per_frame(ws: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(frames, PSNR) of ``t2m run``'s per-frame records in ``WS/metrics.json``; None without such records."""
    from t2m.io.metrics import read_metrics

    if not (ws / "metrics.json").is_file():
        return None
    recs = read_metrics(ws).get("frames")
    if not isinstance(recs, list):  # another stage's metrics.json (t2m odometry + eval) has no records
        return None
    rows = [(r["frame"], r.get("psnr")) for r in recs if isinstance(r, dict) and "frame" in r]
    if not rows:
        return None
    return (np.array([f for f, _ in rows]),
            np.array([np.nan if p is None else p for _, p in rows], float))
