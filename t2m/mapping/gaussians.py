"""The canonical 3D Gaussians of the map: pre-activation parameters, seeding, growth, pruning, snapshots.

Parameters are stored as the standard 3DGS PLY keeps them (``DESIGN.md``,
"Formats"): centres ``means`` (N, 3) metres in the world frame (canonical, i.e.
before the deformation of :mod:`t2m.mapping.deformation`), ``quats`` (N, 4)
wxyz (any nonzero norm), ``log_scales`` (N, 3) log metres, ``opacity_logits``
(N,) and the SH DC colour term ``f_dc`` (N, 3) with
``colour = 0.5 + SH_C0 · f_dc`` (degree-0 spherical harmonics).

Seeding (frame 0) and growth (later frames) both lift pixels of an RGB-D frame
on tissue: one Gaussian per ``stride``-th pixel per axis, colour from the image,
an isotropic scale from the distances to the 3 nearest seeded points (as
3DGS's ``distCUDA2``: sqrt of the mean squared distance, here with Open3D's
nearest-neighbour search), identity rotation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import open3d as o3d
import torch

from t2m.errors import InputError
from t2m.imageops import SH_C0, rgb_to_sh, sh_to_rgb  # noqa: F401 (part of this module's API)

__all__ = ["SH_C0", "GaussianModel", "rgb_to_sh", "sh_to_rgb", "knn_mean_distance",
           "lift_pixels_world", "PARAM_NAMES", "AUX_NAMES"]

# The per-Gaussian tensors, in the order state_dict() and the optimiser use them.
PARAM_NAMES = ("means", "quats", "log_scales", "opacity_logits", "f_dc")
# Bookkeeping per Gaussian (int64, not optimised).
AUX_NAMES = ("visits", "last_seen", "born")

# Opacity logits are clamped to this range when seeded (sigmoid(±9.2) ≈ 1e-4 from 0/1).
_LOGIT_LIMIT = 9.2


def knn_mean_distance(points: np.ndarray, k: int = 3, others: np.ndarray | None = None) -> np.ndarray:
    """sqrt of the mean squared distance of each point to its ``k`` nearest neighbours (Open3D kNN).

    Args:
        points: (N, 3) float64 positions, metres.
        k: neighbours (the point itself excluded).
        others: (P, 3) further points that count as neighbours (e.g. the existing
            Gaussians when new ones are added), or None.

    Returns:
        (N,) float64 distances; 0 when there is no neighbour.
    """
    n = len(points)
    ref = points if others is None or len(others) == 0 else np.concatenate([points, others], 0)
    if n == 0 or len(ref) < 2:
        return np.zeros(n)
    kk = min(k + 1, len(ref))
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.ascontiguousarray(ref, np.float64)))
    nns.knn_index()
    _, d2 = nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(points, np.float64)), kk)
    d2 = d2.numpy()[:, 1:]  # the first neighbour is the point itself
    return np.sqrt(np.maximum(d2.mean(1), 0.0))


def lift_pixels_world(select: np.ndarray, depth: np.ndarray, K: np.ndarray, T_w_c: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """World points of the pixels where ``select`` is True (depth must be > 0 there).

    Returns:
        ``(P_w (M, 3) float64, (rows, cols))``.
    """
    rows, cols = np.nonzero(select)
    z = depth[rows, cols].astype(np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    s = K[0, 1]
    y = (rows - cy) / fy
    x = (cols - cx - s * y) / fx
    P_c = np.stack([x * z, y * z, z], 1)
    P_w = P_c @ T_w_c[:3, :3].T + T_w_c[:3, 3]
    return P_w, (rows, cols)


class GaussianModel:
    """A growable set of 3D Gaussians with pre-activation parameters (torch tensors).

    Args:
        device: torch device of the tensors (``None``: CPU).
        dtype: float dtype (float32 default).

    The tensors are plain attributes (``means``, ``quats``, ``log_scales``,
    ``opacity_logits``, ``f_dc``) and ``visits`` (N,) int64, the number of
    optimisation iterations in which each Gaussian was visible (the
    predecessor's gradient weighting reads it) and ``last_seen`` (N,) int64,
    the last frame in which it was visible (the cap on their number drops the
    longest unseen first). Growing or pruning replaces the
    tensors, so an optimiser must be rebuilt after either (the mapper builds a
    fresh Adam per frame).
    """

    def __init__(self, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32):
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        z = lambda *s: torch.zeros(*s, dtype=dtype, device=self.device)  # noqa: E731
        self.means = z(0, 3)
        self.quats = z(0, 4)
        self.log_scales = z(0, 3)
        self.opacity_logits = z(0)
        self.f_dc = z(0, 3)
        self.visits = torch.zeros(0, dtype=torch.int64, device=self.device)
        self.last_seen = torch.zeros(0, dtype=torch.int64, device=self.device)
        self.born = torch.zeros(0, dtype=torch.int64, device=self.device)  # the frame that added each Gaussian

    def __len__(self) -> int:
        return int(self.means.shape[0])

    # ------------------------------------------------------------------ construction
    def candidates_from_rgbd(self, image: np.ndarray, depth: np.ndarray, select: np.ndarray, K: np.ndarray,
                             T_w_c: np.ndarray, stride: int, *, opacity: float | np.ndarray,
                             scale_factor: float = 1.0,
                             max_scale_px: float = 2.0, offset: tuple[int, int] = (0, 0),
                             others: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Parameters (numpy) of one Gaussian per ``stride``-th pixel where ``select`` is True.

        Args:
            image: (H, W, 3) float32 RGB in [0, 1].
            depth: (H, W) float32 metres, 0 = invalid.
            select: (H, W) bool, pixels allowed (tissue, valid depth, low alpha, ...).
            K: (3, 3) intrinsics; T_w_c: (4, 4) camera-to-world pose of the frame.
            stride: keep pixels whose row and column are ``offset`` modulo ``stride``.
            opacity: initial opacity in (0, 1), one for all or (H, W) per pixel.
            scale_factor: the isotropic scale is this × the 3-NN distance.
            max_scale_px: the scale is clamped to ``[0.25, max_scale_px] × stride`` pixel footprints.
            offset: (x, y) phase of the pixel grid.
            others: (P, 3) world centres of existing Gaussians (count as neighbours for the scale).

        Returns:
            a dict with the :data:`PARAM_NAMES` arrays in world (not yet canonical) space.
        """
        H, W = depth.shape
        grid = np.zeros((H, W), bool)
        grid[offset[1]::stride, offset[0]::stride] = True
        sel = grid & select & (depth > 0)
        P_w, (rows, cols) = lift_pixels_world(sel, depth, K, T_w_c)
        n = len(P_w)
        z = depth[rows, cols].astype(np.float64)
        foot = z * stride / float(K[0, 0])  # spacing of the seeded grid on the surface, m
        s = knn_mean_distance(P_w, 3, others) * scale_factor
        s = np.where(s > 0, s, foot * scale_factor)
        s = np.clip(s, 0.25 * foot, max_scale_px * foot)
        quats = np.zeros((n, 4))
        quats[:, 0] = 1.0
        o = np.asarray(opacity, np.float64)
        o = np.full(n, float(o)) if o.ndim == 0 else o[rows, cols]
        if not ((o > 0) & (o < 1)).all():
            raise InputError("GaussianModel.candidates_from_rgbd: opacity must be in (0, 1)")
        logit = np.log(o / (1.0 - o))
        return {
            "means": P_w,
            "quats": quats,
            "log_scales": np.repeat(np.log(s)[:, None], 3, 1),
            "opacity_logits": np.clip(logit, -_LOGIT_LIMIT, _LOGIT_LIMIT),
            "f_dc": rgb_to_sh(image[rows, cols].astype(np.float64)),
        }

    def append(self, params: dict[str, Any], frame: int = 0) -> int:
        """Append Gaussians given as arrays (numpy or torch) named as :data:`PARAM_NAMES`; return the count.

        ``frame`` initialises their ``last_seen`` and ``born``.
        """
        n = len(params["means"])
        for name in PARAM_NAMES:
            v = torch.as_tensor(np.asarray(params[name]) if not isinstance(params[name], torch.Tensor)
                                else params[name], dtype=self.dtype, device=self.device).detach()
            if v.shape[0] != n:
                raise InputError(f"GaussianModel.append: {name} has {v.shape[0]} rows, means {n}")
            setattr(self, name, torch.cat([getattr(self, name).detach(), v], 0))
        self.visits = torch.cat([self.visits, torch.zeros(n, dtype=torch.int64, device=self.device)])
        self.last_seen = torch.cat([self.last_seen, torch.full((n,), int(frame), dtype=torch.int64,
                                                               device=self.device)])
        self.born = torch.cat([self.born, torch.full((n,), int(frame), dtype=torch.int64, device=self.device)])
        return n

    def keep(self, mask: torch.Tensor) -> None:
        """Keep only the Gaussians where ``mask`` (N,) bool is True (every tensor drops the same rows)."""
        mask = mask.to(self.device)
        for name in PARAM_NAMES + AUX_NAMES:
            setattr(self, name, getattr(self, name).detach()[mask].clone())

    def prune_mask(self, min_opacity: float, max_count: int) -> torch.Tensor:
        """(N,) bool, True = keep: opacity above ``min_opacity``, and at most ``max_count`` of them.

        Beyond the cap the longest unseen go first (then the most transparent):
        the score is ``last_seen + opacity``.
        """
        with torch.no_grad():
            keep = self.opacity > min_opacity
            if int(keep.sum()) > max_count:
                score = self.last_seen.double() + self.opacity.double()
                score = torch.where(keep, score, torch.full_like(score, -math.inf))
                order = torch.argsort(score, descending=True)
                keep = torch.zeros_like(keep)
                keep[order[:max_count]] = True
        return keep

    def snapshot(self) -> dict[str, torch.Tensor]:
        """Detached copies of every tensor, on this model's device, for :meth:`restore`."""
        return {name: getattr(self, name).detach().clone() for name in PARAM_NAMES + AUX_NAMES}

    def restore(self, snap: dict[str, torch.Tensor]) -> None:
        """Put back the tensors of :meth:`snapshot` (they become the model's own: restore a snapshot once)."""
        for name, v in snap.items():
            setattr(self, name, v)

    # ------------------------------------------------------------------ activations
    @property
    def opacity(self) -> torch.Tensor:
        """(N,) opacity in (0, 1)."""
        return torch.sigmoid(self.opacity_logits)

    def colors(self, f_dc: torch.Tensor | None = None) -> torch.Tensor:
        """(N, 3) RGB ``clamp(0.5 + SH_C0 f_dc, 0, 1)``."""
        return sh_to_rgb(self.f_dc if f_dc is None else f_dc).clamp(0.0, 1.0)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, torch.Tensor]:
        """Detached CPU copies of every tensor (for checkpoints)."""
        return {name: getattr(self, name).detach().cpu().clone() for name in PARAM_NAMES + AUX_NAMES}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` (on this model's device and dtype)."""
        n = len(state["means"])
        for name in PARAM_NAMES:
            v = torch.as_tensor(state[name]).to(dtype=self.dtype, device=self.device).clone()
            if v.shape[0] != n:
                raise InputError(f"GaussianModel.load_state_dict: {name} has {v.shape[0]} rows, means {n}")
            setattr(self, name, v)
        for name in AUX_NAMES:
            v = torch.as_tensor(state.get(name, torch.zeros(n))).to(torch.int64).to(self.device).clone()
            setattr(self, name, v)
