"""SO(3) and SE(3): exp, log, composition, adjoint, quaternions; numpy and torch.

Conventions (see ``DESIGN.md``):

- A pose is a 4×4 homogeneous matrix ``T_a_b`` mapping points of frame b to
  frame a: ``P_a = R P_b + t``.
- A tangent vector is ``ξ = [ρ, φ]`` (translation part first, then rotation),
  and ``T = exp(ξ^)`` with ``ξ^ = [[φ^, ρ], [0, 0]]``.
- Quaternions are ``(w, x, y, z)``; :func:`matrix_to_quat_wxyz` returns the
  canonical sign ``w >= 0``.

The numpy functions work in float64 and are the reference; the ``*_torch``
functions keep the input's dtype (float32 or float64) and device, broadcast
over leading dimensions, and are differentiable. Near θ = 0 every coefficient
(``sin θ / θ`` and friends) is a Taylor series in θ² that never takes
``sqrt(0)`` or divides by θ, so gradients at ξ = 0 exactly are finite and
correct; near θ = π the logarithm reads the axis from the symmetric part of R.

Each formula is written once over an array namespace (numpy or torch, see
``_xp``) and the public functions only check their inputs and call it; the
SO(3) logarithm alone keeps a numpy and a torch form (see ``_so3_log``).
Contract checks come from :mod:`t2m.checks`.

References: J. Solà, J. Deray, D. Atchuthan, "A micro Lie theory for state
estimation in robotics" (2018), eqs. 77 (SO(3) exp), 79 (log), 174 (V), 175
(SE(3) exp); T. Barfoot, "State Estimation for Robotics" (2017), §7.1.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from t2m.checks import ROTATION_ORTHO_TOL, as_float64, as_pose, check_rotation, check_tensor
from t2m.errors import InputError

__all__ = [
    "ROTATION_ORTHO_TOL",
    "hat",
    "vee",
    "so3_exp",
    "so3_log",
    "se3_exp",
    "se3_log",
    "se3_inverse",
    "se3_compose",
    "se3_adjoint",
    "quat_wxyz_to_matrix",
    "matrix_to_quat_wxyz",
    "make_pose",
    "project_to_so3",
    "pose_distance",
    "hat_torch",
    "vee_torch",
    "so3_exp_torch",
    "so3_log_torch",
    "se3_exp_torch",
    "se3_log_torch",
    "se3_inverse_torch",
    "se3_compose_torch",
    "quat_wxyz_to_matrix_torch",
    "matrix_to_quat_wxyz_torch",
]

# Below these angles (rad) the exp/log coefficients use their Taylor series
# (terms up to θ⁶: the remainder is < 1e-20 in float64 and < 1e-12 in float32,
# and above the threshold the closed forms lose no more than a few ulps).
_SMALL_ANGLE = {np.dtype(np.float64): 1e-2, np.dtype(np.float32): 0.2,
                torch.float64: 1e-2, torch.float32: 0.2}

# When cos θ is below this (θ ≳ 2.69 rad) so3_log reads the rotation axis from
# the symmetric part (R + Rᵀ)/2, whose axis information does not vanish at π,
# instead of the antisymmetric part, which does (it scales with sin θ).
_NEAR_PI_COS = -0.9

# A quaternion must have at least this norm to be normalised.
_QUAT_MIN_NORM = 1e-12


# ----------------------------------------------------------------------------
# one implementation per formula, over an array namespace: ``xp`` is numpy for
# arrays and torch for tensors (both spell stack, where, sqrt, sin, cos, sum,
# moveaxis, swapaxes, zeros_like alike); only building I and a pose differ.
# Each formula runs the same operations in the same order as the numpy and
# torch twins it replaced, so the numbers are the same to the bit.
# ----------------------------------------------------------------------------


def _xp(x: Any) -> Any:
    """The array namespace of ``x``: torch for a tensor, numpy otherwise."""
    return torch if isinstance(x, torch.Tensor) else np


def _eye(like: Any, n: int) -> Any:
    """I_n: float64 numpy, or a tensor of ``like``'s dtype and device."""
    if isinstance(like, torch.Tensor):
        return torch.eye(n, dtype=like.dtype, device=like.device)
    return np.eye(n)


