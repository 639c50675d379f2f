"""Differentiable Gaussian-splat rasterizer: colour, depth and alpha, fast on a CPU.

One function, :func:`render`. It projects 3D Gaussians (:mod:`.projection`:
torch, autograd; with the cpu backend the same arithmetic as one fused C++
kernel with a hand-written backward, :func:`.cpu.project_cpu`), bins them into
16×16-pixel tiles (:mod:`.binning`) and composites them front to back with one
of two backends:

- ``"cpu"``: C++ kernels parallel over tiles (:mod:`.cpu`), built on first use;
- ``"reference"``: pure torch on any device (:mod:`.reference`), the test oracle;
- ``"auto"`` (default): ``"cpu"`` for CPU tensors when the extension is
  available, else ``"reference"`` (CUDA tensors, or no compiler).

Gradients flow to every Gaussian parameter, to ``background`` and to the pose
``T_c_w`` (for example ``T_c_w = se3_exp_torch(δξ) @ T_c_w_init`` with ``δξ``
requiring grad). See ``docs/rasterizer.md``.

Example:
    >>> import torch
    >>> from t2m.mapping.rasterizer import render
    >>> K = torch.tensor([[50.0, 0, 16.0], [0, 50.0, 12.0], [0, 0, 1]])
    >>> out = render(torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([[1.0, 0, 0, 0]]),
    ...              torch.full((1, 3), -3.0), torch.zeros(1), torch.ones(1, 3),
    ...              K, torch.eye(4), 32, 24, backend="reference")
    >>> out.rgb.shape, out.depth.shape, round(float(out.alpha[12, 16]), 3)
    (torch.Size([24, 32, 3]), torch.Size([24, 32]), 0.5)
"""

from __future__ import annotations

import logging
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from t2m.errors import InputError
from t2m.mapping.rasterizer import cpu as _cpu
from t2m.mapping.rasterizer.binning import TILE_SIZE, TileBins, bin_gaussians
from t2m.mapping.rasterizer.projection import (
    ALPHA_MAX,
    ALPHA_MIN,
    DEPTH_ALPHA_MIN,
    T_MIN,
    Projection,
    project_gaussians,
)
from t2m.mapping.rasterizer.reference import composite_reference

__all__ = ["render", "RenderResult", "BACKENDS", "cpu_backend_available", "DEFAULT_NEAR",
           "DEPTH_ALPHA_MIN", "POSE_ORTHO_TOL", "TILE_SIZE", "ALPHA_MIN", "ALPHA_MAX", "T_MIN",
           "Projection", "TileBins", "project_gaussians", "bin_gaussians"]

logger = logging.getLogger(__name__)

BACKENDS = ("auto", "cpu", "reference")
# Near plane, metres: Gaussians whose centre is closer (or behind) are culled.
DEFAULT_NEAR = 0.01
# T_c_w's rotation block may differ from orthonormal by this much (max |RᵀR − I|):
# float32 poses updated by exp(δξ^) drift by ~1e-6 per update.
POSE_ORTHO_TOL = 1e-3


@dataclass(frozen=True)
class RenderResult:
    """What :func:`render` returns (H, W = height, width; N Gaussians).

    Attributes:
        rgb: (H, W, 3) colour, ``Σ c_i w_i + T_final · background``.
        depth: (H, W) expected depth normalised by alpha, ``Σ z_i w_i / alpha``,
            metres along the camera z axis; 0 where ``alpha < DEPTH_ALPHA_MIN``.
        alpha: (H, W) accumulated opacity ``1 − T_final = Σ w_i``.
        depth_sum: (H, W) unnormalised ``Σ z_i w_i`` (alpha-weighted depth),
            metres; equals ``depth · alpha`` where ``depth`` is valid.
        radii: (N,) int32 3σ radius of each projected Gaussian, pixels; 0 where
            culled (behind the near plane, off the image, or too transparent).
        means2d: (N, 2) projected centres, pixels; call ``.retain_grad()`` on it
            before ``backward()`` to get the screen-space gradient used for
            densification.
        backend: the backend that composited (``"cpu"`` or ``"reference"``).
        n_pairs: number of (tile, Gaussian) pairs composited.

    Here ``w_i = α_i ∏_{j<i}(1 − α_j)`` are the compositing weights along a pixel.
    """

    rgb: torch.Tensor
    depth: torch.Tensor
    alpha: torch.Tensor
    depth_sum: torch.Tensor
    radii: torch.Tensor
    means2d: torch.Tensor
    backend: str
    n_pairs: int

    @property
    def visible(self) -> torch.Tensor:
        """(N,) bool, True where the Gaussian was binned (``radii > 0``)."""
        return self.radii > 0


