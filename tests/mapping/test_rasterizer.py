"""Gaussian rasterizer: cpu vs reference, gradcheck, analytic scenes, bad input."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pytest
import torch

from t2m.errors import InputError, T2MError
from t2m.geometry.camera import intrinsics, project, transform_points
from t2m.geometry.se3 import se3_exp, se3_exp_torch, se3_inverse
from t2m.mapping.rasterizer import (
    ALPHA_MAX,
    DEPTH_ALPHA_MIN,
    TILE_SIZE,
    bin_gaussians,
    cpu_backend_available,
    project_gaussians,
    render,
)
from t2m.mapping.rasterizer import cpu as cpu_backend

SEED = 20261213
# cpu vs reference (the issue's acceptance bounds): values relative to the
# largest value, gradients as ‖g_cpu − g_ref‖ / ‖g_ref‖.
VALUE_RTOL = {torch.float32: 1e-4, torch.float64: 1e-10}
GRAD_RTOL = {torch.float32: 1e-3, torch.float64: 1e-8}
TOL_PEAK = 1e-6  # peak alpha vs opacity (exp(0) = 1 exactly; float32 sigmoid)
TOL_PLANE_DEPTH = 1e-5  # relative, float32 normalised depth of a constant-depth plane
PARAM_NAMES = ("means", "quats_wxyz", "log_scales", "opacity_logits", "colors", "delta_xi")


def _has_compiler() -> bool:
    return any(shutil.which(c) for c in ("c++", "g++", "clang++"))


@pytest.fixture(scope="module")
def cpu_ok() -> bool:
    """The C++ backend must build where a compiler exists (else the cpu cases skip)."""
    ok = cpu_backend_available()
    if not ok and _has_compiler():
        pytest.fail(f"C++ rasterizer failed to build: {cpu_backend.extension_error()}")
    if not ok:
        pytest.skip("no C++ compiler: the cpu backend falls back to reference")
    return ok


def _K(width: int, height: int, dtype=torch.float32) -> torch.Tensor:
    f = 0.9 * width
    return torch.tensor(intrinsics(f, 1.05 * f, (width - 1) / 2 + 0.3, (height - 1) / 2 - 0.2),
                        dtype=dtype)


def _pose(rng: np.random.Generator) -> np.ndarray:
    xi = np.r_[rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 3)]
    return se3_exp(xi)


def random_scene(n: int, width: int, height: int, dtype, rng: np.random.Generator, *,
                 opacity_shift: float = 0.0, z_range=(1.5, 4.0)) -> dict:
    """Gaussians spread over (and a little beyond) the view, in world coordinates."""
    T_c_w = _pose(rng)
    K = _K(width, height).double().numpy()
    z = rng.uniform(*z_range, n)
    uv = np.c_[rng.uniform(-0.1 * width, 1.1 * width, n), rng.uniform(-0.1 * height, 1.1 * height, n)]
    P_c = np.c_[(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z]
    P_w = transform_points(se3_inverse(T_c_w), P_c)
    px = z_range[0] / K[0, 0]  # metres per pixel at the nearest depth
    t = lambda a: torch.tensor(a, dtype=dtype)  # noqa: E731
    return {
        "means": t(P_w),
        "quats_wxyz": t(rng.normal(size=(n, 4))),
        "log_scales": t(np.log(px * rng.uniform(0.6, 4.0, (n, 3)))),
        "opacity_logits": t(rng.normal(opacity_shift, 1.0, n)),
        "colors": t(rng.uniform(0, 1, (n, 3))),
        "K": _K(width, height, dtype),
        "T_c_w": t(T_c_w),
        "width": width,
        "height": height,
    }


def run(scene: dict, backend: str, background=(0.2, 0.3, 0.4), grads: bool = True):
    """Render with a pose increment δξ = 0 and back-propagate a fixed random loss."""
    dtype = scene["means"].dtype
    params = {k: scene[k].clone().requires_grad_(grads) for k in PARAM_NAMES[:-1]}
    delta_xi = torch.zeros(6, dtype=dtype, requires_grad=grads)
    T_c_w = se3_exp_torch(delta_xi) @ scene["T_c_w"]
    out = render(**params, K=scene["K"], T_c_w=T_c_w, width=scene["width"],
                 height=scene["height"], background=torch.tensor(background, dtype=dtype),
                 backend=backend)
    assert out.backend == backend
    if not grads:
        return out, None
    g = torch.Generator().manual_seed(3)
    H, W = scene["height"], scene["width"]
    loss = ((out.rgb * torch.rand(H, W, 3, generator=g, dtype=dtype)).sum()
            + (out.depth * torch.rand(H, W, generator=g, dtype=dtype)).sum()
            + (out.alpha * torch.rand(H, W, generator=g, dtype=dtype)).sum()
            + (out.depth_sum * torch.rand(H, W, generator=g, dtype=dtype)).sum())
    loss.backward()
    grads_out = {k: v.grad for k, v in params.items()}
    grads_out["delta_xi"] = delta_xi.grad
    return out, grads_out


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm().clamp_min(1e-30))


# ----------------------------------------------------------------------------
# cpu against the reference
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kind", ["translucent", "saturated"])
def test_cpu_matches_reference(cpu_ok, dtype, kind):
    rng = np.random.default_rng(SEED)
    if kind == "translucent":  # no pixel reaches T < 1e-4: no early termination
        scene = random_scene(300, 83, 61, dtype, rng, opacity_shift=-1.5)
    else:  # dense and opaque: many pixels stop early
        scene = random_scene(1500, 83, 61, dtype, rng, opacity_shift=2.5)
    ref, g_ref = run(scene, "reference")
    out, g_cpu = run(scene, "cpu")
    t_min = float((1 - ref.alpha.detach()).min())
    if kind == "translucent":
        assert t_min > 1e-3
    else:  # early termination (T stops just above T_MIN = 1e-4) in many pixels
        assert t_min < 2e-4 and float((ref.alpha.detach() > 1 - 1e-3).float().mean()) > 0.05
    assert out.n_pairs == ref.n_pairs and torch.equal(out.radii, ref.radii)
    for name in ("rgb", "depth", "alpha", "depth_sum"):
        a, b = getattr(out, name), getattr(ref, name)
        err = float((a - b).detach().abs().max() / b.detach().abs().max())
        assert err <= VALUE_RTOL[dtype], f"{name}: {err:.2e}"
    for name in PARAM_NAMES:
        assert torch.isfinite(g_cpu[name]).all(), name
        err = _rel(g_cpu[name], g_ref[name])
        assert err <= GRAD_RTOL[dtype], f"d/d{name}: {err:.2e}"
    assert float(g_ref["delta_xi"].norm()) > 0  # the pose gradient is exercised


def test_gradcheck_reference_float64():
    _gradcheck("reference")


def test_gradcheck_cpu_float64(cpu_ok):
    _gradcheck("cpu")


def _gradcheck(backend: str):
    """Finite differences vs autograd for every input, pose δξ and background included."""
    rng = np.random.default_rng(SEED + 1)
    s = random_scene(4, 21, 13, torch.float64, rng, opacity_shift=-0.5, z_range=(1.5, 2.0))
    # Larger, well-inside Gaussians keep the 1/255 skip and tile-edge cut-offs far
    # from the evaluated pixels, so the output is smooth at this point.
    s["means"] = s["means"][:3]
    for k in ("quats_wxyz", "log_scales", "opacity_logits", "colors"):
        s[k] = s[k][:3]
    T_w_c = torch.linalg.inv(s["T_c_w"])
    P_c = torch.tensor([[0.02, 0.01, 1.6], [-0.2, -0.05, 1.8], [0.15, 0.1, 1.7]], dtype=torch.float64)
    s["means"] = P_c @ T_w_c[:3, :3].T + T_w_c[:3, 3]
    s["log_scales"] = torch.log(torch.tensor([[0.06, 0.04, 0.05], [0.05, 0.07, 0.04],
                                              [0.04, 0.05, 0.06]], dtype=torch.float64))
    s["opacity_logits"] = torch.tensor([-0.3, 0.2, -0.6], dtype=torch.float64)

    def fn(means, quats, log_scales, logits, colors, delta_xi, background):
        T_c_w = se3_exp_torch(delta_xi) @ s["T_c_w"]
        out = render(means, quats, log_scales, logits, colors, s["K"], T_c_w, s["width"],
                     s["height"], background, backend=backend)
        return out.rgb, out.depth, out.alpha
    inputs = tuple(x.clone().requires_grad_() for x in (
        s["means"], s["quats_wxyz"], s["log_scales"], s["opacity_logits"], s["colors"],
        torch.zeros(6, dtype=torch.float64), torch.tensor([0.1, 0.5, 0.9], dtype=torch.float64)))
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)


# ----------------------------------------------------------------------------
# analytic scenes
# ----------------------------------------------------------------------------

BACKENDS = ["reference", "cpu"]


def _backend(request, name: str) -> str:
    if name == "cpu":
        request.getfixturevalue("cpu_ok")
    return name


def _single(P_c: np.ndarray, T_c_w: np.ndarray, scale: float, logit: float, dtype=torch.float32):
    P_w = transform_points(se3_inverse(T_c_w), P_c[None])
    return dict(means=torch.tensor(P_w, dtype=dtype),
                quats_wxyz=torch.tensor([[0.9, 0.1, -0.3, 0.2]], dtype=dtype),
                log_scales=torch.full((1, 3), float(np.log(scale)), dtype=dtype),
                opacity_logits=torch.tensor([logit], dtype=dtype),
                colors=torch.tensor([[0.9, 0.5, 0.1]], dtype=dtype))


@pytest.mark.parametrize("name", BACKENDS)
def test_single_gaussian_lands_where_the_camera_model_predicts(request, name):
    backend = _backend(request, name)
    W, H = 70, 45
    K = _K(W, H).double().numpy()
    T_c_w = _pose(np.random.default_rng(SEED + 2))
    for target in [(31.0, 17.0), (12.0, 40.0), (50.3, 9.7)]:
        z = 2.3  # choose the camera point that projects to the target pixel
        P_c = np.array([(target[0] - K[0, 2]) / K[0, 0] * z, (target[1] - K[1, 2]) / K[1, 1] * z, z])
        uv, _ = project(transform_points(T_c_w, transform_points(se3_inverse(T_c_w), P_c[None])), K)
        g = _single(P_c, T_c_w, scale=0.01, logit=0.4)
        out = render(**g, K=K, T_c_w=T_c_w, width=W, height=H, backend=backend)
        peak = np.unravel_index(int(out.alpha.argmax()), (H, W))
        assert (peak[1], peak[0]) == (round(uv[0, 0]), round(uv[0, 1]))
        np.testing.assert_allclose(out.means2d.detach().numpy()[0], uv[0], atol=1e-3)
        assert out.radii[0] > 0 and bool(out.visible[0])
        if target[0] == int(target[0]):  # on a pixel centre the peak alpha is the opacity
            opacity = float(torch.sigmoid(torch.tensor(0.4)))
            assert abs(float(out.alpha[peak]) - opacity) < TOL_PEAK
            np.testing.assert_allclose(out.rgb[peak].numpy(), opacity * np.array([0.9, 0.5, 0.1]),
                                       atol=TOL_PEAK)
            assert abs(float(out.depth[peak]) - z) < 1e-5 * z


@pytest.mark.parametrize("name", BACKENDS)
def test_fronto_parallel_plane_renders_its_depth(request, name):
    backend = _backend(request, name)
    W, H = 48, 40
    K = _K(W, H).double().numpy()
    T_c_w = _pose(np.random.default_rng(SEED + 3))
    d = 1.7
    px = d / K[0, 0]  # metres per pixel at depth d
    gx, gy = np.meshgrid(np.arange(-6, W + 6, 2.0), np.arange(-6, H + 6, 2.0))
    P_c = np.c_[(gx.ravel() - K[0, 2]) * px, (gy.ravel() - K[1, 2]) / K[1, 1] * d,
                np.full(gx.size, d)]
    n = len(P_c)
    P_w = transform_points(se3_inverse(T_c_w), P_c)
    out = render(torch.tensor(P_w, dtype=torch.float32), torch.randn(n, 4),
                 torch.full((n, 3), float(np.log(1.5 * px))), torch.full((n,), 3.0),
                 torch.rand(n, 3), K, T_c_w, W, H, backend=backend)
    assert float(out.alpha.min()) > 0.99
    assert float((out.depth - d).abs().max()) < TOL_PLANE_DEPTH * d
    assert torch.allclose(out.depth_sum, d * out.alpha, rtol=1e-5)


@pytest.mark.parametrize("name", BACKENDS)
def test_empty_scene_renders_background(request, name):
    backend = _backend(request, name)
    bg = torch.tensor([0.25, 0.5, 0.75])
    z = torch.zeros((0, 3))
    out = render(z, torch.zeros((0, 4)), z, torch.zeros(0), z, _K(30, 20), torch.eye(4), 30, 20,
                 bg, backend=backend)
    assert out.rgb.shape == (20, 30, 3) and out.depth.shape == (20, 30)
    assert torch.equal(out.rgb, bg.expand(20, 30, 3))
    assert torch.equal(out.depth, torch.zeros(20, 30)) and torch.equal(out.alpha, torch.zeros(20, 30))
    assert out.radii.shape == (0,) and out.n_pairs == 0


@pytest.mark.parametrize("name", BACKENDS)
def test_gaussian_behind_camera_contributes_nothing(request, name):
    backend = _backend(request, name)
    W, H = 40, 30
    T_c_w = _pose(np.random.default_rng(SEED + 4))
    # behind the camera, inside the near plane, and (for reference) one in view
    P_c = np.array([[0.0, 0.0, -1.0], [0.1, -0.1, -0.2], [0.0, 0.0, 0.005], [0.01, 0.02, 1.0]])
    P_w = torch.tensor(transform_points(se3_inverse(T_c_w), P_c), dtype=torch.float32,
                       requires_grad=True)
    args = dict(quats_wxyz=torch.randn(4, 4), log_scales=torch.full((4, 3), -2.0),
                opacity_logits=torch.full((4,), 2.0), colors=torch.rand(4, 3), K=_K(W, H),
                T_c_w=T_c_w, width=W, height=H, background=0.5, backend=backend)
    out = render(P_w, **args)
    assert out.radii.tolist()[:3] == [0, 0, 0] and out.visible.tolist() == [False, False, False, True]
    only = render(P_w[3:].detach(), **{k: (v[3:] if k in ("quats_wxyz", "log_scales",
                                                          "opacity_logits", "colors") else v)
                                       for k, v in args.items()})
    assert torch.equal(out.rgb, only.rgb) and torch.equal(out.depth, only.depth)
    (out.rgb.sum() + out.depth.sum()).backward()
    assert torch.isfinite(P_w.grad).all()
    assert torch.equal(P_w.grad[:3], torch.zeros(3, 3)) and float(P_w.grad[3].norm()) > 0
    # nothing at all in front: the background
    alone = render(P_w[:1].detach(), **{k: (v[:1] if k in ("quats_wxyz", "log_scales",
                                                          "opacity_logits", "colors") else v)
                                        for k, v in args.items()})
    assert torch.equal(alone.rgb, torch.full((H, W, 3), 0.5)) and alone.n_pairs == 0


def test_depth_is_normalised_by_alpha_and_zero_where_empty():
    W, H = 40, 30
    g = _single(np.array([0.0, 0.0, 2.0]), np.eye(4), scale=0.02, logit=-1.0)
    out = render(**g, K=_K(W, H), T_c_w=torch.eye(4), width=W, height=H, backend="reference")
    covered = out.alpha >= DEPTH_ALPHA_MIN
    assert covered.any() and (~covered).any()
    assert torch.allclose(out.depth[covered], torch.full_like(out.depth[covered], 2.0), rtol=1e-5)
    assert torch.equal(out.depth[~covered], torch.zeros_like(out.depth[~covered]))
    assert torch.allclose(out.depth_sum, out.depth * out.alpha, atol=1e-6)
    assert float(out.alpha.max()) < ALPHA_MAX


def test_binning_lists_every_touched_tile_in_depth_order():
    rng = np.random.default_rng(SEED + 5)
    s = random_scene(200, 70, 50, torch.float32, rng)
    with torch.no_grad():
        p = project_gaussians(s["means"], s["quats_wxyz"], s["log_scales"], s["opacity_logits"],
                              s["K"], s["T_c_w"], 70, 50, 0.01)
        bins = bin_gaussians(p.depth, p.radii, p.rect, 70, 50)
    offsets, ids = bins.offsets.tolist(), bins.gauss_ids.long()
    expected = set()
    for g in torch.nonzero(p.radii > 0)[:, 0].tolist():
        x0, y0, x1, y1 = (int(v) // TILE_SIZE for v in p.rect[g])
        expected |= {(ty * bins.tiles_x + tx, g) for ty in range(y0, y1 + 1)
                     for tx in range(x0, x1 + 1)}
    got = set()
    for t in range(bins.tiles_x * bins.tiles_y):
        seg = ids[offsets[t]:offsets[t + 1]]
        assert torch.all(p.depth[seg][1:] >= p.depth[seg][:-1])
        got |= {(t, g) for g in seg.tolist()}
    assert got == expected and len(got) == bins.n_pairs


def test_failed_build_warns_once_and_falls_back(monkeypatch, caplog):
    import torch.utils.cpp_extension as ext

    def broken(*args, **kwargs):
        raise RuntimeError("no compiler here")
    monkeypatch.setattr(ext, "load", broken)
    monkeypatch.setattr(cpu_backend, "_state", {"lib": None, "tried": False, "error": None})
    rng = np.random.default_rng(SEED + 6)
    s = random_scene(20, 32, 24, torch.float32, rng)
    with caplog.at_level(logging.WARNING, logger="t2m.mapping.rasterizer.cpu"):
        outs = [render(**s, backend=b) for b in ("auto", "cpu", "auto")]
    assert [o.backend for o in outs] == ["reference"] * 3
    warnings = [r for r in caplog.records if "could not be built" in r.getMessage()]
    assert len(warnings) == 1 and "no compiler here" in warnings[0].getMessage()
    assert not cpu_backend_available()


# ----------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------


def _good() -> dict:
    rng = np.random.default_rng(SEED + 7)
    return random_scene(5, 32, 24, torch.float32, rng)


def _nan(x: torch.Tensor) -> torch.Tensor:
    x = x.clone()
    x.view(-1)[0] = float("nan")
    return x


BAD = {
    "means shape": (lambda s: {"means": s["means"][:, :2]}, "means must have shape"),
    "means type": (lambda s: {"means": s["means"].numpy()}, "means must be a torch.Tensor"),
    "means int": (lambda s: {"means": s["means"].long()}, "means must be float32 or float64"),
    "quats rows": (lambda s: {"quats_wxyz": s["quats_wxyz"][:3]}, r"quats_wxyz must have shape \(5, 4\)"),
    "quats dtype": (lambda s: {"quats_wxyz": s["quats_wxyz"].double()}, "quats_wxyz must have the dtype"),
    "quats zero": (lambda s: {"quats_wxyz": s["quats_wxyz"] * torch.tensor([0.0, 1, 1, 1, 1])[:, None]},
                   "quats_wxyz must have a nonzero norm"),
    "scales shape": (lambda s: {"log_scales": s["log_scales"][:, None]}, "log_scales must have shape"),
    "opacity shape": (lambda s: {"opacity_logits": s["opacity_logits"][:, None]},
                      r"opacity_logits must have shape \(5,\)"),
    "colors shape": (lambda s: {"colors": s["colors"][:, :1]}, "colors must have shape"),
    "means NaN": (lambda s: {"means": _nan(s["means"])}, "means must be finite"),
    "quats NaN": (lambda s: {"quats_wxyz": _nan(s["quats_wxyz"])}, "quats_wxyz must be finite"),
    "scales inf": (lambda s: {"log_scales": s["log_scales"] + float("inf")}, "log_scales must be finite"),
    "opacity NaN": (lambda s: {"opacity_logits": _nan(s["opacity_logits"])}, "opacity_logits must be finite"),
    "colors NaN": (lambda s: {"colors": _nan(s["colors"])}, "colors must be finite"),
    "K shape": (lambda s: {"K": s["K"][:2]}, "K must have shape"),
    "K layout": (lambda s: {"K": s["K"] * 2}, r"K must be \[\[fx, 0, cx\]"),
    "K NaN": (lambda s: {"K": _nan(s["K"])}, "K must be finite"),
    "pose singular": (lambda s: {"T_c_w": torch.zeros(4, 4)}, "T_c_w must be an invertible rigid"),
    "pose scaled": (lambda s: {"T_c_w": torch.diag(torch.tensor([2.0, 2.0, 2.0, 1.0]))},
                    "T_c_w must be an invertible rigid"),
    "pose reflection": (lambda s: {"T_c_w": torch.diag(torch.tensor([1.0, 1.0, -1.0, 1.0]))},
                        "T_c_w must be an invertible rigid"),
    "pose NaN": (lambda s: {"T_c_w": _nan(s["T_c_w"])}, "T_c_w must be finite"),
    "pose shape": (lambda s: {"T_c_w": s["T_c_w"][:3]}, "T_c_w must have shape"),
    "zero width": (lambda s: {"width": 0}, "width must be a positive int"),
    "zero height": (lambda s: {"height": 0}, "height must be a positive int"),
    "float width": (lambda s: {"width": 32.0}, "width must be a positive int"),
    "background": (lambda s: {"background": torch.ones(4)}, "background must be"),
    "background NaN": (lambda s: {"background": float("nan")}, "background must be finite"),
    "backend": (lambda s: {"backend": "cuda"}, "backend must be one of"),
    "near": (lambda s: {"near": 0.0}, "near must be a positive"),
    "pixel mask dtype": (lambda s: {"pixel_mask": torch.ones(24, 32)}, "pixel_mask must be None or a bool"),
    "pixel mask shape": (lambda s: {"pixel_mask": torch.ones(32, 24, dtype=torch.bool)},
                         r"pixel_mask must be None or a bool array of shape \(24, 32\)"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_raises_naming_the_argument(case):
    s = _good()
    change, match = BAD[case]
    s.update(change(s))
    with pytest.raises(InputError, match=match) as info:
        render(**s)
    assert isinstance(info.value, T2MError)


def test_good_input_renders():
    out = render(**_good())
    assert out.rgb.shape == (24, 32, 3) and torch.isfinite(out.rgb).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cpu_binning_equals_torch_binning(cpu_ok, dtype):
    rng = np.random.default_rng(SEED + 8)
    s = random_scene(3000, 150, 101, dtype, rng)
    with torch.no_grad():
        p = project_gaussians(s["means"], s["quats_wxyz"], s["log_scales"], s["opacity_logits"],
                              s["K"], s["T_c_w"], 150, 101, 0.01)
        p.depth[:50] = p.depth[50:100]  # ties are broken by index in both
        a = bin_gaussians(p.depth, p.radii, p.rect, 150, 101)
        b = cpu_backend.bin_gaussians_cpu(p.depth, p.radii, p.rect, 150, 101)
        # the C++ radix sort on keys of every sign and magnitude (every digit of the key varies)
        wild = p.depth * torch.from_numpy(rng.choice([-1e6, -1.0, -1e-6, 1e-6, 1.0, 1e6], p.depth.shape)).to(dtype)
        wild[100:140] = wild[140:180]
        c = bin_gaussians(wild, p.radii, p.rect, 150, 101)
        d = cpu_backend.bin_gaussians_cpu(wild, p.radii, p.rect, 150, 101)
    assert (a.tiles_x, a.tiles_y) == (b.tiles_x, b.tiles_y)
    assert torch.equal(a.offsets, b.offsets) and torch.equal(a.gauss_ids, b.gauss_ids)
    assert not torch.equal(a.gauss_ids, c.gauss_ids)
    assert torch.equal(c.offsets, d.offsets) and torch.equal(c.gauss_ids, d.gauss_ids)


# ----------------------------------------------------------------------------
# the fused C++ projection against the torch projection (its reference)
# ----------------------------------------------------------------------------


def _projection_scene(dtype) -> dict:
    """A random scene plus rows on every culling and clamping branch."""
    rng = np.random.default_rng(SEED + 9)
    s = random_scene(400, 90, 70, dtype, rng)
    T_w_c = torch.linalg.inv(s["T_c_w"].double())
    P_c = torch.tensor([[0.0, 0.0, -1.0],  # behind the camera
                        [0.0, 0.0, 0.005],  # inside the near plane
                        [40.0, 0.0, 2.0],  # far off the image (culled), Jacobian clamped
                        [1.5, -1.0, 2.0],  # off-axis beyond the frustum margin, footprint still on the image
                        [0.1, 0.1, 2.0]], dtype=torch.float64)
    extra = (P_c @ T_w_c[:3, :3].T + T_w_c[:3, 3]).to(dtype)
    s["means"] = torch.cat([s["means"], extra])
    s["quats_wxyz"] = torch.cat([s["quats_wxyz"], torch.randn(5, 4, dtype=dtype,
                                                             generator=torch.Generator().manual_seed(1))])
    s["log_scales"] = torch.cat([s["log_scales"], torch.full((5, 3), float(np.log(0.05)), dtype=dtype)])
    s["log_scales"][-2] = float(np.log(0.5))  # huge: reaches the image from beyond the margin
    s["opacity_logits"] = torch.cat([s["opacity_logits"], torch.tensor([0.0, 0.0, 0.0, 0.0, -9.0],
                                                                       dtype=dtype)])  # last: too transparent
    return s


def _project_both(s: dict, fn):
    dtype = s["means"].dtype
    leaves = [s[k].clone().requires_grad_() for k in ("means", "quats_wxyz", "log_scales", "opacity_logits")]
    T = s["T_c_w"].clone().requires_grad_()
    p = fn(*leaves, s["K"], T, s["width"], s["height"], 0.01)
    g = torch.Generator().manual_seed(4)
    loss = sum((torch.randn(x.shape, generator=g, dtype=dtype) * x).sum()
               for x in (p.means2d, p.conics, p.opacity, p.depth))
    loss.backward()
    return p, [x.grad for x in leaves] + [T.grad]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_projection_matches_torch_projection(cpu_ok, dtype):
    s = _projection_scene(dtype)
    ref, g_ref = _project_both(s, project_gaussians)
    got, g_got = _project_both(s, cpu_backend.project_cpu)
    radii = ref.radii.tolist()
    assert radii[-5] == 0 and radii[-4] == 0 and radii[-3] == 0 and radii[-1] == 0 and radii[-2] > 0
    assert torch.equal(got.radii, ref.radii) and torch.equal(got.rect[ref.radii > 0], ref.rect[ref.radii > 0])
    for name in ("means2d", "conics", "opacity", "depth"):
        a, b = getattr(got, name).detach(), getattr(ref, name).detach()
        assert float((a - b).abs().max() / b.abs().max()) <= VALUE_RTOL[dtype], name
    for name, a, b in zip(("means", "quats", "log_scales", "opacity_logits", "T_c_w"), g_got, g_ref):
        assert torch.isfinite(a).all(), name
        assert _rel(a, b) <= GRAD_RTOL[dtype], f"d/d{name}: {_rel(a, b):.2e}"
    assert float(g_ref[4][:3].norm()) > 0 and float(g_ref[4][3].abs().max()) == 0.0


def test_fused_projection_gradcheck_float64(cpu_ok):
    s = _projection_scene(torch.float64)
    keep = slice(0, 6)
    args = [s[k][keep].clone().requires_grad_() for k in ("means", "quats_wxyz", "log_scales",
                                                          "opacity_logits")]
    T = s["T_c_w"].clone().requires_grad_()

    def fn(means, quats, log_scales, logits, T_c_w):
        p = cpu_backend.project_cpu(means, quats, log_scales, logits, s["K"], T_c_w, s["width"], s["height"], 0.01)
        return p.means2d, p.conics, p.opacity, p.depth

    assert torch.autograd.gradcheck(fn, (*args, T), eps=1e-6, atol=1e-6, rtol=1e-5)


def test_fused_projection_backward_is_reproducible(cpu_ok):
    s = _projection_scene(torch.float32)
    a = _project_both(s, cpu_backend.project_cpu)[1]
    b = _project_both(s, cpu_backend.project_cpu)[1]
    assert all(torch.equal(x, y) for x, y in zip(a, b))


def test_intrinsics_with_grad_use_the_torch_projection(cpu_ok):
    """The fused kernel treats K as a constant; a K that requires grad gets the torch path and its gradient."""
    rng = np.random.default_rng(SEED + 10)
    s = random_scene(50, 40, 30, torch.float64, rng)
    s["K"] = s["K"].clone().requires_grad_()
    out = render(**s, backend="cpu")
    out.rgb.sum().backward()
    assert out.backend == "cpu" and s["K"].grad is not None and float(s["K"].grad.abs().sum()) > 0


# ----------------------------------------------------------------------------
# the fused C++ deformation against the torch ops of AnchorDeformation.deform
# ----------------------------------------------------------------------------


def _deformation(dtype):
    from t2m.mapping.deformation import AnchorDeformation
    rng = np.random.default_rng(SEED + 11)
    d = AnchorDeformation(4, 45.0, 4, "cpu", dtype)
    pts = rng.uniform(-0.05, 0.05, (1200, 3))
    d.add_anchors(pts[::30], None, None)
    d.bind(pts)
    t = lambda a: torch.tensor(a, dtype=dtype)  # noqa: E731
    state = (t(pts), t(rng.normal(size=(1200, 4))), t(rng.normal(0, 1e-3, (d.n_anchors, 3))),
             t(rng.normal(0, 0.05, (d.n_anchors, 4))))
    return d, state


def _deform_grads(d, state, fused: bool, monkeypatch):
    monkeypatch.setitem(cpu_backend.FUSED_DEFORM, "on", fused)
    leaves = [x.clone().requires_grad_() for x in state]
    md, qd = d.deform(*leaves)
    g = torch.Generator().manual_seed(5)
    loss = (torch.randn(md.shape, generator=g, dtype=md.dtype) * md).sum() + \
        (torch.randn(qd.shape, generator=g, dtype=qd.dtype) * qd).sum()
    loss.backward()
    return [md.detach(), qd.detach()], [x.grad for x in leaves]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_deformation_matches_torch_ops(cpu_ok, dtype, monkeypatch):
    d, state = _deformation(dtype)
    out_ref, g_ref = _deform_grads(d, state, False, monkeypatch)
    out, g = _deform_grads(d, state, True, monkeypatch)
    for a, b in zip(out, out_ref):
        assert float((a - b).abs().max() / b.abs().max()) <= VALUE_RTOL[dtype]
    for name, a, b in zip(("means", "quats", "translation", "dquat"), g, g_ref):
        assert _rel(a, b) <= GRAD_RTOL[dtype], f"d/d{name}: {_rel(a, b):.2e}"
    # a zero state is the identity, bit for bit, on the fused path too
    monkeypatch.setitem(cpu_backend.FUSED_DEFORM, "on", True)
    m0, q0 = d.deform(state[0], state[1], torch.zeros_like(state[2]), torch.zeros_like(state[3]))
    assert torch.equal(m0, state[0]) and torch.equal(q0, state[1])


def test_fused_deformation_gradcheck_float64(cpu_ok):
    d, state = _deformation(torch.float64)
    sub = slice(0, 30)
    idx, w = d.nbr_idx[sub], d.nbr_w[sub]
    inputs = (state[0][sub].clone().requires_grad_(), state[1][sub].clone().requires_grad_(),
              state[2].clone().requires_grad_(), state[3].clone().requires_grad_())
    assert torch.autograd.gradcheck(lambda a, b, c, e: cpu_backend.deform_cpu(a, b, c, e, idx, w), inputs)


def _terms_case(dtype):
    """The anchor graph of _deformation, a moved state and a frame-start state (p0, R0) elsewhere."""
    from t2m.mapping import losses
    d, state = _deformation(dtype)
    rng = np.random.default_rng(SEED + 12)
    t = lambda a: torch.tensor(a, dtype=dtype)  # noqa: E731
    anchors = t(d.anchors)
    p0 = anchors + t(rng.normal(0, 2e-3, anchors.shape))
    R0 = losses.anchor_rotation_matrices(t(np.c_[np.ones(d.n_anchors), rng.normal(0, 0.1, (d.n_anchors, 3))]))
    return d, anchors, state[2], state[3], p0, R0


def _terms_torch(d, anchors, tr, dq, p0, R0):
    from t2m.mapping import losses
    p = anchors + tr
    R = losses.anchor_rotation_matrices(d.anchor_quats(dq))
    return torch.stack([losses.rigidity_loss(p, p0, R, R0, d.anc_idx, d.anc_w),
                        losses.isometry_loss(p, d.anc_idx, d.anc_w, d.anc_d0),
                        losses.rotation_loss(R, R0, d.anc_idx, d.anc_w)])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_deformation_terms_match_the_torch_losses(cpu_ok, dtype):
    """L_rigid, L_iso, L_rot and their gradients by one C++ pass equal the torch functions of losses.py."""
    d, anchors, tr, dq, p0, R0 = _terms_case(dtype)
    gw = torch.tensor([0.7, 1.3, 0.4], dtype=dtype)
    out = {}
    for name, fn in (("torch", lambda a, b: _terms_torch(d, anchors, a, b, p0, R0)),
                     ("cpu", lambda a, b: cpu_backend.deform_terms_cpu(a, b, anchors, p0, R0, d.anc_idx, d.anc_w,
                                                                       d.anc_d0))):
        leaves = [tr.clone().requires_grad_(), dq.clone().requires_grad_()]
        v = fn(*leaves)
        out[name] = (v.detach(), torch.autograd.grad((v * gw).sum(), leaves))
    (v_ref, g_ref), (v, g) = out["torch"], out["cpu"]
    assert float(((v - v_ref).abs() / v_ref.abs()).max()) <= VALUE_RTOL[dtype]
    for a, b in zip(g, g_ref):
        assert _rel(a, b) <= GRAD_RTOL[dtype]


def test_fused_deformation_terms_gradcheck_and_rest(cpu_ok):
    d, anchors, tr, dq, p0, R0 = _terms_case(torch.float64)
    args = (anchors, p0, R0, d.anc_idx, d.anc_w, d.anc_d0)
    assert torch.autograd.gradcheck(lambda a, b: cpu_backend.deform_terms_cpu(a, b, *args),
                                    (tr.clone().requires_grad_(), dq.clone().requires_grad_()))
    # at the frame-start state (p = p0, R = R0) the rigidity residuals are exactly 0: gradient 0, not NaN
    zero_t = torch.zeros_like(tr, requires_grad=True)
    zero_q = torch.zeros_like(dq, requires_grad=True)
    R_id = torch.eye(3, dtype=torch.float64).expand(d.n_anchors, 3, 3).contiguous()
    v = cpu_backend.deform_terms_cpu(zero_t, zero_q, anchors, anchors.clone(), R_id, d.anc_idx, d.anc_w, d.anc_d0)
    g = torch.autograd.grad(v[0], (zero_t, zero_q))
    assert float(v[0]) == 0.0 and all(bool(torch.isfinite(x).all()) and float(x.abs().max()) == 0.0 for x in g)


@pytest.mark.parametrize("name", ["cpu", "reference"])
def test_no_background_equals_a_black_one(request, name):
    """background=None (black: nothing is added to the composite) renders and differentiates exactly as an
    explicit black background, and the rgb comes back contiguous like the sum did."""
    backend = _backend(request, name)
    scene = random_scene(60, 40, 32, torch.float32, np.random.default_rng(SEED + 7))
    results = []
    for bg in (None, torch.zeros(3)):
        params = {k: scene[k].clone().requires_grad_(True) for k in PARAM_NAMES[:-1]}
        out = render(**params, K=scene["K"], T_c_w=scene["T_c_w"], width=40, height=32, background=bg,
                     backend=backend)
        g = torch.Generator().manual_seed(5)
        ((out.rgb * torch.rand(32, 40, 3, generator=g)).sum() + (out.depth * torch.rand(32, 40, generator=g)).sum()
         + (out.alpha * torch.rand(32, 40, generator=g)).sum()).backward()
        results.append((out, {k: v.grad for k, v in params.items()}))
    (a, ga), (b, gb) = results
    assert a.rgb.is_contiguous() and a.rgb.shape == (32, 40, 3)
    for field in ("rgb", "depth", "alpha", "depth_sum"):
        assert torch.equal(getattr(a, field), getattr(b, field)), field
    for k in ga:
        assert torch.equal(ga[k], gb[k]), k


def _mask(height: int, width: int) -> torch.Tensor:
    """A loss mask with a fully masked-out band of tiles, a block and scattered pixels."""
    g = torch.Generator().manual_seed(11)
    m = torch.rand(height, width, generator=g) > 0.3
    m[:, 16:32] = False  # a column of whole tiles
    m[5:9, 40:] = True
    return m


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("name", ["cpu", "reference"])
def test_pixel_mask_keeps_a_masked_loss_and_its_gradients_bitwise(request, name, dtype):
    """render(pixel_mask=m) with a loss that sees only m: the same loss and the same gradients, bit for bit,
    as the whole render; inside m the same images; outside background, alpha 0, depth 0."""
    from t2m.mapping import losses
    backend = _backend(request, name)
    W, H = 64, 40
    scene = random_scene(300, W, H, dtype, np.random.default_rng(SEED + 21))
    m = _mask(H, W)
    g = torch.Generator().manual_seed(12)
    target, target_d = torch.rand(H, W, 3, generator=g, dtype=dtype), 3 * torch.rand(H, W, generator=g, dtype=dtype)
    bg = torch.tensor([0.2, 0.3, 0.4], dtype=dtype)
    results = []
    for pm in (None, m):
        params = {k: scene[k].clone().requires_grad_(True) for k in PARAM_NAMES[:-1]}
        out = render(**params, K=scene["K"], T_c_w=scene["T_c_w"], width=W, height=H, background=bg,
                     backend=backend, pixel_mask=pm)
        loss = losses.masked_l1(out.rgb, target, m) + losses.masked_l1(out.depth, target_d, m & (out.depth > 0))
        loss.backward()
        results.append((out, loss.detach(), {k: v.grad for k, v in params.items()}))
    (a, la, ga), (b, lb, gb) = results
    assert torch.equal(la, lb)
    for k in ga:
        assert torch.equal(ga[k], gb[k]), k
    for field in ("rgb", "depth", "alpha", "depth_sum"):
        assert torch.equal(getattr(a, field)[m], getattr(b, field)[m]), field
    assert bool((b.alpha[~m] == 0).all() and (b.depth[~m] == 0).all() and (b.depth_sum[~m] == 0).all())
    assert torch.equal(b.rgb[~m], bg.expand(int((~m).sum()), 3))
    assert float(a.alpha.detach()[~m].max()) > 0.5  # the scene does cover the masked-out pixels


def test_pixel_mask_cpu_matches_reference(cpu_ok):
    W, H = 64, 40
    scene = random_scene(300, W, H, torch.float64, np.random.default_rng(SEED + 22))
    m = _mask(H, W)
    outs = {}
    for backend in ("cpu", "reference"):
        params = {k: scene[k].clone().requires_grad_(True) for k in PARAM_NAMES[:-1]}
        out = render(**params, K=scene["K"], T_c_w=scene["T_c_w"], width=W, height=H, background=0.5,
                     backend=backend, pixel_mask=m)
        g = torch.Generator().manual_seed(13)
        ((out.rgb * torch.rand(H, W, 3, generator=g, dtype=torch.float64)).sum()
         + (out.alpha * torch.rand(H, W, generator=g, dtype=torch.float64)).sum()).backward()
        outs[backend] = (out, {k: v.grad for k, v in params.items()})
    (c, gc), (r, gr) = outs["cpu"], outs["reference"]
    for field in ("rgb", "depth", "alpha"):
        assert _rel(getattr(c, field), getattr(r, field)) < VALUE_RTOL[torch.float64], field
    for k in gc:
        assert _rel(gc[k], gr[k]) < GRAD_RTOL[torch.float64], k
