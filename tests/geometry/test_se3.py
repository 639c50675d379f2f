"""SO(3)/SE(3) numpy and torch: round trips, scipy agreement, gradients, identities."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from t2m.errors import InputError
from t2m.geometry import se3
from t2m.geometry.se3 import (
    hat,
    hat_torch,
    make_pose,
    matrix_to_quat_wxyz,
    matrix_to_quat_wxyz_torch,
    pose_distance,
    project_to_so3,
    quat_wxyz_to_matrix,
    quat_wxyz_to_matrix_torch,
    se3_adjoint,
    se3_compose,
    se3_compose_torch,
    se3_exp,
    se3_exp_torch,
    se3_inverse,
    se3_inverse_torch,
    se3_log,
    se3_log_torch,
    se3_perturb_torch,
    so3_exp,
    so3_exp_torch,
    so3_log,
    so3_log_torch,
    vee,
    vee_torch,
)

TOL64 = 1e-12  # float64 round trips and identities
TOL_NEAR_PI = 1e-8  # log near π: conditioning ~ 1/(π − θ) on the input's rounding
TOL_TORCH = {torch.float64: 1e-12, torch.float32: 2e-6}  # torch vs numpy reference
ULPS_NP_TORCH = 4 * np.finfo(np.float64).eps  # the same formula in numpy and torch: their sin/matmul differ by ulps
TOL_ANALYTIC = {torch.float64: 1e-15, torch.float32: 1e-6}
TOL_SERIES_SWITCH = {torch.float64: 1e-12, torch.float32: 2e-6}  # exp/log coefficients either side of the switch
SEED = 20240611


def random_phi(rng: np.random.Generator, n: int, max_angle: float = np.pi - 1e-3) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, size=(n, 1))


def random_xi(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.concatenate([rng.normal(scale=0.5, size=(n, 3)), random_phi(rng, n)], axis=1)


def random_pose(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    T = se3_exp(random_xi(rng, 1 if n is None else n))
    return T[0] if n is None else T


def manifold_err(T_a: np.ndarray, T_b: np.ndarray) -> float:
    return float(np.abs(se3_log(se3_inverse(T_a) @ T_b)).max())


def same_rotvec_up_to_pi(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """a == b, or both are π-rotations about opposite axis signs (the same rotation)."""
    return bool(np.all(np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1)) < tol))


# ---------------------------------------------------------------- hat / vee


def test_hat_is_cross_product_and_vee_inverts():
    rng = np.random.default_rng(SEED)
    a, b = rng.normal(size=(2, 7, 3))
    np.testing.assert_allclose((hat(a) @ b[..., None])[..., 0], np.cross(a, b), atol=TOL64)
    np.testing.assert_array_equal(vee(hat(a)), a)
    xi = rng.normal(size=(4, 6))
    X = hat(xi)
    assert X.shape == (4, 4, 4)
    np.testing.assert_array_equal(vee(X), xi)
    np.testing.assert_array_equal(X[:, 3], 0.0)


# ---------------------------------------------------------------- exp / log


def test_so3_exp_matches_scipy():
    rng = np.random.default_rng(SEED)
    phi = random_phi(rng, 200, max_angle=2 * np.pi)
    np.testing.assert_allclose(so3_exp(phi), Rotation.from_rotvec(phi).as_matrix(), atol=TOL64)


def test_so3_log_matches_scipy():
    R = Rotation.random(200, random_state=SEED).as_matrix()
    np.testing.assert_allclose(so3_log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-10)


@pytest.mark.parametrize("max_angle", [1e-9, 1e-5, 1e-2, 0.3, np.pi - 1e-3])
def test_so3_round_trip(max_angle):
    rng = np.random.default_rng(SEED)
    phi = random_phi(rng, 100, max_angle)
    np.testing.assert_allclose(so3_log(so3_exp(phi)), phi, atol=TOL64, rtol=0)
    R = so3_exp(phi)
    np.testing.assert_allclose(so3_exp(so3_log(R)), R, atol=TOL64)


def test_so3_tiny_angles_keep_relative_precision():
    phi = np.array([[1e-9, -2e-9, 3e-9], [0.0, 0.0, 0.0], [1e-300, 0.0, 0.0]])
    out = so3_log(so3_exp(phi))
    np.testing.assert_allclose(out, phi, rtol=1e-9, atol=0)
    np.testing.assert_array_equal(so3_exp(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-9, 1e-6, 1e-3, 0.3])
def test_so3_log_near_pi(eps):
    rng = np.random.default_rng(SEED)
    axis = rng.normal(size=(50, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    phi = axis * (np.pi - eps)
    R = so3_exp(phi)
    out = so3_log(R)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.pi - eps, atol=TOL_NEAR_PI)
    assert same_rotvec_up_to_pi(out, phi, TOL_NEAR_PI)
    if eps >= 1e-6:  # away from π itself the sign is determined
        np.testing.assert_allclose(out, phi, atol=TOL_NEAR_PI)
    np.testing.assert_allclose(so3_exp(out), R, atol=TOL64)
    # scipy agrees (as rotations)
    np.testing.assert_allclose(so3_exp(Rotation.from_matrix(R).as_rotvec()), so3_exp(out), atol=1e-10)


def test_so3_log_exact_pi_about_axes():
    for k in range(3):
        R = -np.eye(3)
        R[k, k] = 1.0
        out = so3_log(R)
        expect = np.zeros(3)
        expect[k] = np.pi
        assert same_rotvec_up_to_pi(out, expect, TOL64)


@pytest.mark.parametrize("max_angle", [1e-9, 1e-4, 0.3, np.pi - 1e-3])
def test_se3_round_trip(max_angle):
    rng = np.random.default_rng(SEED)
    xi = np.concatenate([rng.normal(size=(100, 3)), random_phi(rng, 100, max_angle)], 1)
    np.testing.assert_allclose(se3_log(se3_exp(xi)), xi, atol=TOL64, rtol=0)
    T = se3_exp(xi)
    np.testing.assert_allclose(se3_exp(se3_log(T)), T, atol=TOL64)


def test_se3_exp_against_matrix_exponential():
    from scipy.linalg import expm

    rng = np.random.default_rng(SEED)
    for xi in random_xi(rng, 20):
        np.testing.assert_allclose(se3_exp(xi), expm(hat(xi)), atol=1e-11)


def test_se3_exp_pure_translation_and_zero():
    np.testing.assert_array_equal(se3_exp(np.zeros(6)), np.eye(4))
    T = se3_exp([1.0, -2.0, 3.0, 0, 0, 0])
    np.testing.assert_array_equal(T[:3, 3], [1.0, -2.0, 3.0])


def test_batching_shapes():
    rng = np.random.default_rng(SEED)
    xi = random_xi(rng, 24).reshape(2, 3, 4, 6)
    T = se3_exp(xi)
    assert T.shape == (2, 3, 4, 4, 4)
    assert se3_log(T).shape == (2, 3, 4, 6)
    assert se3_adjoint(T).shape == (2, 3, 4, 6, 6)
    np.testing.assert_allclose(T[1, 2, 3], se3_exp(xi[1, 2, 3]), atol=0)


# ---------------------------------------------------------------- group identities


def test_inverse_and_compose():
    rng = np.random.default_rng(SEED)
    T_a_b, T_b_c, T_c_d = random_pose(rng, 3)
    assert manifold_err(se3_compose(T_a_b, se3_inverse(T_a_b)), np.eye(4)) < TOL64
    np.testing.assert_allclose(se3_inverse(T_a_b), np.linalg.inv(T_a_b), atol=TOL64)
    np.testing.assert_allclose(se3_compose(T_a_b, T_b_c, T_c_d), T_a_b @ T_b_c @ T_c_d, atol=TOL64)
    # (AB)⁻¹ = B⁻¹A⁻¹
    np.testing.assert_allclose(se3_inverse(se3_compose(T_a_b, T_b_c)),
                               se3_compose(se3_inverse(T_b_c), se3_inverse(T_a_b)), atol=TOL64)
    # log(T⁻¹) = −log(T)
    np.testing.assert_allclose(se3_log(se3_inverse(T_a_b)), -se3_log(T_a_b), atol=TOL64)


def test_adjoint_identity():
    rng = np.random.default_rng(SEED)
    Ts = random_pose(rng, 20)
    xis = 0.3 * random_xi(rng, 20)
    for T, xi in zip(Ts, xis):
        lhs = T @ se3_exp(xi) @ se3_inverse(T)
        rhs = se3_exp(se3_adjoint(T) @ xi)
        assert manifold_err(lhs, rhs) < 1e-11
    # Ad is a homomorphism: Ad(AB) = Ad(A) Ad(B); Ad(T⁻¹) = Ad(T)⁻¹
    A, B = Ts[:2]
    np.testing.assert_allclose(se3_adjoint(A @ B), se3_adjoint(A) @ se3_adjoint(B), atol=TOL64)
    np.testing.assert_allclose(se3_adjoint(se3_inverse(A)), np.linalg.inv(se3_adjoint(A)), atol=1e-11)


def test_make_pose_and_pose_distance():
    rng = np.random.default_rng(SEED)
    R = so3_exp([0.0, 0.0, 0.25])
    T_w_a = make_pose(np.eye(3), [1.0, 2.0, 3.0])
    T_w_b = make_pose(R, [1.0, 2.0, 3.5])
    trans, rot = pose_distance(T_w_a, T_w_b)
    assert abs(trans - 0.5) < TOL64 and abs(rot - 0.25) < TOL64
    # invariant under a common left transform (change of world frame)
    T_x = random_pose(rng)
    trans2, rot2 = pose_distance(T_x @ T_w_a, T_x @ T_w_b)
    assert abs(trans2 - 0.5) < 1e-11 and abs(rot2 - 0.25) < 1e-11
    Ts = random_pose(rng, 5)
    trans_b, rot_b = pose_distance(Ts, Ts)
    assert trans_b.shape == (5,) and np.all(trans_b < TOL64) and np.all(rot_b < 1e-7)
    T = make_pose(np.broadcast_to(R, (4, 3, 3)), [0.0, 0.0, 1.0])
    assert T.shape == (4, 4, 4)


def test_project_to_so3():
    rng = np.random.default_rng(SEED)
    R = so3_exp(random_phi(rng, 10))
    noisy = np.round(R, 4)
    P = project_to_so3(noisy)
    np.testing.assert_allclose(np.swapaxes(P, -1, -2) @ P, np.broadcast_to(np.eye(3), P.shape), atol=TOL64)
    assert np.all(np.linalg.det(P) > 0) and np.abs(P - R).max() < 1e-3


# ---------------------------------------------------------------- quaternions


def test_quaternion_round_trip_and_scipy():
    R = Rotation.random(300, random_state=SEED)
    q_xyzw = R.as_quat()
    q_wxyz = np.roll(q_xyzw, 1, axis=-1)
    M = R.as_matrix()
    np.testing.assert_allclose(quat_wxyz_to_matrix(q_wxyz), M, atol=TOL64)
    np.testing.assert_allclose(quat_wxyz_to_matrix(-q_wxyz), M, atol=TOL64)  # q and −q
    np.testing.assert_allclose(quat_wxyz_to_matrix(3.0 * q_wxyz), M, atol=TOL64)  # normalised
    q = matrix_to_quat_wxyz(M)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=TOL64)
    canon = np.where(q_wxyz[:, :1] < 0, -q_wxyz, q_wxyz)
    np.testing.assert_allclose(q, canon, atol=TOL64)
    np.testing.assert_allclose(quat_wxyz_to_matrix(q), M, atol=TOL64)


def test_quaternion_at_180_degrees():
    for axis in np.eye(3):
        R = so3_exp(np.pi * axis)
        q = matrix_to_quat_wxyz(R)
        np.testing.assert_allclose(q, np.concatenate([[0.0], axis]), atol=TOL64)
    # exactly w = 0: the sign is fixed by the first nonzero of x, y, z
    q = matrix_to_quat_wxyz(np.diag([-1.0, 1.0, -1.0]))
    np.testing.assert_array_equal(q, [0.0, 0.0, 1.0, 0.0])
    q = matrix_to_quat_wxyz(np.diag([-1.0, -1.0, 1.0]))
    np.testing.assert_array_equal(q, [0.0, 0.0, 0.0, 1.0])


# ---------------------------------------------------------------- torch


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_torch_matches_numpy(dtype):
    rng = np.random.default_rng(SEED)
    tol = TOL_TORCH[dtype]
    xi = np.concatenate([random_xi(rng, 50),
                         np.concatenate([rng.normal(size=(5, 3)), random_phi(rng, 5, 1e-6)], 1)])
    xt = torch.tensor(xi, dtype=dtype)
    T = se3_exp(xi)
    Tt = se3_exp_torch(xt)
    assert Tt.dtype == dtype and Tt.shape == (55, 4, 4)
    np.testing.assert_allclose(Tt.double().numpy(), T, atol=tol * 10)
    # log of the float64 matrices cast to dtype: compare with the numpy log
    Tc = torch.tensor(T, dtype=dtype)
    np.testing.assert_allclose(se3_log_torch(Tc).double().numpy(), se3_log(T), atol=tol * 100)
    np.testing.assert_allclose(so3_exp_torch(xt[:, 3:]).double().numpy(), T[:, :3, :3], atol=tol * 10)
    np.testing.assert_allclose(so3_log_torch(Tc[:, :3, :3]).double().numpy(),
                               so3_log(T[:, :3, :3]), atol=tol * 100)
    np.testing.assert_allclose(se3_inverse_torch(Tc).double().numpy(), se3_inverse(T), atol=tol * 10)
    np.testing.assert_allclose(se3_compose_torch(Tc[:10], Tc[10:20]).double().numpy(),
                               T[:10] @ T[10:20], atol=tol * 10)
    q = matrix_to_quat_wxyz(T[:, :3, :3])
    np.testing.assert_allclose(matrix_to_quat_wxyz_torch(Tc[:, :3, :3]).double().numpy(), q,
                               atol=tol * 10)
    np.testing.assert_allclose(quat_wxyz_to_matrix_torch(torch.tensor(q, dtype=dtype)).double().numpy(),
                               T[:, :3, :3], atol=tol * 10)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_torch_log_near_pi(dtype):
    rng = np.random.default_rng(SEED)
    axis = rng.normal(size=(20, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    for eps in (1e-2, 1e-4):
        phi = axis * (np.pi - eps)
        out = so3_log_torch(torch.tensor(so3_exp(phi), dtype=dtype)).double().numpy()
        tol = 1e-9 if dtype == torch.float64 else 1e-3
        np.testing.assert_allclose(out, phi, atol=tol)


def test_torch_keeps_device_and_batch():
    xi = torch.zeros(2, 3, 6, dtype=torch.float64)
    T = se3_exp_torch(xi)
    assert T.shape == (2, 3, 4, 4) and T.device == xi.device
    assert torch.equal(T, torch.eye(4, dtype=torch.float64).expand(2, 3, 4, 4))
    assert se3_log_torch(T).shape == (2, 3, 6)


def test_gradcheck_se3_exp_torch():
    rng = np.random.default_rng(SEED)
    cases = [np.zeros(6), np.r_[0.1, -0.2, 0.3, 0.0, 0.0, 0.0],
             np.r_[0.1, 0.2, 0.3, 1e-7, -2e-7, 1e-7], np.r_[0.0, 0.0, 0.0, 9e-3, 0.0, 0.0],
             np.r_[0.0, 0.0, 0.0, 1.1e-2, 0.0, 0.0], *random_xi(rng, 3)]
    for xi in cases:
        x = torch.tensor(xi, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda v: se3_exp_torch(v), (x,), eps=1e-6, atol=1e-7)
    batch = torch.tensor(random_xi(rng, 4), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: se3_exp_torch(v), (batch,), eps=1e-6, atol=1e-7)


def test_se3_perturb_torch_matches_exp_times_pose_and_its_gradients():
    """One autograd node for exp(ξ^) T: the value and both gradients of se3_exp_torch(ξ) @ T."""
    rng = np.random.default_rng(SEED)
    T = torch.tensor(se3_exp(rng.normal(size=6) * 0.5), dtype=torch.float64, requires_grad=True)
    cases = [np.zeros(6), np.r_[1e-4, -2e-4, 3e-4, 1e-3, -2e-3, 5e-4], np.r_[0.0, 0.0, 0.0, 9e-3, 0.0, 0.0],
             np.r_[0.1, -0.2, 0.3, 0.4, 1.2, -0.7], np.r_[0.5, 0.0, 0.2, 0.0, 0.0, 3.1], *random_xi(rng, 3)]
    G = torch.tensor(rng.normal(size=(4, 4)))
    for xi in cases:
        x = torch.tensor(xi, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(se3_perturb_torch, (x, T), eps=1e-6, atol=1e-8)
        a = se3_perturb_torch(x, T)
        b = se3_exp_torch(x) @ T
        np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), atol=1e-14)
        for ga, gb in zip(torch.autograd.grad((a * G).sum(), (x, T)), torch.autograd.grad((b * G).sum(), (x, T))):
            np.testing.assert_allclose(ga.numpy(), gb.numpy(), atol=1e-13)
    # float32 in, float32 out; the pose may be a constant
    x32 = torch.zeros(6, requires_grad=True)
    out = se3_perturb_torch(x32, torch.eye(4))
    assert out.dtype == torch.float32
    (g,) = torch.autograd.grad(out[0, 3] + out[2, 1], (x32,))
    np.testing.assert_allclose(g.numpy(), [1, 0, 0, 1, 0, 0], atol=1e-7)  # ∂/∂ρx of t_x, ∂/∂φx of R_21


def test_se3_perturb_torch_rejects_what_it_cannot_take():
    with pytest.raises(InputError, match="se3_perturb_torch"):
        se3_perturb_torch(torch.zeros(2, 6), torch.eye(4))
    with pytest.raises(InputError, match="se3_perturb_torch"):
        se3_perturb_torch(torch.zeros(6, dtype=torch.float64), torch.eye(4))
    # a non-finite twist gives a NaN pose (the mapper's finiteness check stops there), not an exception
    x = torch.tensor([float("inf"), 0, 0, 0, 0, 0], requires_grad=True)
    out = se3_perturb_torch(x, torch.eye(4))
    out.sum().backward()
    assert torch.isnan(out).all() and torch.isnan(x.grad).all()


def test_gradcheck_se3_log_torch():
    rng = np.random.default_rng(SEED)
    xis = [np.zeros(6), np.r_[0.1, 0.2, 0.3, 1e-8, 0.0, 0.0], np.r_[0.3, 0.0, 0.1, 0.0, 9e-3, 0.0],
           *random_xi(rng, 3), np.r_[0.1, 0.2, 0.3, 0.0, 0.0, 3.0]]
    for xi in xis:
        T = torch.tensor(se3_exp(xi), dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda M: se3_log_torch(M), (T,), eps=1e-7, atol=1e-6)


def test_gradient_at_zero_is_exact_and_finite():
    """d exp(δξ) / dδξ at 0 is the generators: the mapper's first step depends on it."""
    for dtype in (torch.float32, torch.float64):
        d = torch.zeros(6, dtype=dtype, requires_grad=True)
        J = torch.autograd.functional.jacobian(se3_exp_torch, d)  # (4, 4, 6)
        assert torch.isfinite(J).all()
        for k in range(6):
            e = np.zeros(6)
            e[k] = 1.0
            np.testing.assert_allclose(J[..., k].double().numpy(), hat(e), atol=1e-7)
        # a loss through exp at 0 has a finite gradient; so does the log at I
        T = se3_exp_torch(d)
        loss = (T[:3, 3] - torch.tensor([1.0, 2.0, 3.0], dtype=dtype)).square().sum() + T[0, 1]
        (g,) = torch.autograd.grad(loss, d)
        assert torch.isfinite(g).all()
        I = torch.eye(4, dtype=dtype, requires_grad=True)
        (gI,) = torch.autograd.grad(se3_log_torch(I).sum(), I)
        assert torch.isfinite(gI).all()


