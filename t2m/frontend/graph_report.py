"""Pose-graph inspection (``t2m graph WS``): factor residuals per frame and plots.

Works on what :func:`t2m.io.g2o.read_g2o` reads back, so any
``posegraph.g2o`` written by t2m (or a plain SE3:QUAT g2o file) can be
inspected without re-running the front end. :func:`report_figure` builds the
plot; :func:`t2m.io.figures.save_figure` writes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from t2m.frontend.posegraph import G2oGraph
from t2m.geometry.se3 import se3_inverse, se3_log


@dataclass
class FactorResidual:
    """One factor of a read-back graph at the graph's stored estimate.

    Attributes:
        kind: ``anchor`` | ``prior`` | ``odometry`` | ``static`` | ``between``.
        frames: (i,) for priors, (i, j) for between-factors.
        trans_residual: translation part of the error ‖ρ‖, metres.
        rot_residual: rotation part ‖φ‖, radians.
        chi2: ``eᵀ Ω e`` with Ω the factor's information (before any robust kernel).
        kernel: the robust kernel recorded for the factor.
    """

    kind: str
    frames: tuple[int, ...]
    trans_residual: float
    rot_residual: float
    chi2: float
    kernel: str


def _error(T_meas: np.ndarray, T_est: np.ndarray, info: np.ndarray) -> tuple[float, float, float]:
    # e = Log(T_meas⁻¹ T_est) in [ρ, φ], the right-perturbation error GTSAM uses.
    e = se3_log(se3_inverse(T_meas) @ T_est)
    return float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:])), float(e @ info @ e)


def factor_residuals(graph: G2oGraph) -> list[FactorResidual]:
    """Residual of every factor of ``graph`` at its stored poses, priors first."""
    out = []
    for kind, i, T_w_c, info, kernel in graph.priors:
        if i in graph.poses:
            out.append(FactorResidual(kind, (i,), *_error(T_w_c, graph.poses[i], info), kernel))
    for kind, i, j, T_ci_cj, info, kernel in graph.edges:
        if i in graph.poses and j in graph.poses:
            T_est = se3_inverse(graph.poses[i]) @ graph.poses[j]
            out.append(FactorResidual(kind, (i, j), *_error(T_ci_cj, T_est, info), kernel))
    return out


def per_frame_table(residuals: list[FactorResidual], gate: dict[int, tuple[float, int]] | None = None
                    ) -> list[dict[str, Any]]:
    """One row per frame: the factors that end at it, their residuals, and the gate.

    Args:
        residuals: from :func:`factor_residuals`.
        gate: frame -> (sigma_theta, gate) from ``gate.csv`` (optional).
    """
    by_frame: dict[int, list[FactorResidual]] = {}
    for r in residuals:
        by_frame.setdefault(r.frames[-1], []).append(r)
    rows = []
    for f in sorted(by_frame):
        fs = by_frame[f]
        sig, g = (gate or {}).get(f, (float("nan"), -1))
        rows.append({
            "frame": f,
            "factors": "+".join(r.kind for r in fs),
            "trans_mm": 1e3 * max(r.trans_residual for r in fs),
            "rot_deg": float(np.degrees(max(r.rot_residual for r in fs))),
            "chi2": float(sum(r.chi2 for r in fs)),
            "sigma_theta": sig,
            "gate": g,
        })
    return rows


def totals(residuals: list[FactorResidual]) -> dict[str, dict[str, float]]:
    """Per factor kind: count, total χ², largest translation (mm) and rotation (deg) residual."""
    out: dict[str, dict[str, float]] = {}
    for r in residuals:
        t = out.setdefault(r.kind, {"count": 0, "chi2": 0.0, "max_trans_mm": 0.0, "max_rot_deg": 0.0})
        t["count"] += 1
        t["chi2"] += r.chi2
        t["max_trans_mm"] = max(t["max_trans_mm"], 1e3 * r.trans_residual)
        t["max_rot_deg"] = max(t["max_rot_deg"], float(np.degrees(r.rot_residual)))
    return out


def _gate_panel(ax: Any, gate_rows: list[tuple[int, float, int]], tau: float, table: list[dict] | None) -> None:
    """σθ with τ (eq. 1) or, when gate.csv has them, the rigid gate's flows and threshold; the gate shaded."""
    rigid = bool(table) and any(np.isfinite(r.get("rigid_flow_px", np.nan)) for r in table)
    if gate_rows:
        f = np.array([r[0] for r in gate_rows])
        s = np.array([r[1] for r in gate_rows], float)
        g = np.array([r[2] for r in gate_rows])
        ax_s = ax.twinx() if rigid else ax
        ax_s.plot(f, s, ".-", color="0.6" if rigid else "k", lw=0.8 if rigid else 1.5, label="σθ")
        ax_s.axhline(tau, color="tab:orange", ls="--", lw=0.8 if rigid else 1.5, label=f"τ = {tau:g}")
        ymax = float(np.nanmax(np.r_[s[np.isfinite(s)], tau])) * 1.1 if np.isfinite(s).any() else 2 * tau
        ax_s.set_ylim(0, ymax)
        ax_s.set_ylabel("σθ (rad)")
        ax_s.legend(fontsize=8, loc="upper left" if rigid else "upper right")
        ax.fill_between(f, 0, 1, where=g == 1, step="mid", color="tab:green", alpha=0.15,
                        transform=ax.get_xaxis_transform(), label="gate open (moving)")
    if rigid:
        ft = np.array([r["frame"] for r in table])
        for key, style, label in (("rigid_flow_px", dict(color="k", marker=".", lw=1.5), "rigid-fit flow"),
                                  ("residual_flow_px", dict(color="tab:purple", marker=".", lw=0.8, alpha=0.7),
                                   "residual flow"),
                                  ("threshold_px", dict(color="tab:red", ls="--", lw=1.0, drawstyle="steps-mid"),
                                   "threshold")):
            v = np.array([r.get(key, np.nan) for r in table], float)
            ax.plot(ft, np.where(v > 0, v, np.nan), label=label, **style)
        ax.set_yscale("log")
        ax.set_ylabel("flow (px)")
    _status_shading(ax, table)
    if rigid:
        ax.legend(fontsize=8, loc="upper right")
    elif not gate_rows:
        ax.set_ylabel("σθ (rad)")
    ax.grid(alpha=0.3)




