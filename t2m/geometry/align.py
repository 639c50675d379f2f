"""Closed-form weighted alignment of two 3D point sets (Umeyama 1991).

S. Umeyama, "Least-squares estimation of transformation parameters between two
point patterns", IEEE TPAMI 13(4), 1991. Equation numbers in the comments refer
to that paper; the weights generalise its uniform 1/n averages to ``w_i / Σw``.

Robust estimation (:func:`estimate_rigid_robust`: RANSAC on minimal 3-point
samples, then confidence-weighted IRLS Umeyama with a Huber or Cauchy kernel)
builds on :func:`umeyama` and returns the same :class:`AlignResult` with
``inliers``, ``sigma`` and ``covariance`` filled in. :func:`lift_correspondences`
turns tracked pixel pairs and two depth maps into the 3D point pairs it takes
(paper §2.1, eq. 2); :class:`LiftLimits` is its one validity rule, with the
front end's and the mapper's values as two named instances.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from t2m.checks import as_float64
from t2m.config import AlignConfig
from t2m.errors import DegenerateError, InputError
from t2m.options import RansacSampler, RobustKernel, choices

__all__ = [
    "AlignResult",
    "umeyama",
    "estimate_rigid_robust",
    "lift_correspondences",
    "LiftLimits",
    "FRONTEND_LIFT_LIMITS",
    "MAPPER_LIFT_LIMITS",
    "rigid_covariance",
    "ROBUST_KERNELS",
    "SAMPLERS",
    "DEGENERATE_SPREAD_RATIO",
    "COINCIDENT_REL_TOL",
    "SAMPLE_SPREAD_RATIO",
]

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
        sigma: residual scale (metres), filled by robust estimators: the
            per-axis weighted residual std over the inliers,
            ``sqrt(Σ w r² / (3n − 6))`` (r = residual norm).
        covariance: (6, 6) float64 covariance of the rigid estimate, filled by
            robust estimators, for a **right** perturbation
            ``T_dst_src = T̂ exp(ξ^)`` with ``ξ = [ρ, φ]`` (t2m order) — the
            convention of a GTSAM BetweenFactor on this relative pose once the
            blocks are swapped to GTSAM's [rotation, translation].
        iterations: RANSAC hypotheses evaluated (robust estimators).
    """

    T_dst_src: np.ndarray
    scale: float
    rmse: float
    residuals: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    num_used: int
    inliers: np.ndarray | None = None
    sigma: float | None = None
    covariance: np.ndarray | None = None
    iterations: int = 0

    def apply(self, P_src: Any) -> np.ndarray:
        """Map (..., 3) src points to dst: ``s R P + t`` (float64)."""
        P = as_float64(P_src, "P_src", "AlignResult.apply", (3,), allow_nan=True)
        return self.scale * P @ self.rotation.T + self.translation


def _as_points(P: Any, name: str) -> np.ndarray:
    arr = as_float64(P, name, "umeyama", ())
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
        w = as_float64(weights, "weights", "umeyama", (n,), batched=False)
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


# ----------------------------------------------------------------------------
# robust rigid estimation: RANSAC (minimal 3-point samples) + IRLS Umeyama
# ----------------------------------------------------------------------------

ROBUST_KERNELS = choices(RobustKernel)
SAMPLERS = choices(RansacSampler)

# A minimal sample is rejected as degenerate when its triangle is this thin:
# sqrt(λ2/λ1) of its src covariance below the ratio (an equilateral triangle
# gives 1, three collinear points 0).
SAMPLE_SPREAD_RATIO = 0.05

# Tuning constants of the kernels for 95 % efficiency on Gaussian residuals
# (Huber 1964; Holland & Welsch 1977), in units of the residual scale.
_HUBER_K = 1.345
_CAUCHY_C = 2.3849

# The residual scale is floored at this fraction of the inlier threshold, so
# noise-free data (σ → 0) does not make every point an outlier of the kernel.
_SIGMA_FLOOR_REL = 1e-3

# Hypotheses scored per vectorised batch of the RANSAC loop.
_BATCH = 64

# IRLS stops when the pose changes by less than this (rad + m).
_IRLS_TOL = 1e-12


