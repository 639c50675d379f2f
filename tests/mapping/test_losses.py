"""Mapping losses: analytic values, zeros where the motion is rigid, gradients that exist."""

import math

import numpy as np
import torch

from t2m.geometry.se3 import so3_exp_torch
from t2m.mapping import losses
from t2m.mapping.rasterizer import cpu
from t2m.mapping.deformation import AnchorDeformation


def test_masked_l1_value_and_empty_mask():
    a = torch.zeros(4, 5, 3)
    b = torch.zeros(4, 5, 3)
    b[0, 0] = 0.3
    b[1, 1] = 9.0  # outside the mask
    m = torch.zeros(4, 5, dtype=torch.bool)
    m[0, 0] = m[0, 1] = True
    assert abs(float(losses.masked_l1(a, b, m)) - 0.3 * 3 / 6) < 1e-7
    assert abs(float(losses.masked_l1(a[..., 0], b[..., 0], m)) - 0.15) < 1e-7
    assert float(losses.masked_l1(a, b, torch.zeros_like(m))) == 0.0



def test_masked_l1_is_the_autograd_formula_value_and_gradient(monkeypatch):
    """The one-node masked L1 gives what (|pred - target| * mask).sum() / n gives under autograd.

    The gradient bitwise on both paths; the value bitwise on the torch path and to float32
    rounding on the C++ one (its sum in double).
    """
    g = torch.Generator().manual_seed(3)
    mask = torch.rand(24, 32, generator=g) > 0.4
    calls = []
    c_pass = cpu.masked_l1_cpu
    monkeypatch.setattr(cpu, "masked_l1_cpu", lambda *a: calls.append(1) or c_pass(*a))
    for fused in (True, False):
        if not fused:
            monkeypatch.setattr(losses, "_fused_l1_ok", lambda *a: False)
        for shape in [(24, 32, 3), (24, 32)]:
            for dtype in (torch.float32, torch.float64):
                pred = torch.rand(*shape, generator=g, dtype=dtype).requires_grad_()
                target = torch.rand(*shape, generator=g, dtype=dtype)
                m = mask.to(dtype)[..., None] if len(shape) == 3 else mask.to(dtype)
                n = (m.sum() * (shape[-1] if len(shape) == 3 else 1)).clamp_min(1.0)
                ref = ((pred - target).abs() * m).sum() / n
                n_calls = len(calls)
                got = losses.masked_l1(pred, target, mask)
                assert type(got.grad_fn).__name__ == "_MaskedL1Backward"
                if fused and cpu.load_extension() is not None:
                    assert len(calls) == n_calls + 1  # the C++ pass ran
                    assert abs(got.item() - ref.item()) <= 2e-7 * ref.item()
                else:
                    assert len(calls) == n_calls and got.item() == ref.item()
                (g_ref,) = torch.autograd.grad(7.0 * ref, pred)
                (g_got,) = torch.autograd.grad(7.0 * got, pred)
                assert torch.equal(g_got, g_ref)
                assert losses.masked_l1(pred, target, torch.zeros_like(mask)).item() == 0.0
    # a target that needs its gradient gets it (the plain autograd formula)
    pred, target = torch.zeros(4, 5, requires_grad=True), torch.full((4, 5), 0.5, requires_grad=True)
    losses.masked_l1(pred, target, torch.ones(4, 5, dtype=torch.bool)).backward()
    assert torch.allclose(target.grad, torch.full((4, 5), 1 / 20)) and torch.allclose(pred.grad, -target.grad)


def _graph(seed=0):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-0.01, 0.01, (20, 3))
    d = AnchorDeformation(k=4, alpha=45.0)
    d.add_anchors(P)
    return torch.tensor(P, dtype=torch.float64), d.anc_idx, d.anc_w.double(), d.anc_d0.double()


def test_regularisers_vanish_under_rigid_motion():
    p0, idx, w, d0 = _graph()
    R = so3_exp_torch(torch.tensor([0.1, -0.2, 0.05], dtype=torch.float64))
    t = torch.tensor([0.002, 0.001, -0.003], dtype=torch.float64)
    p = p0 @ R.T + t
    Rs, R0s = R.expand(20, 3, 3), torch.eye(3, dtype=torch.float64).expand(20, 3, 3)
    assert float(losses.rigidity_loss(p, p0, Rs, R0s, idx, w)) < 1e-12
    assert float(losses.isometry_loss(p, idx, w, d0)) < 1e-9
    assert float(losses.rotation_loss(Rs, R0s, idx, w)) < 1e-9


def test_regularisers_penalise_stretch_and_twist():
    p0, idx, w, d0 = _graph()
    p = p0 * 1.1  # 10 % stretch
    I = torch.eye(3, dtype=torch.float64).expand(20, 3, 3)
    want_iso = float((w * 0.1 * d0).mean())
    assert abs(float(losses.isometry_loss(p, idx, w, d0)) - want_iso) < 1e-9
    assert float(losses.rigidity_loss(p, p0, I, I, idx, w)) > 1e-5
    R = I.clone()
    R[0] = so3_exp_torch(torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64))
    assert float(losses.rotation_loss(R, I, idx, w)) > 1e-3


def test_track_loss_is_the_l1_reprojection_in_pixels():
    K = torch.tensor([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]], dtype=torch.float64)
    P = torch.tensor([[0.0, 0.0, 1.0], [0.1, -0.1, 2.0]], dtype=torch.float64)
    uv = torch.tensor([[50.0, 40.0], [55.0, 35.0]], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    assert float(losses.track_loss(uv, P, T, K)) < 1e-12
    assert abs(float(losses.track_loss(uv + torch.tensor([1.0, -2.0], dtype=torch.float64), P, T, K)) - 3.0) < 1e-12
    # a translation of the camera by dx moves the projection of P[0] by -f dx / z
    T2 = T.clone()
    T2[0, 3] = -0.01
    got = float(losses.track_loss(uv[:1], P[:1], T2, K))
    assert abs(got - 1.0) < 1e-9
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    T3 = T.clone()
    T3[:3, 3] = xi[:3]
    losses.track_loss(uv[:1] + 1.0, P[:1], T3, K).backward()
    assert xi.grad is not None and float(xi.grad.abs().sum()) > 0


def test_psnr_and_pose_prior():
    a = torch.zeros(2, 2, 3)
    b = torch.full((2, 2, 3), 0.1)
    m = torch.ones(2, 2, dtype=torch.bool)
    assert abs(losses.psnr(a, b, m) - 20.0) < 1e-4
    assert math.isinf(losses.psnr(a, a, m))
    assert math.isnan(losses.psnr(a, b, torch.zeros_like(m)))
    assert float(losses.pose_prior(torch.tensor([3.0, 4, 0, 0, 0, 0]))) == 25.0
