"""Weighted Umeyama: exact recovery, weights, reflections, degeneracy, agreement with pycolmap/evo."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import DegenerateError, InputError
from t2m.config import AlignConfig
from t2m.geometry.align import (FRONTEND_LIFT_LIMITS, MAPPER_LIFT_LIMITS, AlignResult, LiftLimits,
                                lift_correspondences, umeyama)
from t2m.geometry.camera import transform_points
from t2m.geometry.se3 import make_pose, pose_distance, se3_exp, so3_exp

TOL_ROT = 1e-9  # rad, noise-free recovery
TOL_TRANS = 1e-9  # m, noise-free recovery
TOL_REF = 1e-9  # agreement with pycolmap / evo on noisy data
SEED = 11


def random_transform(rng: np.random.Generator) -> np.ndarray:
    phi = rng.normal(size=3)
    phi *= rng.uniform(0.1, 3.0) / np.linalg.norm(phi)
    return se3_exp(np.r_[rng.normal(scale=0.1, size=3), phi])


def random_cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.normal(scale=0.03, size=(n, 3)) + [0.0, 0.0, 0.08]  # endoscope-like scale


def test_recovers_rigid_transform_exactly():
    rng = np.random.default_rng(SEED)
    for _ in range(20):
        T_dst_src = random_transform(rng)
        src = random_cloud(rng, int(rng.integers(3, 200)))
        dst = transform_points(T_dst_src, src)
        res = umeyama(src, dst)
        trans, rot = pose_distance(res.T_dst_src, T_dst_src)
        assert rot < TOL_ROT and trans < TOL_TRANS
        assert res.scale == 1.0 and res.rmse < 1e-12 and res.residuals.shape == (len(src),)
        assert res.num_used == len(src) and res.inliers is None


def test_recovers_similarity_exactly():
    rng = np.random.default_rng(SEED + 1)
    for _ in range(10):
        T = random_transform(rng)
        s = rng.uniform(0.2, 5.0)
        src = random_cloud(rng, 50)
        dst = s * src @ T[:3, :3].T + T[:3, 3]
        res = umeyama(src, dst, with_scale=True)
        assert abs(res.scale - s) < 1e-12 * s
        trans, rot = pose_distance(make_pose(res.rotation, res.translation), T)
        assert rot < TOL_ROT and trans < TOL_TRANS
        np.testing.assert_allclose(res.T_dst_src[:3, :3], s * T[:3, :3], atol=1e-12)
        np.testing.assert_allclose(res.apply(src), dst, atol=1e-12)


def test_three_points_and_planar_points():
    """Minimal and planar sets: the reflection correction (eq. 43) must give a rotation."""
    rng = np.random.default_rng(SEED + 2)
    T = random_transform(rng)
    src = np.array([[0.0, 0.0, 0.1], [0.02, 0.0, 0.1], [0.0, 0.03, 0.1]])
    res = umeyama(src, transform_points(T, src))
    assert np.linalg.det(res.rotation) > 0
    trans, rot = pose_distance(res.T_dst_src, T)
    assert rot < TOL_ROT and trans < TOL_TRANS
    planar = np.c_[rng.normal(size=(30, 2)), np.zeros(30)]
    res = umeyama(planar, transform_points(T, planar))
    assert pose_distance(res.T_dst_src, T)[1] < TOL_ROT


def test_reflected_data_still_returns_a_rotation():
    rng = np.random.default_rng(SEED + 3)
    src = random_cloud(rng, 40)
    dst = src * [1.0, 1.0, -1.0]  # a mirror: the best orthogonal fit is a reflection
    res = umeyama(src, dst)
    np.testing.assert_allclose(np.linalg.det(res.rotation), 1.0, atol=1e-12)
    np.testing.assert_allclose(res.rotation.T @ res.rotation, np.eye(3), atol=1e-12)
    assert res.rmse > 0


def test_zero_weight_outliers_are_ignored_exactly():
    rng = np.random.default_rng(SEED + 4)
    T = random_transform(rng)
    src = random_cloud(rng, 60)
    dst = transform_points(T, src) + rng.normal(scale=1e-4, size=(60, 3))
    outliers = rng.permutation(60)[:20]
    dst_bad = dst.copy()
    dst_bad[outliers] = rng.normal(scale=10.0, size=(20, 3))
    w = np.ones(60)
    w[outliers] = 0.0
    ref = umeyama(np.delete(src, outliers, 0), np.delete(dst, outliers, 0))
    res = umeyama(src, dst_bad, weights=w)
    np.testing.assert_allclose(res.T_dst_src, ref.T_dst_src, atol=1e-13)
    assert abs(res.rmse - ref.rmse) < 1e-15 and res.num_used == 40
    # residuals are reported for every point, zero-weight ones included
    assert np.all(res.residuals[outliers] > 1.0)
    # uniform weights of any size equal no weights
    np.testing.assert_allclose(umeyama(src, dst, weights=np.full(60, 3.7)).T_dst_src,
                               umeyama(src, dst).T_dst_src, atol=1e-13)


def test_integer_weights_equal_repeated_points():
    rng = np.random.default_rng(SEED + 5)
    src = random_cloud(rng, 12)
    dst = transform_points(random_transform(rng), src) + rng.normal(scale=1e-3, size=(12, 3))
    reps = rng.integers(1, 4, 12)
    a = umeyama(src, dst, weights=reps.astype(float), with_scale=True)
    b = umeyama(np.repeat(src, reps, 0), np.repeat(dst, reps, 0), with_scale=True)
    np.testing.assert_allclose(a.T_dst_src, b.T_dst_src, atol=1e-12)
    assert abs(a.rmse - b.rmse) < 1e-12


def test_weighted_fit_is_a_least_squares_minimum():
    """Perturbing the weighted solution on the manifold never lowers the weighted cost."""
    rng = np.random.default_rng(SEED + 6)
    src = random_cloud(rng, 30)
    dst = transform_points(random_transform(rng), src) + rng.normal(scale=2e-3, size=(30, 3))
    w = rng.uniform(0.0, 2.0, 30)
    res = umeyama(src, dst, weights=w)

    def cost(T: np.ndarray) -> float:
        r = dst - transform_points(T, src)
        return float(w @ np.sum(r * r, 1))

    c0 = cost(res.T_dst_src)
    assert abs(res.rmse ** 2 - c0 / w.sum()) < 1e-15
    for _ in range(50):
        assert cost(se3_exp(rng.normal(scale=1e-4, size=6)) @ res.T_dst_src) >= c0


@pytest.mark.parametrize("with_scale", [False, True])
def test_agrees_with_pycolmap(with_scale):
    pycolmap = pytest.importorskip("pycolmap")
    rng = np.random.default_rng(SEED + 7)
    for _ in range(5):
        src = random_cloud(rng, 80)
        s = rng.uniform(0.5, 2.0) if with_scale else 1.0
        T = random_transform(rng)
        dst = s * src @ T[:3, :3].T + T[:3, 3] + rng.normal(scale=2e-3, size=(80, 3))
        res = umeyama(src, dst, with_scale=with_scale)
        if with_scale:
            ref = pycolmap.estimate_sim3d(src, dst)
            assert abs(ref.scale - res.scale) < TOL_REF
        else:
            ref = pycolmap.estimate_rigid3d(src, dst)
        np.testing.assert_allclose(ref.matrix(), res.T_dst_src[:3], atol=TOL_REF)


@pytest.mark.parametrize("with_scale", [False, True])
def test_agrees_with_evo(with_scale):
    from evo.core.geometry import umeyama_alignment

    rng = np.random.default_rng(SEED + 8)
    src = random_cloud(rng, 50)
    dst = 1.3 * src @ so3_exp([0.3, -1.0, 2.0]).T + [0.1, 0.2, 0.3] + rng.normal(scale=1e-3, size=(50, 3))
    R, t, c = umeyama_alignment(src.T, dst.T, with_scale)
    res = umeyama(src, dst, with_scale=with_scale)
    np.testing.assert_allclose(res.rotation, R, atol=TOL_REF)
    np.testing.assert_allclose(res.translation, t, atol=TOL_REF)
    assert abs(res.scale - c) < TOL_REF


def test_degenerate_inputs_raise():
    rng = np.random.default_rng(SEED + 9)
    src = random_cloud(rng, 10)
    dst = src + 1.0
    with pytest.raises(DegenerateError, match="at least 3"):
        umeyama(src[:2], dst[:2])
    w = np.zeros(10)
    w[:2] = 1.0
    with pytest.raises(DegenerateError, match="at least 3 points with positive weight, got 2"):
        umeyama(src, dst, weights=w)
    line = np.outer(rng.uniform(-1, 1, 10), [0.3, -0.2, 0.9]) + [1.0, 2.0, 3.0]
    with pytest.raises(DegenerateError, match="collinear"):
        umeyama(line, line + 1.0)
    # scale-invariant: a tiny but well-spread cloud is fine; a tiny-noise line is not
    umeyama(src * 1e-6, src * 1e-6 + 1e-6)
    with pytest.raises(DegenerateError, match="collinear"):
        umeyama(line * 1e3 + rng.normal(scale=1e-8, size=(10, 3)), line)
    with pytest.raises(DegenerateError, match="coincide"):
        umeyama(np.tile([0.1, 0.2, 0.3], (10, 1)), src)
    with pytest.raises(DegenerateError, match="dst points .* coincide"):
        umeyama(src, np.zeros((10, 3)), with_scale=True)
    with pytest.raises(DegenerateError, match="dst points .* collinear"):
        umeyama(src, line)
    # degeneracy is judged on the weighted points: the used ones are collinear
    pts = np.r_[line[:5], src[:5]]
    w = np.r_[np.ones(5), np.zeros(5)]
    with pytest.raises(DegenerateError, match="collinear"):
        umeyama(pts, pts, weights=w)
    # a stricter threshold for robust minimal samples
    near = line + rng.normal(scale=1e-4, size=line.shape)
    umeyama(near, near)
    with pytest.raises(DegenerateError):
        umeyama(near, near, spread_ratio=1e-2)


def test_bad_inputs_raise_input_error():
    rng = np.random.default_rng(SEED + 10)
    src = random_cloud(rng, 10)
    bad = src.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="src must be finite"):
        umeyama(bad, src)
    with pytest.raises(InputError, match="dst must be finite"):
        umeyama(src, bad)
    with pytest.raises(InputError, match=r"src must have shape \(N, 3\), got \(10, 2\)"):
        umeyama(src[:, :2], src)
    with pytest.raises(InputError, match="same shape"):
        umeyama(src, src[:5])
    with pytest.raises(InputError, match=">= 0"):
        umeyama(src, src, weights=-np.ones(10))
    with pytest.raises(InputError, match="weights must be finite"):
        umeyama(src, src, weights=np.full(10, np.inf))
    with pytest.raises(InputError, match=r"weights must have shape \(10,\)"):
        umeyama(src, src, weights=np.ones(9))


def test_align_result_is_a_dataclass_for_reuse():
    import dataclasses

    rng = np.random.default_rng(SEED)
    src = random_cloud(rng, 10)
    res = umeyama(src, src)
    robust = dataclasses.replace(res, inliers=np.ones(10, dtype=bool))
    assert isinstance(robust, AlignResult) and robust.inliers.all()


def test_lift_limits_one_rule_two_value_sets():
    assert FRONTEND_LIFT_LIMITS == LiftLimits.from_config(AlignConfig())
    assert (FRONTEND_LIFT_LIMITS.min_depth, FRONTEND_LIFT_LIMITS.max_depth) == (0.005, 0.5)
    assert (MAPPER_LIFT_LIMITS.min_depth, MAPPER_LIFT_LIMITS.max_depth) == (1e-3, 10.0)
    assert FRONTEND_LIFT_LIMITS.max_depth_jump == MAPPER_LIFT_LIMITS.max_depth_jump == 0.05
    lim = LiftLimits(0.01, 0.2, 0.05)
    lo = np.array([0.0, 0.009, 0.01, 0.1, 0.1, 0.19])
    hi = np.array([0.1, 0.009, 0.01, 0.105, 0.106, 0.21])
    # 0 (invalid) and below min; min itself; a 5 % spread; above 5 %; above max
    assert lim.valid(lo, hi).tolist() == [False, False, True, True, False, False]


def test_lift_correspondences_limits_and_field_overrides_agree():
    K = np.array([[100.0, 0, 15.5], [0, 100.0, 11.5], [0, 0, 1]])
    rng = np.random.default_rng(SEED)
    # 8×8 px blocks of constant depth from 2 mm to 0.7 m: inside a block a read is flat, across blocks an edge
    depth = np.kron(rng.uniform(0.002, 0.7, (3, 4)), np.ones((8, 8))).astype(np.float32)
    uv = rng.uniform([0, 0], [31, 23], (300, 2))
    default = lift_correspondences(uv, uv, depth, depth, K)
    mapper = lift_correspondences(uv, uv, depth, depth, K, limits=MAPPER_LIFT_LIMITS)
    front = lift_correspondences(uv, uv, depth, depth, K, limits=FRONTEND_LIFT_LIMITS)
    from t2m.geometry.scale import concrete

    a = concrete(AlignConfig())  # `auto` unresolved: the endoscopic range the front end falls back to
    fields = lift_correspondences(uv, uv, depth, depth, K, min_depth=a.min_depth, max_depth=a.max_depth,
                                  max_depth_jump=a.max_depth_jump)
    for x, y in zip(default, mapper):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(front, fields):
        np.testing.assert_array_equal(x, y)
    assert 0 < front[3].sum() < default[3].sum()  # the front end's range is narrower