def _kabsch_batch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unweighted rigid fits ``B ≈ R A + t`` of (S, k, 3) sample sets, batched (Umeyama eqs. 38–41)."""
    ma, mb = A.mean(1), B.mean(1)
    cov = np.einsum("ski,skj->sij", B - mb[:, None], A - ma[:, None])
    U, _, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    d[d == 0] = 1.0
    U[:, :, 2] *= d[:, None]  # S = diag(1, 1, det) (eq. 43)
    R = U @ Vt
    t = mb - np.einsum("sij,sj->si", R, ma)
    return R, t


def _kernel_weights(u: np.ndarray, kernel: RobustKernel) -> np.ndarray:
    """IRLS weights ψ(u)/u of a residual in units of the scale."""
    if kernel == "huber":
        return np.where(u <= _HUBER_K, 1.0, _HUBER_K / np.maximum(u, 1e-300))
    if kernel == "cauchy":
        return 1.0 / (1.0 + (u / _CAUCHY_C) ** 2)
    return np.ones_like(u)


def rigid_covariance(res: AlignResult, src: Any, weights: Any) -> tuple[np.ndarray, float]:
    """Gauss–Newton covariance of a rigid fit and its residual scale.

    Model: ``dst_k = T src_k + n_k`` with ``n_k ~ N(0, σ²/w_k I₃)``. With the
    right perturbation ``T = T̂ exp(ξ^)``, ``ξ = [ρ, φ]``, the residual
    ``r_k = dst_k − T̂ exp(ξ^) src_k`` has the Jacobian
    ``J_k = [−R̂, R̂ [src_k]×]``; then ``Σ = σ² (Σ_k w_k J_kᵀ J_k)⁻¹`` with
    ``σ² = Σ w_k ‖r_k‖² / (3n − 6)`` (weights normalised to mean 1).

    Args:
        res: a rigid AlignResult (scale 1).
        src: (N, 3) source points the fit used.
        weights: (N,) final weights (0 = not used).

    Returns:
        ``(covariance (6, 6), sigma)``.

    Raises:
        DegenerateError: fewer than 3 weighted points or a singular information matrix.
    """
    src = _as_points(src, "src")
    w = np.asarray(weights, dtype=np.float64)
    used = w > 0
    n = int(used.sum())
    if n < 3:
        raise DegenerateError(f"rigid_covariance: needs at least 3 weighted points, got {n}")
    wn = w[used] * (n / w[used].sum())
    P = src[used]
    R = res.rotation
    r = res.residuals[used]
    sigma2 = float(wn @ (r * r)) / max(3 * n - 6, 1)
    # J_k = [−R, R [p]×]; JᵀJ = [[I, −[p]×], [[p]×ᵀ... ]] — built explicitly for clarity.
    px = np.zeros((n, 3, 3))
    px[:, 0, 1], px[:, 0, 2] = -P[:, 2], P[:, 1]
    px[:, 1, 0], px[:, 1, 2] = P[:, 2], -P[:, 0]
    px[:, 2, 0], px[:, 2, 1] = -P[:, 1], P[:, 0]
    J = np.concatenate([np.broadcast_to(-R, (n, 3, 3)), R @ px], axis=2)  # (n, 3, 6)
    H = np.einsum("n,nki,nkj->ij", wn, J, J)
    try:
        cov = sigma2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        raise DegenerateError("rigid_covariance: the information matrix is singular") from None
    if not np.isfinite(cov).all():
        raise DegenerateError("rigid_covariance: the information matrix is singular")
    return 0.5 * (cov + cov.T), float(np.sqrt(sigma2))


def _ransac_hypothesis(src: np.ndarray, dst: np.ndarray, cand: np.ndarray, conf: np.ndarray,
                       threshold: float, max_iterations: int, confidence_level: float,
                       rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """MSAC over minimal 3-point samples of the candidate indices; returns (R, t, hypotheses)."""
    m = cand.size
    S, D = src[cand], dst[cand]
    cw = conf[cand]
    th2 = threshold * threshold
    best_cost, best = np.inf, None
    needed, done = max_iterations, 0
    log_fail = np.log(max(1.0 - confidence_level, 1e-300))
    while done < min(needed, max_iterations):
        b = min(_BATCH, max_iterations - done)
        # three distinct indices per sample (rejection of repeats is rare at m >> 3)
        idx = rng.integers(0, m, size=(b, 3))
        idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])]
        done += b
        if idx.shape[0] == 0:
            continue
        A, B = S[idx], D[idx]
        # pre-test: a rigid motion keeps the three pairwise distances
        da = np.linalg.norm(A - A[:, [1, 2, 0]], axis=2)
        db = np.linalg.norm(B - B[:, [1, 2, 0]], axis=2)
        ok = (np.abs(da - db) < 2.0 * threshold).all(1)
        # degenerate (thin / collinear) samples
        e1, e2 = A[:, 1] - A[:, 0], A[:, 2] - A[:, 0]
        area2 = np.linalg.norm(np.cross(e1, e2), axis=1)
        longest = np.maximum(da.max(1), 1e-300)
        ok &= area2 / (longest * longest) > SAMPLE_SPREAD_RATIO
        if not ok.any():
            continue
        R, t = _kabsch_batch(A[ok], B[ok])
        pred = np.einsum("sij,nj->sni", R, S) + t[:, None]
        r2 = np.sum((D[None] - pred) ** 2, axis=2)  # (s, m)
        cost = (cw[None] * np.minimum(r2, th2)).sum(1)  # confidence-weighted MSAC
        k = int(np.argmin(cost))
        if cost[k] < best_cost:
            best_cost, best = float(cost[k]), (R[k], t[k])
            eps = float(np.mean(r2[k] < th2))
            p3 = eps ** 3
            if p3 >= 1.0 - 1e-12:
                needed = done
            elif p3 > 0.0:
                needed = int(np.ceil(log_fail / np.log(1.0 - p3)))
    if best is None:
        raise DegenerateError(f"estimate_rigid_robust: no non-degenerate minimal sample among "
                              f"{m} points in {done} draws (points collinear or inconsistent)")
    return best[0], best[1], done


def _pycolmap_hypothesis(src: np.ndarray, dst: np.ndarray, cand: np.ndarray, threshold: float,
                         max_iterations: int, confidence_level: float,
                         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    from t2m.signals import import_native

    pycolmap = import_native("pycolmap")  # its glog handler off SIGTERM

    opts = pycolmap.RANSACOptions()
    opts.max_error = float(threshold)
    opts.confidence = float(confidence_level)
    opts.max_num_trials = int(max_iterations)
    opts.min_num_trials = 0
    opts.random_seed = int(rng.integers(0, 2**31 - 1))
    out = pycolmap.estimate_rigid3d_robust(src[cand], dst[cand], opts)
    if out is None:
        raise DegenerateError("estimate_rigid_robust: pycolmap found no rigid transform "
                              f"among {cand.size} points")
    M = np.asarray(out["tgt_from_src"].matrix())
    return M[:, :3].copy(), M[:, 3].copy(), 0


def _check_robust_inputs(fn: str, P_src: Any, P_dst: Any, confidence: Any, threshold: float,
                         confidence_level: float, kernel: RobustKernel, sampler: RansacSampler,
                         max_iterations: int, irls_iterations: int,
                         min_inliers: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate the arguments of :func:`estimate_rigid_robust`; returns (src, dst, conf) as float64.

    Raises InputError on bad shapes, negative confidences or bad parameters.
    """
    src = as_float64(P_src, "P_src", fn, (), allow_nan=True)
    dst = as_float64(P_dst, "P_dst", fn, (), allow_nan=True)
    if src.ndim != 2 or src.shape[1] != 3 or src.shape != dst.shape:
        raise InputError(f"{fn}: P_src and P_dst must both have shape (N, 3), got "
                         f"{src.shape} and {dst.shape}")
    n = src.shape[0]
    if confidence is None:
        conf = np.ones(n)
    else:
        conf = as_float64(confidence, "confidence", fn, (n,), batched=False)
        if (conf < 0).any():
            raise InputError(f"{fn}: confidence must be >= 0")
    if not threshold > 0 or not np.isfinite(threshold):
        raise InputError(f"{fn}: threshold must be a positive distance in metres, got {threshold}")
    if not 0.0 < confidence_level < 1.0:
        raise InputError(f"{fn}: confidence_level must be in (0, 1), got {confidence_level}")
    if kernel not in ROBUST_KERNELS:
        raise InputError(f"{fn}: kernel must be one of {ROBUST_KERNELS}, got {kernel!r}")
    if sampler not in SAMPLERS:
        raise InputError(f"{fn}: sampler must be one of {SAMPLERS}, got {sampler!r}")
    if max_iterations < 1 or irls_iterations < 1 or min_inliers < 3:
        raise InputError(f"{fn}: need max_iterations >= 1, irls_iterations >= 1 and "
                         f"min_inliers >= 3, got {max_iterations}, {irls_iterations}, {min_inliers}")
    return src, dst, conf


