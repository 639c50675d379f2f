"""The online deformable Gaussian mapper (paper §2.2–2.3), one call per frame.

Per frame t (rectified left image, depth, tissue mask, ``T_t^init`` and the
gate ``g_t`` from the front end, optionally the tracked correspondences):

1. **Skip** when fewer than ``min_valid_pixels`` tissue pixels have depth (no
   depth, all tool): nothing is added, nothing moves, the pose is ``T_t^init``.
2. **First frame**: seed one Gaussian per ``seed_stride``-th tissue pixel,
   sample the anchors, optimise the scene for ``iterations_first`` iterations
   (the first ``coarse_iterations_first`` on the frame averaged 2×2, at half size).
3. **Track-anchored deformation init** (eqs. 4–5): lift the correspondences
   with the depth and pose of t−1 and of t (``T_t^init``), attach each anchor
   to the tracked points near it and add their displacement ΔP_k to its
   translation, so every Gaussian starts at ``Δx_i^(0) = Σ_k w_ik ΔP_k``.
4. **Pose** (when g_t = 1, or always with ``no_gating``; never with
   ``no_pose_opt``): ``T_t = exp(δξ^) T_t^init`` (T world-to-camera, as in the
   paper), δξ = [ρ, φ] optimised: first ``pose_iterations`` with the scene
   fixed, then jointly. With g_t = 0 the returned pose is ``T_t^init`` itself.
5. **Grow** where the render at the current pose estimate is transparent on
   tissue; new anchors for 1 in ``anchor_subsample`` new Gaussians.
6. **Joint optimisation** (up to ``iterations`` Adam steps, fresh moments per
   frame, stopped early by the plateau and floor rules; the first
   ``coarse_iterations`` at half size when the frame starts ≥ ``coarse_ratio`` × the
   first frame's final photometric term):
   ``L = w_color L_photo + w_depth L_geo + w_rigid L_rigid + w_iso L_iso +
   w_rot L_rot [+ w_trk L_trk + w_pose_prior ‖δξ‖²]``; Gaussian gradients are
   weighted by ``1 − sigmoid(freeze_slope (visits − freeze_visits))`` (the
   predecessor's "grad weighing": well-observed Gaussians freeze, so later
   motion goes into the deformation; under Adam an on/off switch, or with
   ``freeze_on: update`` a weight on each step, and ``freeze_params: means``
   for the centres alone). The scene's rates start boosted and
   fall to their configured values (``lr_boost``, :func:`lr_boost_factor`;
   steps 2 and 6), more so the worse the map explains the frame at the start.
7. **Prune** transparent Gaussians and, above ``max_gaussians``, the longest
   unseen; anchors no Gaussian uses any more go too.

A non-finite loss stops the frame with a warning and restores the state from
before the frame (the returned pose is ``T_t^init``).

In the code (the split of MonoGS's front-end tracking and back-end mapping):
``Mapper._track_pose`` is step 4's pose-only iterations and ``Mapper._map``
the scene optimisation of steps 2 and 6 (with δξ jointly when it is
optimised); both run ``Mapper._iterate`` on the one loss ``Mapper._loss``.
Every frame ends in ``Mapper._end_frame``, which records it as the
:class:`PrevFrame` of the next one (all but a failed seeding, after which the
next frame seeds again). The Gaussians and the deformation take
their own snapshots and remove their own rows when pruned. Lifted tracks are
valid by :class:`~t2m.geometry.align.LiftLimits` with the mapper's values
(:data:`~t2m.geometry.align.MAPPER_LIFT_LIMITS`).

Everything is torch on the device of the mapper (CPU by default); numpy at
the boundary. Poses are float64 ``T_w_c`` (camera-to-world) at the boundary.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import open3d as o3d
import torch

from t2m.checks import as_image, as_intrinsics, as_mask, as_pose
from t2m.config import Config, MappingConfig
from t2m.errors import InputError
from t2m.geometry.align import MAPPER_LIFT_LIMITS, lift_correspondences
from t2m.geometry.se3 import se3_exp, se3_inverse, se3_perturb_torch
from t2m.imageops import specular_mask
from t2m.mapping import losses
from t2m.mapping.deformation import AnchorDeformation, DeformationHistory, anchor_weights
from t2m.mapping.gaussians import PARAM_NAMES, GaussianModel
from t2m.mapping.rasterizer import cpu as _cpu
from t2m.mapping.rasterizer import render as rasterize
from t2m.options import StrEnum

__all__ = ["Mapper", "MapResult", "MapStatus", "STATUSES"]

log = logging.getLogger(__name__)

# Pixels darker than this in every channel are no tissue to seed (the rectification's black border).
_BLACK = 0.04


class MapStatus(StrEnum):
    """What the mapper did with a frame (:attr:`MapResult.status`); a member equals its string value."""

    FIRST = "first"  # the map was seeded from this frame
    MAPPED = "mapped"  # the frame was optimised
    SKIPPED = "skipped"  # too few valid tissue pixels: nothing added, nothing moved
    NAN = "nan"  # a non-finite loss: the frame's optimisation stopped, previous state kept


STATUSES = tuple(MapStatus)

@dataclass
class MapResult:
    """What the mapper did with one frame.

    Attributes:
        frame: frame index.
        T_w_c: (4, 4) float64 refined camera-to-world pose (``T_w_c_init``
            itself, bitwise, when the pose was not optimised).
        psnr: PSNR (dB) of the render at ``T_w_c`` against the image on tissue
            pixels after the frame's optimisation (nan when skipped).
        n_gaussians, n_anchors: after the frame.
        n_added, n_pruned: Gaussians added / removed in this frame.
        iterations: optimisation iterations run (pose-only ones included).
        pose_optimised: whether δξ was optimised.
        seconds: wall time of :meth:`Mapper.process`.
        losses: the terms of the last iteration (weighted sum under ``total``).
        status: one of :data:`STATUSES`.
        render: (H, W, 3) float32 render at ``T_w_c`` (None when skipped).
        render_depth: (H, W) float32 rendered depth there, metres (alpha-weighted; None when skipped).
        n_track_anchors: anchors moved by the track-anchored initialisation.
        psnr_curve: with ``record_curve``: the PSNR before the joint optimisation
            and after each of its iterations (pose-only iterations first, when run).
    """

    frame: int
    T_w_c: np.ndarray
    psnr: float
    n_gaussians: int
    n_anchors: int
    n_added: int
    n_pruned: int
    iterations: int
    pose_optimised: bool
    seconds: float
    losses: dict[str, float]
    status: str
    render: np.ndarray | None = None
    render_depth: np.ndarray | None = None
    n_track_anchors: int = 0
    psnr_curve: list[float] = field(default_factory=list)


@dataclass
class PrevFrame:
    """The previous processed frame, whose tracks eqs. 4–5 and L_trk lift.

    ``Mapper.state_dict()["prev"]`` stores it as a dict with the same keys
    (:meth:`to_dict`, :meth:`from_dict`), the checkpoint format.

    Attributes:
        depth: (H, W) float32 metres, 0 = invalid.
        mask: (H, W) bool, True = tissue.
        T_w_c: (4, 4) float64 camera-to-world pose of the frame after mapping (``T_w_c_init`` when not refined).
    """

    depth: np.ndarray
    mask: np.ndarray
    T_w_c: np.ndarray

    def to_dict(self) -> dict[str, np.ndarray]:
        """``{"depth", "mask", "T_w_c"}``, copies (the checkpoint form)."""
        return {"depth": self.depth.copy(), "mask": self.mask.copy(), "T_w_c": self.T_w_c.copy()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PrevFrame:
        """From :meth:`to_dict` (copies)."""
        return cls(depth=np.asarray(d["depth"]).copy(), mask=np.asarray(d["mask"]).copy(),
                   T_w_c=np.asarray(d["T_w_c"]).copy())


@dataclass
class _Frame:
    """One frame's checked inputs (numpy), as :meth:`Mapper.process` received them."""

    index: int
    image: np.ndarray  # (H, W, 3) float32 RGB
    depth: np.ndarray  # (H, W) float32 m, 0 = invalid
    mask: np.ndarray  # (H, W) bool, True = tissue
    valid: np.ndarray  # (H, W) bool, tissue with depth (specular highlights out, with mapping.specular)
    photo: np.ndarray  # (H, W) bool, the photometric loss's pixels: tissue (specular highlights out)
    T_w_c_init: np.ndarray  # (4, 4) float64
    t_start: float  # perf_counter at the start of process()


