"""GTSAM pose graph: static segments, priors, robust odometry, its export; the whole front-end chain.

The ``posegraph.g2o`` round trip is in ``tests/io/test_g2o.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from t2m.config import Config, PoseGraphConfig
from t2m.errors import DegenerateError, InputError
from t2m.frontend.gate import motion_gate
from t2m.frontend.posegraph import GraphFactor, PoseGraph, to_gtsam_cov
from t2m.frontend.tracking import LKTracker
from t2m.geometry.align import estimate_rigid_robust, lift_correspondences
from t2m.geometry.se3 import pose_distance, se3_exp, se3_inverse

STILL_TOL = 1e-9  # m and rad: "exactly still" across static factors
ODO_COV = np.diag([1e-4] * 3 + [1e-3] * 3) ** 2


def step_pose(k: int) -> np.ndarray:
    return se3_exp(np.r_[0.001, 0.0002 * k, -0.0003, 0.002, -0.001, 0.003])


def test_static_segments_stay_still():
    g = PoseGraph()
    g.add_frame(0, np.eye(4))
    g.update()
    T = np.eye(4)
    moving = [k % 10 >= 5 for k in range(1, 30)]
    for k, mv in enumerate(moving, 1):
        T_prev = g.estimate(k - 1)
        if mv:
            d = step_pose(k)
            g.add_frame(k, T_prev @ d)
            g.add_odometry(k - 1, k, d, ODO_COV)
            T = T @ d
        else:
            g.add_frame(k, T_prev @ se3_exp(np.full(6, 1e-3)))  # a wrong initial guess on purpose
            g.add_static(k - 1, k)
        g.update()
    frames, est = g.estimates()
    assert list(frames) == list(range(30))
    for k, mv in enumerate(moving, 1):
        if not mv:
            dt, dr = pose_distance(est[k - 1], est[k])
            assert dt < STILL_TOL and dr < STILL_TOL
    dt, dr = pose_distance(est[-1], T)
    assert dt < 1e-9 and dr < 1e-9
    kinds = {r.kind for r in g.factors()}
    assert kinds == {"anchor", "odometry", "static"}


def test_noisy_priors_are_fused():
    rng = np.random.default_rng(0)
    n = 40
    gt = [np.eye(4)]
    for k in range(1, n):
        gt.append(gt[-1] @ step_pose(k))
    sig_odo = np.r_[[2e-4] * 3, [2e-3] * 3]
    sig_prior = np.r_[[1e-3] * 3, [1e-2] * 3]
    g = PoseGraph(PoseGraphConfig(prior_kernel="none"))
    g.add_frame(0, gt[0])
    odo_only = [gt[0]]
    for k in range(1, n):
        d_true = se3_inverse(gt[k - 1]) @ gt[k]
        d = d_true @ se3_exp(rng.normal(scale=sig_odo))
        odo_only.append(odo_only[-1] @ d)
        g.add_frame(k, odo_only[-1])
        g.add_odometry(k - 1, k, d, np.diag(sig_odo ** 2))
        g.add_prior(k, gt[k] @ se3_exp(rng.normal(scale=sig_prior)), sig_prior)
        g.update()
    g.update(extra_iterations=2)
    _, est = g.estimates()
    err_fused = np.array([pose_distance(e, t)[0] for e, t in zip(est, gt)])
    err_odo = np.array([pose_distance(e, t)[0] for e, t in zip(odo_only, gt)])
    # priors bound the odometry drift: fused error well below the odometry-only drift at the end
    assert err_fused[-10:].mean() < 0.5 * err_odo[-10:].mean()
    assert err_fused.max() < 3 * sig_prior[0] * np.sqrt(3)


def test_robust_kernel_downweights_an_outlier_odometry():
    def solve(robust: bool) -> float:
        g = PoseGraph()
        g.add_frame(0, np.eye(4))
        gt = [np.eye(4)]
        for k in range(1, 6):
            d = step_pose(k)
            gt.append(gt[-1] @ d)
            g.add_frame(k, gt[-1])
            g.add_odometry(k - 1, k, d, ODO_COV)
        # a loop edge 0 -> 5 that is 5 cm wrong (an absorbed tool motion)
        bad = se3_inverse(gt[0]) @ gt[5] @ se3_exp(np.r_[0.05, 0, 0, 0, 0, 0])
        g.add_odometry(0, 5, bad, ODO_COV, robust=robust)
        g.update(extra_iterations=5)
        return pose_distance(g.estimate(5), gt[5])[0]

    err_plain, err_robust = solve(False), solve(True)
    assert err_plain > 0.01  # Gaussian: the outlier drags frame 5 by about half of 5 cm
    assert err_robust < 0.1 * err_plain


def test_export_poses_and_factor_records():
    g = PoseGraph()
    g.add_frame(0, np.eye(4))
    g.add_frame(1, step_pose(1))
    g.add_odometry(0, 1, step_pose(1), ODO_COV)
    g.update()
    g.add_frame(2, step_pose(2))  # not optimised yet: its initial pose is exported
    g.add_static(1, 2)
    poses = g.current_poses()
    assert list(poses) == [0, 1, 2]
    np.testing.assert_array_equal(poses[1], g.estimate(1))
    np.testing.assert_array_equal(poses[2], step_pose(2))
    recs = g.factor_records()
    assert all(isinstance(r, GraphFactor) for r in recs)
    assert [(r.kind, r.keys, r.kernel) for r in recs] == [("anchor", (0,), "none"), ("odometry", (0, 1), "huber"),
                                                          ("static", (1, 2), "none")]
    np.testing.assert_array_equal(recs[1].measured, step_pose(1))
    floor = np.diag(np.r_[[1e-5] * 3, [1e-4] * 3] ** 2)  # the default sigma floors, added to the covariance
    np.testing.assert_allclose(recs[1].cov, ODO_COV + floor, rtol=1e-12)
    recs[1].measured[0, 3] = 99.0  # copies: the graph is unchanged
    poses[2][0, 3] = 99.0
    assert g.factor_records()[1].measured[0, 3] != 99.0 and g.current_poses()[2][0, 3] != 99.0


def test_covariance_order_and_bad_input():
    C = np.diag([1.0, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(np.diag(to_gtsam_cov(C)), [4, 5, 6, 1, 2, 3])
    g = PoseGraph()
    g.add_frame(0, np.eye(4))
    with pytest.raises(InputError, match="no node"):
        g.add_static(0, 1)
    g.add_frame(1, np.eye(4))
    with pytest.raises(InputError, match="already"):
        g.add_frame(1, np.eye(4))
    with pytest.raises(InputError, match="positive definite"):
        g.add_odometry(0, 1, np.eye(4), -np.eye(6))
    with pytest.raises(InputError, match="rotation"):
        g.add_prior(1, np.diag([2.0, 1, 1, 1]))
    with pytest.raises(InputError, match="kernel"):
        PoseGraph(PoseGraphConfig(odometry_kernel="tukey"))


def run_front_end(seq, cfg: Config, use_gate: bool = True):
    """tracker -> gate -> lift (GT depth) -> robust align -> pose graph, online (docs/frontend-motion.md)."""
    tracker, graph = LKTracker(cfg.tracking), PoseGraph(cfg.posegraph)
    a, gc = cfg.align, cfg.gate
    gates = []
    for t in range(len(seq.images)):
        corr = tracker.step(t, seq.images[t], seq.masks[t])
        if t == 0:
            graph.add_frame(0, np.eye(4))
            graph.update()
            continue
        g = motion_gate(corr.prev, corr.cur, corr.confidence, tau=gc.tau, weighting=gc.weighting,
                        min_flow_px=gc.min_flow_px, min_tracks=gc.min_tracks, frame=t)
        gates.append(g.gate)
        T_w_prev = graph.estimate(t - 1)
        moved = False
        if g.gate or not use_gate:
            P_prev, P_cur, w, _ = lift_correspondences(
                corr.prev, corr.cur, seq.depths[t - 1], seq.depths[t], seq.K, corr.confidence,
                min_depth=a.min_depth, max_depth=a.max_depth, max_depth_jump=a.max_depth_jump)
            try:
                # src = P_cur, dst = P_prev: T_dst_src = T_cprev_ccur (same objective as eq. 2)
                res = estimate_rigid_robust(P_cur, P_prev, w, threshold=a.threshold,
                                            max_iterations=a.max_iterations,
                                            confidence_level=a.confidence_level, kernel=a.kernel,
                                            irls_iterations=a.irls_iterations,
                                            min_inliers=a.min_inliers, sampler=a.sampler, seed=t)
                graph.add_frame(t, T_w_prev @ res.T_dst_src)
                graph.add_odometry(t - 1, t, res.T_dst_src, res.covariance)
                moved = True
            except DegenerateError:
                pass  # hold the pose (the odometry stage warns)
        if not moved:
            graph.add_frame(t, T_w_prev)
            graph.add_static(t - 1, t)
        graph.update()
    return graph.estimates()[1], np.array(gates)


def test_front_end_chain_on_intermittent_scene(sequences):
    seq = sequences(0)
    cfg = Config()
    cfg.gate.tau, cfg.gate.weighting = 1.1, "magnitude"  # synthetic-tuned gate (test_gate.py)
    est, gates = run_front_end(seq, cfg)
    err = np.linalg.norm(est[:, :3, 3] - seq.poses[:, :3, 3], axis=1)
    ate = float(np.sqrt(np.mean(err ** 2)))
    # zero drift while the gate is closed
    for t in np.flatnonzero(~gates) + 1:
        dt, dr = pose_distance(est[t - 1], est[t])
        assert dt < STILL_TOL and dr < STILL_TOL
    # breathing (2 mm, mostly along the view axis) is absorbed by frame-to-frame
    # alignment during moving frames: ~0.7 mm is the floor here (0.006 mm with
    # deform="none"); see docs/frontend-motion.md
    assert ate < 1.0e-3, ate
    est_ng, _ = run_front_end(seq, cfg, use_gate=False)
    err_ng = np.linalg.norm(est_ng[:, :3, 3] - seq.poses[:, :3, 3], axis=1)
    static = ~seq.moving
    assert err[static].mean() < err_ng[static].mean()  # the gate prevents static-segment drift
