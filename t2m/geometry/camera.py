"""Pinhole camera: projection, lifting, depth back-projection and sampling.

Conventions (see ``DESIGN.md``): OpenCV axes (x right, y down, z forward);
pixel coordinates ``(x, y) = (column, row)`` with the centre of pixel
``(i, j)`` at the integer point ``(j, i)``; intrinsics ``K`` 3×3 upper
triangular (skew allowed); depth in metres with 0 = invalid.

Invalid values, one rule everywhere:

- :func:`project` returns NaN pixel coordinates for points with ``z <= 0``
  (behind or on the camera plane) and their true ``z``; ``z > 0`` is the
  validity flag.
- :func:`lift` and :func:`backproject_depth` return NaN points where the depth is
  0 (invalid); :func:`transform_points` passes NaN rows through.
- :func:`sample_depth` returns 0 (invalid) for NaN or out-of-bounds pixel
  coordinates and where the needed depth pixels are invalid.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from t2m.checks import as_float64, as_intrinsics, as_pose, check_tensor
from t2m.errors import InputError

__all__ = [
    "intrinsics",
    "scale_intrinsics",
    "project",
    "lift",
    "backproject_depth",
    "transform_points",
    "sample_depth",
    "project_torch",
    "transform_points_torch",
]

_SAMPLE_MODES = ("nearest", "bilinear")


def _as_depth(depth: Any, fn: str) -> np.ndarray:
    if isinstance(depth, torch.Tensor):
        raise InputError(f"{fn}: depth must be a numpy array, got a torch.Tensor")
    d = np.asarray(depth)
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
        raise InputError(f"{fn}: depth must be a numeric array of shape (H, W), got "
                         f"{d.dtype} {tuple(d.shape)}")
    if not np.isfinite(d).all() or (d < 0).any():
        raise InputError(f"{fn}: depth must be finite and >= 0 (metres, 0 = invalid)")
    return d


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Pinhole intrinsics matrix.

    Args:
        fx, fy: focal lengths in pixels, > 0.
        cx, cy: principal point in pixels (pixel-centre convention).

    Returns:
        (3, 3) float64 ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
    """
    vals = as_float64([fx, fy, cx, cy], "fx, fy, cx, cy", "intrinsics", (4,), batched=False)
    if vals[0] <= 0 or vals[1] <= 0:
        raise InputError(f"intrinsics: fx and fy must be > 0, got fx={fx}, fy={fy}")
    return np.array([[vals[0], 0.0, vals[2]], [0.0, vals[1], vals[3]], [0.0, 0.0, 1.0]])


def scale_intrinsics(K: Any, sx: float, sy: float) -> np.ndarray:
    """Intrinsics of an image resized by ``(sx, sy)`` (new size = old size × s).

    With pixel centres at integer coordinates (as cv2.resize assumes), a point at
    ``x`` moves to ``x' = sx (x + 0.5) − 0.5``; so ``fx' = sx fx``,
    ``cx' = sx (cx + 0.5) − 0.5``, skew ``s' = sx s``, and likewise in y.

    Args:
        K: (3, 3) intrinsics of the original image.
        sx, sy: scale factors > 0, e.g. ``new_width / old_width``.

    Returns:
        (3, 3) float64 intrinsics of the resized image.
    """
    K = as_intrinsics(K, "K", "scale_intrinsics")
    s = as_float64([sx, sy], "sx, sy", "scale_intrinsics", (2,), batched=False)
    if (s <= 0).any():
        raise InputError(f"scale_intrinsics: sx and sy must be > 0, got sx={sx}, sy={sy}")
    out = K.copy()
    out[0, :2] *= s[0]
    out[1, 1] *= s[1]
    out[0, 2] = s[0] * (K[0, 2] + 0.5) - 0.5
    out[1, 2] = s[1] * (K[1, 2] + 0.5) - 0.5
    return out