def _status_shading(ax: Any, table: list[dict] | None) -> None:
    """Frames held or lost (red) and tissue excursions opened online then pinned at rest (orange) shaded."""
    if not table or "status" not in table[0]:
        return
    f = np.array([r["frame"] for r in table])
    status = np.array([r["status"] for r in table])
    online = np.array([r.get("gate_online", r["gate"]) for r in table])
    final = np.array([r["gate"] for r in table])
    from t2m.frontend.odometry import STATUSES, UNMEASURED

    unmeasured = [STATUSES.index(s) for s in UNMEASURED]  # gate.csv's status codes of those frames
    for where, colour, label in ((np.isin(status, unmeasured), "tab:red", "held / lost (not measured)"),
                                 ((online == 1) & (final == 0), "tab:orange", "tissue excursion (returned)")):
        if where.any():
            ax.fill_between(f, 0, 1, where=where, step="mid", color=colour, alpha=0.2,
                            transform=ax.get_xaxis_transform(), label=label)


def report_figure(frames: np.ndarray, T_w_c: np.ndarray, gate_rows: list[tuple[int, float, int]],
                  tau: float, gt: np.ndarray | None = None,
                  psnr: tuple[np.ndarray, np.ndarray] | None = None,
                  gate_table: list[dict] | None = None) -> Any:
    """The report figure: camera position per axis (with ground truth), the gate's statistics, and PSNR.

    Save it with :func:`t2m.io.figures.save_figure` (which also closes it).

    Args:
        frames: (N,) frame indices of ``T_w_c``.
        T_w_c: (N, 4, 4) estimated camera-to-world poses.
        gate_rows: ``(frame, sigma_theta, gate)`` per frame.
        tau: the gate threshold τ, rad.
        gt: (M, 4, 4) ground-truth poses indexed by frame, or None.
        psnr: ``(frames, dB)`` of the renders, drawn in a third panel when given.
        gate_table: the rows of :func:`t2m.io.gate.read_gate_table`; where they hold the
            rigid gate's statistics, the gate panel draws the fitted motion's flow
            (``rigid_flow_px``), the residual flow and the threshold in force (px, log
            scale), with σθ on a second axis.

    Returns:
        A ``matplotlib.figure.Figure`` (Agg backend).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = 3 if psnr is not None else 2
    fig, axes = plt.subplots(rows, 1, figsize=(9, 6.5 if rows == 2 else 8.5), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2, 2][:rows]})
    ax = axes[0]
    colours = ("tab:red", "tab:green", "tab:blue")
    for k, name in enumerate("xyz"):
        ax.plot(frames, 1e3 * T_w_c[:, k, 3], color=colours[k], label=f"{name} estimate")
        if gt is not None:
            ok = frames < len(gt)
            ax.plot(frames[ok], 1e3 * gt[frames[ok], k, 3], color=colours[k], ls="--", lw=1,
                    label=f"{name} ground truth")
    ax.set_ylabel("camera position (mm)")
    ax.legend(ncol=3, fontsize=8)
    ax.grid(alpha=0.3)
    _gate_panel(axes[1], gate_rows, tau, gate_table)
    if psnr is not None:
        ax = axes[2]
        ax.plot(psnr[0], psnr[1], ".-", color="tab:purple")
        ax.set_ylabel("PSNR on tissue (dB)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("frame")
    fig.tight_layout()
    return fig
