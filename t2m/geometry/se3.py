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

References: J. Solà, J. Deray, D. Atchuthan, "A micro Lie theory for state
estimation in robotics" (2018), eqs. 77 (SO(3) exp), 79 (log), 174 (V), 175
(SE(3) exp); T. Barfoot, "State Estimation for Robotics" (2017), §7.1.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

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

# A rotation matrix given to a numpy function may differ from orthonormal by this
# much (max |RᵀR − I|): poses read from text files carry ~1e-7 rounding.
ROTATION_ORTHO_TOL = 1e-5

# Below these angles (rad) the exp/log coefficients use their Taylor series
# (terms up to θ⁶: the remainder is < 1e-20 in float64 and < 1e-12 in float32,
# and above the threshold the closed forms lose no more than a few ulps).
_SMALL_ANGLE = {np.dtype(np.float64): 1e-2, np.dtype(np.float32): 0.2}
_SMALL_ANGLE_TORCH = {torch.float64: 1e-2, torch.float32: 0.2}

# When cos θ is below this (θ ≳ 2.69 rad) so3_log reads the rotation axis from
# the symmetric part (R + Rᵀ)/2, whose axis information does not vanish at π,
# instead of the antisymmetric part, which does (it scales with sin θ).
_NEAR_PI_COS = -0.9

# A quaternion must have at least this norm to be normalised.
_QUAT_MIN_NORM = 1e-12


# ----------------------------------------------------------------------------
# contract checks (shared by camera.py and align.py)
# ----------------------------------------------------------------------------


def _shape_str(tail: tuple[int, ...], batched: bool) -> str:
    inner = ", ".join(str(d) for d in tail)
    if batched:
        return f"(..., {inner})"
    return f"({inner},)" if len(tail) == 1 else f"({inner})"


def _as_float64(x: Any, name: str, fn: str, tail: tuple[int, ...], batched: bool = True,
                allow_nan: bool = False) -> np.ndarray:
    """Return ``x`` as a float64 array whose trailing shape is ``tail``.

    Raises:
        InputError: naming ``fn`` and ``name`` when ``x`` is not numeric, has the
            wrong shape or holds non-finite values (NaN allowed if ``allow_nan``).
    """
    if isinstance(x, torch.Tensor):
        raise InputError(f"{fn}: {name} must be a numpy array, got a torch.Tensor "
                         f"(use the *_torch function)")
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{fn}: {name} must be a numeric array, got {type(x).__name__}") from None
    ok = arr.ndim >= len(tail) if batched else arr.ndim == len(tail)
    if ok and tail:
        ok = arr.shape[arr.ndim - len(tail):] == tail
    if not ok:
        raise InputError(f"{fn}: {name} must have shape {_shape_str(tail, batched)}, "
                         f"got {tuple(arr.shape)}")
    bad = ~np.isfinite(arr)
    if allow_nan:
        bad &= ~np.isnan(arr)
    if bad.any():
        raise InputError(f"{fn}: {name} must be finite, got {int(bad.sum())} non-finite value(s)")
    return arr


def _check_rotation(R: np.ndarray, name: str, fn: str) -> None:
    """Raise InputError unless every matrix in ``R`` (..., 3, 3) is a rotation."""
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3))
    if err.size and err.max() > ROTATION_ORTHO_TOL:
        raise InputError(f"{fn}: {name} must be a rotation matrix (RᵀR = I within "
                         f"{ROTATION_ORTHO_TOL:g}), got max |RᵀR − I| = {err.max():.3g}")
    if R.size and (np.linalg.det(R) <= 0).any():
        raise InputError(f"{fn}: {name} must be a rotation matrix with det(R) = +1, "
                         f"got a reflection")


def _as_pose(T: Any, name: str, fn: str) -> np.ndarray:
    """Return ``T`` as a float64 (..., 4, 4) rigid transform, or raise InputError."""
    arr = _as_float64(T, name, fn, (4, 4))
    bottom = arr[..., 3, :]
    if np.abs(bottom - np.array([0.0, 0.0, 0.0, 1.0])).max(initial=0.0) > ROTATION_ORTHO_TOL:
        raise InputError(f"{fn}: {name} must have bottom row [0, 0, 0, 1]")
    _check_rotation(arr[..., :3, :3], f"{name}[..., :3, :3]", fn)
    return arr