def project(P_c: Any, K: Any) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points to pixels.

    Args:
        P_c: (..., 3) points in the camera frame, metres.
        K: (3, 3) intrinsics.

    Returns:
        ``(uv, z)``: (..., 2) float64 pixel coordinates (x, y), NaN where
        ``z <= 0``; and (..., ) float64 depth z of each point (metres), the
        validity flag being ``z > 0``.
    """
    P_c = as_float64(P_c, "P_c", "project", (3,))
    K = as_intrinsics(K, "K", "project")
    z = P_c[..., 2]
    valid = z > 0.0
    z_safe = np.where(valid, z, 1.0)[..., None]
    uv = (P_c[..., :2] / z_safe) @ K[:2, :2].T + K[:2, 2]
    uv[~valid] = np.nan
    return uv, z.copy()


def lift(uv: Any, depth_values: Any, K: Any) -> np.ndarray:
    """Back-project pixels with known depth to camera-frame points.

    Inverse of :func:`project`: ``project(lift(uv, z, K), K) == (uv, z)``.

    Args:
        uv: (..., 2) pixel coordinates (x, y), finite.
        depth_values: (...) depth z per pixel, metres, >= 0 (0 = invalid).
        K: (3, 3) intrinsics.

    Returns:
        (..., 3) float64 points ``z K⁻¹ [u, v, 1]`` in the camera frame; NaN rows
        where the depth is 0.
    """
    uv = as_float64(uv, "uv", "lift", (2,))
    d = as_float64(depth_values, "depth_values", "lift", ())
    K = as_intrinsics(K, "K", "lift")
    if d.shape != uv.shape[:-1]:
        raise InputError(f"lift: depth_values must have shape {uv.shape[:-1]} (one per uv), "
                         f"got {d.shape}")
    if (d < 0).any():
        raise InputError("lift: depth_values must be >= 0 (metres, 0 = invalid)")
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    y = (uv[..., 1] - cy) / fy
    x = (uv[..., 0] - cx - s * y) / fx
    P = np.stack([x * d, y * d, d], -1)
    P[d == 0] = np.nan
    return P


def backproject_depth(depth: Any, K: Any) -> np.ndarray:
    """Camera-frame point of every pixel of a depth map.

    Args:
        depth: (H, W) depth, metres, 0 = invalid (float32 by convention).
        K: (3, 3) intrinsics of that image.

    Returns:
        (H, W, 3) float64 points in the camera frame; NaN where depth is 0.
    """
    d = _as_depth(depth, "backproject_depth").astype(np.float64)
    H, W = d.shape
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    return lift(np.stack([xs, ys], -1), d, K)


def transform_points(T_a_b: Any, P_b: Any) -> np.ndarray:
    """Map points of frame b to frame a: ``P_a = R P_b + t``.

    Args:
        T_a_b: (4, 4) rigid transform, or (..., 4, 4) broadcast against P_b's
            leading dims (one pose per point set: ``T (B, 4, 4)``, ``P (B, N, 3)``).
        P_b: (..., N, 3), (N, 3) or (3,) points in frame b, metres; NaN rows
            pass through as NaN.

    Returns:
        P_a with the shape of ``P_b`` (batch dims broadcast), float64.
    """
    T = as_pose(T_a_b, "T_a_b", "transform_points")
    P = as_float64(P_b, "P_b", "transform_points", (3,), allow_nan=True)
    R, t = T[..., :3, :3], T[..., None, :3, 3]
    if P.ndim == 1:  # a single point (3,)
        return transform_points(T, P[None])[..., 0, :]
    try:
        return P @ np.swapaxes(R, -1, -2) + t
    except ValueError:
        raise InputError(f"transform_points: T_a_b {T.shape} and P_b {P.shape} do not "
                         f"broadcast; expected (4, 4) or (..., 4, 4) with P_b (..., N, 3)") from None


def sample_depth(depth: Any, uv: Any, mode: str = "nearest") -> np.ndarray:
    """Read a depth map at sub-pixel positions.

    Args:
        depth: (H, W) depth, metres, 0 = invalid.
        uv: (..., 2) pixel coordinates (x, y); NaN allowed (gives 0).
        mode: ``"nearest"`` (the pixel whose centre is nearest) or
            ``"bilinear"`` (only where all four neighbours are valid; a position
            exactly on the last row/column uses the neighbours inside).

    Returns:
        (...) depth values with depth's dtype; 0 where uv is NaN, out of bounds
        (outside ``[-0.5, W − 0.5)`` for nearest, ``[0, W − 1]`` for bilinear), or
        the needed depth pixels are invalid.
    """
    d = _as_depth(depth, "sample_depth")
    uv = as_float64(uv, "uv", "sample_depth", (2,), allow_nan=True)
    if mode not in _SAMPLE_MODES:
        raise InputError(f"sample_depth: mode must be one of {_SAMPLE_MODES}, got {mode!r}")
    H, W = d.shape
    u, v = uv[..., 0], uv[..., 1]
    out = np.zeros(u.shape, dtype=d.dtype)
    if mode == "nearest":
        with np.errstate(invalid="ignore"):
            iu, iv = np.floor(u + 0.5), np.floor(v + 0.5)
            ok = (iu >= 0) & (iu < W) & (iv >= 0) & (iv < H)  # False for NaN
        out[ok] = d[iv[ok].astype(np.intp), iu[ok].astype(np.intp)]
        return out
    if H < 2 or W < 2:
        raise InputError(f"sample_depth: bilinear mode needs depth of at least 2×2, got {H}×{W}")
    with np.errstate(invalid="ignore"):
        ok = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    uo, vo = u[ok], v[ok]
    x0 = np.minimum(np.floor(uo), W - 2).astype(np.intp)
    y0 = np.minimum(np.floor(vo), H - 2).astype(np.intp)
    ax, ay = uo - x0, vo - y0
    d00, d01 = d[y0, x0], d[y0, x0 + 1]
    d10, d11 = d[y0 + 1, x0], d[y0 + 1, x0 + 1]
    val = ((1 - ay) * ((1 - ax) * d00 + ax * d01) + ay * ((1 - ax) * d10 + ax * d11))
    all_valid = (d00 > 0) & (d01 > 0) & (d10 > 0) & (d11 > 0)
    out[ok] = np.where(all_valid, val, 0.0)
    return out


def project_torch(P_c: torch.Tensor, K: torch.Tensor, *,
                  check_finite: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Torch :func:`project`, differentiable; dtype and device of ``P_c``.

    Args:
        P_c: (..., 3) float32/float64 camera-frame points, metres.
        K: (3, 3) intrinsics tensor (moved to P_c's dtype/device if needed).
        check_finite: check for NaN/inf (a host-device sync; off in hot loops).

    Returns:
        ``(uv, z)``: (..., 2) pixels, NaN where ``z <= 0`` (with zero gradient
        there, never NaN gradient), and (...) depth z.
    """
    P_c = check_tensor(P_c, "P_c", "project_torch", (3,), check_finite)
    if not isinstance(K, torch.Tensor) or tuple(K.shape) != (3, 3):
        raise InputError(f"project_torch: K must be a (3, 3) torch.Tensor, got "
                         f"{type(K).__name__} {tuple(getattr(K, 'shape', ()))}")
    K = K.to(dtype=P_c.dtype, device=P_c.device)
    z = P_c[..., 2]
    valid = z > 0.0
    z_safe = torch.where(valid, z, torch.ones_like(z))[..., None]
    uv = (P_c[..., :2] / z_safe) @ K[:2, :2].transpose(0, 1) + K[:2, 2]
    uv = torch.where(valid[..., None], uv, torch.full_like(uv, float("nan")))
    return uv, z


def transform_points_torch(T_a_b: torch.Tensor, P_b: torch.Tensor, *,
                           check_finite: bool = True) -> torch.Tensor:
    """Torch :func:`transform_points`: ``P_a = R P_b + t``, differentiable.

    Args:
        T_a_b: (4, 4) or (..., 4, 4) float32/float64 rigid transform.
        P_b: (..., N, 3) points in frame b, same dtype (NaN rows allowed).
        check_finite: check T_a_b for NaN/inf (a host-device sync).

    Returns:
        (..., N, 3) points in frame a.
    """
    T = check_tensor(T_a_b, "T_a_b", "transform_points_torch", (4, 4), check_finite)
    P = check_tensor(P_b, "P_b", "transform_points_torch", (3,), check_finite=False)
    if P.dtype != T.dtype:
        raise InputError(f"transform_points_torch: T_a_b ({T.dtype}) and P_b ({P.dtype}) "
                         f"must have the same dtype")
    return P @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]