def cpu_backend_available() -> bool:
    """Whether the C++ backend can be used (builds it on the first call)."""
    return _cpu.load_extension() is not None


# ----------------------------------------------------------------------------
# contract checks
# ----------------------------------------------------------------------------

_FN = "render"


def _param(x: Any, name: str, tail: tuple[int, ...], n: int | None,
           ref: torch.Tensor | None) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{_FN}: {name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype not in (torch.float32, torch.float64):
        raise InputError(f"{_FN}: {name} must be float32 or float64, got {x.dtype}")
    want = ("N",) + tail
    if x.ndim != len(want) or tuple(x.shape[1:]) != tail or (n is not None and x.shape[0] != n):
        shape = "(" + ", ".join(str(s) for s in ((n if n is not None else "N",) + tail)) + \
                ("," if not tail else "") + ")"
        raise InputError(f"{_FN}: {name} must have shape {shape}, got {tuple(x.shape)}")
    if ref is not None:
        if x.dtype != ref.dtype:
            raise InputError(f"{_FN}: {name} must have the dtype of means ({ref.dtype}), "
                             f"got {x.dtype}")
        if x.device != ref.device:
            raise InputError(f"{_FN}: {name} must be on the device of means ({ref.device}), "
                             f"got {x.device}")
    return x


def _matrix(x: Any, name: str, shape: tuple[int, int], ref: torch.Tensor) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{_FN}: {name} must be a torch.Tensor or numpy array, "
                         f"got {type(x).__name__}")
    if not (x.dtype.is_floating_point or x.dtype in (torch.int32, torch.int64)):
        raise InputError(f"{_FN}: {name} must be a real-valued array, got {x.dtype}")
    if tuple(x.shape) != shape:
        raise InputError(f"{_FN}: {name} must have shape {shape}, got {tuple(x.shape)}")
    return x.to(dtype=ref.dtype, device=ref.device)


def _size(x: Any, name: str) -> int:
    if isinstance(x, bool) or not isinstance(x, numbers.Integral) or int(x) < 1:
        raise InputError(f"{_FN}: {name} must be a positive int (pixels), got {x!r}")
    return int(x)


def _background(x: Any, ref: torch.Tensor) -> torch.Tensor:
    if x is None:
        return torch.zeros(3, dtype=ref.dtype, device=ref.device)
    if isinstance(x, numbers.Real) and not isinstance(x, bool):
        return torch.full((3,), float(x), dtype=ref.dtype, device=ref.device)
    if isinstance(x, (np.ndarray, list, tuple)):
        x = torch.as_tensor(np.asarray(x, dtype=np.float64))
    if not isinstance(x, torch.Tensor) or tuple(x.shape) != (3,):
        raise InputError(f"{_FN}: background must be None, a float or a (3,) RGB array, "
                         f"got {type(x).__name__} {tuple(getattr(x, 'shape', ()))}")
    return x.to(dtype=ref.dtype, device=ref.device)


def _pixel_mask(x: Any, width: int, height: int, ref: torch.Tensor) -> torch.Tensor | None:
    if x is None:
        return None
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    if not isinstance(x, torch.Tensor) or x.dtype != torch.bool or tuple(x.shape) != (height, width):
        raise InputError(f"{_FN}: pixel_mask must be None or a bool array of shape ({height}, {width}), "
                         f"got {type(x).__name__} {getattr(x, 'dtype', '')} {tuple(getattr(x, 'shape', ()))}")
    return x.to(device=ref.device)


