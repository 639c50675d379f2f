"""Robust rigid alignment (RANSAC + IRLS Umeyama) and lifting of tracked correspondences."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import DegenerateError, InputError
from t2m.geometry.align import estimate_rigid_robust, lift_correspondences, refine_reprojection
from t2m.geometry.camera import intrinsics, project, transform_points
from t2m.geometry.se3 import pose_distance, se3_exp, se3_inverse, se3_log

MAX_ROT_DEG = 0.05  # issue 3 acceptance (30 % outliers + noise)
MAX_TRANS_M = 0.05e-3
# per-axis inlier noise, m (the acceptance figure is stated at this level; see tools/bench_align.py for others)
NOISE_M = 0.05e-3
OUTLIER_FRACTION = 0.3
SEED = 5


def make_problem(rng, n=500, outliers=OUTLIER_FRACTION, noise=NOISE_M):
    """Endoscope-scale points (5 cm away, 4 cm wide), a small camera motion, gross outliers."""
    P_src = rng.uniform([-0.02, -0.016, 0.05], [0.02, 0.016, 0.07], (n, 3))
    T = se3_exp(np.r_[rng.normal(scale=0.001, size=3), rng.normal(scale=0.02, size=3)])
    P_dst = transform_points(T, P_src) + rng.normal(scale=noise, size=(n, 3))
    bad = rng.random(n) < outliers
    # tool-like outliers: a coherent wrong motion of 3-10 mm plus scatter
    P_dst[bad] += [0.004, -0.002, 0.003] + rng.normal(scale=0.003, size=(bad.sum(), 3))
    return P_src, P_dst, T, bad


@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
@pytest.mark.parametrize("sampler", ["ransac", "pycolmap"])
def test_accuracy_with_outliers(kernel, sampler):
    rng = np.random.default_rng(SEED)
    for trial in range(5):
        P_src, P_dst, T, bad = make_problem(rng)
        res = estimate_rigid_robust(P_src, P_dst, threshold=1.5e-3, kernel=kernel, sampler=sampler, seed=trial)
        dt, dr = pose_distance(res.T_dst_src, T)
        assert np.degrees(dr) <= MAX_ROT_DEG and dt <= MAX_TRANS_M, (trial, dt, np.degrees(dr))
        assert res.inliers.shape == bad.shape
        assert np.mean(res.inliers[~bad]) > 0.99 and np.mean(res.inliers[bad]) < 0.1
        assert res.covariance.shape == (6, 6) and res.sigma == pytest.approx(NOISE_M, rel=0.3)  # per-axis std


def test_noise_free_exact_and_seeded():
    rng = np.random.default_rng(1)
    P_src, P_dst, T, _ = make_problem(rng, noise=0.0, outliers=0.0)
    a = estimate_rigid_robust(P_src, P_dst, seed=3)
    dt, dr = pose_distance(a.T_dst_src, T)
    assert dt < 1e-12 and dr < 1e-10 and a.inliers.all()
    P_src, P_dst, T, _ = make_problem(rng, noise=0.0)
    a = estimate_rigid_robust(P_src, P_dst, seed=3)
    b = estimate_rigid_robust(P_src, P_dst, seed=3)
    np.testing.assert_array_equal(a.T_dst_src, b.T_dst_src)
    dt, dr = pose_distance(a.T_dst_src, T)
    assert dt < 1e-6 and dr < 1e-4  # outliers inside the threshold keep a small Huber weight


def test_confidence_zero_points_are_ignored():
    rng = np.random.default_rng(2)
    P_src, P_dst, T, bad = make_problem(rng, outliers=0.6)
    conf = np.where(bad, 0.0, 1.0)  # a tracker that knows the outliers
    res = estimate_rigid_robust(P_src, P_dst, conf, seed=0)
    dt, dr = pose_distance(res.T_dst_src, T)
    assert dt < MAX_TRANS_M and np.degrees(dr) < MAX_ROT_DEG
    # NaN rows (invalid depth) are ignored too
    P_src[:10] = np.nan
    res2 = estimate_rigid_robust(P_src, P_dst, conf, seed=0)
    assert not res2.inliers[:10].any() and np.isnan(res2.residuals[:10]).all()


def test_covariance_matches_monte_carlo():
    # right perturbation T = T̂ exp(ξ^), ξ = [ρ, φ]: the spread of log(T̂⁻¹ T_true)
    rng = np.random.default_rng(4)
    P_src = rng.uniform([-0.02, -0.016, 0.05], [0.02, 0.016, 0.07], (60, 3))
    T = se3_exp(np.r_[0.001, -0.002, 0.0005, 0.03, -0.01, 0.02])
    xs, covs = [], []
    for k in range(300):
        P_dst = transform_points(T, P_src) + rng.normal(scale=NOISE_M, size=P_src.shape)
        res = estimate_rigid_robust(P_src, P_dst, threshold=0.01, kernel="none", seed=k)
        xs.append(se3_log(se3_inverse(res.T_dst_src) @ T))
        covs.append(res.covariance)
    emp = np.cov(np.array(xs).T)
    pred = np.mean(covs, 0)
    np.testing.assert_allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(pred)), rtol=0.15)
    # the full matrix too (correlations between translation and rotation are strong here)
    def corr(C):
        return C / np.sqrt(np.outer(np.diag(C), np.diag(C)))
    np.testing.assert_allclose(corr(emp), corr(pred), atol=0.15)


def test_degenerate_inputs_raise():
    rng = np.random.default_rng(6)
    line = np.outer(np.linspace(0, 0.02, 30), [1.0, 0.5, 0.2]) + [0, 0, 0.06]
    with pytest.raises(DegenerateError, match="collinear"):
        estimate_rigid_robust(line, line + 0.001)
    P = rng.normal(scale=0.01, size=(2, 3))
    with pytest.raises(DegenerateError, match="at least 3"):
        estimate_rigid_robust(P, P)
    P = rng.normal(scale=0.01, size=(20, 3))
    with pytest.raises(DegenerateError, match="at least 3"):
        estimate_rigid_robust(P, P, np.r_[1.0, 1.0, np.zeros(18)])
    # every point moves independently: no rigid consensus
    with pytest.raises(DegenerateError, match="inliers|no non-degenerate|found no rigid"):
        estimate_rigid_robust(P, P + rng.normal(scale=0.05, size=P.shape), threshold=1e-4, min_inliers=6)


@pytest.mark.parametrize("kwargs, fragment", [
    ({"P_src": np.zeros((5, 2)), "P_dst": np.zeros((5, 2))}, "shape"),
    ({"P_src": np.zeros((5, 3)), "P_dst": np.zeros((4, 3))}, "shape"),
    ({"confidence": -np.ones(5)}, "confidence"),
    ({"threshold": 0.0}, "threshold"),
    ({"kernel": "tukey"}, "kernel"),
    ({"sampler": "magsac"}, "sampler"),
    ({"confidence_level": 1.0}, "confidence_level"),
])
def test_bad_arguments_raise(kwargs, fragment):
    args = {"P_src": np.random.default_rng(0).normal(size=(5, 3)), "P_dst": np.zeros((5, 3))}
    args.update(kwargs)
    with pytest.raises(InputError, match=fragment):
        estimate_rigid_robust(**args)


def test_lift_correspondences_round_trip_and_invalid_depth():
    K = intrinsics(228.0, 228.0, 159.5, 127.5)
    H, W = 256, 320
    rng = np.random.default_rng(7)
    depth = np.full((H, W), 0.06, np.float32)
    depth[:, 250:] = 0.0  # invalid region
    depth[100:140, 40:80] = 0.03  # a near object: its edges are depth jumps
    uv = rng.uniform([5, 5], [W - 6, H - 6], (200, 2))
    conf = rng.uniform(0.2, 1.0, 200)
    P_prev, P_cur, w, valid = lift_correspondences(uv, uv + 0.3, depth, depth, K, conf)
    flat = (uv[:, 0] < 249) & ((uv[:, 0] < 39) | (uv[:, 0] > 81) | (uv[:, 1] < 99) | (uv[:, 1] > 141))
    assert valid[flat].all() and not valid[uv[:, 0] > 250.5].any()
    edge = (np.abs(uv[:, 0] - 40) < 0.9) & (uv[:, 1] > 101) & (uv[:, 1] < 138)
    assert not valid[edge].any()
    back, z = project(P_prev[valid], K)
    np.testing.assert_allclose(back, uv[valid], atol=1e-9)
    np.testing.assert_allclose(w, np.where(valid, conf, 0.0))
    assert np.isnan(P_cur[~valid]).all()
    with pytest.raises(InputError):
        lift_correspondences(uv, uv[:5], depth, depth, K)


def _stereo_like(rng, n=400, sigma_px=0.05, sigma_disp=0.15):
    """Points seen by a 320-px-wide camera; depth from a noisy disparity (error ∝ z²), 2D nearly exact."""
    K = intrinsics(280.0, 280.0, 160.0, 128.0)
    P_i = rng.uniform([-0.02, -0.016, 0.05], [0.02, 0.016, 0.07], (n, 3))  # camera i
    T_ci_cj = se3_exp(np.r_[rng.normal(scale=0.001, size=3), rng.normal(scale=0.01, size=3)])
    P_j = transform_points(se3_inverse(T_ci_cj), P_i)
    uv_i = project(P_i, K)[0] + rng.normal(scale=sigma_px, size=(n, 2))
    uv_j = project(P_j, K)[0] + rng.normal(scale=sigma_px, size=(n, 2))
    fb = 280.0 * 0.005  # f x baseline, px m

    def lift(uv, P):
        z = fb / (fb / P[:, 2] + rng.normal(scale=sigma_disp, size=len(P)))
        return np.c_[(uv - K[:2, 2]) / 280.0 * z[:, None], z]

    return K, T_ci_cj, uv_i, lift(uv_i, P_i), lift(uv_j, P_j)


def test_reprojection_refinement_exact_and_more_accurate_than_3d_fit():
    rng = np.random.default_rng(SEED)
    K, T, uv_i, Pn_i, Pn_j = _stereo_like(rng)
    # exact data: the truth is a fixed point of the refinement, and a 0.5 mm / 0.3 deg start converges to it
    K0, T0, uv0, P0_i, P0_j = _stereo_like(np.random.default_rng(1), sigma_px=0.0, sigma_disp=0.0)
    start = se3_exp(np.r_[0.0005, -0.0003, 0.0002, 0.004, -0.003, 0.002]) @ T0
    dt, dr = pose_distance(refine_reprojection(start, P0_j, uv0, K0), T0)
    assert dt < 1e-8 and dr < 1e-8
    # noisy stereo depth: the 3D-3D fit carries both depths' errors, the 2D refinement one
    fit = estimate_rigid_robust(Pn_j, Pn_i, threshold=2e-3, seed=0)
    ref = refine_reprojection(fit.T_dst_src, Pn_j[fit.inliers], uv_i[fit.inliers], K)
    e3d, e2d = pose_distance(fit.T_dst_src, T), pose_distance(ref, T)
    assert e2d[0] < 0.5 * e3d[0] and e2d[1] < 0.5 * e3d[1], (e3d, e2d)


def test_reprojection_refinement_inputs():
    K = intrinsics(280.0, 280.0, 160.0, 128.0)
    T = se3_exp(np.r_[0.001, 0, 0, 0, 0.01, 0])
    P = np.array([[0.0, 0.0, 0.05]] * 5)
    assert np.array_equal(refine_reprojection(T, P, np.zeros((5, 2)), K), T)  # < 6 points: unchanged
    with pytest.raises(InputError, match="points but"):
        refine_reprojection(T, np.zeros((8, 3)), np.zeros((7, 2)), K)