@dataclass
class _Targets:
    """What the loss compares a render with, for one frame (torch on the mapper's device)."""

    frame: int  # frame index (recorded in last_seen)
    image: torch.Tensor  # (H, W, 3)
    depth: torch.Tensor  # (H, W) m
    color_mask: torch.Tensor  # (H, W) bool: tissue
    depth_mask: torch.Tensor  # (H, W) bool: tissue with depth
    T_c_w_init_np: np.ndarray  # (4, 4) float64
    T_c_w_init: torch.Tensor  # (4, 4)
    curve: list[float] | None  # PSNR after each iteration, with record_curve
    exposure: torch.Tensor | None = None  # (2, 3) [log gain; bias] per channel applied to the render, or None
    # the resolution rendered for this comparison: None = the mapper's K and size; (K (3, 3), W, H) for a
    # coarse level (_coarse_targets)
    level: tuple[torch.Tensor, int, int] | None = None
    # (H, W) bool: the pixels some loss term sees (colour or depth mask); the optimisation renders only
    # these (rasterizer pixel_mask: the same loss and gradients, without compositing the rest)
    loss_pixels: torch.Tensor = field(init=False)

    def __post_init__(self) -> None:
        self.loss_pixels = self.color_mask | self.depth_mask


def _coarse_targets(tg: _Targets, K: torch.Tensor) -> _Targets:
    """``tg`` averaged over 2x2 pixel blocks (an odd last row / column dropped), with the K of that grid.

    The colour is the block mean; a block is in a mask only when all four pixels are (its depth is then
    their mean). Block (i, j) covers pixels 2i, 2i + 1, whose centres average to 2i + 0.5, so
    f' = f / 2 and c' = (c - 0.5) / 2 (pixel centres at integer coordinates). The exposure and the
    PSNR curve are ``tg``'s own objects (the coarse iterations optimise the same exposure).
    """
    H, W = tg.depth.shape[0] // 2, tg.depth.shape[1] // 2

    def blocks(x: torch.Tensor) -> torch.Tensor:
        return x[:2 * H, :2 * W].reshape(H, 2, W, 2, *x.shape[2:])

    color_mask = blocks(tg.color_mask).all(3).all(1)
    depth_mask = blocks(tg.depth_mask).all(3).all(1)
    depth = torch.where(depth_mask, blocks(tg.depth).mean((1, 3)), tg.depth.new_zeros(()))
    Kc = K.clone()
    Kc[:2, :2] = K[:2, :2] / 2
    Kc[:2, 2] = (K[:2, 2] - 0.5) / 2
    return dataclasses.replace(tg, image=blocks(tg.image).mean((1, 3)), depth=depth, color_mask=color_mask,
                               depth_mask=depth_mask, level=(Kc, W, H))


@dataclass
class _AnchorRef:
    """The anchors' state at the start of the mapping step; L_def is relative to it."""

    p0: torch.Tensor  # (M, 3) deformed positions
    R0: torch.Tensor  # (M, 3, 3) rotations
    anchors: torch.Tensor  # (M, 3) canonical positions (the deformation's numpy array, converted once a frame)


def _as_mapping_config(config: Any) -> MappingConfig:
    if config is None:
        return MappingConfig()
    if isinstance(config, Config):
        return config.mapping
    if isinstance(config, MappingConfig):
        return config
    raise InputError(f"Mapper: config must be a Config or MappingConfig, got {type(config).__name__}")