def _pose(R: Any, t: Any) -> Any:
    """``[[R, t], [0, 1]]`` from (..., 3, 3) and (..., 3)."""
    if isinstance(R, torch.Tensor):
        top = torch.cat([R, t[..., None]], -1)
        bottom = torch.zeros_like(top[..., :1, :])
        bottom = torch.cat([bottom[..., :3], torch.ones_like(bottom[..., 3:])], -1)
        return torch.cat([top, bottom], -2)  # no in-place writes: stays differentiable
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def _hat3(v: Any) -> Any:
    xp = _xp(v)
    x, y, z = xp.moveaxis(v, -1, 0)
    o = xp.zeros_like(x)
    return xp.stack([xp.stack([o, -z, y], -1),
                     xp.stack([z, o, -x], -1),
                     xp.stack([-y, x, o], -1)], -2)


def _vee3(M: Any) -> Any:
    # Antisymmetrises first, so vee(R - Rᵀ) and vee(hat(v)) both read correctly.
    return 0.5 * _xp(M).stack([M[..., 2, 1] - M[..., 1, 2],
                               M[..., 0, 2] - M[..., 2, 0],
                               M[..., 1, 0] - M[..., 0, 1]], -1)


def _exp_coeffs(theta2: Any) -> tuple[Any, Any, Any]:
    """A = sin θ/θ, B = (1 − cos θ)/θ², C = (θ − sin θ)/θ³ for θ² (any shape)."""
    xp = _xp(theta2)
    small = _SMALL_ANGLE[theta2.dtype]
    is_small = theta2 < small * small
    # "Double where": the closed forms only ever see θ² >= small², so neither
    # their values nor their gradients can be inf/NaN where the series is used.
    t2 = xp.where(is_small, 1.0, theta2)
    th = xp.sqrt(t2)
    s, half = xp.sin(th), xp.sin(0.5 * th)
    a_big = s / th
    b_big = 2.0 * half * half / t2  # 1 − cos θ = 2 sin²(θ/2): no cancellation
    c_big = (th - s) / (t2 * th)
    x = theta2
    a_small = 1.0 - x / 6.0 * (1.0 - x / 20.0 * (1.0 - x / 42.0))
    b_small = 0.5 - x / 24.0 * (1.0 - x / 30.0 * (1.0 - x / 56.0))
    c_small = 1.0 / 6.0 - x / 120.0 * (1.0 - x / 42.0 * (1.0 - x / 72.0))
    return (xp.where(is_small, a_small, a_big), xp.where(is_small, b_small, b_big),
            xp.where(is_small, c_small, c_big))


def _vinv_coeff(theta2: Any) -> Any:
    """D = (1 − (θ/2) cot(θ/2)) / θ², so that V⁻¹ = I − φ^/2 + D φ^²."""
    xp = _xp(theta2)
    small = _SMALL_ANGLE[theta2.dtype]
    is_small = theta2 < small * small
    t2 = xp.where(is_small, 1.0, theta2)
    half = 0.5 * xp.sqrt(t2)
    d_big = (1.0 - half * xp.cos(half) / xp.sin(half)) / t2
    x = theta2
    d_small = 1.0 / 12.0 + x / 720.0 + x * x / 30240.0 + x ** 3 / 1209600.0
    return xp.where(is_small, d_small, d_big)


def _so3_exp(phi: Any) -> Any:
    """Rodrigues, Solà eq. 77: I + A φ^ + B φ^²."""
    theta2 = _xp(phi).sum(phi * phi, -1)[..., None, None]
    A, B, _ = _exp_coeffs(theta2)
    K = _hat3(phi)
    return _eye(phi, 3) + A * K + B * (K @ K)


def _se3_exp(xi: Any) -> Any:
    """Solà eqs. 174–175: ``[[exp(φ^), V(φ) ρ], [0, 1]]``, V = I + B φ^ + C φ^²."""
    rho, phi = xi[..., :3], xi[..., 3:]
    theta2 = _xp(xi).sum(phi * phi, -1)[..., None, None]
    A, B, C = _exp_coeffs(theta2)
    K = _hat3(phi)
    K2 = K @ K
    I = _eye(xi, 3)
    R = I + A * K + B * K2
    V = I + B * K + C * K2
    return _pose(R, (V @ rho[..., None])[..., 0])


