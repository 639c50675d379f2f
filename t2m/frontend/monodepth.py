"""Monocular depth for the front end: per-frame affine alignment of an external model's maps.

A monocular network gives, per frame, a map ``r`` that is the depth ``z`` only up to an
unknown affine map that changes from frame to frame (``depth_kind``):

* ``metric``: ``z = c · r`` (``c`` = ``monocular.depth_scale``, 1 by default: metres);
* ``relative``: ``z = s_t r + b_t``;
* ``inverse-relative``: ``1 / z = s_t r + b_t`` (Depth Anything V2's relative output is of this kind).

The first frame fixes the scale (``s_0`` from ``--depth-scale``, else chosen so that its median
depth is ``monocular.first_median_depth``; ``b_0 = 0``: the map's zero is the camera, or infinity
for inverse maps). Every later frame is aligned to it through the tracked points
(:class:`MonoDepthAligner`): each live track carries a 3D anchor in the world, lifted with an
earlier frame's aligned depth and pose; PnP of the anchors against the track's pixels in the
current frame gives the current camera, hence each anchor's depth ``z_k`` in it, and ``(s_t, b_t)``
is fitted robustly (2-point RANSAC, then least squares and Huber IRLS on the inliers) to the pairs
``(r(q_k), z_k)`` with the relative residual ``z_fit / z_k − 1`` (``z_k / z_fit − 1`` for inverse
maps). The aligned depth then runs through the stereo front end unchanged
(:class:`MonocularOdometry`: lifted tracks, the gate, the robust alignment, the pose graph).

The reconstruction is metric only as far as ``s_0`` is: an automatic scale leaves a global
scale unobservable, which is why a monocular run's ATE is also reported after a Sim(3)
alignment (``t2m eval``). Arrays in, arrays out: the maps are read by :mod:`t2m.io.depth`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from t2m.checks import as_mask
from t2m.config import Config, MonocularConfig
from t2m.errors import InputError
from t2m.frontend.odometry import FrameResult, StereoOdometry, lift_pixels
from t2m.geometry.se3 import se3_inverse

__all__ = ["DepthFit", "affine_to_depth", "first_frame_fit", "fit_affine", "anchor_depths", "MonoDepthAligner",
           "MonoDepthMaps", "MonocularOdometry", "FIT_STATUSES", "fit_summary"]

log = logging.getLogger(__name__)

#: What :class:`DepthFit.status` can say.
FIT_STATUSES = ("first", "metric", "fitted", "scale_only", "kept", "given")
#: Huber IRLS rounds after the RANSAC of :func:`fit_affine`.
IRLS_ROUNDS = 5


@dataclass
class DepthFit:
    """The affine map that turned a frame's raw map into depth.

    Attributes:
        frame: frame index.
        scale, shift: ``s_t``, ``b_t`` (``z = s r + b``; inverse maps ``1 / z = s r + b``; metric ``z = s r``).
        status: one of :data:`FIT_STATUSES` (``kept``: too few anchors, the previous frame's fit reused;
            ``given``: depth given already aligned, a resumed run's saved map).
        n_points: anchored tracks with a map value; n_inliers: those the fit kept.
        residual: median |relative depth residual| of the inliers.
    """

    frame: int
    scale: float
    shift: float
    status: str
    n_points: int = 0
    n_inliers: int = 0
    residual: float = float("nan")

    def row(self) -> dict[str, Any]:
        return asdict(self)


def affine_to_depth(r: np.ndarray, scale: float, shift: float, kind: str) -> np.ndarray:
    """(H, W) float32 depth, metres, of a raw map ``r`` (0 = invalid) under the affine map of ``kind``.

    Pixels with ``r <= 0`` or a non-positive result are 0.
    """
    r = np.asarray(r, np.float32)
    valid = r > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == "inverse-relative":
            w = np.float32(scale) * r + np.float32(shift)
            z = np.where(valid & (w > 0), np.float32(1.0) / np.where(w > 0, w, np.float32(1.0)), np.float32(0.0))
        elif kind in ("relative", "metric"):
            z = np.float32(scale) * r + np.float32(shift if kind == "relative" else 0.0)
            z = np.where(valid & (z > 0), z, np.float32(0.0))
        else:
            raise InputError(f"affine_to_depth: unknown depth kind {kind!r}")
    return np.ascontiguousarray(z, dtype=np.float32)


def first_frame_fit(r: np.ndarray, kind: str, depth_scale: float, median_depth: float, frame: int = 0) -> DepthFit:
    """The first frame's map: ``s_0`` from ``depth_scale`` (> 0), else median depth ``median_depth``; ``b_0 = 0``.

    ``depth_scale`` is metres per map unit (relative, metric) or metres times map units
    (inverse-relative: ``z = depth_scale / r``).
    """
    pos = np.asarray(r)[np.asarray(r) > 0]
    if kind == "metric":
        return DepthFit(frame, float(depth_scale) if depth_scale > 0 else 1.0, 0.0, "metric")
    if depth_scale > 0:
        s = 1.0 / depth_scale if kind == "inverse-relative" else float(depth_scale)
    else:
        med = float(np.median(pos)) if pos.size else 1.0
        s = 1.0 / (median_depth * med) if kind == "inverse-relative" else median_depth / med
    return DepthFit(frame, s, 0.0, "first", n_points=int(pos.size))


def _design(r: np.ndarray, z: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """(g, h) with ``g s + h b - 1`` the relative residual of the affine map at (r, z)."""
    if kind == "inverse-relative":
        return r * z, z  # z (s r + b) - 1 = z / z_fit - 1
    return r / z, 1.0 / z  # (s r + b) / z - 1 = z_fit / z - 1


def fit_affine(r: np.ndarray, z: np.ndarray, kind: str, threshold: float, iterations: int,
               rng: np.random.Generator, min_spread: float = 0.0, shift_prev: float = 0.0
               ) -> tuple[float, float, np.ndarray, str]:
    """Robust ``(s, b)`` with the map ``r`` ↦ ``z`` of ``kind`` (relative residuals, see the module docstring).

    Args:
        r: (M,) map values at the anchored tracks (> 0).
        z: (M,) the anchors' depths in the current camera, m (> 0).
        kind: ``relative`` or ``inverse-relative``.
        threshold: RANSAC inlier bound on |relative residual|.
        iterations: 2-point samples.
        rng: the sampler's generator.
        min_spread: std(r) / mean(r) below this: ``b`` is held at ``shift_prev`` and only ``s`` fitted
            (a near-constant map cannot separate scale and shift).

    Returns:
        ``(s, b, inliers (M,) bool, status)``: status ``fitted`` or ``scale_only``.

    Raises:
        InputError: fewer than 2 pairs, or non-finite / non-positive values.
    """
    r, z = np.asarray(r, np.float64).reshape(-1), np.asarray(z, np.float64).reshape(-1)
    if r.shape != z.shape or len(r) < 2 or not (np.isfinite(r).all() and np.isfinite(z).all()):
        raise InputError(f"fit_affine: need >= 2 finite pairs of the same length, got {r.shape} and {z.shape}")
    if (r <= 0).any() or (z <= 0).any():
        raise InputError("fit_affine: map values and depths must be positive")
    g, h = _design(r, z, kind)
    if float(np.std(r) / np.mean(r)) < min_spread:
        s = float(np.median((1.0 - h * shift_prev) / g))
        inl = np.abs(g * s + h * shift_prev - 1.0) < threshold
        if inl.sum() >= 2:
            s = float(np.median((1.0 - h[inl] * shift_prev) / g[inl]))
        return s, float(shift_prev), inl, "scale_only"
    m = len(r)
    idx = rng.integers(0, m, size=(int(iterations), 2))
    g1, g2, h1, h2 = g[idx[:, 0]], g[idx[:, 1]], h[idx[:, 0]], h[idx[:, 1]]
    det = g1 * h2 - g2 * h1
    ok = np.abs(det) > 1e-12 * (np.abs(g1 * h2) + np.abs(g2 * h1) + 1e-300)
    best = np.ones(m, bool)
    if ok.any():
        s_c = (h2[ok] - h1[ok]) / det[ok]  # 2x2 solve of [g h][s b]^T = 1
        b_c = (g1[ok] - g2[ok]) / det[ok]
        counts = (np.abs(g[None, :] * s_c[:, None] + h[None, :] * b_c[:, None] - 1.0) < threshold).sum(axis=1)
        k = int(np.argmax(counts))  # the first best sample: deterministic for a seeded rng
        best = np.abs(g * s_c[k] + h * b_c[k] - 1.0) < threshold
        if best.sum() < 2:
            best = np.ones(m, bool)
    A = np.stack([g, h], axis=1)
    w = best.astype(np.float64)
    sol = np.zeros(2)
    for _ in range(IRLS_ROUNDS):  # least squares on the inliers, then Huber weights (k = threshold / 2)
        sw = np.sqrt(w)
        sol = np.linalg.lstsq(A * sw[:, None], sw, rcond=None)[0]
        e = np.abs(A @ sol - 1.0)
        k_h = 0.5 * threshold
        w = best * np.where(e <= k_h, 1.0, k_h / np.maximum(e, 1e-300))
    inliers = np.abs(A @ sol - 1.0) < threshold
    return float(sol[0]), float(sol[1]), inliers, "fitted"


def anchor_depths(X_w: np.ndarray, uv: np.ndarray, K: np.ndarray, T_w_c_guess: np.ndarray, reproj_px: float
                  ) -> tuple[np.ndarray, np.ndarray, bool]:
    """The anchors' depths in the current camera, by PnP of world anchors against their current pixels.

    Args:
        X_w: (M, 3) anchors, world, m. uv: (M, 2) their tracked pixels in the current frame.
        K: (3, 3) intrinsics. T_w_c_guess: (4, 4) the previous frame's pose (PnP's start).
        reproj_px: PnP RANSAC inlier bound, px.

    Returns:
        ``(z (M,) float64 m, NaN for PnP outliers and points behind the camera; T_w_c (4, 4); pnp_ok)``.
        Without a PnP solution (too few points, degenerate) the guess is kept (``pnp_ok`` False).
    """
    X_w = np.asarray(X_w, np.float64).reshape(-1, 3)
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    T_c_w = se3_inverse(np.asarray(T_w_c_guess, np.float64))
    ok, inl = False, np.ones(len(X_w), bool)
    if len(X_w) >= 6:
        rvec0, _ = cv2.Rodrigues(T_c_w[:3, :3])
        tvec0 = T_c_w[:3, 3].reshape(3, 1).copy()
        try:
            ok, rvec, tvec, idx = cv2.solvePnPRansac(
                X_w.reshape(-1, 1, 3), uv.reshape(-1, 1, 2), np.asarray(K, np.float64), None, rvec0.copy(),
                tvec0.copy(), useExtrinsicGuess=True, iterationsCount=100, reprojectionError=float(reproj_px),
                confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
        except cv2.error:
            ok = False
        if ok and idx is not None and len(idx) >= 6:
            inl = np.zeros(len(X_w), bool)
            inl[idx.reshape(-1)] = True
            rvec, tvec = cv2.solvePnPRefineLM(X_w[inl].reshape(-1, 1, 3), uv[inl].reshape(-1, 1, 2),
                                              np.asarray(K, np.float64), None, rvec, tvec)
            R, _ = cv2.Rodrigues(rvec)
            T_c_w = np.eye(4)
            T_c_w[:3, :3], T_c_w[:3, 3] = R, tvec.reshape(3)
        else:
            ok, inl = False, np.ones(len(X_w), bool)
    z = (X_w @ T_c_w[:3, :3].T + T_c_w[:3, 3])[:, 2]
    z = np.where(inl & (z > 0), z, np.nan)
    return z, se3_inverse(T_c_w), bool(ok)


class MonoDepthAligner:
    """Per-frame affine alignment of raw maps against 3D anchors of the tracks (the module docstring).

    Args:
        kind: ``metric``, ``relative`` or ``inverse-relative``.
        K: (3, 3) intrinsics of the (undistorted) camera.
        config: the ``monocular`` section.
        lift: the ``align`` section (depth limits of the lifted anchors).
    """

    def __init__(self, kind: str, K: np.ndarray, config: MonocularConfig, lift: Any):
        if kind not in ("metric", "relative", "inverse-relative"):
            raise InputError(f"MonoDepthAligner: unknown depth kind {kind!r}")
        self.kind, self.K, self.cfg, self.lift = kind, np.asarray(K, np.float64), config, lift
        self.anchors: dict[int, tuple[np.ndarray, int]] = {}  # track id -> (X_w (3,), frame anchored)
        self.fits: list[DepthFit] = []

    @property
    def previous(self) -> DepthFit | None:
        return self.fits[-1] if self.fits else None

    def align(self, index: int, raw: np.ndarray, track_id: np.ndarray, uv: np.ndarray,
              T_w_c_guess: np.ndarray | None) -> tuple[np.ndarray, DepthFit]:
        """Depth (H, W) float32 m of frame ``index``'s raw map, and its :class:`DepthFit`.

        Args:
            raw: (H, W) float32 raw map (0 = invalid), undistorted and masked.
            track_id, uv: the frame's tracked correspondences (ids, current pixels).
            T_w_c_guess: the previous frame's pose (None at the first frame).
        """
        c = self.cfg
        prev = self.previous
        if prev is None or self.kind == "metric":
            fit = first_frame_fit(raw, self.kind, c.depth_scale, c.first_median_depth, index)
        else:
            fit = self._fit(index, raw, np.asarray(track_id), np.asarray(uv, np.float64), T_w_c_guess, prev)
        self.fits.append(fit)
        return affine_to_depth(raw, fit.scale, fit.shift, self.kind), fit

    def _fit(self, index: int, raw: np.ndarray, ids: np.ndarray, uv: np.ndarray, T_w_c_guess: np.ndarray,
             prev: DepthFit) -> DepthFit:
        c = self.cfg
        have = np.array([int(i) in self.anchors for i in ids], bool)
        H, W = raw.shape
        px = np.rint(uv).astype(np.int64)
        inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
        sel = np.flatnonzero(have & inside)
        r = raw[px[sel, 1], px[sel, 0]].astype(np.float64) if len(sel) else np.zeros(0)
        sel, r = sel[r > 0], r[r > 0]
        kept = DepthFit(index, prev.scale, prev.shift, "kept", n_points=len(sel))
        if len(sel) < c.min_points:
            log.debug("frame %d: %d anchored tracks (< monocular.min_points %d): previous depth fit kept",
                      index, len(sel), c.min_points)
            return kept
        X_w = np.stack([self.anchors[int(ids[k])][0] for k in sel])
        z, _, _ = anchor_depths(X_w, uv[sel], self.K, T_w_c_guess, c.pnp_reproj_px)
        good = np.isfinite(z)
        if good.sum() < c.min_points:
            return kept
        rng = np.random.default_rng([int(c.seed), int(index)])  # per frame: a resumed run samples the same
        s, b, inl, status = fit_affine(r[good], z[good], self.kind, c.fit_threshold, c.fit_iterations, rng,
                                       c.min_spread, prev.shift)
        if not s > 0:
            # the map decreases where the anchors are farther, unlike the frames before (a map of the wrong
            # kind on every frame is consistent with itself and cannot be told from this fit)
            log.warning("frame %d: depth fit gave scale %.4g <= 0 (the map's kind changed?); previous fit kept",
                        index, s)
            return kept
        g, h = _design(r[good], z[good], self.kind)
        res = np.abs(g * s + h * b - 1.0)[inl]
        return DepthFit(index, s, b, status, n_points=int(good.sum()), n_inliers=int(inl.sum()),
                        residual=float(np.median(res)) if res.size else float("nan"))

    def update_anchors(self, index: int, track_id: np.ndarray, uv: np.ndarray, depth: np.ndarray,
                       T_w_c: np.ndarray) -> None:
        """Anchor the live tracks of frame ``index`` (lifted with its aligned ``depth`` at pose ``T_w_c``).

        A track keeps its anchor for ``anchor_max_age`` frames plus a stagger (its id modulo that age,
        so that not every anchor is renewed on the same frame); tracks no longer live are dropped.
        """
        if self.kind == "metric":
            return
        ids = [int(i) for i in np.asarray(track_id).reshape(-1)]
        P = lift_pixels(np.asarray(uv, np.float64).reshape(-1, 2), depth, self.K, self.lift)
        T = np.asarray(T_w_c, np.float64)
        age = int(self.cfg.anchor_max_age)
        live = {}
        for k, i in enumerate(ids):
            old = self.anchors.get(i)
            if old is not None and index - old[1] < age + (i % age):
                live[i] = old
            elif np.isfinite(P[k]).all():
                live[i] = (T[:3, :3] @ P[k] + T[:3, 3], index)
            elif old is not None:
                live[i] = old
        self.anchors = live


class MonoDepthMaps:
    """The raw maps of a monocular run at the processed frames: read, undistorted, masked.

    Args:
        maps: a reader with ``read(index)`` and ``path(index)`` (:class:`t2m.io.depth.DepthFolder`
            with a ``kind``), maps of the raw frames at the native or the processed size.
        rectifier: the :class:`~t2m.frontend.mono.MonoRectifier` (size, undistortion).
        kind: the maps' ``depth_kind``.
        depth_range: (min, max) metres applied to metric maps (the ``depth`` section's range), or None.
        metric_scale: metres per unit of a metric map (``monocular.depth_scale``, 1 when unset).
    """

    def __init__(self, maps: Any, rectifier: Any, kind: str, depth_range: tuple[float, float] | None = None,
                 metric_scale: float = 1.0):
        self.maps, self.rectifier, self.kind, self.depth_range = maps, rectifier, kind, depth_range
        self.metric_scale = float(metric_scale)

    def load(self, index: int, mask: np.ndarray | None = None) -> np.ndarray:
        """Frame ``index``'s raw map (H, W) float32 at the processed size, undistorted, 0 off the tissue mask.

        Raises:
            InputError naming the file: a map of neither the frames' native nor the processed size.
        """
        r = self.maps.read(index)
        rect = self.rectifier
        if (r.shape[1], r.shape[0]) not in (rect.size, rect.input_size):
            raise InputError(f"{self.maps.path(index)}: depth map is {r.shape[1]}x{r.shape[0]} but the frames are "
                             f"{rect.input_size[0]}x{rect.input_size[1]}"
                             + (f" (processed at {rect.size[0]}x{rect.size[1]})" if rect.size != rect.input_size
                                else ""))
        r = rect.rectify_depth(r)
        m = as_mask(mask, "mask", "MonoDepthMaps.load", r.shape, cast=True)
        if m is not None:
            r = np.where(m, r, np.float32(0.0))
        if self.depth_range is not None:
            z = r * np.float32(self.metric_scale)
            r = np.where((z >= self.depth_range[0]) & (z <= self.depth_range[1]), r, np.float32(0.0))
        return np.ascontiguousarray(r, dtype=np.float32)


class _Replay:
    """The odometry's tracker for one ``step``: hands back correspondences already tracked."""

    def __init__(self, inner: Any, corr: Any):
        self._inner, self._corr = inner, corr

    def step(self, index: int, image: Any, mask: Any = None) -> Any:
        return self._corr

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class MonocularOdometry(StereoOdometry):
    """:class:`~t2m.frontend.odometry.StereoOdometry` on aligned monocular depth.

    Per frame: the tracker runs first; :class:`MonoDepthAligner` turns the raw map into depth with
    the tracks and their anchors; then the stereo front end runs on that depth unchanged (with the
    tracks already computed); finally the live tracks are anchored with the new depth and pose.

    Args:
        K, config, tracker, use_gate, T_w_c0: as :class:`~t2m.frontend.odometry.StereoOdometry`.
        kind: the maps' ``depth_kind`` (default ``config.monocular.depth_kind``).

    Attributes:
        aligner: the :class:`MonoDepthAligner` (``aligner.fits``: one :class:`DepthFit` per frame).
        last_depth: the aligned depth of the last frame.
    """

    def __init__(self, K: Any, config: Config | None = None, tracker: Any = None, use_gate: bool | None = None,
                 T_w_c0: Any = None, kind: str | None = None):
        super().__init__(K, config, tracker=tracker, use_gate=use_gate, T_w_c0=T_w_c0)
        mc = self.cfg.monocular
        self.aligner = MonoDepthAligner(kind or mc.depth_kind, self.K, mc, self.cfg.align)
        self.last_depth: np.ndarray | None = None

    def step(self, index: int, image: np.ndarray, depth: np.ndarray, mask: np.ndarray | None = None,
             prior_T_w_c: np.ndarray | None = None, aligned: bool = False) -> FrameResult:
        """Process frame ``index``: ``depth`` is its raw map (``aligned``: depth in metres already, e.g. resumed)."""
        raw = np.asarray(depth, np.float32)
        if raw.ndim != 2 or raw.shape != np.asarray(image).shape[:2]:
            raise InputError(f"MonocularOdometry.step: depth must be (H, W) like the image, got {raw.shape}")
        inner = self.tracker
        t0 = time.perf_counter()
        corr = inner.step(index, image, mask)
        t1 = time.perf_counter()
        guess = self.graph.estimate(self._prev_index) if self._prev_index is not None else None
        if aligned:
            z = raw
            prev = self.aligner.previous  # a resumed run replaces these with the recorded fits (restore_fits)
            self.aligner.fits.append(DepthFit(index, prev.scale if prev else 1.0, prev.shift if prev else 0.0,
                                              "given"))
        else:
            z, _ = self.aligner.align(index, raw, corr.track_id, corr.cur, guess)
        t2 = time.perf_counter()
        self.tracker = _Replay(inner, corr)
        try:
            result = super().step(index, image, z, mask, prior_T_w_c)
        finally:
            self.tracker = inner
        ids, uv, _ = inner.live()
        self.aligner.update_anchors(index, ids, uv, z, result.T_w_c)
        result.seconds["track"] = t1 - t0
        result.seconds["depth_align"] = t2 - t1
        self.last_depth = z
        return result

    @property
    def fits(self) -> list[DepthFit]:
        return self.aligner.fits

    def restore_fits(self, rows: list[dict[str, Any]]) -> int:
        """Replace the ``given`` fits of replayed frames by the recorded ones (``WS/depth_fits.csv`` rows).

        A resumed run replays its front end from the saved, already aligned depth; the fits it recorded
        say how each frame was aligned and give the next frame its fallback. Returns how many were restored.
        """
        by_frame = {int(r["frame"]): r for r in rows}
        n = 0
        for k, f in enumerate(self.aligner.fits):
            r = by_frame.get(f.frame)
            if f.status == "given" and r is not None:
                self.aligner.fits[k] = DepthFit(f.frame, float(r["scale"]), float(r["shift"]), str(r["status"]),
                                                int(r["n_points"]), int(r["n_inliers"]), float(r["residual"]))
                n += 1
        return n


def fit_summary(fits: list[DepthFit]) -> dict[str, Any]:
    """Counts per status and the spread of the fitted scales (relative to the first frame's)."""
    out: dict[str, Any] = {"frames": len(fits), "statuses": {}}
    for f in fits:
        out["statuses"][f.status] = out["statuses"].get(f.status, 0) + 1
    res = [f.residual for f in fits if np.isfinite(f.residual)]
    out["residual_median"] = float(np.median(res)) if res else float("nan")
    return out