def _check_tensor(x: Any, name: str, fn: str, tail: tuple[int, ...],
                  check_finite: bool = True) -> torch.Tensor:
    """Check a float32/float64 tensor with trailing shape ``tail``; return it."""
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{fn}: {name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype not in (torch.float32, torch.float64):
        raise InputError(f"{fn}: {name} must be float32 or float64, got {x.dtype}")
    if x.ndim < len(tail) or tuple(x.shape[x.ndim - len(tail):]) != tail:
        raise InputError(f"{fn}: {name} must have shape {_shape_str(tail, True)}, "
                         f"got {tuple(x.shape)}")
    # .item() synchronises with the device; pass check_finite=False in hot loops.
    if check_finite and not bool(torch.isfinite(x).all().item()):
        raise InputError(f"{fn}: {name} must be finite")
    return x


# ----------------------------------------------------------------------------
# numpy
# ----------------------------------------------------------------------------


def _hat3(v: np.ndarray) -> np.ndarray:
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack([np.stack([o, -z, y], -1),
                     np.stack([z, o, -x], -1),
                     np.stack([-y, x, o], -1)], -2)


def _vee3(M: np.ndarray) -> np.ndarray:
    # Antisymmetrises first, so vee(R - Rᵀ) and vee(hat(v)) both read correctly.
    return 0.5 * np.stack([M[..., 2, 1] - M[..., 1, 2],
                           M[..., 0, 2] - M[..., 2, 0],
                           M[..., 1, 0] - M[..., 0, 1]], -1)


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
    arr = _as_float64(v, "v", "hat", ())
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
    arr = _as_float64(M, "M", "vee", ())
    if arr.ndim < 2 or arr.shape[-2:] not in ((3, 3), (4, 4)):
        raise InputError(f"vee: M must have shape (..., 3, 3) or (..., 4, 4), got {tuple(arr.shape)}")
    if arr.shape[-1] == 3:
        return _vee3(arr)
    return np.concatenate([arr[..., :3, 3], _vee3(arr[..., :3, :3])], -1)


def _exp_coeffs(theta2: np.ndarray, small: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A = sin θ/θ, B = (1 − cos θ)/θ², C = (θ − sin θ)/θ³ for θ² (any shape)."""
    is_small = theta2 < small * small
    t2 = np.where(is_small, 1.0, theta2)
    th = np.sqrt(t2)
    s, half = np.sin(th), np.sin(0.5 * th)
    a_big = s / th
    b_big = 2.0 * half * half / t2  # 1 − cos θ = 2 sin²(θ/2): no cancellation
    c_big = (th - s) / (t2 * th)
    x = theta2
    a_small = 1.0 - x / 6.0 * (1.0 - x / 20.0 * (1.0 - x / 42.0))
    b_small = 0.5 - x / 24.0 * (1.0 - x / 30.0 * (1.0 - x / 56.0))
    c_small = 1.0 / 6.0 - x / 120.0 * (1.0 - x / 42.0 * (1.0 - x / 72.0))
    return (np.where(is_small, a_small, a_big), np.where(is_small, b_small, b_big),
            np.where(is_small, c_small, c_big))


def so3_exp(phi: Any) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues; Solà eq. 77).

    Args:
        phi: (..., 3) rotation vector, axis × angle in radians.

    Returns:
        (..., 3, 3) float64 rotation matrix.
    """
    phi = _as_float64(phi, "phi", "so3_exp", (3,))
    theta2 = np.sum(phi * phi, -1)[..., None, None]
    A, B, _ = _exp_coeffs(theta2, _SMALL_ANGLE[np.dtype(np.float64)])
    K = _hat3(phi)
    return np.eye(3) + A * K + B * (K @ K)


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
    R = _as_float64(R, "R", "so3_log", (3, 3))
    _check_rotation(R, "R", "so3_log")
    return _so3_log(R)


def se3_exp(xi: Any) -> np.ndarray:
    """Pose of a twist ξ = [ρ, φ] (Solà eqs. 174–175).

    Args:
        xi: (..., 6) twist, ρ in metres, φ in radians.

    Returns:
        (..., 4, 4) float64 pose ``[[exp(φ^), V(φ) ρ], [0, 1]]``.
    """
    xi = _as_float64(xi, "xi", "se3_exp", (6,))
    rho, phi = xi[..., :3], xi[..., 3:]
    theta2 = np.sum(phi * phi, -1)[..., None, None]
    A, B, C = _exp_coeffs(theta2, _SMALL_ANGLE[np.dtype(np.float64)])
    K = _hat3(phi)
    K2 = K @ K
    I = np.eye(3)
    R = I + A * K + B * K2
    V = I + B * K + C * K2
    T = np.zeros(xi.shape[:-1] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = (V @ rho[..., None])[..., 0]
    T[..., 3, 3] = 1.0
    return T


def _vinv_coeff(theta2: np.ndarray) -> np.ndarray:
    """D = (1 − (θ/2) cot(θ/2)) / θ², so that V⁻¹ = I − φ^/2 + D φ^²."""
    small = _SMALL_ANGLE[np.dtype(np.float64)]
    is_small = theta2 < small * small
    t2 = np.where(is_small, 1.0, theta2)
    half = 0.5 * np.sqrt(t2)
    d_big = (1.0 - half * np.cos(half) / np.sin(half)) / t2
    x = theta2
    d_small = 1.0 / 12.0 + x / 720.0 + x * x / 30240.0 + x ** 3 / 1209600.0
    return np.where(is_small, d_small, d_big)


def se3_log(T: Any) -> np.ndarray:
    """Twist ξ = [ρ, φ] of a pose, ``se3_exp(se3_log(T)) ≈ T``.

    Args:
        T: (..., 4, 4) rigid transform.

    Returns:
        (..., 6) float64 twist; ρ = V(φ)⁻¹ t (metres), φ = log(R) (radians).
    """
    T = _as_pose(T, "T", "se3_log")
    phi = _so3_log(T[..., :3, :3])
    theta2 = np.sum(phi * phi, -1)[..., None, None]
    K = _hat3(phi)
    Vinv = np.eye(3) - 0.5 * K + _vinv_coeff(theta2) * (K @ K)
    rho = (Vinv @ T[..., :3, 3:4])[..., 0]
    return np.concatenate([rho, phi], -1)


def se3_inverse(T: Any) -> np.ndarray:
    """Inverse of a rigid transform, ``[[Rᵀ, −Rᵀ t], [0, 1]]``.

    Args:
        T: (..., 4, 4) rigid transform ``T_a_b``.

    Returns:
        (..., 4, 4) float64 ``T_b_a``.
    """
    T = _as_pose(T, "T", "se3_inverse")
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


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
    out = _as_pose(Ts[0], "Ts[0]", "se3_compose")
    for i, T in enumerate(Ts[1:], 1):
        T = _as_pose(T, f"Ts[{i}]", "se3_compose")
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
    T = _as_pose(T, "T", "se3_adjoint")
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
    q = _as_float64(q, "q", "quat_wxyz_to_matrix", (4,))
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if (n < _QUAT_MIN_NORM).any():
        raise InputError("quat_wxyz_to_matrix: q must have a nonzero norm")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _canonical_quat_sign(q: np.ndarray) -> np.ndarray:
    """Flip q so that w > 0, or, when w == 0, the first nonzero of x, y, z is > 0."""
    lead = q[..., 0].copy()
    for k in (1, 2, 3):
        lead = np.where(lead == 0.0, q[..., k], lead)
    return np.where((lead < 0.0)[..., None], -q, q)


def matrix_to_quat_wxyz(R: Any) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix, canonical sign w >= 0.

    Uses Shepperd's method (the largest of 1 + tr R and 1 + 2 R_ii as pivot), so
    it is accurate at every angle, 180° included.

    Args:
        R: (..., 3, 3) rotation matrix.

    Returns:
        (..., 4) float64 unit quaternion with w >= 0.
    """
    R = _as_float64(R, "R", "matrix_to_quat_wxyz", (3, 3))
    _check_rotation(R, "R", "matrix_to_quat_wxyz")
    return _canonical_quat_sign(_shepperd(R, np))


def _shepperd(R: Any, xp: Any) -> Any:
    """Shepperd's quaternion of R (numpy array or tensor; ``xp`` is np or torch)."""
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    stack = np.stack if xp is np else torch.stack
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
    return best / (2.0 * torch.sqrt(piv.clamp_min(torch.finfo(R.dtype).tiny)))


def project_to_so3(M: Any) -> np.ndarray:
    """Nearest rotation (Frobenius norm) to a 3×3 matrix, via SVD.

    Useful for re-orthonormalising rotations read from files with few digits.

    Args:
        M: (..., 3, 3) matrix, close to a rotation.

    Returns:
        (..., 3, 3) float64 rotation matrix, ``U diag(1, 1, det(U Vᵀ)) Vᵀ``.
    """
    M = _as_float64(M, "M", "project_to_so3", (3, 3))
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
    R = _as_float64(R, "R", "make_pose", (3, 3))
    t = _as_float64(t, "t", "make_pose", (3,))
    _check_rotation(R, "R", "make_pose")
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
    T_a = _as_pose(T_a, "T_a", "pose_distance")
    T_b = _as_pose(T_b, "T_b", "pose_distance")
    T_ab = se3_inverse(T_a) @ T_b
    trans = np.linalg.norm(T_ab[..., :3, 3], axis=-1)
    rot = np.linalg.norm(_so3_log(T_ab[..., :3, :3]), axis=-1)
    return trans[()], rot[()]


# ----------------------------------------------------------------------------
# torch (differentiable, dtype- and device-preserving)
# ----------------------------------------------------------------------------


def _hat3_t(v: torch.Tensor) -> torch.Tensor:
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack([o, -z, y], -1),
                        torch.stack([z, o, -x], -1),
                        torch.stack([-y, x, o], -1)], -2)


def _vee3_t(M: torch.Tensor) -> torch.Tensor:
    return 0.5 * torch.stack([M[..., 2, 1] - M[..., 1, 2],
                              M[..., 0, 2] - M[..., 2, 0],
                              M[..., 1, 0] - M[..., 0, 1]], -1)


def _eye_like(x: torch.Tensor, n: int) -> torch.Tensor:
    return torch.eye(n, dtype=x.dtype, device=x.device)


def hat_torch(v: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`hat` for (..., 3) → (..., 3, 3); dtype and device kept."""
    v = _check_tensor(v, "v", "hat_torch", (3,), check_finite)
    return _hat3_t(v)


def vee_torch(M: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`vee` for (..., 3, 3) → (..., 3) (antisymmetric part)."""
    M = _check_tensor(M, "M", "vee_torch", (3, 3), check_finite)
    return _vee3_t(M)


def _exp_coeffs_t(theta2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    small = _SMALL_ANGLE_TORCH[theta2.dtype]
    is_small = theta2 < small * small
    # "Double where": the closed forms only ever see θ² >= small², so neither
    # their values nor their gradients can be inf/NaN where the series is used.
    t2 = torch.where(is_small, torch.ones_like(theta2), theta2)
    th = torch.sqrt(t2)
    s, half = torch.sin(th), torch.sin(0.5 * th)
    a_big = s / th
    b_big = 2.0 * half * half / t2
    c_big = (th - s) / (t2 * th)
    x = theta2
    a_small = 1.0 - x / 6.0 * (1.0 - x / 20.0 * (1.0 - x / 42.0))
    b_small = 0.5 - x / 24.0 * (1.0 - x / 30.0 * (1.0 - x / 56.0))
    c_small = 1.0 / 6.0 - x / 120.0 * (1.0 - x / 42.0 * (1.0 - x / 72.0))
    return (torch.where(is_small, a_small, a_big), torch.where(is_small, b_small, b_big),
            torch.where(is_small, c_small, c_big))


def so3_exp_torch(phi: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`so3_exp`: (..., 3) → (..., 3, 3), differentiable at φ = 0.

    Args:
        phi: (..., 3) float32/float64 rotation vector, radians.
        check_finite: check for NaN/inf (a host-device sync; off in hot loops).
    """
    phi = _check_tensor(phi, "phi", "so3_exp_torch", (3,), check_finite)
    theta2 = (phi * phi).sum(-1)[..., None, None]
    A, B, _ = _exp_coeffs_t(theta2)
    K = _hat3_t(phi)
    return _eye_like(phi, 3) + A * K + B * (K @ K)


def _so3_log_t(R: torch.Tensor) -> torch.Tensor:
    small = _SMALL_ANGLE_TORCH[R.dtype]
    w = 2.0 * _vee3_t(R)  # 2 sin θ · axis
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
    I = _eye_like(R, 3)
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
    R = _check_tensor(R, "R", "so3_log_torch", (3, 3), check_finite)
    return _so3_log_t(R)


def _pose_t(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    top = torch.cat([R, t[..., None]], -1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom = torch.cat([bottom[..., :3], torch.ones_like(bottom[..., 3:])], -1)
    return torch.cat([top, bottom], -2)


def se3_exp_torch(xi: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`se3_exp`: (..., 6) ξ = [ρ, φ] → (..., 4, 4).

    Finite, correct gradients at ξ = 0 exactly (the mapper's δξ starts there).

    Args:
        xi: (..., 6) float32/float64 twist, ρ in metres, φ in radians.
        check_finite: check for NaN/inf (a host-device sync; off in hot loops).
    """
    xi = _check_tensor(xi, "xi", "se3_exp_torch", (6,), check_finite)
    rho, phi = xi[..., :3], xi[..., 3:]
    theta2 = (phi * phi).sum(-1)[..., None, None]
    A, B, C = _exp_coeffs_t(theta2)
    K = _hat3_t(phi)
    K2 = K @ K
    I = _eye_like(xi, 3)
    R = I + A * K + B * K2
    V = I + B * K + C * K2
    return _pose_t(R, (V @ rho[..., None])[..., 0])


def se3_log_torch(T: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`se3_log`: (..., 4, 4) → (..., 6) ξ = [ρ, φ].

    Args:
        T: (..., 4, 4) float32/float64 rigid transform (bottom row ignored).
        check_finite: check for NaN/inf (a host-device sync; off in hot loops).
    """
    T = _check_tensor(T, "T", "se3_log_torch", (4, 4), check_finite)
    phi = _so3_log_t(T[..., :3, :3])
    theta2 = (phi * phi).sum(-1)[..., None, None]
    small = _SMALL_ANGLE_TORCH[T.dtype]
    is_small = theta2 < small * small
    t2 = torch.where(is_small, torch.ones_like(theta2), theta2)
    half = 0.5 * torch.sqrt(t2)
    d_big = (1.0 - half * torch.cos(half) / torch.sin(half)) / t2
    x = theta2
    d_small = 1.0 / 12.0 + x / 720.0 + x * x / 30240.0 + x ** 3 / 1209600.0
    D = torch.where(is_small, d_small, d_big)
    K = _hat3_t(phi)
    Vinv = _eye_like(T, 3) - 0.5 * K + D * (K @ K)
    rho = (Vinv @ T[..., :3, 3:4])[..., 0]
    return torch.cat([rho, phi], -1)


def se3_inverse_torch(T: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`se3_inverse`: (..., 4, 4) → (..., 4, 4), ``[[Rᵀ, −Rᵀt], [0, 1]]``."""
    T = _check_tensor(T, "T", "se3_inverse_torch", (4, 4), check_finite)
    Rt = T[..., :3, :3].transpose(-1, -2)
    return _pose_t(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def se3_compose_torch(*Ts: torch.Tensor, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`se3_compose`: product of (..., 4, 4) tensors, broadcast."""
    if not Ts:
        raise InputError("se3_compose_torch: needs at least one pose")
    out = _check_tensor(Ts[0], "Ts[0]", "se3_compose_torch", (4, 4), check_finite)
    for i, T in enumerate(Ts[1:], 1):
        out = out @ _check_tensor(T, f"Ts[{i}]", "se3_compose_torch", (4, 4), check_finite)
    return out


def quat_wxyz_to_matrix_torch(q: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`quat_wxyz_to_matrix`: (..., 4) → (..., 3, 3); q normalised first.

    The gradient is that of the normalised quaternion (3DGS convention), so an
    unnormalised Gaussian rotation parameter can be optimised directly. A zero
    quaternion gives NaN (not checked: it would need a device sync).
    """
    q = _check_tensor(q, "q", "quat_wxyz_to_matrix_torch", (4,), check_finite)
    w, x, y, z = (q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)).unbind(-1)
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat_wxyz_torch(R: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`matrix_to_quat_wxyz`: (..., 3, 3) → (..., 4), sign w >= 0."""
    R = _check_tensor(R, "R", "matrix_to_quat_wxyz_torch", (3, 3), check_finite)
    q = _shepperd(R, torch)
    lead = q[..., 0]
    for k in (1, 2, 3):
        lead = torch.where(lead == 0.0, q[..., k], lead)
    return torch.where((lead < 0.0)[..., None], -q, q)
