"""Projection of 3D Gaussians to image-plane Gaussians (EWA splatting), in torch.

Everything here is plain differentiable torch, so autograd gives the gradients
of the 2D means, conics, opacities and depths with respect to the Gaussian
parameters and the camera pose ``T_c_w``.

For a Gaussian with mean ``μ`` (world), rotation ``R_q`` (from a wxyz
quaternion) and scales ``s = exp(log_scales)``:

- ``P_c = R μ + t`` with ``T_c_w = [[R, t], [0, 1]]`` (OpenCV camera axes);
- ``Σ = R_q S Sᵀ R_qᵀ`` (world), ``Σ_c = R Σ Rᵀ`` (camera);
- ``Σ₂ = J Σ_c Jᵀ + ε I`` with the perspective Jacobian
  ``J = [[fx/z, 0, −fx x/z²], [0, fy/z, −fy y/z²]]`` evaluated at ``(x, y)``
  clamped to the image frustum widened by 15 % of the image on each side
  (EWA splatting, Zwicker et al. 2002, eq. 29; far-off-axis Gaussians would
  otherwise get huge, badly conditioned footprints), and ``ε = 0.3 px²``, a
  low-pass filter that keeps every splat at least about a pixel wide;
- ``conic = Σ₂⁻¹`` stored as ``(a, b, c)`` for ``[[a, b], [b, c]]``;
- the 2D mean is the pinhole projection ``(fx x/z + cx, fy y/z + cy)``, pixel
  centres at integer coordinates (DESIGN.md).

A Gaussian is culled (radius 0) when its centre is not beyond the near plane
(``z <= near``), when its opacity is below ``ALPHA_MIN`` (it could never be
composited) or when its footprint misses the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from t2m.geometry.se3 import quat_wxyz_to_matrix_torch

__all__ = ["ALPHA_MIN", "ALPHA_MAX", "T_MIN", "LOWPASS_PX2", "SIGMA_RADIUS", "FRUSTUM_MARGIN",
           "Projection", "project_gaussians"]

# Compositing thresholds, shared by both backends (and passed to the C++ one):
# a splat with alpha below 1/255 would not change an 8-bit image, so it is
# skipped; alpha is capped below 1 so that T_i = T_{i+1} / (1 − alpha_i) stays
# finite in the backward pass; a pixel stops compositing once its
# transmittance would drop below 1e-4.
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4
# Normalised depth is 0 (invalid, as in DESIGN.md) where alpha is below this;
# any pixel that a Gaussian reaches has alpha >= ALPHA_MIN = 1/255 > 1e-3.
DEPTH_ALPHA_MIN = 1e-3

# Low-pass filter added to every 2D covariance, px² (3DGS, EWA splatting).
LOWPASS_PX2 = 0.3
# Footprint half-extent in standard deviations: 3σ holds 98.9 % of the 2D mass.
SIGMA_RADIUS = 3.0
# The Jacobian's evaluation point is clamped to the frustum widened by this
# fraction of the image width/height on each side.
FRUSTUM_MARGIN = 0.15


@dataclass(frozen=True)
class Projection:
    """Image-plane Gaussians; all (N, ...) rows, culled ones included.

    Attributes:
        means2d: (N, 2) pixel position (x, y) of each centre, differentiable.
        conics: (N, 3) ``(a, b, c)`` of the inverse 2D covariance, px⁻², differentiable.
        opacity: (N,) sigmoid of the opacity logits, differentiable.
        depth: (N,) camera-frame z of each centre, metres, differentiable.
        radii: (N,) int32 3σ radius in pixels (of the major axis); 0 = culled.
        rect: (N, 4) int64 inclusive pixel bounding box ``x0, y0, x1, y1`` of
            the footprint, clipped to the image (meaningless where culled).
    """

    means2d: torch.Tensor
    conics: torch.Tensor
    opacity: torch.Tensor
    depth: torch.Tensor
    radii: torch.Tensor
    rect: torch.Tensor

    @property
    def visible(self) -> torch.Tensor:
        """(N,) bool, True where the Gaussian reaches at least one pixel."""
        return self.radii > 0


def project_gaussians(means: torch.Tensor, quats_wxyz: torch.Tensor, log_scales: torch.Tensor,
                      opacity_logits: torch.Tensor, K: torch.Tensor, T_c_w: torch.Tensor,
                      width: int, height: int, near: float) -> Projection:
    """Project Gaussians into the camera (inputs already checked by ``render``).

    Args:
        means: (N, 3) world positions, metres.
        quats_wxyz: (N, 4) rotations, any nonzero norm.
        log_scales: (N, 3) log of the standard deviations along the local axes, log metres.
        opacity_logits: (N,) logits of the peak opacities.
        K: (3, 3) intrinsics, same dtype/device as ``means``.
        T_c_w: (4, 4) world-to-camera pose, same dtype/device (may require grad).
        width, height: image size, pixels.
        near: near-plane distance, metres.

    Returns:
        The :class:`Projection`.
    """
    R, t = T_c_w[:3, :3], T_c_w[:3, 3]
    P_c = means @ R.transpose(0, 1) + t
    x, y, z = P_c.unbind(-1)
    in_front = z > near
    z = torch.where(in_front, z, torch.ones_like(z))  # safe values for culled rows
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    inv_z = 1.0 / z
    xn, yn = x * inv_z, y * inv_z
    means2d = torch.stack([fx * xn + cx, fy * yn + cy], -1)

    # EWA Jacobian at the clamped point (Zwicker et al. 2002, eq. 29). The image
    # spans x in [-0.5, width - 0.5] with pixel centres at integers.
    mx, my = FRUSTUM_MARGIN * width, FRUSTUM_MARGIN * height
    xc = torch.minimum(torch.maximum(xn, (-0.5 - mx - cx) / fx), (width - 0.5 + mx - cx) / fx)
    yc = torch.minimum(torch.maximum(yn, (-0.5 - my - cy) / fy), (height - 0.5 + my - cy) / fy)
    # Σ₂ = A Aᵀ + ε I with A = J R R_q S; J's rows are (f/z)·(e_k − clamped(x/z or y/z)·e_z),
    # so A's rows are (f/z)·(W_k − clamped·W_z) with W = R R_q S.
    M = quat_wxyz_to_matrix_torch(quats_wxyz, check_finite=False) * torch.exp(log_scales)[:, None, :]
    Wm = R @ M  # (N, 3, 3)
    A0 = (fx * inv_z)[:, None] * (Wm[:, 0] - xc[:, None] * Wm[:, 2])
    A1 = (fy * inv_z)[:, None] * (Wm[:, 1] - yc[:, None] * Wm[:, 2])
    s_xx = (A0 * A0).sum(-1) + LOWPASS_PX2
    s_xy = (A0 * A1).sum(-1)
    s_yy = (A1 * A1).sum(-1) + LOWPASS_PX2
    det = s_xx * s_yy - s_xy * s_xy
    ok_det = det > 0
    inv_det = 1.0 / torch.where(ok_det, det, torch.ones_like(det))
    conics = torch.stack([s_yy * inv_det, -s_xy * inv_det, s_xx * inv_det], -1)
    opacity = torch.sigmoid(opacity_logits)

    with torch.no_grad():
        o = opacity.detach()
        # Beyond k σ a splat cannot reach alpha_min: o·exp(−k²/2) < ALPHA_MIN for
        # k = sqrt(2 ln(o / ALPHA_MIN)); so the footprint is min(3, k) σ.
        k = torch.sqrt(2.0 * torch.log(torch.clamp(o / ALPHA_MIN, min=1.0)))
        k = torch.clamp(k, max=SIGMA_RADIUS)
        # The k σ ellipse's axis-aligned bounding box has half-widths k √Σxx, k √Σyy.
        ex = k * torch.sqrt(s_xx.detach().clamp_min(0.0))
        ey = k * torch.sqrt(s_yy.detach().clamp_min(0.0))
        u, v = means2d.detach().unbind(-1)
        big = float(4 * max(width, height))  # keeps huge footprints finite before the cast
        x0 = torch.ceil(torch.clamp(u - ex, -big, big))
        x1 = torch.floor(torch.clamp(u + ex, -big, big))
        y0 = torch.ceil(torch.clamp(v - ey, -big, big))
        y1 = torch.floor(torch.clamp(v + ey, -big, big))
        on_image = (x1 >= 0) & (x0 <= width - 1) & (y1 >= 0) & (y0 <= height - 1)
        finite = torch.isfinite(means2d.detach()).all(-1) & torch.isfinite(conics.detach()).all(-1)
        keep = in_front & ok_det & (o >= ALPHA_MIN) & on_image & finite & (k > 0)
        rect = torch.stack([x0.clamp(0, width - 1), y0.clamp(0, height - 1),
                            x1.clamp(0, width - 1), y1.clamp(0, height - 1)], -1).to(torch.int64)
        mid = 0.5 * (s_xx + s_yy).detach()
        lam = mid + torch.sqrt(torch.clamp(mid * mid - det.detach(), min=0.0))
        radii = torch.ceil(SIGMA_RADIUS * torch.sqrt(lam.clamp_min(0.0)))
        radii = torch.where(keep & torch.isfinite(radii), radii.clamp(1, 2 ** 30), 0).to(torch.int32)
    return Projection(means2d=means2d, conics=conics, opacity=opacity, depth=P_c[:, 2],
                      radii=radii, rect=rect)