def resolve_device(name: str | torch.device | None) -> torch.device:
    """The torch device of ``mapping.device`` / ``--device``: ``cpu``, ``cuda`` (or ``cuda:N``), ``auto``.

    ``auto`` is CUDA when torch sees a GPU, else the CPU.

    Raises:
        InputError: ``cuda`` without a GPU torch can use, or an unknown name.
    """
    if isinstance(name, torch.device):
        return name
    name = "cpu" if name is None else str(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" or name.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise InputError(f"device {name!r}: torch sees no CUDA GPU (torch {torch.__version__}, "
                             f"CUDA build {torch.version.cuda or 'none'}); use --device cpu or auto")
        return torch.device(name)
    if name != "cpu":
        raise InputError(f"device {name!r}: expected cpu, cuda or auto")
    return torch.device("cpu")


class Mapper:
    """Online deformable 3DGS mapper; see the module docstring for one frame's steps.

    Args:
        K: (3, 3) intrinsics of the rectified left camera.
        width, height: image size, px.
        config: a :class:`~t2m.config.Config` (its ``mapping`` section) or a
            :class:`~t2m.config.MappingConfig`; None = defaults.
        device: torch device (None: the config's ``device``, :func:`resolve_device`); the tensors' dtype is float32.
        record_curve: record the PSNR after every iteration (costs a render each).

    Example::

        mapper = Mapper(K, W, H, cfg)
        for t, frame in enumerate(frames):
            r = mapper.process(t, frame.left, depth[t], frame.mask, T_w_c_init[t], gate[t], corr[t])
            r.T_w_c, r.psnr
    """

    def __init__(self, K: Any, width: int, height: int, config: Any = None,
                 device: torch.device | str | None = None, record_curve: bool = False):
        self.cfg = copy.deepcopy(_as_mapping_config(config)).validate()
        K = as_intrinsics(K, "K", "Mapper", upper_triangular=False)
        for name, v in (("width", width), ("height", height)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise InputError(f"Mapper: {name} must be a positive int, got {v!r}")
        self.K = K
        self.width, self.height = int(width), int(height)
        self.device = resolve_device(self.cfg.device if device is None else device)
        self.dtype = torch.float32
        # the anchors' state after every frame (t2m render --frame); None when mapping.record_deformation is off
        self.history: DeformationHistory | None = DeformationHistory() if self.cfg.record_deformation else None
        self.record_curve = bool(record_curve)
        self._K_t = torch.as_tensor(K, dtype=self.dtype, device=self.device)
        # δξ is optimised as δξ / scale (Adam lr 1): per-component step sizes [ρ ×3, φ ×3]
        self._xi_scale_np = np.array([self.cfg.lr_pose_trans] * 3 + [self.cfg.lr_pose_rot] * 3)
        self._xi_scale = torch.tensor(self._xi_scale_np.tolist(), dtype=self.dtype, device=self.device)
        self.gaussians = GaussianModel(self.device, self.dtype)
        self.deformation = AnchorDeformation(self.cfg.anchor_k, self.cfg.anchor_alpha, 4, self.device, self.dtype)
        self.rng = np.random.default_rng(self.cfg.seed)
        self.n_frames = 0
        # Depth, mask and refined pose of the previous processed frame (for eqs. 4-5 and L_trk).
        self._prev: PrevFrame | None = None
        # the last frame's exposure [log gain; bias] per channel (mapping.exposure; the first frame: identity)
        self._exposure = torch.zeros(2, 3, dtype=self.dtype, device=self.device)
        self._n_replaced = 0  # Gaussians replaced by _replace_coarse in the current frame
        # the first frame's final weighted photometric term (mapping.converge_floor; None before it is mapped)
        self._color_floor: float | None = None

    # ------------------------------------------------------------------ inputs
    def _check_frame(self, image: Any, depth: Any, mask: Any, T_w_c_init: Any) -> tuple[np.ndarray, ...]:
        H, W = self.height, self.width
        image = as_image(image, "image", "Mapper.process", (H, W), finite=True)
        depth = np.asarray(depth)
        if depth.shape != (H, W) or not np.issubdtype(depth.dtype, np.floating):
            raise InputError(f"Mapper.process: depth must be float (H, W) = ({H}, {W}) metres, got "
                             f"{depth.dtype} {depth.shape}")
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        mask = np.ones((H, W), bool) if mask is None else as_mask(mask, "mask", "Mapper.process", (H, W))
        T = as_pose(T_w_c_init, "T_w_c_init", "Mapper.process")
        return image.astype(np.float32), depth, mask, T

    def _tensor(self, x: np.ndarray, dtype: torch.dtype | None = None) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype or self.dtype, device=self.device)

    # ------------------------------------------------------------------ rendering
    def _deformed(self, translation: torch.Tensor | None = None, dquat: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        g = self.gaussians
        if self.cfg.no_deformation:
            return g.means, g.quats
        return self.deformation.deform(g.means, g.quats, translation, dquat)

    def _render(self, T_c_w: torch.Tensor, means: torch.Tensor | None = None, quats: torch.Tensor | None = None,
                level: tuple[torch.Tensor, int, int] | None = None, pixels: torch.Tensor | None = None):
        """Render at ``T_c_w``; ``level`` (K, W, H) of a coarse level (:func:`_coarse_targets`), None = full size;
        ``pixels`` (H, W) bool: composite only these (a loss's pixels), None = all."""
        g = self.gaussians
        if means is None:
            means, quats = self._deformed()
        K, W, H = level if level is not None else (self._K_t, self.width, self.height)
        return rasterize(means, quats, g.log_scales, g.opacity_logits, g.colors(), K, T_c_w, W, H,
                         check_inputs=False, pixel_mask=pixels)

    def _deformed_at(self, frame: int | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(means, quats, selection) deformed as at ``frame`` (None: now; selection None = every Gaussian).

        At a past frame: the Gaussians added up to it (``born <= frame``), deformed
        with the anchor state recorded then (:class:`DeformationHistory`).
        """
        if frame is None:
            means, quats = self._deformed()
            return means, quats, None
        if self.history is None:
            raise InputError("Mapper: no deformation history (mapping.record_deformation was off for this run)")
        g = self.gaussians
        sel = g.born <= int(frame)
        if self.cfg.no_deformation or self.deformation.n_anchors == 0:
            return g.means[sel], g.quats[sel], sel
        tr, dq = self.history.state_for(int(frame), self.deformation)
        means, quats = self.deformation.deform(g.means, g.quats, tr, dq)
        return means[sel], quats[sel], sel

    def render(self, T_w_c: Any, frame: int | None = None) -> dict[str, np.ndarray]:
        """Render the map at camera-to-world ``T_w_c``: rgb, depth, alpha (numpy).

        ``frame``: deformed as after that mapped frame (see :meth:`_deformed_at`); None = the current state.
        """
        T = as_pose(T_w_c, "T_w_c", "Mapper.render")
        H, W = self.height, self.width
        empty = {"rgb": np.zeros((H, W, 3), np.float32), "depth": np.zeros((H, W), np.float32),
                 "alpha": np.zeros((H, W), np.float32)}
        if len(self.gaussians) == 0:
            return empty
        with torch.no_grad():
            if frame is None:
                out = self._render(self._tensor(se3_inverse(T)))
            else:
                means, quats, sel = self._deformed_at(frame)
                if len(means) == 0:
                    return empty
                g = self.gaussians
                out = rasterize(means, quats, g.log_scales[sel], g.opacity_logits[sel], g.colors()[sel], self._K_t,
                                self._tensor(se3_inverse(T)), W, H, check_inputs=False)
        return {"rgb": out.rgb.cpu().numpy(), "depth": out.depth.cpu().numpy(), "alpha": out.alpha.cpu().numpy()}

    def align_pose(self, image: Any, mask: Any, T_w_c_init: Any, steps: int) -> np.ndarray:
        """Test-time pose alignment of a view against the map as it stands; the map is not changed.

        ``steps`` of :meth:`_track_pose` (Adam on a pose increment δξ alone): L_photo on the
        tissue pixels the map covers and ‖δξ‖², no depth, no tracks, no exposure. For scoring
        views held out of the mapping as SLAM evaluations do (a view's pose refined against the
        frozen map), beside the score at the pose the front end gave (``tools/bench_real.py --probe``).

        Args:
            image: (H, W, 3) float RGB in [0, 1], rectified left view.
            mask: (H, W) bool, True = tissue; None = all tissue.
            T_w_c_init: (4, 4) camera-to-world pose to start from.
            steps: Adam steps (0 = ``T_w_c_init`` unchanged).

        Returns:
            the aligned (4, 4) T_w_c (float64); ``T_w_c_init`` on an empty map or a non-finite loss.
        """
        H, W = self.height, self.width
        image = as_image(image, "image", "Mapper.align_pose", (H, W), finite=True).astype(np.float32)
        mask = np.ones((H, W), bool) if mask is None else as_mask(mask, "mask", "Mapper.align_pose", (H, W))
        T = as_pose(T_w_c_init, "T_w_c_init", "Mapper.align_pose")
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise InputError(f"Mapper.align_pose: steps must be an int >= 0, got {steps!r}")
        if steps == 0 or len(self.gaussians) == 0:
            return T.copy()
        no_depth = np.zeros((H, W), bool)
        fr = _Frame(-1, image, np.zeros((H, W), np.float32), mask, no_depth, mask, T, time.perf_counter())
        tg = dataclasses.replace(self._targets(fr), exposure=None, curve=None)
        last_seen = self.gaussians.last_seen.clone()  # the one piece of state pose tracking writes
        delta_xi = torch.zeros(6, dtype=self.dtype, device=self.device, requires_grad=True)
        try:
            ok, _, _ = self._track_pose(tg, delta_xi, None, steps)
        finally:
            self.gaussians.last_seen.copy_(last_seen)
        if not ok:
            return T.copy()
        with torch.no_grad():
            T_c_w = self._pose(delta_xi, tg.T_c_w_init)
        return se3_inverse(T_c_w.detach().cpu().double().numpy())

    # ------------------------------------------------------------------ state
    def _snapshot(self) -> dict[str, Any]:
        """The state a frame may change, for :meth:`_restore` after a non-finite loss."""
        return {"gaussians": self.gaussians.snapshot(), "deformation": self.deformation.snapshot(),
                "rng": copy.deepcopy(self.rng.bit_generator.state)}

    def _restore(self, snap: dict[str, Any]) -> None:
        self.gaussians.restore(snap["gaussians"])
        self.deformation.restore(snap["deformation"])
        self.rng.bit_generator.state = snap["rng"]

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume (no optimiser state: moments restart every frame anyway).

        Plain tensors, numpy arrays and Python scalars (``torch.save`` it).
        """
        return {
            "version": 1,
            "K": self.K.copy(), "width": self.width, "height": self.height,
            "config": copy.deepcopy(self.cfg.__dict__),
            "gaussians": self.gaussians.state_dict(),
            "deformation": self.deformation.state_dict(),
            "n_frames": self.n_frames,
            "rng": copy.deepcopy(self.rng.bit_generator.state),
            "prev": None if self._prev is None else self._prev.to_dict(),
            "history": None if self.history is None else self.history.arrays(),
            "exposure": self._exposure.detach().cpu().clone(),
            "color_floor": self._color_floor,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the image size and K must match this mapper's)."""
        if (int(state["width"]), int(state["height"])) != (self.width, self.height) or \
                not np.allclose(np.asarray(state["K"]), self.K):
            raise InputError("Mapper.load_state_dict: the state was saved for another camera (K or size differ)")
        self.gaussians.load_state_dict(state["gaussians"])
        self.deformation.load_state_dict(state["deformation"], self.gaussians.means.detach().cpu().double().numpy())
        self.n_frames = int(state["n_frames"])
        self.rng.bit_generator.state = copy.deepcopy(state["rng"])
        prev = state.get("prev")
        self._prev = None if prev is None else PrevFrame.from_dict(prev)
        hist = state.get("history")
        self.history = None if hist is None else DeformationHistory.from_arrays(hist)
        if state.get("exposure") is not None:
            self._exposure = torch.as_tensor(state["exposure"]).to(dtype=self.dtype, device=self.device).clone()
        floor = state.get("color_floor")
        self._color_floor = None if floor is None else float(floor)

    def gaussian_arrays(self, frame: int | None = None) -> dict[str, np.ndarray]:
        """The Gaussians in their current deformed state (``frame``: as at that frame), as the 3DGS PLY stores them.

        Returns:
            float32 numpy arrays: ``means`` (N, 3) world metres, ``normals`` (N, 3)
            zeros, ``f_dc`` (N, 3) SH DC, ``opacity_logits`` (N,),
            ``log_scales`` (N, 3), ``quats_wxyz`` (N, 4) normalised.
        """
        with torch.no_grad():
            means, quats, sel = self._deformed_at(frame)
            quats = quats / torch.linalg.vector_norm(quats, dim=-1, keepdim=True).clamp_min(1e-12)
            g = self.gaussians
            pick = (lambda x: x) if sel is None else (lambda x: x[sel])  # noqa: E731
            out = {"means": means, "normals": torch.zeros_like(means), "f_dc": pick(g.f_dc),
                   "opacity_logits": pick(g.opacity_logits), "log_scales": pick(g.log_scales), "quats_wxyz": quats}
            return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in out.items()}

    # ------------------------------------------------------------------ growth and pruning
    def _canonical(self, P_w: np.ndarray) -> tuple[np.ndarray, torch.Tensor | None]:
        """Canonical centres of points observed in the deformed (current) space, and the rotation to undo."""
        if self.cfg.no_deformation or self.deformation.n_anchors == 0:
            return P_w, None
        # x_canon = x_obs − Σ w t_k, neighbours found at x_obs (displacements are ≪ the anchor spacing)
        tr, dq = self.deformation.state_at(P_w)
        return P_w - tr.double().cpu().numpy(), dq

    def _add(self, params: dict[str, np.ndarray], frame: int) -> int:
        """Append Gaussians observed in deformed space; add anchors for 1 in anchor_subsample of them."""
        n = len(params["means"])
        if n == 0:
            return 0
        cfg, d = self.cfg, self.deformation
        P_can, dq = self._canonical(params["means"])
        params = dict(params, means=P_can)
        if dq is not None:  # canonical rotation q with normalize(1 + Δq_i) ⊗ q = the observed identity
            ident = torch.zeros_like(dq)
            ident[:, 0] = 1.0
            r = ident + dq
            r = r / torch.linalg.vector_norm(r, dim=-1, keepdim=True)
            params["quats"] = (r * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=r.dtype, device=r.device)
                               ).cpu().numpy()
        self.gaussians.append(params, frame)
        if cfg.no_deformation:
            return n
        if d.n_anchors == 0:
            pick = self.rng.permutation(n)[::cfg.anchor_subsample]
        else:
            pick = np.nonzero(self.rng.random(n) < 1.0 / cfg.anchor_subsample)[0]
        pick = pick[:max(0, cfg.max_anchors - d.n_anchors)]
        first = d.n_anchors == 0
        if len(pick):
            if not first:
                tr, dqa = d.state_at(P_can[pick])  # continuous field: new anchors take the interpolated state
            else:
                tr, dqa = None, None
            d.add_anchors(P_can[pick], tr, dqa)
        if first:
            d.bind(self.gaussians.means.detach().cpu().double().numpy())
        else:
            # Only the new Gaussians are bound (against the tree with the new anchors); the others keep
            # their anchors: re-binding them changed their deformed positions at once (up to 1.2 dB of
            # the frame's PSNR lost before its first step, docs/mapper.md "Binding").
            d.bind_new(P_can)
        return n

    def _grow(self, fr: _Frame, tg: _Targets, delta_xi: torch.Tensor | None) -> int:
        """Add Gaussians where the render at the current pose estimate is transparent on tissue with depth,
        and (``add_error`` > 0) where its colour is off by more than ``add_error`` (mean over channels)."""
        cfg = self.cfg
        T_c_w_cur = self._current_T_c_w(delta_xi, tg.T_c_w_init_np)
        self._n_replaced = self._replace_coarse(fr, T_c_w_cur)
        with torch.no_grad():
            means_now, quats_now = self._deformed()
            out = self._render(self._tensor(T_c_w_cur), means_now, quats_now)
            visible_now = means_now[out.radii > 0].double().cpu().numpy()
            err = None
            if cfg.add_error > 0:
                rgb = out.rgb if tg.exposure is None else losses.apply_exposure(out.rgb, tg.exposure)
                err = (rgb - tg.image).abs().mean(-1).cpu().numpy()
        depth, valid = self._seed_depth(fr)
        alpha = out.alpha.cpu().numpy()
        want = alpha < cfg.add_alpha
        opacity: float | np.ndarray = cfg.init_opacity
        if cfg.add_fill:  # fill the coverage the render lacks, do not cover the pixel (issue 11)
            # the opacity that lifts the pixel to add_alpha: 1 - (1 - a)(1 - o) = add_alpha
            need = 1.0 - (1.0 - cfg.add_alpha) / np.maximum(1.0 - alpha, 1e-6)
            opacity = np.clip(need, 0.05 * cfg.init_opacity, cfg.init_opacity)
        if err is not None:
            wrong = err > cfg.add_error
            want |= wrong
            if cfg.add_fill:
                opacity = np.where(wrong, cfg.init_opacity, opacity)  # detail the map lacks: as a new one
        sel = valid & want
        params = self.gaussians.candidates_from_rgbd(fr.image, depth, sel, self.K, se3_inverse(T_c_w_cur),
                                                     cfg.add_stride, opacity=opacity,
                                                     scale_factor=cfg.scale_factor,
                                                     offset=self._grid_offset(cfg.add_stride),
                                                     others=visible_now)
        return self._add(params, fr.index)

    def _replace_coarse(self, fr: _Frame, T_c_w: np.ndarray) -> int:
        """Remove the Gaussians too coarse for this view, so :meth:`_grow` re-seeds their pixels finely.

        With ``refine_coarse`` > 0: a Gaussian whose centre lands on a tissue pixel with depth,
        on the observed surface (within 10 % of the depth), and whose largest scale covers more
        than ``refine_coarse × scale_factor × add_stride`` px there (a new Gaussian's size) goes.
        When the camera comes closer than the map was seeded from (hamlyn6: 157 → 56 mm), the
        old Gaussians blur the view and, frozen by the gradient weighting, cannot shrink.
        Returns the number removed.
        """
        cfg, g, d = self.cfg, self.gaussians, self.deformation
        if cfg.refine_coarse <= 0 or len(g) == 0:
            return 0
        with torch.no_grad():
            means, _ = self._deformed()
            T = torch.as_tensor(T_c_w, dtype=torch.float64, device=self.device)
            P = (means.double() @ T[:3, :3].T + T[:3, 3]).cpu().numpy()
            big = torch.exp(g.log_scales.detach().max(1).values).double().cpu().numpy()
        z = P[:, 2]
        K, (H, W) = self.K, fr.depth.shape
        zs = np.where(z > 1e-6, z, 1.0)
        u = K[0, 0] * P[:, 0] / zs + K[0, 1] * P[:, 1] / zs + K[0, 2]
        v = K[1, 1] * P[:, 1] / zs + K[1, 2]
        iu, iv = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
        on = (z > 1e-6) & (iu >= 0) & (iu < W) & (iv >= 0) & (iv < H)
        iu, iv = np.clip(iu, 0, W - 1), np.clip(iv, 0, H - 1)
        obs = fr.depth[iv, iu]
        on &= fr.valid[iv, iu] & (np.abs(z - obs) < 0.1 * np.maximum(obs, 1e-9))
        coarse = on & (big * K[0, 0] / zs > cfg.refine_coarse * cfg.scale_factor * cfg.add_stride)
        n = int(coarse.sum())
        if n == 0:
            return 0
        keep = torch.as_tensor(~coarse, device=self.device)
        g.keep(keep)
        if not cfg.no_deformation and d.n_anchors:
            d.prune(keep)
        return n

    def _grid_offset(self, stride: int) -> tuple[int, int]:
        """Pixel-grid phase of this frame's additions: cycles through all stride² phases, so thin
        newly seen strips (a few px per frame) are sampled over consecutive frames."""
        k = self.n_frames % (stride * stride)
        return (k % stride, (k // stride + k) % stride)

    def _prune(self) -> int:
        """Drop transparent Gaussians and, above ``max_gaussians``, the longest unseen; return the count.

        The Gaussians choose and remove their rows; the deformation removes the
        same rows of its binding and the anchors no Gaussian uses any more.
        """
        g, d, cfg = self.gaussians, self.deformation, self.cfg
        n = len(g)
        if n == 0:
            return 0
        keep = g.prune_mask(cfg.prune_opacity, cfg.max_gaussians)
        n_drop = n - int(keep.sum())
        if n_drop == 0:
            return 0
        g.keep(keep)
        if not cfg.no_deformation and d.n_anchors:
            d.prune(keep)
        return n_drop

    # ------------------------------------------------------------------ track-anchored init (eqs. 4-5)
    def _lift_tracks(self, corr: Any, depth: np.ndarray, mask: np.ndarray, T_w_c: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """World points of the tracked pairs at t−1 and t: (P_prev_w, P_cur_w, uv_cur, ω), valid rows only."""
        prev_frame = self._prev
        if corr is None or prev_frame is None:
            return None
        prev, cur, conf = _unpack_correspondences(corr)
        if len(prev) == 0:
            return None
        P0, P1, w, ok = lift_correspondences(prev, cur, prev_frame.depth, depth, self.K, conf,
                                             limits=MAPPER_LIFT_LIMITS)
        H, W = depth.shape

        def on_tissue(m: np.ndarray, uv: np.ndarray) -> np.ndarray:
            iu = np.clip(np.rint(uv[:, 0]).astype(np.intp), 0, W - 1)
            iv = np.clip(np.rint(uv[:, 1]).astype(np.intp), 0, H - 1)
            return m[iv, iu]

        ok &= on_tissue(prev_frame.mask, prev) & on_tissue(mask, cur) & (w > 0)
        if not ok.any():
            return None
        T0 = prev_frame.T_w_c
        P0w = P0[ok] @ T0[:3, :3].T + T0[:3, 3]
        P1w = P1[ok] @ T_w_c[:3, :3].T + T_w_c[:3, 3]
        return P0w, P1w, cur[ok].astype(np.float64), w[ok]

    def _track_init(self, P0w: np.ndarray, P1w: np.ndarray, w: np.ndarray) -> int:
        """Add the tracked displacement ΔP_k = P_k^t − P_k^{t−1} to the anchors near tracked points."""
        cfg, d = self.cfg, self.deformation
        dP = P1w - P0w
        ok = np.linalg.norm(dP, axis=1) <= cfg.track_max_disp
        if ok.sum() == 0 or d.n_anchors == 0:
            return 0
        P0w, dP, w = P0w[ok], dP[ok], w[ok]
        # Attach: the deformed anchor positions at t−1 against the tracked points at t−1.
        with torch.no_grad():
            p = d.anchor_positions().double().cpu().numpy()
        nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.ascontiguousarray(P0w)))
        nns.knn_index()  # the tracked points are new every frame: one tree per frame
        k = min(cfg.track_k, len(P0w))
        idx, d2 = nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(p)), k)
        idx, dist = idx.numpy().astype(np.int64), np.sqrt(np.maximum(d2.numpy(), 0.0))
        near = dist <= cfg.track_radius
        has = near.any(1)
        if not has.any():
            return 0
        # paper eq. 5 weights over the attached tracks, times the tracker confidence ω
        wk = anchor_weights(np.where(near, dist, 1e3), cfg.anchor_alpha) * w[idx]  # 1e3 m: weight 0
        wk = np.where(near, wk, 0.0)
        s = wk.sum(1, keepdims=True)
        wk = np.where(s > 0, wk / np.where(s > 0, s, 1.0), 0.0)
        dP_k = (wk[..., None] * dP[idx]).sum(1)
        with torch.no_grad():
            d.translation = d.translation.detach() + self._tensor(dP_k)
        return int(has.sum())

    def _tracks(self, fr: _Frame, corr: Any, deform: bool, optimise_pose: bool
                ) -> tuple[int, tuple[torch.Tensor, torch.Tensor] | None]:
        """Lift the correspondences, run the track-anchored init; (anchors moved, L_trk's (uv_t, P_w^{t−1}))."""
        lifted = self._lift_tracks(corr, fr.depth, fr.mask, fr.T_w_c_init)
        n_track = 0
        if deform and self.cfg.deform_init == "tracks" and lifted is not None:
            n_track = self._track_init(lifted[0], lifted[1], lifted[3])
        track = None
        if optimise_pose and lifted is not None:
            track = (self._tensor(lifted[2]), self._tensor(lifted[0]))
        return n_track, track

    # ------------------------------------------------------------------ optimisation: one loss, two steps
    def _pose(self, delta_xi: torch.Tensor | None, T_c_w_init: torch.Tensor) -> torch.Tensor:
        """``T_c_w = exp(δξ^) T_c_w^init`` (paper eq. 3, δξ in its scaled parametrisation), in the graph."""
        if delta_xi is None:
            return T_c_w_init
        return se3_perturb_torch(delta_xi * self._xi_scale, T_c_w_init)

    @staticmethod
    def _adam(groups: list[dict]) -> torch.optim.Adam:
        """The scene optimiser: Adam, fused (one kernel over all the groups' elements: 10k Gaussians
        1.08 -> 0.54 ms a step, 60k 2.6-4.9 -> 0.93 ms on 2 cores; float32 within an ulp of the
        for-loop step)."""
        return torch.optim.Adam(groups, eps=1e-15, fused=True)

    def _loss(self, tg: _Targets, out: Any, T_c_w: torch.Tensor, *, delta_xi: torch.Tensor | None,
              track: tuple[torch.Tensor, torch.Tensor] | None, ref: _AnchorRef | None,
              silhouette: bool) -> dict[str, torch.Tensor]:
        """The weighted terms of paper §2.3 for one render ``out`` at ``T_c_w`` (their sum is the loss).

        Always L_photo and L_geo; with ``ref`` (the deformation is optimised and
        has ≥ 2 anchors) L_rigid, L_iso, L_rot relative to it; with ``delta_xi``
        L_trk (when there are tracks) and ‖δξ‖². ``silhouette`` (pose tracking)
        keeps L_photo and L_geo to the pixels the map covers (alpha > ``pose_alpha``),
        so a newly seen border cannot pull the pose.
        """
        cfg = self.cfg
        cmask, dmask = tg.color_mask, tg.depth_mask
        if silhouette:
            covered = out.alpha.detach() > cfg.pose_alpha
            cmask, dmask = cmask & covered, dmask & covered
        rgb = out.rgb
        if tg.exposure is not None:
            rgb = losses.apply_exposure(rgb, tg.exposure)
        parts = {
            "color": cfg.w_color * losses.masked_l1(rgb, tg.image, cmask),
            "depth": cfg.w_depth * losses.masked_l1(out.depth, tg.depth, dmask),
        }
        if tg.exposure is not None and tg.exposure.requires_grad:
            parts["exposure"] = cfg.w_exposure * (tg.exposure * tg.exposure).sum()
        if ref is not None and self.deformation.n_anchors >= 2:
            parts.update(self._deformation_terms(ref))
        if delta_xi is not None:
            xi = delta_xi * self._xi_scale
            if track is not None:
                parts["trk"] = cfg.w_trk * losses.track_loss(track[0], track[1], T_c_w, self._K_t)
            parts["pose_prior"] = cfg.w_pose_prior * losses.pose_prior(xi)
        return parts

    def _deformation_terms(self, ref: _AnchorRef) -> dict[str, torch.Tensor]:
        """w_rigid L_rigid, w_iso L_iso, w_rot L_rot between neighbouring anchors (paper §2.3, L_def).

        On the CPU one C++ pass each way (:func:`~t2m.mapping.rasterizer.cpu.deform_terms_cpu`, ≈ 60 torch
        ops before: ≈ 2 ms an iteration), else the torch functions of :mod:`t2m.mapping.losses`.
        """
        cfg, d = self.cfg, self.deformation
        if _cpu.fused_terms_ok(d.translation, d.dquat, ref.anchors, ref.p0, ref.R0, d.anc_w, d.anc_d0):
            rigid, iso, rot = _cpu.deform_terms_cpu(d.translation, d.dquat, ref.anchors, ref.p0, ref.R0,
                                                     d.anc_idx, d.anc_w, d.anc_d0).unbind()
            return {"rigid": cfg.w_rigid * rigid, "iso": cfg.w_iso * iso, "rot": cfg.w_rot * rot}
        p = d.anchor_positions()
        R = losses.anchor_rotation_matrices(d.anchor_quats())
        return {"rigid": cfg.w_rigid * losses.rigidity_loss(p, ref.p0, R, ref.R0, d.anc_idx, d.anc_w),
                "iso": cfg.w_iso * losses.isometry_loss(p, d.anc_idx, d.anc_w, d.anc_d0),
                "rot": cfg.w_rot * losses.rotation_loss(R, ref.R0, d.anc_idx, d.anc_w)}

    def _iterate(self, tg: _Targets, opt: torch.optim.Optimizer, iterations: int, *,
                 delta_xi: torch.Tensor | None, track: tuple[torch.Tensor, torch.Tensor] | None,
                 ref: _AnchorRef | None, mapping: bool, seeding: bool = False, coarse: int = 0
                 ) -> tuple[bool, dict[str, float], int]:
        """Up to ``iterations`` steps of ``opt`` on :meth:`_loss`; (finite, last terms, steps run).

        The first ``coarse`` steps compare a render at half size with the 2x2-averaged frame
        (:meth:`_coarse_plan`). Stops at a non-finite loss, and (``mapping``, not ``seeding``,
        ``converge_window`` > 0) when the scene's loss (:func:`_scene_loss`) fell by less than
        ``converge_rtol`` of itself over the last ``converge_window`` full-size steps (after at
        least two windows), and
        (``mapping``, a later frame, ``converge_floor`` > 0) after ``converge_min`` full-size
        steps once the photometric term is at most ``converge_floor`` × the first frame's
        final one. ``mapping``: the scene is optimised (visits counted, Gaussian gradients
        weighted by the freeze factor); otherwise pose tracking (silhouette masks).
        """
        cfg, g = self.cfg, self.gaussians
        freeze = None
        if mapping:
            freeze = 1.0 - torch.sigmoid(cfg.freeze_slope * (g.visits.to(self.dtype) - cfg.freeze_visits))
        terms: dict[str, float] = {}
        # the seeding frame runs all its iterations_first: its fit is the map's base and the floor's reference
        window = int(cfg.converge_window) if mapping and not seeding else 0
        floor = cfg.converge_floor * self._color_floor if (
            mapping and cfg.converge_floor > 0 and self._color_floor is not None) else None
        history: list[float] = []
        boost = [gr for gr in opt.param_groups if gr.get("boost")] if mapping and cfg.lr_boost > 1.0 else []
        top = 1.0
        coarse, start = self._coarse_plan(tg, delta_xi, iterations, coarse, seeding)
        level = _coarse_targets(tg, self._K_t) if coarse > 0 else tg
        for it in range(iterations):
            if it == coarse:
                level = tg
            opt.zero_grad(set_to_none=True)
            T_c_w = self._pose(delta_xi, tg.T_c_w_init)
            means, quats = self._deformed()
            out = self._render(T_c_w, means, quats, level.level, level.loss_pixels)
            parts = self._loss(level, out, T_c_w, delta_xi=delta_xi, track=track, ref=ref, silhouette=not mapping)
            loss = sum(parts.values())
            if not bool(torch.isfinite(loss)):
                log.warning("mapper: frame %d: non-finite loss (%s); the frame's optimisation stops and the "
                            "previous state is kept", tg.frame,
                            ", ".join(f"{k}={float(v.detach()):.3g}" for k, v in parts.items()))
                return False, {k: float(v.detach()) for k, v in parts.items()}, it + 1
            loss.backward()
            before = self._visit_weighting(freeze)
            if boost:
                if it == 0:
                    top = self._frame_boost(start if start is not None else parts, seeding)
                f = lr_boost_factor(it, iterations, top, cfg.lr_boost_span)
                for gr in boost:
                    gr["lr"] = gr["base_lr"] * f
            opt.step()
            if before:
                self._freeze_updates(freeze, before)
            with torch.no_grad():
                vis = out.radii > 0
                if mapping:
                    g.visits += vis.to(torch.int64)
                g.last_seen[vis] = tg.frame
            if tg.curve is not None:
                tg.curve.append(self._psnr_now(T_c_w.detach(), tg.image, tg.color_mask))
            terms = {k: float(v.detach()) for k, v in parts.items()}
            terms["total"] = float(loss.detach())
            if it >= coarse and self._converged_now(terms, history, window, floor, it + 1 - coarse):
                return True, terms, it + 1
        return True, terms, iterations

    def _converged_now(self, terms: dict[str, float], history: list[float], window: int, floor: float | None,
                       full_steps: int) -> bool:
        """The plateau rule (``window`` > 0) or the floor rule (``floor``), after ``full_steps`` full-size steps.

        The plateau rule watches the scene's loss (:func:`_scene_loss`: the total without the pose
        terms): L_trk is nearly constant over a frame's steps (the pose moves ≤ 0.025 mm a step) and,
        on real footage, 95–98 % of the total (hamlyn6: 2–7 px of residual tissue motion and track
        noise), so on the total the rule stopped every moving frame at its minimum while the
        photometric term still fell by 15 % per window (docs/mapper.md, "The plateau rule watches the scene").
        """
        if window and _converged(history, _scene_loss(terms), window, self.cfg.converge_rtol):
            return True
        return floor is not None and full_steps >= self.cfg.converge_min and terms["color"] <= floor

    def _coarse_plan(self, tg: _Targets, delta_xi: torch.Tensor | None, iterations: int, coarse: int,
                     seeding: bool) -> tuple[int, dict[str, torch.Tensor] | None]:
        """(coarse steps, a later frame's full-size terms before its first step or None) for one call.

        At most ``iterations - 1`` (the last step, whose terms are reported, is a full-size one), none
        when a side of the image is shorter than ``coarse_min_side``, and on a later frame none when its
        photometric term at the start is below ``coarse_ratio`` × the first frame's final one (nearly
        explained already).
        """
        small = min(self.width, self.height) < self.cfg.coarse_min_side
        coarse = 0 if small else min(int(coarse), iterations - 1)
        if coarse <= 0 or seeding:
            return max(coarse, 0), None
        start = self._full_size_terms(tg, self._pose(delta_xi, tg.T_c_w_init))
        return (coarse if self._start_ratio(start) >= self.cfg.coarse_ratio else 0), start

    def _full_size_terms(self, tg: _Targets, T_c_w: torch.Tensor) -> dict[str, torch.Tensor]:
        """The photometric and depth terms of the scene as it is, at full size (no gradient)."""
        with torch.no_grad():
            T_c_w = T_c_w.detach()
            return self._loss(tg, self._render(T_c_w, pixels=tg.loss_pixels), T_c_w, delta_xi=None, track=None,
                              ref=None, silhouette=False)

    def _frame_boost(self, parts: dict[str, torch.Tensor], seeding: bool) -> float:
        """The frame's starting multiplier of the scene rates (``mapping.lr_boost``).

        The seeding frame: ``lr_boost``. A later frame: (its photometric term before the first
        step / the first frame's final one) ** ``lr_boost_power``, within [1, ``lr_boost``]: a frame the
        map already explains about as well as the first (consecutive synthetic frames: ratio 1.1-1.6, so
        1.2-2.4x) keeps about its rates; one far from it (real footage 2 s apart: 3.5-10.6, so 12-16x)
        takes large steps.
        """
        cfg = self.cfg
        if seeding:
            return float(cfg.lr_boost)
        r = self._start_ratio(parts)
        return float(min(cfg.lr_boost, max(1.0, r) ** cfg.lr_boost_power))

    def _start_ratio(self, parts: dict[str, torch.Tensor]) -> float:
        """A frame's photometric term / the first frame's final one (1 without a floor or a photometric term)."""
        if not self._color_floor or "color" not in parts:
            return 1.0
        return float(parts["color"].detach()) / self._color_floor

    def _frozen_names(self) -> tuple[str, ...]:
        """The Gaussian parameters the visit weighting holds (``freeze_params``)."""
        return PARAM_NAMES if self.cfg.freeze_params == "all" else ("means",)

    def _freeze_gradients(self, freeze: torch.Tensor) -> None:
        """``freeze_on: gradient``: Gaussian gradients × the weight ``freeze`` (the predecessor's hooks).

        Adam normalises its step per element, so a weight constant over the frame's steps cancels: this
        holds a Gaussian only where float32 makes the weight exactly 0 (from ``freeze_visits`` + 166 visits
        on; docs/mapper.md, "Tracking through the map").
        """
        for name in self._frozen_names():
            gr = getattr(self.gaussians, name).grad
            if gr is not None:
                gr.mul_(freeze.view(-1, *([1] * (gr.ndim - 1))))

    def _visit_weighting(self, freeze: torch.Tensor | None) -> dict[str, torch.Tensor]:
        """Before an optimiser step: ``freeze_on: gradient`` weighs the gradients now (returns nothing);
        ``update`` returns copies of the weighted parameters for :meth:`_freeze_updates` after the step."""
        if freeze is None:
            return {}
        if self.cfg.freeze_on == "gradient":
            self._freeze_gradients(freeze)
            return {}
        return {name: getattr(self.gaussians, name).detach().clone() for name in self._frozen_names()}

    def _freeze_updates(self, freeze: torch.Tensor, before: dict[str, torch.Tensor]) -> None:
        """``freeze_on: update``: each Gaussian's optimiser step × its weight ``freeze`` (a weight, not a switch)."""
        with torch.no_grad():
            for name, old in before.items():
                p = getattr(self.gaussians, name)
                w = freeze.view(-1, *([1] * (p.ndim - 1)))
                p.copy_(old + w * (p - old))

    def _track_pose(self, tg: _Targets, delta_xi: torch.Tensor, track: tuple[torch.Tensor, torch.Tensor] | None,
                    steps: int | None = None) -> tuple[bool, dict[str, float], int]:
        """Pose tracking (as MonoGS's front-end tracking): ``steps`` (default ``pose_iterations``) Adam steps
        on δξ alone.

        The scene is fixed; L_photo + L_geo on the rendered silhouette, L_trk, ‖δξ‖².
        """
        opt = torch.optim.Adam([{"params": [delta_xi], "lr": 1.0, "name": "delta_xi"}], eps=1e-15)
        n = self.cfg.pose_iterations if steps is None else int(steps)
        return self._iterate(tg, opt, n, delta_xi=delta_xi, track=track, ref=None, mapping=False)

    def _map(self, tg: _Targets, iterations: int, *, deform: bool, delta_xi: torch.Tensor | None,
             track: tuple[torch.Tensor, torch.Tensor] | None, seeding: bool = False
             ) -> tuple[bool, dict[str, float], int]:
        """Mapping (as MonoGS's back-end mapping): up to ``iterations`` Adam steps on the Gaussians.

        With ``deform`` also on the anchors' state, regularised (L_def) against its
        state now; with ``delta_xi`` also on the pose, jointly, at ``lr_pose_joint``
        of the pose-tracking rate; with ``mapping.exposure`` (not on the first frame) also on the
        frame's exposure. Fresh Adam moments, eps 1e-15. Returns (finite, last terms, iterations run).
        """
        ref = self._anchor_reference() if deform else None
        # with exposure, a frame's colour change is the exposure's to explain: boosted colours would take it
        groups = self._scene_groups(boost_colour=tg.exposure is None) + (
            self._deformation_groups() if deform else [])
        if delta_xi is not None:
            groups.append({"params": [delta_xi], "lr": self.cfg.lr_pose_joint, "name": "delta_xi"})
        if tg.exposure is not None:
            tg.exposure = tg.exposure.detach().clone().requires_grad_(True)
            groups.append({"params": [tg.exposure], "lr": self.cfg.lr_exposure, "name": "exposure"})
        opt = self._adam(groups)
        if tg.curve is not None:  # the PSNR after the initialisation, before any step
            tg.curve.append(self._psnr_now(self._current_T_c_w_t(delta_xi, tg.T_c_w_init), tg.image, tg.color_mask))
        coarse = self.cfg.coarse_iterations_first if seeding else self.cfg.coarse_iterations
        ok, terms, n_it = self._iterate(tg, opt, iterations, delta_xi=delta_xi, track=track, ref=ref, mapping=True,
                                        seeding=seeding, coarse=coarse)
        if tg.exposure is not None:
            tg.exposure = tg.exposure.detach()
            if ok:
                self._exposure = tg.exposure.clone()
        g, d = self.gaussians, self.deformation
        for name in PARAM_NAMES:
            setattr(g, name, getattr(g, name).detach())
        d.translation, d.dquat = d.translation.detach(), d.dquat.detach()
        return ok, terms, n_it

    def _anchor_reference(self) -> _AnchorRef:
        """The anchors' deformed positions and rotations now (L_def's frame-start state)."""
        d = self.deformation
        with torch.no_grad():
            return _AnchorRef(p0=d.anchor_positions().detach().clone(),
                              R0=losses.anchor_rotation_matrices(d.anchor_quats()).detach().clone(),
                              anchors=d._t(d.anchors))

    def _scene_groups(self, boost_colour: bool = True) -> list[dict[str, Any]]:
        """Adam groups of the Gaussian parameters (made leaves that require grad), marked for ``lr_boost``
        (the colours only with ``boost_colour``)."""
        cfg, g = self.cfg, self.gaussians
        groups = []
        for name, lr in (("means", cfg.lr_means), ("quats", cfg.lr_quats), ("log_scales", cfg.lr_scales),
                         ("opacity_logits", cfg.lr_opacity), ("f_dc", cfg.lr_f_dc)):
            t = getattr(g, name).detach().requires_grad_(True)
            setattr(g, name, t)
            groups.append({"params": [t], "lr": lr, "base_lr": lr, "name": name,
                           "boost": boost_colour or name != "f_dc"})
        return groups

    def _deformation_groups(self) -> list[dict[str, Any]]:
        """Adam groups of the anchors' translations and Δq (made leaves that require grad)."""
        cfg, d = self.cfg, self.deformation
        d.translation = d.translation.detach().requires_grad_(True)
        d.dquat = d.dquat.detach().requires_grad_(True)
        return [{"params": [d.translation], "lr": cfg.lr_translation, "name": "translation"},
                {"params": [d.dquat], "lr": cfg.lr_dquat, "name": "dquat"}]

    def _current_T_c_w_t(self, delta_xi: torch.Tensor | None, T_c_w_init: torch.Tensor) -> torch.Tensor:
        if delta_xi is None:
            return T_c_w_init
        with torch.no_grad():
            return se3_perturb_torch(delta_xi.detach() * self._xi_scale, T_c_w_init)

    def _current_T_c_w(self, delta_xi: torch.Tensor | None, T_c_w_init: np.ndarray) -> np.ndarray:
        """float64 ``exp(δξ^) T_c_w_init`` (δξ in its scaled parametrisation)."""
        if delta_xi is None:
            return T_c_w_init
        return se3_exp(delta_xi.detach().cpu().double().numpy() * self._xi_scale_np) @ T_c_w_init

    def _psnr_now(self, T_c_w: torch.Tensor, image_t: torch.Tensor, mask_t: torch.Tensor) -> float:
        with torch.no_grad():
            out = self._render(T_c_w)
            return losses.psnr(out.rgb, image_t, mask_t)

    # ------------------------------------------------------------------ the frame
    def process(self, frame_index: int, image: Any, depth: Any, mask: Any, T_w_c_init: Any, gate_open: bool,
                correspondences: Any = None) -> MapResult:
        """Map one frame (see the module docstring).

        Args:
            frame_index: index of the frame (recorded in ``last_seen``; any int).
            image: (H, W, 3) float RGB in [0, 1], rectified left view.
            depth: (H, W) float metres, 0 (or NaN) = invalid.
            mask: (H, W) bool, True = tissue; None = all tissue.
            T_w_c_init: (4, 4) camera-to-world initial pose of the rectified left camera.
            gate_open: g_t of the motion gate (True = the camera moved).
            correspondences: tracked pairs against the previous processed frame: a
                :class:`~t2m.frontend.tracking.Correspondences`, or a tuple
                ``(prev (M, 2), cur (M, 2), confidence (M,) or None)``; None = no tracks.

        Returns:
            a :class:`MapResult`.
        """
        t_start = time.perf_counter()
        image, depth, mask, T_init = self._check_frame(image, depth, mask, T_w_c_init)
        photo = mask
        if self.cfg.specular:
            photo = mask & ~specular_mask(image, self.cfg.specular_value, self.cfg.specular_saturation)
        fr = _Frame(int(frame_index), image, depth, mask, photo & (depth > 0), photo, T_init, t_start)
        n_valid = int(fr.valid.sum())
        if n_valid < self.cfg.min_valid_pixels:
            log.warning("mapper: frame %d: %d tissue pixels with valid depth (< %d): nothing added, the scene "
                        "and the pose are left as they are", fr.index, n_valid, self.cfg.min_valid_pixels)
            return self._end_frame(fr, MapStatus.SKIPPED, T_init.copy())
        tg = self._targets(fr)
        snap = self._snapshot()
        if len(self.gaussians) == 0:
            return self._seed_frame(fr, tg, snap)
        return self._map_frame(fr, tg, snap, gate_open, correspondences)

    def _targets(self, fr: _Frame) -> _Targets:
        T_c_w_init_np = se3_inverse(fr.T_w_c_init)
        return _Targets(frame=fr.index, image=self._tensor(fr.image), depth=self._tensor(fr.depth),
                        color_mask=self._tensor(fr.photo, torch.bool), depth_mask=self._tensor(fr.valid, torch.bool),
                        T_c_w_init_np=T_c_w_init_np, T_c_w_init=self._tensor(T_c_w_init_np),
                        curve=[] if self.record_curve else None,
                        exposure=self._exposure if self.cfg.exposure and len(self.gaussians) else None)

    def _seed_depth(self, fr: _Frame) -> tuple[np.ndarray, np.ndarray]:
        """(depth, select) for seeding: with ``seed_fill_px`` > 0, tissue pixels without depth (SGBM holes)
        take the depth of the nearest valid pixel within that many px, so the map has no speckle holes
        (the depth loss still uses measured depth only)."""
        if self.cfg.seed_fill_px <= 0 or fr.valid.all() or not fr.valid.any():
            return fr.depth, fr.valid
        from scipy.ndimage import distance_transform_edt

        dist, (ri, ci) = distance_transform_edt(~fr.valid, return_indices=True)
        # specular highlights too; never the black border a rectification leaves (nothing to see there)
        fill = fr.mask & ~fr.valid & (dist <= self.cfg.seed_fill_px) & (fr.image.max(axis=2) > _BLACK)
        depth = np.where(fill, fr.depth[ri, ci], fr.depth).astype(np.float32)
        return depth, fr.valid | fill

    def _seed_frame(self, fr: _Frame, tg: _Targets, snap: dict[str, Any]) -> MapResult:
        """The first frame: seed the Gaussians and the anchors, map ``iterations_first`` steps."""
        cfg = self.cfg
        depth, select = self._seed_depth(fr)
        params = self.gaussians.candidates_from_rgbd(fr.image, depth, select, self.K, fr.T_w_c_init,
                                                     cfg.seed_stride, opacity=cfg.init_opacity,
                                                     scale_factor=cfg.scale_factor)
        n_added = self._add(params, fr.index)
        self._color_floor = None  # a seeding frame runs its iterations_first and sets the floor anew
        ok, terms, n_it = self._map(tg, cfg.iterations_first, deform=False, delta_xi=None, track=None, seeding=True)
        if not ok:
            self._restore(snap)
            # A failed seeding keeps the previous-frame record as it was (the next frame seeds again).
            return self._end_frame(fr, MapStatus.NAN, fr.T_w_c_init.copy(), record_prev=False, losses=terms)
        n_pruned = self._prune()
        self._color_floor = float(terms["color"]) if "color" in terms else None  # none after 0 iterations
        return self._end_frame(fr, MapStatus.FIRST, fr.T_w_c_init.copy(), **self._final_render(tg, tg.T_c_w_init),
                               n_added=n_added, n_pruned=n_pruned, iterations=n_it,
                               losses=terms, psnr_curve=tg.curve or [])

    def _map_frame(self, fr: _Frame, tg: _Targets, snap: dict[str, Any], gate_open: bool,
                   correspondences: Any) -> MapResult:
        """A later frame: track init, pose tracking (gate open), growth, mapping, pruning."""
        cfg = self.cfg
        deform = not cfg.no_deformation and self.deformation.n_anchors > 0
        optimise_pose = (not cfg.no_pose_opt) and (bool(gate_open) or cfg.no_gating)
        n_track, track = self._tracks(fr, correspondences, deform, optimise_pose)
        delta_xi = torch.zeros(6, dtype=self.dtype, device=self.device, requires_grad=True) if optimise_pose else None
        iters = 0
        terms: dict[str, float] = {}
        ok = True
        if optimise_pose and cfg.pose_iterations > 0:
            ok, terms, n_it = self._track_pose(tg, delta_xi, track)
            iters += n_it
        self._n_replaced = 0
        if ok:
            n_added = self._grow(fr, tg, delta_xi)
            # The mapping step takes the regularisers' frame-start state after the additions (new anchors
            # start at their interpolated state; pose tracking does not move anchors), so new anchors are in it.
            deform = not cfg.no_deformation and self.deformation.n_anchors > 0
            ok, terms, n_it = self._map(tg, cfg.iterations, deform=deform, delta_xi=delta_xi, track=track)
            iters += n_it
        if not ok:
            self._restore(snap)
            return self._end_frame(fr, MapStatus.NAN, fr.T_w_c_init.copy(), losses=terms, iterations=iters,
                                   n_track_anchors=n_track)
        n_pruned = self._prune() + self._n_replaced
        if optimise_pose:
            T_c_w_np = self._current_T_c_w(delta_xi, tg.T_c_w_init_np)
            T_w_c = se3_inverse(T_c_w_np)
        else:
            T_c_w_np, T_w_c = tg.T_c_w_init_np, fr.T_w_c_init.copy()  # gate closed: the pose is not touched
        return self._end_frame(fr, MapStatus.MAPPED, T_w_c, **self._final_render(tg, self._tensor(T_c_w_np)),
                               n_added=n_added, n_pruned=n_pruned, iterations=iters, pose_optimised=optimise_pose,
                               losses=terms, n_track_anchors=n_track, psnr_curve=tg.curve or [])

    def _final_render(self, tg: _Targets, T_c_w: torch.Tensor) -> dict[str, Any]:
        """``psnr`` on tissue and the ``render`` (H, W, 3) float32 at the frame's final pose."""
        with torch.no_grad():
            out = self._render(T_c_w)
            p = losses.psnr(out.rgb, tg.image, tg.color_mask)
            rgb = out.rgb.detach().cpu().numpy().astype(np.float32)
            depth = out.depth.detach().cpu().numpy().astype(np.float32)
        return {"psnr": p, "render": rgb, "render_depth": depth}

    def _end_frame(self, fr: _Frame, status: str, T_w_c: np.ndarray, *, record_prev: bool = True,
                   **kw: Any) -> MapResult:
        """Every frame ends here: it becomes the previous frame (for the next one's tracks), is counted, reported.

        Args:
            fr: the frame.
            status: one of :data:`STATUSES`.
            T_w_c: (4, 4) the frame's pose (refined, or ``T_w_c_init``); the record keeps a copy.
            record_prev: False keeps the previous-frame record as it was.
            **kw: further :class:`MapResult` fields (psnr nan, counts 0, no losses by default).
        """
        if record_prev:
            self._prev = PrevFrame(depth=fr.depth, mask=fr.mask, T_w_c=T_w_c.copy())
        if self.history is not None:
            self.history.record(fr.index, self.deformation)
        self.n_frames += 1
        kw.setdefault("psnr", float("nan"))
        for key, val in (("n_added", 0), ("n_pruned", 0), ("iterations", 0), ("pose_optimised", False),
                         ("losses", {})):
            kw.setdefault(key, val)
        return MapResult(frame=fr.index, T_w_c=T_w_c, n_gaussians=len(self.gaussians),
                         n_anchors=self.deformation.n_anchors, seconds=time.perf_counter() - fr.t_start,
                         status=status, **kw)


def lr_boost_factor(it: int, cap: int, boost: float, span: float) -> float:
    """The scene rates' multiplier at step ``it`` of a frame capped at ``cap`` steps (``mapping.lr_boost``).

    ``boost`` at the first step, falling geometrically to 1 at ``span`` x ``cap`` steps (so at the cap it is
    ``boost ** (1 - 1 / span)``); 1 from there on, and always 1 for ``boost`` <= 1.
    """
    if boost <= 1.0:
        return 1.0
    return float(boost) ** max(0.0, 1.0 - it / max(1.0, span * cap))


# Terms of the loss on the pose alone (they do not measure the frame's fit of the map).
POSE_TERMS = ("trk", "pose_prior")


def _scene_loss(terms: dict[str, float]) -> float:
    """The weighted sum of a frame's loss terms, ``total`` and :data:`POSE_TERMS` left out."""
    return float(sum(v for k, v in terms.items() if k != "total" and k not in POSE_TERMS))


def _converged(history: list[float], loss: float, window: int, rtol: float) -> bool:
    """Append ``loss``; True when, after two windows, it fell by less than ``rtol`` of the loss a window ago."""
    history.append(loss)
    if len(history) < 2 * window:
        return False
    before = history[-1 - window]
    return before - loss < rtol * abs(before)


def _unpack_correspondences(corr: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(prev (M, 2), cur (M, 2), confidence (M,) or None) from a Correspondences or a tuple."""
    if hasattr(corr, "prev") and hasattr(corr, "cur"):
        prev, cur, conf = corr.prev, corr.cur, getattr(corr, "confidence", None)
    elif isinstance(corr, (tuple, list)) and len(corr) in (2, 3):
        prev, cur = corr[0], corr[1]
        conf = corr[2] if len(corr) == 3 else None
    else:
        raise InputError("Mapper.process: correspondences must be a Correspondences or a tuple "
                         "(prev (M, 2), cur (M, 2)[, confidence (M,)])")
    prev = np.asarray(prev, np.float64).reshape(-1, 2)
    cur = np.asarray(cur, np.float64).reshape(-1, 2)
    if prev.shape != cur.shape:
        raise InputError(f"Mapper.process: correspondences prev {prev.shape} and cur {cur.shape} differ")
    if conf is not None:
        conf = np.asarray(conf, np.float64).reshape(-1)
        if conf.shape[0] != prev.shape[0]:
            raise InputError(f"Mapper.process: {conf.shape[0]} confidences for {prev.shape[0]} correspondences")
    fin = np.isfinite(prev).all(1) & np.isfinite(cur).all(1)
    if not fin.all():
        prev, cur = prev[fin], cur[fin]
        conf = None if conf is None else conf[fin]
    return prev, cur, conf