def _check_values(named: dict[str, torch.Tensor], quats: torch.Tensor, K: torch.Tensor,
                  T_c_w: torch.Tensor) -> None:
    """NaN/inf, zero quaternions, intrinsics layout and a rigid pose, with one sync."""
    flags: list[torch.Tensor] = [torch.isfinite(v.detach()).all() for v in named.values()]
    Kd, Td = K.detach(), T_c_w.detach()
    R = Td[:3, :3]
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    ortho_err = (R.transpose(0, 1) @ R - eye).abs().max()
    extra = torch.stack([
        (torch.linalg.vector_norm(quats.detach(), dim=-1) > 0).all() if quats.shape[0] else
        torch.ones((), dtype=torch.bool, device=quats.device),
        (Kd[0, 0] > 0) & (Kd[1, 1] > 0) & (Kd[0, 1] == 0) & (Kd[1, 0] == 0)
        & (Kd[2, 0] == 0) & (Kd[2, 1] == 0) & (Kd[2, 2] == 1),
        (ortho_err <= POSE_ORTHO_TOL) & (torch.linalg.det(R) > 0)
        & ((Td[3] - torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=Td.dtype, device=Td.device))
           .abs().max() <= 1e-6),
    ])
    ok = torch.cat([torch.stack(flags), extra]).tolist()  # the one host sync
    for name, good in zip(named, ok):
        if not good:
            raise InputError(f"{_FN}: {name} must be finite (it contains NaN or inf)")
    q_ok, k_ok, pose_ok = ok[len(named):]
    if not q_ok:
        raise InputError(f"{_FN}: quats_wxyz must have a nonzero norm in every row")
    if not k_ok:
        raise InputError(f"{_FN}: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with "
                         f"fx, fy > 0, got {Kd.tolist()}")
    if not pose_ok:
        raise InputError(f"{_FN}: T_c_w must be an invertible rigid transform [[R, t], [0, 1]] "
                         f"with R a rotation (max |RᵀR − I| <= {POSE_ORTHO_TOL}, det R > 0), "
                         f"got max |RᵀR − I| = {float(ortho_err):.3g}, "
                         f"bottom row {Td[3].tolist()}")


# ----------------------------------------------------------------------------
# render
# ----------------------------------------------------------------------------


def render(means: torch.Tensor, quats_wxyz: torch.Tensor, log_scales: torch.Tensor,
           opacity_logits: torch.Tensor, colors: torch.Tensor, K: Any, T_c_w: Any,
           width: int, height: int, background: Any = None, *, backend: str = "auto",
           near: float = DEFAULT_NEAR, check_inputs: bool = True, pixel_mask: Any = None) -> RenderResult:
    """Render colour, depth and alpha of 3D Gaussians seen from one pinhole camera.

    Args:
        means: (N, 3) float32/float64 Gaussian centres, metres, world frame.
            Every other per-Gaussian argument must have the same dtype and device.
        quats_wxyz: (N, 4) rotations (w, x, y, z), any nonzero norm (normalised here).
        log_scales: (N, 3) log standard deviations along the Gaussian's axes, log metres.
        opacity_logits: (N,) opacity before the sigmoid.
        colors: (N, 3) RGB (any range; [0, 1] by convention).
        K: (3, 3) intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (tensor or
            numpy; converted to the dtype/device of ``means``), pixels, centres
            at integer coordinates.
        T_c_w: (4, 4) world-to-camera pose (tensor, possibly requiring grad, or
            numpy), OpenCV axes: x right, y down, z forward.
        width, height: image size, pixels (>= 1).
        background: None (black), a float, or (3,) RGB seen where alpha < 1
            (a tensor may require grad).
        backend: ``"auto"``, ``"cpu"`` or ``"reference"`` (module docstring).
            ``"cpu"`` needs CPU tensors; if the C++ extension cannot be built,
            a warning is logged once and ``"reference"`` is used.
        near: near-plane distance, metres; Gaussians with centre z <= near are culled.
        check_inputs: check values too (NaN/inf, zero quaternions, the layout
            of K, a rigid T_c_w); costs one host sync. Shapes, dtypes and
            devices are always checked.
        pixel_mask: None, or an (H, W) bool array: only the pixels where it is
            True are composited; the others read background, alpha 0 and depth
            0 and pass no gradient. For an optimisation step whose loss sees
            only those pixels (the mapper's masked losses): the loss and its
            gradients are those of the whole render, and tiles or tile rows
            without a pixel in the mask cost nothing (cpu backend).

    Returns:
        A :class:`RenderResult`; its tensors have the dtype/device of ``means``.

    Raises:
        InputError: an argument breaks this contract (the message names it).
    """
    if backend not in BACKENDS:
        raise InputError(f"{_FN}: backend must be one of {BACKENDS}, got {backend!r}")
    means = _param(means, "means", (3,), None, None)
    n = means.shape[0]
    quats_wxyz = _param(quats_wxyz, "quats_wxyz", (4,), n, means)
    log_scales = _param(log_scales, "log_scales", (3,), n, means)
    opacity_logits = _param(opacity_logits, "opacity_logits", (), n, means)
    colors = _param(colors, "colors", (3,), n, means)
    K = _matrix(K, "K", (3, 3), means)
    T_c_w = _matrix(T_c_w, "T_c_w", (4, 4), means)
    width, height = _size(width, "width"), _size(height, "height")
    bg = _background(background, means)
    mask = _pixel_mask(pixel_mask, width, height, means)
    if isinstance(near, bool) or not isinstance(near, numbers.Real) or not (0 < near < np.inf):
        raise InputError(f"{_FN}: near must be a positive finite float (metres), got {near!r}")
    if check_inputs:
        _check_values({"means": means, "quats_wxyz": quats_wxyz, "log_scales": log_scales,
                       "opacity_logits": opacity_logits, "colors": colors, "K": K,
                       "T_c_w": T_c_w, "background": bg}, quats_wxyz, K, T_c_w)

    on_cpu = means.device.type == "cpu"
    if backend == "cpu" and not on_cpu:
        raise InputError(f"{_FN}: backend='cpu' needs CPU tensors, got means on {means.device}; "
                         "use backend='auto' or 'reference'")
    use_cpu = backend in ("auto", "cpu") and on_cpu and _cpu.load_extension() is not None
    proj = _project(means, quats_wxyz, log_scales, opacity_logits, K, T_c_w, width, height, float(near), use_cpu)
    bins = _bin(proj, width, height, use_cpu)
    # no background given: black, and _composite adds nothing
    return _composite(proj, bins, colors, None if background is None else bg, width, height, use_cpu, mask)


