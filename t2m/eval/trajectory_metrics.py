"""Trajectory error: ATE and RPE, defined as evo defines them (cross-checked in the tests).

- **ATE** (absolute trajectory error): RMSE of the translation difference
  ``‖t_est,i − t_gt,i‖`` after an optional SE(3) Umeyama alignment of the
  estimated positions onto the ground truth (evo ``ape -a``, translation part).
- **ATE, Sim(3)-aligned** (:func:`ate_sim3`): the same after a similarity
  alignment (evo ``ape -as``), for monocular runs whose scale is unobservable.
- **RPE** (relative pose error) at ``delta`` frames: for consecutive pairs
  ``E_i = (T_gt,i⁻¹ T_gt,i+δ)⁻¹ (T_est,i⁻¹ T_est,i+δ)``; translation RMSE of
  ``‖trans(E_i)‖`` and rotation RMSE of ``angle(E_i)`` (evo ``rpe`` with
  ``--delta δ --delta_unit f``, ``trans_part`` / ``angle_deg``).

Poses are ``T_w_c`` (camera-to-world), (N, 4, 4) float64, already associated
frame by frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.geometry.align import umeyama
from t2m.geometry.se3 import se3_inverse, so3_log


@dataclass
class TrajectoryErrors:
    """ATE and RPE of one trajectory, SI units (metres, radians).

    Attributes:
        ate_rmse: ATE RMSE after SE(3) alignment, m.
        ate_rmse_unaligned: ATE RMSE without alignment, m.
        ate_max: largest aligned position error, m.
        rpe_trans_rmse: RPE translation RMSE at ``delta`` frames, m.
        rpe_rot_rmse: RPE rotation RMSE, rad.
        delta: the RPE frame offset.
        n: number of poses.
        T_gt_est: the (4, 4) SE(3) alignment applied to the estimate.
    """

    ate_rmse: float
    ate_rmse_unaligned: float
    ate_max: float
    rpe_trans_rmse: float
    rpe_rot_rmse: float
    delta: int
    n: int
    T_gt_est: np.ndarray

    def as_dict(self, mm_deg: bool = True) -> dict[str, float]:
        """The figures for reports: millimetres and degrees when ``mm_deg``."""
        k, a = (1e3, np.degrees(1.0)) if mm_deg else (1.0, 1.0)
        unit, aunit = ("mm", "deg") if mm_deg else ("m", "rad")
        return {f"ate_rmse_{unit}": k * self.ate_rmse, f"ate_rmse_unaligned_{unit}": k * self.ate_rmse_unaligned,
                f"ate_max_{unit}": k * self.ate_max, f"rpe_trans_rmse_{unit}": k * self.rpe_trans_rmse,
                f"rpe_rot_rmse_{aunit}": a * self.rpe_rot_rmse, "n": self.n}


def _check(T: Any, name: str) -> np.ndarray:
    T = np.asarray(T, np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.isfinite(T).all():
        raise InputError(f"trajectory_errors: {name} must be a finite (N, 4, 4) array of poses, got {T.shape}")
    return T


def trajectory_errors(T_w_c_est: Any, T_w_c_gt: Any, delta: int = 1, align: bool = True) -> TrajectoryErrors:
    """ATE (aligned and not) and RPE of an estimate against ground truth.

    Args:
        T_w_c_est: (N, 4, 4) estimated camera-to-world poses.
        T_w_c_gt: (N, 4, 4) ground truth for the same frames.
        delta: RPE frame offset (>= 1).
        align: False skips the Umeyama alignment (``ate_rmse`` then equals
            ``ate_rmse_unaligned``); it also falls back to no alignment when the
            positions are degenerate (fewer than 3, or collinear).
    """
    est, gt = _check(T_w_c_est, "T_w_c_est"), _check(T_w_c_gt, "T_w_c_gt")
    if est.shape != gt.shape or len(est) < 1:
        raise InputError(f"trajectory_errors: estimate {est.shape} and ground truth {gt.shape} must match")
    if delta < 1:
        raise InputError(f"trajectory_errors: delta must be >= 1, got {delta}")
    p_est, p_gt = est[:, :3, 3], gt[:, :3, 3]
    err_un = np.linalg.norm(p_est - p_gt, axis=1)
    T_align = np.eye(4)
    if align:
        from t2m.errors import DegenerateError

        try:
            T_align = umeyama(p_est, p_gt).T_dst_src  # evo: align estimate onto reference, no scale
        except DegenerateError:
            T_align = np.eye(4)
    p_al = p_est @ T_align[:3, :3].T + T_align[:3, 3]
    err = np.linalg.norm(p_al - p_gt, axis=1)
    if len(est) > delta:
        rel_gt = se3_inverse(gt[:-delta]) @ gt[delta:]
        rel_est = se3_inverse(est[:-delta]) @ est[delta:]
        E = se3_inverse(rel_gt) @ rel_est
        rpe_t = np.linalg.norm(E[:, :3, 3], axis=1)
        rpe_r = np.linalg.norm(so3_log(E[:, :3, :3]), axis=1)
        rpe_t_rmse, rpe_r_rmse = float(np.sqrt(np.mean(rpe_t ** 2))), float(np.sqrt(np.mean(rpe_r ** 2)))
    else:
        rpe_t_rmse = rpe_r_rmse = float("nan")
    return TrajectoryErrors(
        ate_rmse=float(np.sqrt(np.mean(err ** 2))), ate_rmse_unaligned=float(np.sqrt(np.mean(err_un ** 2))),
        ate_max=float(err.max()), rpe_trans_rmse=rpe_t_rmse, rpe_rot_rmse=rpe_r_rmse, delta=int(delta),
        n=len(est), T_gt_est=T_align)


@dataclass
class Sim3ATE:
    """ATE after a Sim(3) Umeyama alignment of the estimated positions (evo ``ape -as``).

    Attributes:
        rmse: RMSE of ``‖s R p_est + t − p_gt‖``, m.
        scale: the fitted ``s`` (ground-truth metres per estimated unit).
        T_gt_est: the (4, 4) ``[[s R, t], [0, 1]]`` applied to the estimate.
        n: number of poses.
    """

    rmse: float
    scale: float
    T_gt_est: np.ndarray
    n: int


def ate_sim3(T_w_c_est: Any, T_w_c_gt: Any) -> Sim3ATE:
    """ATE RMSE after a Sim(3) alignment (evo ``ape --align --correct_scale``, translation part).

    Falls back to no alignment (scale 1) when the positions are degenerate (fewer than 3, collinear).

    Raises:
        InputError: shapes differ, non-finite poses.
    """
    est, gt = _check(T_w_c_est, "T_w_c_est"), _check(T_w_c_gt, "T_w_c_gt")
    if est.shape != gt.shape or len(est) < 1:
        raise InputError(f"ate_sim3: estimate {est.shape} and ground truth {gt.shape} must match")
    p_est, p_gt = est[:, :3, 3], gt[:, :3, 3]
    from t2m.errors import DegenerateError

    try:
        fit = umeyama(p_est, p_gt, with_scale=True)
        T, scale = fit.T_dst_src, float(fit.scale)
    except DegenerateError:
        T, scale = np.eye(4), 1.0
    p_al = p_est @ T[:3, :3].T + T[:3, 3]  # T[:3, :3] = s R
    err = np.linalg.norm(p_al - p_gt, axis=1)
    return Sim3ATE(rmse=float(np.sqrt(np.mean(err ** 2))), scale=scale, T_gt_est=T, n=len(est))
