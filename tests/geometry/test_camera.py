"""Pinhole camera: project/lift identities, invalid-value rules, resizing, sampling."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from t2m.errors import InputError
from t2m.geometry.camera import (
    backproject_depth,
    intrinsics,
    lift,
    project,
    project_torch,
    sample_depth,
    scale_intrinsics,
    transform_points,
    transform_points_torch,
)
from t2m.geometry.se3 import make_pose, se3_exp, se3_inverse

TOL64 = 1e-12
TOL32 = 1e-5
TOL_RESIZE_PX = 0.02  # blob centroid after cv2.resize vs scaled intrinsics, pixels
SEED = 7
K = intrinsics(500.0, 480.0, 319.5, 239.5)


def random_points(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.c_[rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(0.03, 0.2, n)]


def test_intrinsics_layout():
    np.testing.assert_array_equal(K, [[500.0, 0, 319.5], [0, 480.0, 239.5], [0, 0, 1]])
    with pytest.raises(InputError, match="fx and fy must be > 0"):
        intrinsics(0.0, 1.0, 0.0, 0.0)


def test_project_known_values():
    uv, z = project(np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 2.0]]), K)
    np.testing.assert_allclose(uv, [[319.5, 239.5], [319.5 + 25.0, 239.5 - 48.0]], atol=TOL64)
    np.testing.assert_array_equal(z, [1.0, 2.0])


def test_project_lift_identity():
    rng = np.random.default_rng(SEED)
    P = random_points(rng, 500)
    Ks = K.copy()
    Ks[0, 1] = 1.5  # skew is supported too
    for KK in (K, Ks):
        uv, z = project(P, KK)
        np.testing.assert_allclose(lift(uv, z, KK), P, atol=TOL64)
        uv2 = rng.uniform(0, 640, (50, 2))
        d = rng.uniform(0.1, 1.0, 50)
        uv3, z3 = project(lift(uv2, d, KK), KK)
        np.testing.assert_allclose(uv3, uv2, atol=1e-9)
        np.testing.assert_allclose(z3, d, atol=TOL64)


def test_project_behind_camera_is_nan():
    P = np.array([[0.1, 0.1, -1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    uv, z = project(P, K)
    assert np.isnan(uv[:2]).all() and np.isfinite(uv[2]).all()
    np.testing.assert_array_equal(z, [-1.0, 0.0, 1.0])  # z > 0 is the validity flag


def test_project_torch_matches_numpy_and_gradients():
    rng = np.random.default_rng(SEED)
    P = random_points(rng, 100)
    P[0, 2] = -0.1
    P[1, 2] = 0.0
    uv, z = project(P, K)
    for dtype, tol in ((torch.float64, TOL64), (torch.float32, TOL32)):
        Pt = torch.tensor(P, dtype=dtype, requires_grad=True)
        uvt, zt = project_torch(Pt, torch.tensor(K))
        assert uvt.dtype == dtype
        np.testing.assert_allclose(uvt.detach().double().numpy(), uv, rtol=tol, atol=tol * 1e3)
        np.testing.assert_allclose(zt.detach().double().numpy(), z, rtol=tol)
        valid = zt > 0
        (g,) = torch.autograd.grad(uvt[valid].sum(), Pt)
        assert torch.isfinite(g).all() and torch.all(g[:2] == 0)
    Pt = torch.tensor(P[2:6], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: project_torch(x, torch.tensor(K))[0], (Pt,))


def test_lift_invalid_depth_is_nan():
    P = lift(np.array([[10.0, 20.0], [30.0, 40.0]]), np.array([0.0, 0.5]), K)
    assert np.isnan(P[0]).all() and np.isfinite(P[1]).all()
    with pytest.raises(InputError, match=">= 0"):
        lift(np.zeros((1, 2)), np.array([-1.0]), K)
    with pytest.raises(InputError, match="one per uv"):
        lift(np.zeros((3, 2)), np.ones(2), K)


def test_backproject_depth():
    H, W = 6, 8
    depth = np.full((H, W), 0.5, dtype=np.float32)
    depth[2, 3] = 0.0
    P = backproject_depth(depth, K)
    assert P.shape == (H, W, 3) and P.dtype == np.float64
    assert np.isnan(P[2, 3]).all() and np.isfinite(np.delete(P.reshape(-1, 3), 2 * W + 3, 0)).all()
    uv, z = project(P[4, 5], K)
    np.testing.assert_allclose(uv, [5.0, 4.0], atol=TOL64)  # pixel centre at integer coords
    np.testing.assert_allclose(z, 0.5)
    with pytest.raises(InputError, match=r"depth must be .* \(H, W\)"):
        backproject_depth(np.zeros((2, 2, 1)), K)
    with pytest.raises(InputError, match="finite and >= 0"):
        backproject_depth(np.full((2, 2), np.nan), K)


def test_transform_points():
    rng = np.random.default_rng(SEED)
    T_a_b = se3_exp(np.r_[0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
    P_b = random_points(rng, 20)
    P_a = transform_points(T_a_b, P_b)
    np.testing.assert_allclose(P_a, (T_a_b @ np.c_[P_b, np.ones(20)].T).T[:, :3], atol=TOL64)
    np.testing.assert_allclose(transform_points(se3_inverse(T_a_b), P_a), P_b, atol=TOL64)
    np.testing.assert_allclose(transform_points(T_a_b, P_b[0]), P_a[0], atol=TOL64)
    # batched: one pose per point set; NaN rows pass through
    Ts = np.stack([T_a_b, np.eye(4)])
    Ps = np.stack([P_b, P_b])
    Ps[1, 0] = np.nan
    out = transform_points(Ts, Ps)
    np.testing.assert_allclose(out[0], P_a, atol=TOL64)
    assert np.isnan(out[1, 0]).all()
    np.testing.assert_allclose(out[1, 1:], P_b[1:], atol=0)
    with pytest.raises(InputError, match="T_a_b"):
        transform_points(np.eye(3), P_b)
    with pytest.raises(InputError, match="rotation"):
        transform_points(make_pose(np.eye(3), np.zeros(3)) * 2.0 + np.diag([0, 0, 0, -1.0]), P_b)
    # torch version
    for dtype, tol in ((torch.float64, TOL64), (torch.float32, TOL32)):
        outt = transform_points_torch(torch.tensor(T_a_b, dtype=dtype), torch.tensor(P_b, dtype=dtype))
        np.testing.assert_allclose(outt.double().numpy(), P_a, atol=tol)


def test_scale_intrinsics_formula():
    Ks = scale_intrinsics(K, 0.5, 0.25)
    np.testing.assert_allclose(Ks, [[250.0, 0, 0.5 * 320 - 0.5], [0, 120.0, 0.25 * 240 - 0.5], [0, 0, 1]])
    np.testing.assert_allclose(scale_intrinsics(Ks, 2.0, 4.0), K, atol=TOL64)


@pytest.mark.parametrize("size,interp", [((320, 240), cv2.INTER_AREA), ((320, 240), cv2.INTER_LINEAR),
                                         ((960, 360), cv2.INTER_LINEAR), ((500, 300), cv2.INTER_LINEAR)])
def test_scale_intrinsics_matches_cv2_resize(size, interp):
    """A smooth blob's centroid after cv2.resize lands where the scaled K projects its centre."""
    W, H = 640, 480
    P = np.array([[0.013, -0.007, 0.1]])
    x0, y0 = project(P, K)[0][0]
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    img = np.exp(-((xs - x0) ** 2 + (ys - y0) ** 2) / (2 * 6.0 ** 2)).astype(np.float32)
    out = cv2.resize(img, size, interpolation=interp).astype(np.float64)
    Wn, Hn = size
    yn, xn = np.mgrid[0:Hn, 0:Wn].astype(np.float64)
    centroid = np.array([(out * xn).sum(), (out * yn).sum()]) / out.sum()
    uv, _ = project(P, scale_intrinsics(K, Wn / W, Hn / H))
    np.testing.assert_allclose(centroid, uv[0], atol=TOL_RESIZE_PX)
    # the naive x' = s·x would be off by (s − 1)/2 px: make sure the test can tell
    naive = np.array([x0 * Wn / W, y0 * Hn / H])
    assert np.abs(naive - centroid).max() > 5 * TOL_RESIZE_PX