# The three stages of render, separately callable (tools/bench_mapper.py --only profile times each).

def _project(means: torch.Tensor, quats_wxyz: torch.Tensor, log_scales: torch.Tensor,
             opacity_logits: torch.Tensor, K: torch.Tensor, T_c_w: torch.Tensor, width: int, height: int,
             near: float, use_cpu: bool) -> Projection:
    """The fused C++ projection with the cpu backend (K constant), else the torch one (autograd)."""
    if use_cpu and not K.requires_grad and _FUSED_PROJECTION["on"]:
        return _cpu.project_cpu(means, quats_wxyz, log_scales, opacity_logits, K, T_c_w, width, height, near)
    return project_gaussians(means, quats_wxyz, log_scales, opacity_logits, K, T_c_w, width, height, near)


def _bin(proj: Projection, width: int, height: int, use_cpu: bool) -> TileBins:
    if use_cpu:
        return _cpu.bin_gaussians_cpu(proj.depth, proj.radii, proj.rect, width, height)
    return bin_gaussians(proj.depth, proj.radii, proj.rect, width, height)


def _composite(proj: Projection, bins: TileBins, colors: torch.Tensor, bg: torch.Tensor | None, width: int, height: int,
               use_cpu: bool, mask: torch.Tensor | None = None) -> RenderResult:
    if use_cpu:  # the background and the depth normalisation inside the kernels, forward and backward
        rgb, depth, alpha, depth_sum = _cpu.composite_cpu(proj.means2d, proj.conics, proj.opacity, colors,
                                                          proj.depth, bg, bins, width, height, mask)
        return RenderResult(rgb=rgb, depth=depth, alpha=alpha, depth_sum=depth_sum, radii=proj.radii,
                            means2d=proj.means2d, backend="cpu", n_pairs=bins.n_pairs)
    features = torch.cat([colors, proj.depth[:, None]], 1)  # depth rides as a 4th channel
    image, t_final = composite_reference(proj.means2d, proj.conics, proj.opacity, features,
                                         bins, width, height)
    # one split, not two slices: each slice's backward zero-fills an (H, W, 4) gradient (≈ 1 ms each at
    # 640x480) and the two are added; the split's backward concatenates the two gradients
    rgb, depth_sum = image.split([3, 1], dim=-1)
    depth_sum = depth_sum[..., 0]
    # None: black, nothing to add (the mapper's renders); contiguous like the sum (numpy / OpenCV callers)
    rgb = rgb.contiguous() if bg is None else rgb + t_final[..., None] * bg
    alpha = 1.0 - t_final
    has_depth = alpha >= DEPTH_ALPHA_MIN
    depth = torch.where(has_depth, depth_sum / alpha.clamp_min(DEPTH_ALPHA_MIN),
                        torch.zeros_like(depth_sum))
    if mask is not None:  # as the cpu kernels: outside the mask nothing is composited
        zero = torch.zeros((), dtype=alpha.dtype, device=alpha.device)
        rgb = torch.where(mask[..., None], rgb, zero if bg is None else bg)
        alpha, depth, depth_sum = (torch.where(mask, x, zero) for x in (alpha, depth, depth_sum))
    return RenderResult(rgb=rgb, depth=depth, alpha=alpha, depth_sum=depth_sum,
                        radii=proj.radii, means2d=proj.means2d, backend="reference", n_pairs=bins.n_pairs)


# The cpu backend projects with the fused C++ kernel; off, it uses the torch projection (the
# reference of the tests; tools/bench_mapper.py --only profile times both). Not a user setting.
_FUSED_PROJECTION = {"on": True}