def _se3_log(T: Any) -> Any:
    """ρ = V(φ)⁻¹ t, φ = log(R) (the log itself has a numpy and a torch form, below)."""
    xp = _xp(T)
    phi = (_so3_log_t if xp is torch else _so3_log)(T[..., :3, :3])
    theta2 = xp.sum(phi * phi, -1)[..., None, None]
    K = _hat3(phi)
    Vinv = _eye(T, 3) - 0.5 * K + _vinv_coeff(theta2) * (K @ K)
    rho = (Vinv @ T[..., :3, 3:4])[..., 0]
    return xp.concatenate([rho, phi], -1)


def _se3_inverse(T: Any) -> Any:
    """``[[Rᵀ, −Rᵀ t], [0, 1]]``."""
    Rt = _xp(T).swapaxes(T[..., :3, :3], -1, -2)
    return _pose(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def _quat_matrix(q_unit: Any) -> Any:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    xp = _xp(q_unit)
    w, x, y, z = xp.moveaxis(q_unit, -1, 0)
    return xp.stack([
        xp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        xp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        xp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _canonical_quat_sign(q: Any) -> Any:
    """Flip q so that w > 0, or, when w == 0, the first nonzero of x, y, z is > 0."""
    xp = _xp(q)
    lead = q[..., 0]
    for k in (1, 2, 3):
        lead = xp.where(lead == 0.0, q[..., k], lead)
    return xp.where((lead < 0.0)[..., None], -q, q)


def _shepperd(R: Any) -> Any:
    """Shepperd's quaternion of R (the largest of 1 + tr R and 1 + 2 R_ii as pivot)."""
    xp = _xp(R)
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    stack = xp.stack
    # Each row is 4·(pivot) · q for one choice of pivot component.
    cands = stack([
        stack([1 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01], -1),
        stack([r21 - r12, 1 + r00 - r11 - r22, r01 + r10, r02 + r20], -1),
        stack([r02 - r20, r01 + r10, 1 - r00 + r11 - r22, r12 + r21], -1),
        stack([r10 - r01, r02 + r20, r12 + r21, 1 - r00 - r11 + r22], -1),
    ], -2)
    diag = stack([cands[..., 0, 0], cands[..., 1, 1], cands[..., 2, 2], cands[..., 3, 3]], -1)
    if xp is np:
        k = np.argmax(diag, -1)
        best = np.take_along_axis(cands, k[..., None, None].repeat(4, -1), -2)[..., 0, :]
        piv = np.take_along_axis(diag, k[..., None], -1)
        return best / (2.0 * np.sqrt(piv))
    k = torch.argmax(diag, -1, keepdim=True)
    best = torch.gather(cands, -2, k[..., None].expand(*k.shape[:-1], 1, 4))[..., 0, :]
    piv = torch.gather(diag, -1, k)
    # clamp: keeps the gradient finite where the pivot is 0 (never at a rotation)
    return best / (2.0 * torch.sqrt(piv.clamp_min(torch.finfo(R.dtype).tiny)))


# ----------------------------------------------------------------------------
# numpy
# ----------------------------------------------------------------------------


def hat(v: Any) -> np.ndarray:
    """Map a vector to its Lie-algebra matrix.

    Args:
        v: (..., 3) rotation vector φ, or (..., 6) twist ξ = [ρ, φ].

    Returns:
        (..., 3, 3) skew matrix φ^ (so that ``hat(a) @ b == cross(a, b)``), or
        (..., 4, 4) twist matrix ``[[φ^, ρ], [0, 0]]``; float64.

    Example:
        >>> hat([1.0, 2.0, 3.0]) @ np.array([0.0, 0.0, 1.0])
        array([ 2., -1.,  0.])
    """
    arr = as_float64(v, "v", "hat", ())
    if arr.ndim < 1 or arr.shape[-1] not in (3, 6):
        raise InputError(f"hat: v must have shape (..., 3) or (..., 6), got {tuple(arr.shape)}")
    if arr.shape[-1] == 3:
        return _hat3(arr)
    out = np.zeros(arr.shape[:-1] + (4, 4))
    out[..., :3, :3] = _hat3(arr[..., 3:])
    out[..., :3, 3] = arr[..., :3]
    return out


def vee(M: Any) -> np.ndarray:
    """Inverse of :func:`hat`.

    Args:
        M: (..., 3, 3) skew matrix (its antisymmetric part is used), or
            (..., 4, 4) twist matrix.

    Returns:
        (..., 3) φ or (..., 6) ξ = [ρ, φ]; float64.
    """
    arr = as_float64(M, "M", "vee", ())
    if arr.ndim < 2 or arr.shape[-2:] not in ((3, 3), (4, 4)):
        raise InputError(f"vee: M must have shape (..., 3, 3) or (..., 4, 4), got {tuple(arr.shape)}")
    if arr.shape[-1] == 3:
        return _vee3(arr)
    return np.concatenate([arr[..., :3, 3], _vee3(arr[..., :3, :3])], -1)


def so3_exp(phi: Any) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues; Solà eq. 77).

    Args:
        phi: (..., 3) rotation vector, axis × angle in radians.

    Returns:
        (..., 3, 3) float64 rotation matrix.
    """
    return _so3_exp(as_float64(phi, "phi", "so3_exp", (3,)))


# The SO(3) logarithm has two forms on purpose. numpy evaluates the near-π axis
# on the selected rows only and guards sin θ = 0 off the series branch; torch is
# branch-free ("double where" everywhere, clamped sqrt) so that autograd never
# meets a NaN. One shared form gives the same bits on rotations, but it would need
# five namespace shims (trace, gather, norm, clamp, atan2) and drop numpy's guard
# (NaN and a RuntimeWarning instead of 0 on a symmetric non-rotation).
def _so3_log(R: np.ndarray) -> np.ndarray:
    small = _SMALL_ANGLE[np.dtype(np.float64)]
    w = 2.0 * _vee3(R)  # = 2 sin θ · axis
    s2 = 0.25 * np.sum(w * w, -1)  # sin² θ
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)  # cos θ
    s = np.sqrt(s2)
    theta = np.arctan2(s, c)
    is_small = (s2 < small * small) & (c > 0.0)
    near_pi = c < _NEAR_PI_COS
    # general: φ = θ / (2 sin θ) · w (Solà eq. 79)
    s_safe = np.where(is_small | near_pi | (s == 0.0), 1.0, s)
    k_big = theta / (2.0 * s_safe)
    # θ/(2 sin θ) as a series in sin² θ: asin(s)/(2s)
    k_small = 0.5 + s2 / 12.0 + 3.0 * s2 * s2 / 80.0 + 5.0 * s2 ** 3 / 224.0
    phi = np.where(is_small, k_small, k_big)[..., None] * w
    if near_pi.any():
        # (R + Rᵀ)/2 − cos θ I = (1 − cos θ) a aᵀ: take its largest column.
        Rp, cp, wp, thp = R[near_pi], c[near_pi], w[near_pi], theta[near_pi]
        B = 0.5 * (Rp + np.swapaxes(Rp, -1, -2)) - cp[:, None, None] * np.eye(3)
        j = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), -1)
        col = np.take_along_axis(B, j[:, None, None].repeat(3, 1), -1)[..., 0]
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        sign = np.where(np.sum(axis * wp, -1) < 0.0, -1.0, 1.0)
        phi[near_pi] = (sign * thp)[:, None] * axis
    return phi


def so3_log(R: Any) -> np.ndarray:
    """Rotation vector of a rotation matrix, angle in [0, π].

    Robust at θ = 0 (series) and near θ = π (axis from the symmetric part; at
    θ = π exactly either of the two valid signs may be returned).

    Args:
        R: (..., 3, 3) rotation matrix (orthonormal within ``ROTATION_ORTHO_TOL``).

    Returns:
        (..., 3) float64 rotation vector φ with ``so3_exp(φ) ≈ R``.
    """
    R = as_float64(R, "R", "so3_log", (3, 3))
    check_rotation(R, "R", "so3_log")
    return _so3_log(R)


def se3_exp(xi: Any) -> np.ndarray:
    """Pose of a twist ξ = [ρ, φ] (Solà eqs. 174–175).

    Args:
        xi: (..., 6) twist, ρ in metres, φ in radians.

    Returns:
        (..., 4, 4) float64 pose ``[[exp(φ^), V(φ) ρ], [0, 1]]``.
    """
    return _se3_exp(as_float64(xi, "xi", "se3_exp", (6,)))


def se3_log(T: Any) -> np.ndarray:
    """Twist ξ = [ρ, φ] of a pose, ``se3_exp(se3_log(T)) ≈ T``.

    Args:
        T: (..., 4, 4) rigid transform.

    Returns:
        (..., 6) float64 twist; ρ = V(φ)⁻¹ t (metres), φ = log(R) (radians).
    """
    return _se3_log(as_pose(T, "T", "se3_log"))


def se3_inverse(T: Any) -> np.ndarray:
    """Inverse of a rigid transform, ``[[Rᵀ, −Rᵀ t], [0, 1]]``.

    Args:
        T: (..., 4, 4) rigid transform ``T_a_b``.

    Returns:
        (..., 4, 4) float64 ``T_b_a``.
    """
    return _se3_inverse(as_pose(T, "T", "se3_inverse"))


def se3_compose(*Ts: Any) -> np.ndarray:
    """Product ``T_1 @ T_2 @ … @ T_n`` of rigid transforms (broadcast over batch dims).

    Args:
        *Ts: one or more (..., 4, 4) rigid transforms, e.g.
            ``se3_compose(T_w_a, T_a_b) -> T_w_b``.

    Returns:
        (..., 4, 4) float64 product.
    """
    if not Ts:
        raise InputError("se3_compose: needs at least one pose")
    out = as_pose(Ts[0], "Ts[0]", "se3_compose")
    for i, T in enumerate(Ts[1:], 1):
        T = as_pose(T, f"Ts[{i}]", "se3_compose")
        try:
            out = out @ T
        except ValueError:
            raise InputError(f"se3_compose: batch shapes {out.shape[:-2]} and {T.shape[:-2]} "
                             f"do not broadcast") from None
    return out


def se3_adjoint(T: Any) -> np.ndarray:
    """Adjoint of a pose acting on ξ = [ρ, φ]: ``[[R, t^ R], [0, R]]``.

    Satisfies ``T exp(ξ^) T⁻¹ = exp((Ad_T ξ)^)``.

    Args:
        T: (..., 4, 4) rigid transform.

    Returns:
        (..., 6, 6) float64 adjoint matrix.
    """
    T = as_pose(T, "T", "se3_adjoint")
    R, t = T[..., :3, :3], T[..., :3, 3]
    Ad = np.zeros(T.shape[:-2] + (6, 6))
    Ad[..., :3, :3] = R
    Ad[..., :3, 3:] = _hat3(t) @ R
    Ad[..., 3:, 3:] = R
    return Ad


def quat_wxyz_to_matrix(q: Any) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z); q is normalised first.

    Args:
        q: (..., 4) quaternion, any nonzero norm; q and −q give the same R.

    Returns:
        (..., 3, 3) float64 rotation matrix.
    """
    q = as_float64(q, "q", "quat_wxyz_to_matrix", (4,))
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if (n < _QUAT_MIN_NORM).any():
        raise InputError("quat_wxyz_to_matrix: q must have a nonzero norm")
    return _quat_matrix(q / n)


def matrix_to_quat_wxyz(R: Any) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix, canonical sign w >= 0.

    Uses Shepperd's method (the largest of 1 + tr R and 1 + 2 R_ii as pivot), so
    it is accurate at every angle, 180° included.

    Args:
        R: (..., 3, 3) rotation matrix.

    Returns:
        (..., 4) float64 unit quaternion with w >= 0.
    """
    R = as_float64(R, "R", "matrix_to_quat_wxyz", (3, 3))
    check_rotation(R, "R", "matrix_to_quat_wxyz")
    return _canonical_quat_sign(_shepperd(R))


def project_to_so3(M: Any) -> np.ndarray:
    """Nearest rotation (Frobenius norm) to a 3×3 matrix, via SVD.

    Useful for re-orthonormalising rotations read from files with few digits.

    Args:
        M: (..., 3, 3) matrix, close to a rotation.

    Returns:
        (..., 3, 3) float64 rotation matrix, ``U diag(1, 1, det(U Vᵀ)) Vᵀ``.
    """
    M = as_float64(M, "M", "project_to_so3", (3, 3))
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0.0, 1.0, d)
    S = np.broadcast_to(np.eye(3), M.shape).copy()
    S[..., 2, 2] = d
    return U @ S @ Vt


def make_pose(R: Any, t: Any) -> np.ndarray:
    """Build a 4×4 pose ``[[R, t], [0, 1]]``.

    Args:
        R: (..., 3, 3) rotation matrix.
        t: (..., 3) translation, metres (broadcast against R's batch dims).

    Returns:
        (..., 4, 4) float64 pose.
    """
    R = as_float64(R, "R", "make_pose", (3, 3))
    t = as_float64(t, "t", "make_pose", (3,))
    check_rotation(R, "R", "make_pose")
    try:
        batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    except ValueError:
        raise InputError(f"make_pose: batch shapes of R {R.shape} and t {t.shape} "
                         f"do not broadcast") from None
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def pose_distance(T_a: Any, T_b: Any) -> tuple[np.ndarray, np.ndarray]:
    """Translation and rotation distance between two poses of the same frames.

    With ``T_ab = T_a⁻¹ T_b``, the rotation error is the angle ``‖log(R_ab)‖``
    (radians, in [0, π]) and the translation error is ``‖t_ab‖`` (metres; for
    camera-to-world poses ``T_w_c`` this equals the distance between the two
    camera centres).

    Args:
        T_a: (..., 4, 4) rigid transform.
        T_b: (..., 4, 4) rigid transform, broadcast against ``T_a``.

    Returns:
        ``(trans_err_m, rot_err_rad)``, float64 arrays of the batch shape
        (0-d for single poses, usable as floats).
    """
    T_a = as_pose(T_a, "T_a", "pose_distance")
    T_b = as_pose(T_b, "T_b", "pose_distance")
    T_ab = se3_inverse(T_a) @ T_b
    trans = np.linalg.norm(T_ab[..., :3, 3], axis=-1)
    rot = np.linalg.norm(_so3_log(T_ab[..., :3, :3]), axis=-1)
    return trans[()], rot[()]


# ----------------------------------------------------------------------------
# torch (differentiable, dtype- and device-preserving)
# ----------------------------------------------------------------------------


def hat_torch(v: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`hat` for (..., 3) → (..., 3, 3); dtype and device kept."""
    return _hat3(check_tensor(v, "v", "hat_torch", (3,), check_finite))


def vee_torch(M: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`vee` for (..., 3, 3) → (..., 3) (antisymmetric part)."""
    return _vee3(check_tensor(M, "M", "vee_torch", (3, 3), check_finite))


def so3_exp_torch(phi: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`so3_exp`: (..., 3) → (..., 3, 3), differentiable at φ = 0.

    Args:
        phi: (..., 3) float32/float64 rotation vector, radians.
        check_finite: check for NaN/inf (a host-device sync; off in hot loops).
    """
    return _so3_exp(check_tensor(phi, "phi", "so3_exp_torch", (3,), check_finite))


def _so3_log_t(R: torch.Tensor) -> torch.Tensor:
    # the torch form of _so3_log (see there)
    small = _SMALL_ANGLE[R.dtype]
    w = 2.0 * _vee3(R)  # 2 sin θ · axis
    s2 = 0.25 * (w * w).sum(-1)
    c = 0.5 * (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0)
    is_small = (s2 < small * small) & (c > 0.0)
    near_pi = c < _NEAR_PI_COS
    general = ~(is_small | near_pi)
    one = torch.ones_like(s2)
    s = torch.sqrt(torch.where(general, s2, one))
    theta_g = torch.atan2(s, c)
    k_big = theta_g / (2.0 * s)
    k_small = 0.5 + s2 / 12.0 + 3.0 * s2 * s2 / 80.0 + 5.0 * s2 ** 3 / 224.0
    phi = torch.where(is_small, k_small, k_big)[..., None] * w
    # Near π: (R + Rᵀ)/2 − cos θ I = (1 − cos θ) a aᵀ; its largest column gives a.
    c_pi = torch.where(near_pi, c, -one)
    # clamp: at θ = π exactly the angle is not differentiable; keep it finite
    s_pi = torch.sqrt(torch.where(near_pi, s2, one).clamp_min(torch.finfo(R.dtype).tiny))
    theta_pi = torch.atan2(s_pi, c_pi)
    I = _eye(R, 3)
    B = 0.5 * (R + R.transpose(-1, -2)) - c_pi[..., None, None] * I
    B = torch.where(near_pi[..., None, None], B, I)
    j = torch.argmax(B.diagonal(dim1=-2, dim2=-1), -1)
    col = torch.gather(B, -1, j[..., None, None].expand(*j.shape, 3, 1))[..., 0]
    axis = col / torch.linalg.vector_norm(col, dim=-1, keepdim=True)
    sign = torch.where((axis * w).sum(-1) < 0.0, -one, one)
    phi_pi = (sign * theta_pi)[..., None] * axis
    return torch.where(near_pi[..., None], phi_pi, phi)


def so3_log_torch(R: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`so3_log`: (..., 3, 3) → (..., 3), differentiable at R = I.

    Does not check orthonormality (finite-difference gradient checks perturb R
    off the manifold); pass rotation matrices.

    Args:
        R: (..., 3, 3) float32/float64 rotation matrix.
        check_finite: check for NaN/inf (a host-device sync; off in hot loops).
    """
    R = check_tensor(R, "R", "so3_log_torch", (3, 3), check_finite)
    return _so3_log_t(R)


def se3_exp_torch(xi: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`se3_exp`: (..., 6) ξ = [ρ, φ] → (..., 4, 4).

    Finite, correct gradients at ξ = 0 exactly (the mapper's δξ starts there).

    Args:
        xi: (..., 6) float32/float64 twist, ρ in metres, φ in radians.
        check_finite: check for NaN/inf (a host-device sync; off in hot loops).
    """
    return _se3_exp(check_tensor(xi, "xi", "se3_exp_torch", (6,), check_finite))


def se3_perturb_torch(xi: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """``exp(ξ^) T`` for one twist ξ (6,) and one pose T (4, 4), as one autograd node.

    The same value as ``se3_exp_torch(xi) @ T``, computed in float64 and returned
    in T's dtype, with a hand-written backward: dL/dT = exp(ξ^)ᵀ G and dL/dξ from
    the adjoint of the exponential's Fréchet derivative, ``L(X^T, G Tᵀ)`` with
    X = ξ^, read off the top-right block of ``expm([[Xᵀ, G Tᵀ], [0, Xᵀ]])`` (an
    8×8 exponential) — exact at ξ = 0 and everywhere else. A pose optimiser's
    hot path (the mapper's δξ, once per iteration): ≈ 0.4 ms forward and backward
    where ``se3_exp_torch(xi) @ T`` builds about 40 small autograd ops (≈ 1.1 ms on
    two CPU cores). On other devices it is ``se3_exp_torch(xi) @ T`` (torch ops, no
    host round trip); first-order gradients only on the CPU. Values are not checked (hot path).

    Args:
        xi: (6,) float32/float64 twist [ρ, φ].
        T: (4, 4) pose of the same dtype and device; either may require grad.
    """
    if (xi.shape != (6,) or T.shape != (4, 4) or xi.device != T.device
            or xi.dtype != T.dtype or xi.dtype not in (torch.float32, torch.float64)):
        raise InputError(f"se3_perturb_torch: needs xi (6,) and T (4, 4) tensors of one float dtype and device, "
                         f"got {tuple(xi.shape)} {xi.dtype} {xi.device} and {tuple(T.shape)} {T.dtype} {T.device}")
    if xi.device.type != "cpu":
        return _se3_exp(xi) @ T
    return _Perturb.apply(xi, T)


def _expm_series(A: torch.Tensor, x: float) -> torch.Tensor:
    """exp(A) of a small float64 matrix by its Taylor series, scaled and squared.

    ``x`` bounds the Frobenius norm of A, or, for a block matrix ``[[X, E], [0, X]]``
    (a Fréchet derivative), that of X: the top-right block of ``A^k / k!`` is at most
    ``x^(k-1) / (k-1)! |E|``, so the series stops where that falls below 1e-17 (six terms
    for the mapper's |ξ| ≈ 1e-3). A is first divided by ``2^s`` so that x <= 1/2.
    """
    if not math.isfinite(x):  # a non-finite twist: a NaN pose, for the caller's finiteness check
        return torch.full_like(A, float("nan"))
    s = max(0, math.ceil(math.log2(x / 0.5))) if x > 0.5 else 0
    if s:
        A, x = A / 2.0 ** s, x / 2.0 ** s
    k, bound = 1, 1.0
    while bound > 1e-17:  # bound = x^(k-1) / (k-1)!
        bound *= x / k
        k += 1
    term = A
    out = torch.eye(A.shape[0], dtype=A.dtype) + A
    for j in range(2, k + 1):
        term = (term @ A) / j
        out += term
    for _ in range(s):
        out = out @ out
    return out


class _Perturb(torch.autograd.Function):
    """Forward and backward of :func:`se3_perturb_torch`: float64 torch ops on 4×4 and 8×8 matrices.

    Not numpy/scipy: their OpenBLAS/LAPACK calls wake OpenBLAS's own thread pool, whose
    threads then spin on the cores that torch's OpenMP threads need (measured with
    ``scipy.linalg.expm``: the rasterizer bench's iteration 1.6× slower, its CPU time twice
    its wall time); nor ``torch.linalg.matrix_exp`` (≈ 0.1–0.2 ms for these sizes).
    """

    @staticmethod
    def forward(ctx: Any, xi: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
        rx, ry, rz, px, py, pz = xi.detach().tolist()
        X = torch.tensor([[0.0, -pz, py, rx], [pz, 0.0, -px, ry], [-py, px, 0.0, rz], [0.0, 0.0, 0.0, 0.0]],
                         dtype=torch.float64)
        x = math.sqrt(2.0 * (px * px + py * py + pz * pz) + rx * rx + ry * ry + rz * rz)  # |ξ^|_F
        E = _expm_series(X, x)
        Td = T.detach().to(torch.float64)
        ctx.saved = (X, x, E, Td)
        return (E @ Td).to(T.dtype)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, g: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        X, x, E, Td = ctx.saved
        G = g.to(torch.float64)
        g_xi = g_T = None
        if ctx.needs_input_grad[0]:
            block = torch.zeros(8, 8, dtype=torch.float64)
            block[:4, :4] = block[4:, 4:] = X.T
            block[:4, 4:] = G @ Td.T  # dL/d exp(ξ^)
            M = _expm_series(block, x)[:4, 4:].tolist()  # ⟨M, dX⟩ = dL for a change dX of ξ^
            g_xi = torch.tensor([M[0][3], M[1][3], M[2][3], M[2][1] - M[1][2], M[0][2] - M[2][0],
                                 M[1][0] - M[0][1]], dtype=g.dtype)
        if ctx.needs_input_grad[1]:
            g_T = (E.T @ G).to(g.dtype)
        return g_xi, g_T


def se3_log_torch(T: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`se3_log`: (..., 4, 4) → (..., 6) ξ = [ρ, φ].

    Args:
        T: (..., 4, 4) float32/float64 rigid transform (bottom row ignored).
        check_finite: check for NaN/inf (a host-device sync; off in hot loops).
    """
    return _se3_log(check_tensor(T, "T", "se3_log_torch", (4, 4), check_finite))


def se3_inverse_torch(T: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`se3_inverse`: (..., 4, 4) → (..., 4, 4), ``[[Rᵀ, −Rᵀt], [0, 1]]``."""
    return _se3_inverse(check_tensor(T, "T", "se3_inverse_torch", (4, 4), check_finite))


def se3_compose_torch(*Ts: torch.Tensor, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`se3_compose`: product of (..., 4, 4) tensors, broadcast."""
    if not Ts:
        raise InputError("se3_compose_torch: needs at least one pose")
    out = check_tensor(Ts[0], "Ts[0]", "se3_compose_torch", (4, 4), check_finite)
    for i, T in enumerate(Ts[1:], 1):
        out = out @ check_tensor(T, f"Ts[{i}]", "se3_compose_torch", (4, 4), check_finite)
    return out


def quat_wxyz_to_matrix_torch(q: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`quat_wxyz_to_matrix`: (..., 4) → (..., 3, 3); q normalised first.

    The gradient is that of the normalised quaternion (3DGS convention), so an
    unnormalised Gaussian rotation parameter can be optimised directly. A zero
    quaternion gives NaN (not checked: it would need a device sync).
    """
    q = check_tensor(q, "q", "quat_wxyz_to_matrix_torch", (4,), check_finite)
    return _quat_matrix(q / torch.linalg.vector_norm(q, dim=-1, keepdim=True))


def matrix_to_quat_wxyz_torch(R: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`matrix_to_quat_wxyz`: (..., 3, 3) → (..., 4), sign w >= 0."""
    R = check_tensor(R, "R", "matrix_to_quat_wxyz_torch", (3, 3), check_finite)
    return _canonical_quat_sign(_shepperd(R))
