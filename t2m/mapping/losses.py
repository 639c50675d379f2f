"""Mapping losses (paper §2.3; weights and forms of the online-endo-track predecessor).

All functions are differentiable torch, device- and dtype-agnostic, and take
already-selected tensors (no host syncs), so the mapper can call them in its
inner loop.

- :func:`masked_l1`: L_photo and L_geo, the mean absolute error over the valid
  tissue pixels Ω_t.
- :func:`rigidity_loss`, :func:`isometry_loss`, :func:`rotation_loss`: L_def
  between neighbouring anchors, relative to their state at the start of the
  frame (p⁰, q⁰) and to the canonical rest lengths.
- :func:`track_loss`: L_trk, the L1 2D reprojection of the tracked points of
  t−1 under the estimated pose.
- :func:`pose_prior`: ‖δξ‖².
- :func:`apply_exposure`: the per-frame affine exposure of a render.
"""

from __future__ import annotations

import torch

from t2m.geometry.se3 import quat_wxyz_to_matrix_torch
from t2m.mapping.rasterizer import cpu as _cpu

__all__ = ["masked_l1", "rigidity_loss", "isometry_loss", "rotation_loss", "track_loss",
           "pose_prior", "psnr", "apply_exposure"]

# Inside the square root of the rotation loss (its gradient is infinite at 0).
_ROT_EPS = 1e-20


def masked_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean ``|pred − target|`` over the pixels where ``mask`` is True (paper §2.3, Ω_t).

    One autograd node when ``target`` needs no gradient (as in the mapper): the forward keeps
    ``sign(pred − target) · mask`` and the backward is one multiply by it — the gradient bitwise
    that of ``(|pred − target| · mask).sum() / n`` under autograd, which takes about ten
    image-sized ops forward and backward. On the CPU with the C++ extension the forward is one
    pass (``csrc/losses.cpp``; its sum in double, so the value may differ from torch's float32
    sum in the last bits); elsewhere it is five torch ops (the same value bitwise).

    Args:
        pred, target: (H, W) or (H, W, C).
        mask: (H, W) bool; an all-False mask gives 0 (no pixel, no loss).

    Returns:
        scalar; for (H, W, C) the mean over pixels and channels.
    """
    if target.requires_grad:
        m, denom = _weights(pred, mask)
        return ((pred - target).abs() * m).sum() / denom
    return _MaskedL1.apply(pred, target, mask)


def _weights(pred: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mask as ``pred``'s dtype, broadcastable to it, and the number of values it selects (>= 1)."""
    m = mask.to(pred.dtype)
    if pred.ndim == 3:
        return m[..., None], (m.sum() * pred.shape[-1]).clamp_min(1.0)
    return m, m.sum().clamp_min(1.0)