def _masked_residuals(src_v: np.ndarray, dst_v: np.ndarray, valid: np.ndarray,
                      R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Point distances ``‖dst − (R src + t)‖`` (N,), with ``inf`` at the invalid rows."""
    r = np.linalg.norm(dst_v - (src_v @ R.T + t), axis=1)
    r[~valid] = np.inf
    return r


def _irls_refine(fn: str, src_v: np.ndarray, dst_v: np.ndarray, valid: np.ndarray, conf: np.ndarray,
                 R: np.ndarray, t: np.ndarray, threshold: float, kernel: RobustKernel,
                 irls_iterations: int, min_inliers: int) -> tuple[AlignResult, np.ndarray, np.ndarray]:
    """IRLS stage of :func:`estimate_rigid_robust` from the hypothesis (R, t).

    Weighted Umeyama on the points within ``threshold``, weights ``ω_k · ψ(u_k)/u_k``
    with a MAD scale; returns (last Umeyama result, its residuals (N,), last weights (N,)).
    Raises DegenerateError when fewer than ``min_inliers`` points are within the threshold.
    """
    n = valid.shape[0]
    n_valid = int(np.count_nonzero(valid))
    r = _masked_residuals(src_v, dst_v, valid, R, t)
    sigma_floor = _SIGMA_FLOOR_REL * threshold
    res = None
    w = np.zeros(n)
    for _ in range(irls_iterations):
        inl = r < threshold
        k = int(inl.sum())
        if k < min_inliers:
            raise DegenerateError(f"{fn}: only {k} inliers within {threshold:g} m of {n_valid} "
                                  f"valid points (need {min_inliers})")
        scale = max(1.4826 * float(np.median(r[inl])), sigma_floor)
        w = np.zeros(n)
        w[inl] = conf[inl] * _kernel_weights(r[inl] / scale, kernel)
        res = umeyama(src_v, dst_v, w)
        dR = np.linalg.norm(res.rotation - R)
        dt = np.linalg.norm(res.translation - t)
        R, t = res.rotation, res.translation
        r = _masked_residuals(src_v, dst_v, valid, R, t)
        if dR + dt < _IRLS_TOL:
            break
    assert res is not None  # irls_iterations >= 1 (checked by _check_robust_inputs)
    return res, r, w


def estimate_rigid_robust(P_src: Any, P_dst: Any, confidence: Any = None, *,
                          threshold: float = 0.002, max_iterations: int = 1000,
                          confidence_level: float = 0.999, kernel: RobustKernel = "huber",
                          irls_iterations: int = 10, min_inliers: int = 6,
                          sampler: RansacSampler = "pycolmap", seed: int | np.random.Generator | None = 0
                          ) -> AlignResult:
    """Robust rigid transform ``P_dst ≈ R P_src + t`` (paper eq. 2).

    Minimises ``Σ_k ω_k ρ(‖P_dst_k − ΔT P_src_k‖)`` over SE(3): ``ω_k`` is the
    tracker confidence and ρ a robust kernel. Two stages:

    1. RANSAC (MSAC scoring, confidence-weighted) on minimal 3-point samples,
       vectorised in batches; a sample is skipped when its pairwise distances
       disagree by more than ``2·threshold`` (no rigid motion fits it) or its
       triangle is thin (``SAMPLE_SPREAD_RATIO``); the number of hypotheses
       adapts, ``N = log(1 − p) / log(1 − ε³)`` with ε the best inlier ratio.
       ``sampler="pycolmap"`` takes this stage from COLMAP's LO-RANSAC instead.
    2. IRLS: weighted Umeyama on the points within ``threshold`` with weights
       ``ω_k · ψ(u_k)/u_k``, ``u_k = r_k / σ̂`` and σ̂ = 1.4826·median of the
       inlier residuals (Huber k = 1.345, Cauchy c = 2.385); points beyond the
       threshold get weight 0 (Huber alone does not redescend, so gross
       outliers would still bias the fit by about k σ̂ each).

    Args:
        P_src: (N, 3) float points in the source frame (e.g. frame t−1), metres;
            NaN rows are ignored (invalid depth).
        P_dst: (N, 3) the corresponding points in the destination frame.
        confidence: (N,) weights ω in [0, 1] (or any non-negative), None = 1.
            Points with ω = 0 are ignored.
        threshold: inlier distance, metres (> 0).
        max_iterations: cap on the RANSAC hypotheses.
        confidence_level: p of the adaptive iteration count, in (0, 1).
        kernel: ``"huber"``, ``"cauchy"`` or ``"none"`` (plain weighted LS on inliers).
        irls_iterations: IRLS rounds (>= 1).
        min_inliers: fewer inliers than this is a DegenerateError (>= 3).
        sampler: ``"pycolmap"`` (default: COLMAP LO-RANSAC hypothesis, faster at equal
            final accuracy, tools/bench_align.py) or ``"ransac"`` (this module, the reference).
        seed: int seed or numpy Generator (None = OS entropy).

    Returns:
        AlignResult of the rigid transform with ``inliers`` (N,) bool, ``sigma``
        (m), ``covariance`` (6, 6) in [ρ, φ] order for the right perturbation,
        ``iterations`` and ``num_used`` = number of inliers.

    Raises:
        InputError: bad shapes, negative confidences or bad parameters.
        DegenerateError: fewer than 3 valid points, collinear points, or fewer
            than ``min_inliers`` inliers — never a silent identity.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> src = rng.normal(scale=0.02, size=(100, 3)) + [0, 0, 0.06]
        >>> res = estimate_rigid_robust(src, src + [0.001, 0.0, 0.0], threshold=1e-3)
        >>> bool(res.inliers.all()), (np.round(res.translation, 9) + 0.0).tolist()
        (True, [0.001, 0.0, 0.0])
    """
    fn = "estimate_rigid_robust"
    if isinstance(threshold, str) and threshold == "auto":  # an unresolved AlignConfig.threshold passed as is
        from t2m.geometry.scale import ENDOSCOPE_FALLBACK

        threshold = ENDOSCOPE_FALLBACK["align.threshold"]
    src, dst, conf = _check_robust_inputs(fn, P_src, P_dst, confidence, threshold, confidence_level,
                                          kernel, sampler, max_iterations, irls_iterations, min_inliers)
    n = src.shape[0]
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    valid = np.isfinite(src).all(1) & np.isfinite(dst).all(1) & (conf > 0)
    cand = np.flatnonzero(valid)
    if cand.size < 3:
        raise DegenerateError(f"{fn}: needs at least 3 valid points (finite, confidence > 0), "
                              f"got {cand.size} of {n}")
    src_v = np.where(valid[:, None], src, 0.0)
    dst_v = np.where(valid[:, None], dst, 0.0)
    # Whole-set degeneracy first: a collinear set has no defined rotation at all.
    w_all = valid / valid.sum()
    _check_spread(src_v, w_all, "P_src", DEGENERATE_SPREAD_RATIO)
    _check_spread(dst_v, w_all, "P_dst", DEGENERATE_SPREAD_RATIO)

    if sampler == "ransac":
        R, t, hyps = _ransac_hypothesis(src_v, dst_v, cand, conf, threshold, max_iterations,
                                        confidence_level, rng)
    else:
        R, t, hyps = _pycolmap_hypothesis(src_v, dst_v, cand, threshold, max_iterations,
                                          confidence_level, rng)

    res, r, w = _irls_refine(fn, src_v, dst_v, valid, conf, R, t, threshold, kernel,
                             irls_iterations, min_inliers)
    inliers = r < threshold
    res.residuals = np.where(valid, r, np.nan)
    res.inliers = inliers
    res.num_used = int(inliers.sum())
    res.iterations = hyps
    w_final = np.where(inliers, w, 0.0)
    if np.count_nonzero(w_final) < 3:
        w_final = inliers.astype(np.float64)
    res.covariance, res.sigma = rigid_covariance(res, src_v, w_final)
    return res


def refine_reprojection(T_dst_src: Any, P_src: Any, uv_dst: Any, K: Any, *, iterations: int = 20) -> np.ndarray:
    """Refine a rigid ``T_dst_src`` on the reprojection error of ``P_src`` at ``uv_dst`` (Levenberg–Marquardt).

    A 3D–3D alignment carries the stereo depth error of both frames, which
    grows with z² and is far larger than the tracker's 2D error; projecting the
    points of one frame into the other keeps one depth and the precise 2D
    position. Run it on the inliers of :func:`estimate_rigid_robust` (it is
    least squares, not robust).

    Args:
        T_dst_src: (4, 4) initial rigid transform (src camera → dst camera).
        P_src: (N, 3) points in the src camera, N ≥ 6, all with z > 0.
        uv_dst: (N, 2) their observed pixels in the dst image.
        K: (3, 3) intrinsics of the dst camera.
        iterations: LM iterations (OpenCV ``solvePnPRefineLM``).

    Returns:
        (4, 4) float64 refined ``T_dst_src``; a copy of the input when fewer than 6 points are
        given or the solve is not finite.
    """
    import cv2

    T = np.asarray(T_dst_src, np.float64)
    P = _as_points(P_src, "P_src")
    uv = np.asarray(uv_dst, np.float64).reshape(-1, 2)
    if len(P) != len(uv):
        raise InputError(f"refine_reprojection: {len(P)} points but {len(uv)} pixels")
    if len(P) < 6:
        return T.copy()
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    tvec = T[:3, 3].reshape(3, 1).copy()
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, int(iterations), 1e-10)
    rvec, tvec = cv2.solvePnPRefineLM(P.reshape(-1, 1, 3), uv.reshape(-1, 1, 2), np.asarray(K, np.float64),
                                      None, rvec, tvec, crit)
    out = np.eye(4)
    out[:3, :3] = cv2.Rodrigues(rvec)[0]
    out[:3, 3] = tvec.ravel()
    return out if np.isfinite(out).all() else T.copy()  # a failed solve never replaces the 3D fit


@dataclass(frozen=True)
class LiftLimits:
    """When a bilinear depth read of a lifted track is valid: the one rule of the front end and the mapper.

    A read is valid when the four depth pixels around the point all lie in
    ``[min_depth, max_depth]`` (0 = invalid is below any ``min_depth``) and
    differ by at most ``max_depth_jump`` relative (max/min − 1) — a larger
    spread is a depth edge such as a tool silhouette, where interpolation mixes
    surfaces.

    Two value sets use it:

    - :data:`FRONTEND_LIFT_LIMITS` — the defaults of ``AlignConfig``
      (``align.min_depth`` 5 mm, ``align.max_depth`` 0.5 m,
      ``align.max_depth_jump`` 0.05; declared there because a run can override
      them): the endoscopic working range, so a far or near outlier never
      enters the rigid fit of eq. 2.
    - :data:`MAPPER_LIFT_LIMITS` — 1 mm, 10 m, 0.05: the mapper takes any
      metric depth its caller gives (its Python API is used at other scales
      too) and only needs the depth-edge test for the track init and L_trk.

    The jump limit is the same in both, and both ranges contain the depth
    stage's default range (``depth.min_depth`` 3 cm to ``depth.max_depth``
    20 cm), so with default settings the two sets differ only on depth maps
    from elsewhere; they are kept apart so that no output changes.

    Attributes:
        min_depth: nearest valid depth, m.
        max_depth: farthest valid depth, m.
        max_depth_jump: largest relative spread (max/min − 1) of the 2×2 neighbourhood.
    """

    min_depth: float
    max_depth: float
    max_depth_jump: float

    @classmethod
    def from_config(cls, cfg: Any) -> LiftLimits:
        """The limits of an ``AlignConfig`` (its ``min_depth``, ``max_depth``, ``max_depth_jump``)."""
        from t2m.geometry.scale import concrete

        cfg = concrete(cfg)  # `auto`: the endoscopic range unless resolved for a rig
        return cls(cfg.min_depth, cfg.max_depth, cfg.max_depth_jump)

    def valid(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(M,) bool: the 2×2 neighbourhoods with smallest depth ``lo`` and largest ``hi`` (m) are usable."""
        return (lo >= self.min_depth) & (hi <= self.max_depth) & (hi <= lo * (1.0 + self.max_depth_jump))