def test_torch_log_gradient_finite_near_pi_and_at_pi():
    for theta in (np.pi - 1e-3, np.pi):
        R = torch.tensor(so3_exp([0.0, theta, 0.0]), requires_grad=True)
        (g,) = torch.autograd.grad(so3_log_torch(R).sum(), R)
        assert torch.isfinite(g).all()


def test_torch_quat_gradient_is_tangent_to_normalisation():
    q = torch.tensor([0.9, 0.1, -0.3, 0.2], dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(quat_wxyz_to_matrix_torch(q)[0, 1], q)
    assert abs(float(g @ q.detach())) < 1e-12  # scaling q does not change R



# ---------------------------------------------------------------- one formula, two namespaces


def test_one_formula_gives_numpy_and_torch_alike():
    """Each Lie formula is written once over numpy/torch: hat and vee (no rounding) give the same float64
    bits in both; elsewhere the two libraries' sin, sqrt, division and matmul differ by a few ulps."""
    rng = np.random.default_rng(SEED)
    phi, xi, M = random_phi(rng, 200), random_xi(rng, 200), rng.normal(size=(200, 3, 3))

    def t(a):
        return torch.tensor(a, dtype=torch.float64)

    R = so3_exp(phi)
    assert np.array_equal(hat(phi), hat_torch(t(phi)).numpy())
    assert np.array_equal(vee(M), vee_torch(t(M)).numpy())
    T = se3_exp(xi)
    q = matrix_to_quat_wxyz(R)
    for np_out, torch_out in [(R, so3_exp_torch(t(phi))), (T, se3_exp_torch(t(xi))),
                              (se3_log(T), se3_log_torch(t(T))), (se3_inverse(T), se3_inverse_torch(t(T))),
                              (quat_wxyz_to_matrix(q), quat_wxyz_to_matrix_torch(t(q))),
                              (q, matrix_to_quat_wxyz_torch(t(R)))]:
        assert torch_out.dtype == torch.float64
        np.testing.assert_allclose(torch_out.numpy(), np_out, rtol=0, atol=ULPS_NP_TORCH)


def test_coefficients_at_zero_are_exact_and_continuous_at_the_series_switch():
    for x, f in ((np.zeros(1), np.float64), (torch.zeros(1, dtype=torch.float64), np.float64),
                 (torch.zeros(1, dtype=torch.float32), np.float32)):
        got = [float(c[0]) for c in (*se3._exp_coeffs(x), se3._vinv_coeff(x))]
        assert got == [float(f(v)) for v in (1.0, 0.5, 1.0 / 6.0, 1.0 / 12.0)]  # A, B, C, D at θ = 0
    # Just below the switch the series is used, just above the closed form: both match the series
    # summed to 12 terms (exact in float64 here) within the stated truncation and rounding error.
    def series(x):
        A, B, C = (sum((-x) ** k / math.factorial(2 * k + j) for k in range(12)) for j in (1, 2, 3))
        return A, B, C, 1 / 12 + x / 720 + x ** 2 / 30240 + x ** 3 / 1209600 + x ** 4 / 47900160

    for dtype in (torch.float64, torch.float32):
        small = se3._SMALL_ANGLE[dtype]
        for theta in ((1 - 1e-6) * small, (1 + 1e-6) * small):
            th2 = torch.tensor([theta * theta], dtype=dtype)
            got = [float(c[0]) for c in (*se3._exp_coeffs(th2), se3._vinv_coeff(th2))]
            np.testing.assert_allclose(got, series(float(th2[0])), rtol=0, atol=TOL_SERIES_SWITCH[dtype])

@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_quarter_turn_about_z_analytic(dtype):
    """exp of [ρ, φ] = [e_x, (π/2) e_z]: R = the quarter turn, t = V e_x = (2/π, 2/π, 0)."""
    xi = np.array([1.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2])
    R_z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t_z = np.array([2 / np.pi, 2 / np.pi, 0.0])
    q_z = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    tol = TOL_ANALYTIC[dtype]
    for T in (se3_exp(xi), se3_exp_torch(torch.tensor(xi, dtype=dtype)).double().numpy()):
        np.testing.assert_allclose(T[:3, :3], R_z, atol=tol)
        np.testing.assert_allclose(T[:3, 3], t_z, atol=tol)
        assert np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
    for R in (quat_wxyz_to_matrix(q_z), quat_wxyz_to_matrix_torch(torch.tensor(q_z, dtype=dtype)).double().numpy()):
        np.testing.assert_allclose(R, R_z, atol=tol)
    np.testing.assert_allclose(se3_log_torch(torch.tensor(se3_exp(xi), dtype=dtype)).double().numpy(), xi,
                               atol=10 * tol)
    Ti = se3_inverse_torch(torch.tensor(se3_exp(xi), dtype=dtype)).double().numpy()
    np.testing.assert_allclose(Ti[:3, :3], R_z.T, atol=tol)
    np.testing.assert_allclose(Ti[:3, 3], -R_z.T @ t_z, atol=tol)


# ---------------------------------------------------------------- contracts


def test_input_errors_name_argument_and_shape():
    with pytest.raises(InputError, match=r"so3_log: R must have shape \(\.\.\., 3, 3\), got \(3, 4\)"):
        so3_log(np.zeros((3, 4)))
    with pytest.raises(InputError, match=r"se3_exp: xi must have shape \(\.\.\., 6\)"):
        se3_exp(np.zeros(5))
    with pytest.raises(InputError, match="finite"):
        so3_exp([np.nan, 0.0, 0.0])
    with pytest.raises(InputError, match="finite"):
        se3_log(np.full((4, 4), np.inf))
    with pytest.raises(InputError, match="rotation"):
        so3_log(2.0 * np.eye(3))
    with pytest.raises(InputError, match="det"):
        so3_log(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="bottom row"):
        se3_inverse(np.ones((4, 4)))
    with pytest.raises(InputError, match="nonzero"):
        quat_wxyz_to_matrix(np.zeros(4))
    with pytest.raises(InputError, match="torch"):
        se3_exp(torch.zeros(6))
    with pytest.raises(InputError, match="at least one"):
        se3_compose()
    with pytest.raises(InputError, match="hat: v"):
        hat(np.zeros(4))


def test_torch_input_errors():
    with pytest.raises(InputError, match=r"se3_exp_torch: xi must have shape \(\.\.\., 6\), got \(5,\)"):
        se3_exp_torch(torch.zeros(5))
    with pytest.raises(InputError, match="float32 or float64"):
        se3_exp_torch(torch.zeros(6, dtype=torch.int64))
    with pytest.raises(InputError, match="torch.Tensor"):
        se3_exp_torch(np.zeros(6))
    with pytest.raises(InputError, match="finite"):
        so3_log_torch(torch.full((3, 3), float("nan")))
    # the check can be skipped in hot loops
    assert torch.isnan(so3_exp_torch(torch.full((3,), float("nan")), check_finite=False)).all()


def test_tolerance_constant_is_documented():
    assert 0 < se3.ROTATION_ORTHO_TOL < 1e-3


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_torch_functions_run_on_cuda():
    from t2m.geometry.camera import project_torch, transform_points_torch

    rng = np.random.default_rng(SEED)
    xi = torch.tensor(random_xi(rng, 8), device="cuda", requires_grad=True)
    T = se3_exp_torch(xi)
    assert T.device.type == "cuda"
    np.testing.assert_allclose(se3_log_torch(T).detach().cpu().numpy(), xi.detach().cpu().numpy(),
                               atol=1e-10)
    P = transform_points_torch(T, torch.ones(8, 5, 3, dtype=torch.float64, device="cuda"))
    uv, _ = project_torch(P, torch.eye(3, dtype=torch.float64))
    uv.nan_to_num().sum().backward()
    assert xi.grad is not None and torch.isfinite(xi.grad).all()
