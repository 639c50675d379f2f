"""Closed-form weighted alignment of two 3D point sets (Umeyama 1991).

S. Umeyama, "Least-squares estimation of transformation parameters between two
point patterns", IEEE TPAMI 13(4), 1991. Equation numbers in the comments refer
to that paper; the weights generalise its uniform 1/n averages to ``w_i / Σw``.

Robust estimation (RANSAC) builds on :func:`umeyama` and returns the same
:class:`AlignResult` with ``inliers`` filled in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from t2m.errors import DegenerateError, InputError
from t2m.geometry.se3 import _as_float64

__all__ = ["AlignResult", "umeyama", "DEGENERATE_SPREAD_RATIO", "COINCIDENT_REL_TOL"]

# A point set is (near-)collinear when the spread across its principal axis is
# below this fraction of the spread along it: sqrt(λ2 / λ1) of the weighted
# covariance (scale-invariant). Rotation about that line is then undetermined.
DEGENERATE_SPREAD_RATIO = 1e-6

# A point set is (near-)coincident when its RMS spread sqrt(λ1) is below this
# fraction of the largest point norm (or is exactly zero).
COINCIDENT_REL_TOL = 1e-12


@dataclass
class AlignResult:
    """A similarity (or rigid) transform from src to dst and its fit.

    ``dst ≈ scale · rotation @ src + translation``.

    Attributes:
        T_dst_src: (4, 4) float64 ``[[scale · R, t], [0, 1]]``; a rigid pose
            (usable with ``camera.transform_points``) when ``scale == 1``.
        scale: the scale s (1.0 unless estimated).
        rmse: weighted residual RMS, ``sqrt(Σ w_i r_i² / Σ w_i)``, metres of dst.
        residuals: (N,) float64 ``r_i = ‖dst_i − (s R src_i + t)‖`` for every
            point, zero-weight ones included (for inlier tests).
        rotation: (3, 3) float64 rotation R.
        translation: (3,) float64 translation t.
        num_used: number of points with positive weight.
        inliers: (N,) bool, filled by robust estimators; None from umeyama.
    """

    T_dst_src: np.ndarray
    scale: float
    rmse: float
    residuals: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    num_used: int
    inliers: np.ndarray | None = None

    def apply(self, P_src: Any) -> np.ndarray:
        """Map (..., 3) src points to dst: ``s R P + t`` (float64)."""
        P = _as_float64(P_src, "P_src", "AlignResult.apply", (3,), allow_nan=True)
        return self.scale * P @ self.rotation.T + self.translation


def _as_points(P: Any, name: str) -> np.ndarray:
    arr = _as_float64(P, name, "umeyama", ())
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"umeyama: {name} must have shape (N, 3), got {arr.shape}")
    return arr


def _check_spread(P: np.ndarray, w: np.ndarray, name: str, ratio: float) -> None:
    """Raise DegenerateError if the positive-weight points of P are coincident or collinear."""
    mu = w @ P
    C = (P - mu).T @ ((P - mu) * w[:, None])  # weighted covariance (eq. 36, matrix form)
    lam = np.linalg.svd(C, compute_uv=False)  # λ1 >= λ2 >= λ3 >= 0
    scale = np.abs(P[w > 0]).max()
    if lam[0] <= 0.0 or np.sqrt(lam[0]) <= COINCIDENT_REL_TOL * scale:
        raise DegenerateError(f"umeyama: all {name} points (with positive weight) coincide; "
                              f"the transform is undefined")
    if np.sqrt(max(lam[1], 0.0) / lam[0]) < ratio:
        raise DegenerateError(f"umeyama: the {name} points are (nearly) collinear "
                              f"(spread ratio sqrt(λ2/λ1) = {np.sqrt(max(lam[1], 0.0) / lam[0]):.2g} "
                              f"< {ratio:g}); rotation about the line is undefined")


def umeyama(src: Any, dst: Any, weights: Any = None, with_scale: bool = False, *,
            spread_ratio: float = DEGENERATE_SPREAD_RATIO) -> AlignResult:
    """Least-squares similarity (or rigid) transform with ``dst ≈ s R src + t``.

    Minimises ``Σ w_i ‖dst_i − (s R src_i + t)‖²`` in closed form; R is a proper
    rotation (det +1) even when the best orthogonal fit would be a reflection.

    Args:
        src: (N, 3) points in the source frame, metres.
        dst: (N, 3) corresponding points in the destination frame.
        weights: (N,) non-negative finite weights, or None for all ones.
            Points with weight 0 do not influence the estimate at all.
        with_scale: estimate s (Sim(3)); otherwise s = 1 (SE(3)).
        spread_ratio: degeneracy threshold on sqrt(λ2/λ1) of each point set's
            weighted covariance (default ``DEGENERATE_SPREAD_RATIO``); a robust
            estimator may pass a stricter one for minimal samples.

    Returns:
        AlignResult with ``T_dst_src``, scale, rmse and per-point residuals.

    Raises:
        InputError: shapes differ or are not (N, 3); NaN/inf in points; negative
            or non-finite weights.
        DegenerateError: fewer than 3 points with positive weight, or src or dst
            (near-)coincident or (near-)collinear.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> src = rng.normal(size=(10, 3))
        >>> res = umeyama(src, src + [1.0, 2.0, 3.0])
        >>> np.round(res.translation, 9).tolist()
        [1.0, 2.0, 3.0]
    """
    src = _as_points(src, "src")
    dst = _as_points(dst, "dst")
    if src.shape != dst.shape:
        raise InputError(f"umeyama: src and dst must have the same shape (N, 3), got "
                         f"{src.shape} and {dst.shape}")
    n = src.shape[0]
    if weights is None:
        w = np.ones(n)
    else:
        w = _as_float64(weights, "weights", "umeyama", (n,), batched=False)
        if (w < 0).any():
            raise InputError("umeyama: weights must be >= 0")
    used = int(np.count_nonzero(w > 0))
    if used < 3:
        raise DegenerateError(f"umeyama: needs at least 3 points with positive weight, got {used}")
    wn = w / w.sum()

    _check_spread(src, wn, "src", spread_ratio)
    _check_spread(dst, wn, "dst", spread_ratio)

    # means, eqs. 34–35
    mu_x = wn @ src
    mu_y = wn @ dst
    xc, yc = src - mu_x, dst - mu_y
    # variance of src, eq. 36
    var_x = float(wn @ np.sum(xc * xc, axis=1))
    # covariance Σ_xy = Σ w_i (y_i − μ_y)(x_i − μ_x)ᵀ, eq. 38
    cov = yc.T @ (xc * wn[:, None])
    U, D, Vt = np.linalg.svd(cov)  # eq. 39 context: Σ_xy = U D Vᵀ
    # S = diag(1, 1, −1) when det(U) det(V) < 0 (eq. 43), preventing a reflection
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[2] = -1.0
    R = (U * S) @ Vt  # eq. 40
    s = float(np.dot(D, S) / var_x) if with_scale else 1.0  # eq. 42
    t = mu_y - s * R @ mu_x  # eq. 41

    residuals = np.linalg.norm(dst - (s * src @ R.T + t), axis=1)
    rmse = float(np.sqrt(wn @ (residuals * residuals)))
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = t
    return AlignResult(T_dst_src=T, scale=s, rmse=rmse, residuals=residuals, rotation=R,
                       translation=t, num_used=used)