# The front end's limits: AlignConfig's defaults (a run may override them in its `align` section).
FRONTEND_LIFT_LIMITS = LiftLimits.from_config(AlignConfig())
# The mapper's limits (also lift_correspondences' default): any plausible depth, depth edges rejected.
MAPPER_LIFT_LIMITS = LiftLimits(min_depth=1e-3, max_depth=10.0, max_depth_jump=0.05)


def lift_correspondences(prev_uv: Any, cur_uv: Any, depth_prev: Any, depth_cur: Any, K: Any,
                         confidence: Any = None, *, limits: LiftLimits = MAPPER_LIFT_LIMITS,
                         min_depth: float | None = None, max_depth: float | None = None,
                         max_depth_jump: float | None = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lift tracked pixel pairs to 3D with two depth maps (paper §2.1, before eq. 2).

    Depth is read bilinearly; a point is invalid where its four depth pixels
    fail :meth:`LiftLimits.valid` (any of them invalid (0) or outside
    ``[min_depth, max_depth]``, or a depth edge: a relative spread above
    ``max_depth_jump``).

    Args:
        prev_uv, cur_uv: (M, 2) pixel coordinates (x, y) at t−1 and t.
        depth_prev, depth_cur: (H, W) depth maps, metres, 0 = invalid.
        K: (3, 3) intrinsics of both (rectified left) images.
        confidence: (M,) tracker confidence in [0, 1], None = 1.
        limits: the validity limits (default :data:`MAPPER_LIFT_LIMITS`).
        min_depth, max_depth, max_depth_jump: override single fields of
            ``limits`` (None = keep), for callers that pass ``AlignConfig``'s fields.

    Returns:
        ``(P_prev, P_cur, w, valid)``: (M, 3) float64 points in camera t−1 and
        camera t (NaN rows where invalid), (M,) weights (confidence, 0 where
        invalid) and (M,) bool validity.
    """
    from t2m.geometry.camera import _as_depth, lift

    fn = "lift_correspondences"
    a = as_float64(prev_uv, "prev_uv", fn, (2,))
    b = as_float64(cur_uv, "cur_uv", fn, (2,))
    if a.ndim != 2 or a.shape != b.shape:
        raise InputError(f"{fn}: prev_uv and cur_uv must both have shape (M, 2), got "
                         f"{a.shape} and {b.shape}")
    m = a.shape[0]
    conf = np.ones(m) if confidence is None else as_float64(confidence, "confidence", fn, (m,), batched=False)
    given = {"min_depth": min_depth, "max_depth": max_depth, "max_depth_jump": max_depth_jump}
    # an unresolved `auto` (an AlignConfig field passed as is) keeps the limits' value
    limits = dataclasses.replace(limits, **{k: v for k, v in given.items() if v is not None and v != "auto"})

    def read(depth: Any, uv: np.ndarray, name: str) -> np.ndarray:
        d = _as_depth(depth, fn).astype(np.float64)
        H, W = d.shape
        if H < 2 or W < 2:
            raise InputError(f"{fn}: {name} must be at least 2×2, got {H}×{W}")
        u, v = uv[:, 0], uv[:, 1]
        ok = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        x0 = np.clip(np.floor(u), 0, W - 2).astype(np.intp)
        y0 = np.clip(np.floor(v), 0, H - 2).astype(np.intp)
        ax, ay = np.clip(u - x0, 0, 1), np.clip(v - y0, 0, 1)
        q = np.stack([d[y0, x0], d[y0, x0 + 1], d[y0 + 1, x0], d[y0 + 1, x0 + 1]], 1)
        lo, hi = q.min(1), q.max(1)
        ok &= limits.valid(lo, hi)
        z = (1 - ay) * ((1 - ax) * q[:, 0] + ax * q[:, 1]) + ay * ((1 - ax) * q[:, 2] + ax * q[:, 3])
        return np.where(ok, z, 0.0)

    z_prev = read(depth_prev, a, "depth_prev")
    z_cur = read(depth_cur, b, "depth_cur")
    valid = (z_prev > 0) & (z_cur > 0) & (conf > 0)
    P_prev = lift(a, np.where(valid, z_prev, 0.0), K)
    P_cur = lift(b, np.where(valid, z_cur, 0.0), K)
    w = np.where(valid, conf, 0.0)
    return P_prev, P_cur, w, valid