def test_sample_depth_nearest():
    depth = np.arange(12, dtype=np.float32).reshape(3, 4) + 1.0
    depth[1, 2] = 0.0
    uv = np.array([[0.0, 0.0], [0.49, 0.49], [0.5, 0.0], [3.4, 2.4], [2.0, 1.0],
                   [-0.6, 0.0], [3.6, 0.0], [0.0, 2.6], [np.nan, 1.0]])
    out = sample_depth(depth, uv)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [1.0, 1.0, 2.0, 12.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_sample_depth_bilinear():
    H, W = 5, 6
    ys, xs = np.mgrid[0:H, 0:W]
    depth = (1.0 + 0.1 * xs + 0.2 * ys).astype(np.float64)  # affine: bilinear is exact
    rng = np.random.default_rng(SEED)
    uv = np.c_[rng.uniform(0, W - 1, 100), rng.uniform(0, H - 1, 100)]
    uv = np.r_[uv, [[W - 1, H - 1], [0.0, 0.0], [W - 1, 0.0]]]
    out = sample_depth(depth, uv, mode="bilinear")
    np.testing.assert_allclose(out, 1.0 + 0.1 * uv[:, 0] + 0.2 * uv[:, 1], atol=TOL64)
    # any invalid neighbour → 0; out of bounds → 0
    depth[2, 3] = 0.0
    out = sample_depth(depth, np.array([[3.5, 2.5], [2.5, 1.5], [3.0, 2.0], [4.5, 3.5],
                                        [-0.1, 1.0], [W - 0.9, 1.0], [np.nan, 0.0]]), mode="bilinear")
    assert np.all(out[:3] == 0.0) and out[3] > 0 and np.all(out[4:] == 0.0)
    with pytest.raises(InputError, match="mode"):
        sample_depth(depth, uv, mode="cubic")


def test_camera_contracts():
    with pytest.raises(InputError, match=r"project: P_c must have shape \(\.\.\., 3\)"):
        project(np.zeros((4, 2)), K)
    with pytest.raises(InputError, match="upper triangular"):
        project(np.zeros((1, 3)), np.ones((3, 3)))
    with pytest.raises(InputError, match=r"K must have shape \(3, 3\)"):
        project(np.zeros((1, 3)), np.eye(4))
    with pytest.raises(InputError, match="finite"):
        project(np.array([[np.nan, 0, 1.0]]), K)
    with pytest.raises(InputError, match="finite"):
        lift(np.array([[np.nan, 0.0]]), np.ones(1), K)
    with pytest.raises(InputError, match="torch.Tensor"):
        project_torch(torch.zeros(1, 3), K)