def _fused_l1_ok(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> bool:
    return (pred.device.type == "cpu" and target.device.type == "cpu" and mask.device.type == "cpu"
            and pred.dtype in (torch.float32, torch.float64) and target.dtype == pred.dtype
            and mask.dtype == torch.bool and target.shape == pred.shape and pred.ndim in (2, 3)
            and tuple(mask.shape) == tuple(pred.shape[:2]) and (pred.ndim == 2 or pred.shape[2] in (1, 3))
            and _cpu.load_extension() is not None)


class _MaskedL1(torch.autograd.Function):
    """:func:`masked_l1` with a gradient to ``pred`` only: the C++ pass on the CPU, else torch ops."""

    @staticmethod
    def forward(ctx, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        if _fused_l1_ok(pred, target, mask):
            total, count, s = _cpu.masked_l1_cpu(pred, target, mask)
            n = max(count * (pred.shape[2] if pred.ndim == 3 else 1), 1)
            denom = torch.tensor(float(n), dtype=pred.dtype)
            value = torch.tensor(total / n, dtype=pred.dtype)
        else:
            m, denom = _weights(pred, mask)
            d = pred - target
            s = torch.sign(d).mul_(m)  # d/dpred of |d| m
            value = d.mul_(s).sum() / denom  # d · sign(d) m = |d| m exactly
        ctx.save_for_backward(s, denom)
        return value

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        s, denom = ctx.saved_tensors
        return s * (g / denom), None, None


def rigidity_loss(p: torch.Tensor, p0: torch.Tensor, R: torch.Tensor, R0: torch.Tensor,
                  idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Local rigidity: neighbour offsets follow the anchor's rotation since the frame start.

    ``mean_cj w_cj ‖(p_j − p_c) − R_c R⁰_cᵀ (p⁰_j − p⁰_c)‖`` (Luiten et al.'s
    form; with unchanged rotations it is the predecessor's
    ``‖(p⁰_j − p⁰_c) − (p_j − p_c)‖``).

    Args:
        p, p0: (M, 3) anchor positions now and at the frame start.
        R, R0: (M, 3, 3) anchor rotations now and at the frame start.
        idx, w: (M, k) neighbour anchors and weights.
    """
    if p.shape[0] < 2:
        return p.sum() * 0.0
    d = p[idx] - p[:, None]
    d0 = p0[idx] - p0[:, None]
    R_rel = R @ R0.transpose(-1, -2)
    d0r = (R_rel[:, None] @ d0[..., None])[..., 0]
    return (w * torch.linalg.vector_norm(d - d0r + 0.0, dim=-1)).mean()


def isometry_loss(p: torch.Tensor, idx: torch.Tensor, w: torch.Tensor, d_rest: torch.Tensor) -> torch.Tensor:
    """Isometry: ``mean_cj w_cj |‖p_j − p_c‖ − d_cj|`` with canonical rest lengths d_cj."""
    if p.shape[0] < 2:
        return p.sum() * 0.0
    diff = p[idx] - p[:, None]
    dist = torch.sqrt((diff * diff).sum(-1) + _ROT_EPS)
    return (w * (dist - d_rest).abs()).mean()


def rotation_loss(R: torch.Tensor, R0: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Rotation consistency: ``mean_cj sqrt(w_cj ‖R^rel_c − R^rel_j‖²_F + ε)``, ``R^rel = R⁰ Rᵀ``."""
    if R.shape[0] < 2:
        return R.sum() * 0.0
    R_rel = R0 @ R.transpose(-1, -2)
    diff = R_rel[:, None] - R_rel[idx]
    return torch.sqrt(w * (diff * diff).sum((-1, -2)) + _ROT_EPS).mean()


def track_loss(uv_cur: torch.Tensor, P_w_prev: torch.Tensor, T_c_w: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """L_trk: ``mean_k ‖q_k^t − proj(T_t P_k^{t−1})‖_1``, pixels.

    Args:
        uv_cur: (M, 2) tracked pixels q^t at frame t.
        P_w_prev: (M, 3) their 3D points at t−1, world frame (lifted with the
            depth and pose of t−1).
        T_c_w: (4, 4) world-to-camera pose of frame t (T_t of the paper; may require grad).
        K: (3, 3) intrinsics.

    Points behind the camera contribute nothing.
    """
    if uv_cur.shape[0] == 0:
        return T_c_w.sum() * 0.0
    P_c = P_w_prev @ T_c_w[:3, :3].transpose(0, 1) + T_c_w[:3, 3]
    z = P_c[:, 2]
    ok = z > 1e-6
    z_safe = torch.where(ok, z, torch.ones_like(z))
    u = K[0, 0] * P_c[:, 0] / z_safe + K[0, 1] * P_c[:, 1] / z_safe + K[0, 2]
    v = K[1, 1] * P_c[:, 1] / z_safe + K[1, 2]
    err = (u - uv_cur[:, 0]).abs() + (v - uv_cur[:, 1]).abs()
    err = torch.where(ok, err, torch.zeros_like(err))
    return err.sum() / ok.sum().clamp_min(1)


def pose_prior(delta_xi: torch.Tensor) -> torch.Tensor:
    """‖δξ‖² (metres² + radians²), the w_reg term of the joint loss."""
    return (delta_xi * delta_xi).sum()


def anchor_rotation_matrices(quats: torch.Tensor) -> torch.Tensor:
    """(M, 3, 3) from (M, 4) wxyz (normalised inside); no finite check (inner loop)."""
    return quat_wxyz_to_matrix_torch(quats, check_finite=False)


def psnr(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> float:
    """PSNR in dB over masked pixels of images in [0, 1] (nan without pixels, inf when exact)."""
    m = mask.to(pred.dtype)
    n = m.sum() * pred.shape[-1]
    if float(n) == 0:
        return float("nan")
    mse = (((pred - target) ** 2) * m[..., None]).sum() / n
    mse = float(mse)
    return float("inf") if mse == 0 else float(-10.0 * torch.log10(torch.tensor(mse)))


def apply_exposure(rgb: torch.Tensor, exposure: torch.Tensor) -> torch.Tensor:
    """``rgb · exp(gain) + bias`` per channel: ``exposure`` (2, 3) = [log gain; bias]; (H, W, 3) in and out.

    Zero exposure is the identity (exactly: exp(0) = 1, + 0).
    """
    return rgb * torch.exp(exposure[0]) + exposure[1]
