"""Online stereo visual odometry that holds still while the camera rests (paper §2.1).

Per frame t (rectified left image, its depth map, an optional pose prior):

1. the point tracker gives correspondences (q^{t−1}, q^t, ω);
2. the motion gate (eq. 1) decides whether the camera moved;
3. gate open: the correspondences are lifted with the two depth maps and the
   relative motion ΔT_t is estimated by RANSAC + confidence-weighted robust
   Umeyama (eq. 2); it enters the pose graph as an odometry factor with the
   alignment's covariance;
   gate closed: the pose is frozen, ``T_t^init = T_{t−1}``, and a static-camera
   (zero-motion) factor enters the graph instead, so tissue motion is not
   absorbed into the trajectory;
4. a pose prior, when given, enters as a robust prior factor;
5. iSAM2 updates and the frame's pose is read back.

Every pose here is of the *rectified* left camera (the camera of the images,
depth maps and tracks); priors come in and estimates go out rectified, and the
caller converts at its edges (files describe the raw camera:
:meth:`StereoRectifier.to_rect` / :meth:`~StereoRectifier.to_raw`,
:class:`~t2m.geometry.trajectory.Trajectory`). Without a prior the first frame
sits at ``T_w_c0`` (for a t2m run: ``T_raw_rect``, so the world frame is the
raw left camera of the first frame, as in ``groundtruth.txt``).

Failures are handled, never hidden: a frame whose tracks all died or whose
alignment is degenerate is relocalised (SIFT matches against the last few
frames with a measured pose, :mod:`t2m.frontend.relocalise`); when that finds
nothing too, the frame is ``lost``. A lost frame, or one whose depth is invalid
everywhere, keeps the previous pose with a loose zero-motion factor (so the
graph stays connected and a prior can still move it), logs a warning and says
why in :attr:`FrameResult.status`; :func:`held_summary` counts them for the
end of a run.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from t2m.checks import as_intrinsics, as_pose
from t2m.config import Config
from t2m.errors import DegenerateError, InputError
from t2m.frontend.gate import GateResult, MotionGate, TissueReturn, judge_return
from t2m.frontend.posegraph import PoseGraph
from t2m.frontend.relocalise import Relocalisation, Relocaliser
from t2m.frontend.tracking import Correspondences, LKTracker, PointTracker, TrackLog
from t2m.geometry.align import AlignResult, estimate_rigid_robust, lift_correspondences, refine_reprojection
from t2m.geometry.scale import concrete
from t2m.geometry.trajectory import Trajectory
from t2m.options import StrEnum

__all__ = ["StereoOdometry", "FrameResult", "FrameStatus", "STATUSES", "lift_pixels", "held_summary",
           "HELD_WARN_FRACTION", "UNMEASURED"]

log = logging.getLogger(__name__)


class FrameStatus(StrEnum):
    """What happened to a frame (:attr:`FrameResult.status`); a member equals its string value."""

    FIRST = "first"  # the first frame: anchors the graph
    MOVING = "moving"  # gate open, relative motion from the aligned tracks
    STATIC = "static"  # gate closed: pose frozen, static-camera factor
    HELD_NO_DEPTH = "held_no_depth"  # depth invalid everywhere: frame skipped, pose held
    HELD_NO_TRACKS = "held_no_tracks"  # too few tracks survived (tool covers the view, tracking lost): pose held
    HELD_DEGENERATE = "held_degenerate"  # gate open but the alignment is degenerate: pose held
    RELOCALISED = "relocalised"  # tracks failed; the pose from descriptor matches against a recent frame
    LOST = "lost"  # tracks failed and relocalisation found nothing: the frame shares nothing with the recent ones
    MAP_TRACKED = "map_tracked"  # lost to the front end; the pose from a pose-only alignment against the map


#: Every status, in order (members, each equal to its string value).
STATUSES = tuple(FrameStatus)


@dataclass
class FrameResult:
    """What the odometry did with one frame.

    Attributes:
        index: frame index.
        T_w_c: (4, 4) float64 estimate of the rectified left camera after the graph update.
        T_w_c_init: (4, 4) the initial value before the update (odometry chained, or the prior).
        status: a :class:`FrameStatus`.
        gate: the motion gate of the frame (None for the first frame).
        correspondences: the tracked pairs against the previous frame.
        align: the robust alignment when the gate was open and it succeeded.
        n_lifted: correspondences with valid depth in both frames.
        seconds: wall time per stage (``track``, ``gate``, ``align``, ``graph``).
        survival: tracks left after each stage: the tracker's tests (``tracked``, ``lk``,
            ``forward_backward``, ``photometric``, ``mask``; an LK tracker's), then ``pairs`` (correspondences),
            ``lifted`` (valid depth in both frames, when aligned) and ``inliers`` (of the robust fit).
    """

    index: int
    T_w_c: np.ndarray
    T_w_c_init: np.ndarray
    status: FrameStatus
    gate: GateResult | None
    correspondences: Correspondences
    align: AlignResult | None = None
    n_lifted: int = 0
    seconds: dict[str, float] = field(default_factory=dict)
    survival: dict[str, int] = field(default_factory=dict)


#: Statuses whose pose was measured: frames a later one may be relocalised against.
_MEASURED = (FrameStatus.FIRST, FrameStatus.MOVING, FrameStatus.STATIC, FrameStatus.RELOCALISED,
             FrameStatus.MAP_TRACKED)

#: A run with more than this share of its frames held (no depth, no tracks, a failed alignment) ends with a warning.
HELD_WARN_FRACTION = 0.10

#: The statuses of frames whose pose was not measured (held at the previous one), with why.
UNMEASURED = {FrameStatus.HELD_NO_DEPTH: "no depth", FrameStatus.HELD_NO_TRACKS: "too few tracks",
            FrameStatus.HELD_DEGENERATE: "the alignment failed",
            FrameStatus.LOST: "lost: nothing shared with the recent frames"}


def held_summary(results: list["FrameResult"]) -> tuple[dict[str, int], str | None]:
    """``({held status: count}, warning or None)`` over a run's frame results.

    A held frame keeps the previous pose because there was nothing to measure; it is not a still camera, and a
    run with more than :data:`HELD_WARN_FRACTION` of them held says so in one line, with the reasons.
    """
    counts = {str(k): sum(1 for r in results if r.status == k) for k in UNMEASURED}
    counts = {k: n for k, n in counts.items() if n}
    n_held, n = sum(counts.values()), len(results)
    if n == 0 or n_held <= HELD_WARN_FRACTION * n:
        return counts, None
    why = ", ".join(f"{n_k} {UNMEASURED[FrameStatus(k)]}" for k, n_k in counts.items())
    return counts, (f"{n_held} of {n} frames ({100 * n_held / n:.0f} %) held at the previous pose for want of a "
                    f"measurement ({why}): those poses are not estimates of a still camera")


def lift_pixels(uv: np.ndarray, depth: np.ndarray, K: np.ndarray, cfg: Any) -> np.ndarray:
    """(M, 3) camera points of pixels ``uv`` with ``depth`` (NaN where invalid)."""
    if len(uv) == 0:
        return np.zeros((0, 3))
    cfg = concrete(cfg)
    P, _, _, valid = lift_correspondences(uv, uv, depth, depth, K, None, min_depth=cfg.min_depth,
                                          max_depth=cfg.max_depth, max_depth_jump=cfg.max_depth_jump)
    P[~valid] = np.nan
    return P


class StereoOdometry:
    """The online front end: tracker → gate → lift + robust alignment → pose graph.

    Args:
        K: (3, 3) intrinsics of the rectified left camera.
        config: the run's :class:`~t2m.config.Config` (sections ``tracking``,
            ``gate``, ``align``, ``posegraph``, ``odometry``).
        tracker: a :class:`~t2m.frontend.tracking.PointTracker` (default: LK).
        use_gate: False reproduces the ablation without the motion gate (the
            alignment is used on every frame with enough tracks); None takes
            ``config.odometry.use_gate``.
        T_w_c0: (4, 4) pose of the first frame when it has no prior (default
            identity; ``StereoRectifier.T_raw_rect`` puts the world at the raw left
            camera of the first frame).

    Example::

        odo = StereoOdometry(source.K, cfg, T_w_c0=source.rectifier.T_raw_rect)
        for frame in source:
            depth = estimator.estimate_frame(frame).depth
            result = odo.step(frame.index, frame.left, depth, frame.mask)
    """

    def __init__(self, K: Any, config: Config | None = None, tracker: PointTracker | None = None,
                 use_gate: bool | None = None, T_w_c0: Any = None):
        # `auto` depth/alignment values unresolved (no FrontEnd): the endoscopic constants (t2m/geometry/scale.py)
        self.cfg = concrete(config if config is not None else Config())
        self.K = as_intrinsics(K, "K", "StereoOdometry", upper_triangular=False)
        self.T_w_c0 = np.eye(4) if T_w_c0 is None else as_pose(T_w_c0, "T_w_c0", "StereoOdometry")
        self.tracker = tracker if tracker is not None else LKTracker(self.cfg.tracking)
        self.use_gate = bool(self.cfg.odometry.use_gate if use_gate is None else use_gate)
        self.graph = PoseGraph(self.cfg.posegraph)
        self.tracks = TrackLog()
        self.results: list[FrameResult] = []
        self._rng = np.random.default_rng(self.cfg.odometry.seed)
        self.gate = MotionGate(self.cfg.gate, self.cfg.align, self.K, seed=self.cfg.odometry.seed)
        # tissue excursions that return are not camera motion (gate.return_window; off without the gate)
        self.returns = TissueReturn(self.cfg.gate, float(self.K[0, 0]))
        self.returns.enabled &= self.use_gate
        self.reloc = (Relocaliser(self.K, self.cfg.align, keep=self.cfg.odometry.relocalise_keep,
                                  seed=self.cfg.odometry.seed) if self.cfg.odometry.relocalise else None)
        self._prev_index: int | None = None
        self._prev_depth: np.ndarray | None = None

    def step(self, index: int, image: np.ndarray, depth: np.ndarray, mask: np.ndarray | None = None,
             prior_T_w_c: np.ndarray | None = None) -> FrameResult:
        """Process frame ``index`` online.

        Args:
            index: frame index, strictly increasing.
            image: (H, W, 3) float32 RGB in [0, 1], rectified left view.
            depth: (H, W) float32 metres of the rectified left view, 0 = invalid.
            mask: (H, W) bool, True = tissue; None = all tissue.
            prior_T_w_c: (4, 4) pose prior of the rectified left camera, or None.

        Returns:
            the frame's :class:`FrameResult` (also appended to :attr:`results`).
        """
        depth = np.asarray(depth)
        if depth.ndim != 2 or depth.shape != np.asarray(image).shape[:2]:
            raise InputError(f"StereoOdometry.step: depth must be (H, W) like the image, got {depth.shape}")
        if self._prev_index is not None and index <= self._prev_index:
            raise InputError(f"StereoOdometry.step: frame {index} after frame {self._prev_index}; "
                             "indices must increase")
        seconds: dict[str, float] = {}
        t0 = time.perf_counter()
        corr = self.tracker.step(index, image, mask)
        seconds["track"] = time.perf_counter() - t0
        prior_rect = None if prior_T_w_c is None else as_pose(prior_T_w_c, "prior_T_w_c", "StereoOdometry.step")

        if self._prev_index is None:
            T_init = prior_rect if prior_rect is not None else self.T_w_c0.copy()
            t1 = time.perf_counter()
            self.graph.add_frame(index, T_init)
            self.graph.update()
            seconds["graph"] = time.perf_counter() - t1
            result = self._finish(index, T_init, FrameStatus.FIRST, None, corr, None, 0, seconds, depth)
            self._remember(index, image, depth, mask, FrameStatus.FIRST)
            self.returns.update(index, False, *self.tracker.live()[:2], float("nan"))
            self._prev_index, self._prev_depth = index, depth
            return result

        i, j = self._prev_index, index
        T_w_ci = self.graph.estimate(i)
        t1 = time.perf_counter()
        gate, lifted = self._gate(j, corr, depth)
        ids, uv, _ = self.tracker.live()
        judge_return(self.returns, self.gate, gate, ids, uv)
        seconds["gate"] = time.perf_counter() - t1
        moving = gate.gate or (not self.use_gate and gate.reason != "too_few_tracks")

        status, align, T_ci_cj, n_lifted, reloc = self._measure(j, corr, depth, lifted, gate, moving, image, mask,
                                                                seconds)

        t3 = time.perf_counter()
        if reloc is not None:
            T_init = self._add_relocalised(j, reloc, prior_rect)
            align = reloc.align
        else:
            T_init = self._add_to_graph(i, j, status, T_w_ci, T_ci_cj, align, prior_rect)
        seconds["graph"] = time.perf_counter() - t3
        rest = self.returns.rest_frame
        returned = self.returns.update(j, status == FrameStatus.MOVING, ids, uv, gate.return_px, gate.nonrigid)
        if returned:
            self._pin(rest, returned)
        result = self._finish(j, T_init, status, gate, corr, align, n_lifted, seconds, depth)
        if returned:
            self._relabel(returned)
        self._remember(j, image, depth, mask, status)
        self._prev_index, self._prev_depth = j, depth
        return result

    def _measure(self, j: int, corr: Correspondences, depth: np.ndarray, lifted: tuple | None, gate: GateResult,
                 moving: bool, image: np.ndarray, mask: np.ndarray | None, seconds: dict[str, float]) -> tuple:
        """``(status, align, T_ci_cj, n_lifted, relocalisation)`` of frame j after its gate."""
        align, n_lifted, T_ci_cj = None, 0, None
        if not bool((depth > 0).any()):
            status = FrameStatus.HELD_NO_DEPTH
            log.warning("frame %d: depth invalid everywhere; frame skipped, pose held", j)
        elif gate.reason == "too_few_tracks":
            # The gate is closed, but rest is not established either
            status = FrameStatus.HELD_NO_TRACKS
            (log.info if self.reloc is not None else log.warning)("frame %d: only %d tracks survived", j,
                                                                  gate.n_tracks)
        elif moving:
            t2 = time.perf_counter()
            status, align, T_ci_cj, n_lifted = self._align(j, corr, depth, lifted)
            seconds["align"] = time.perf_counter() - t2
        else:
            status = FrameStatus.STATIC
        reloc = None
        if status in (FrameStatus.HELD_NO_TRACKS, FrameStatus.HELD_DEGENERATE) and self.reloc is not None:
            t2 = time.perf_counter()
            status, reloc = self._relocalise(j, image, depth, mask, status)
            seconds["relocalise"] = time.perf_counter() - t2
        return status, align, T_ci_cj, n_lifted, reloc

    def _remember(self, j: int, image: np.ndarray, depth: np.ndarray, mask: np.ndarray | None,
                  status: FrameStatus) -> None:
        """Keep a frame with a measured pose (and depth) as a place to relocalise against."""
        if self.reloc is not None and status in _MEASURED and bool((depth > 0).any()):
            self.reloc.remember(j, image, depth, mask)

    def _relocalise(self, j: int, image: np.ndarray, depth: np.ndarray, mask: np.ndarray | None,
                    held: FrameStatus) -> tuple[FrameStatus, Relocalisation | None]:
        """The tracks failed (``held``): SIFT against the recent frames; (relocalised, answer) or (lost, None)."""
        found = self.reloc.locate(image, depth, mask)
        if found is None:
            log.warning("frame %d: %s, and no recent frame shares enough matches: lost", j,
                        "too few tracks" if held == FrameStatus.HELD_NO_TRACKS else "the alignment failed")
            return FrameStatus.LOST, None
        log.info("frame %d: relocalised against frame %d (%d of %d matches inliers)", j, found.frame,
                 int(found.align.inliers.sum()), found.n_matches)
        return FrameStatus.RELOCALISED, found

    def _add_relocalised(self, j: int, found: Relocalisation, prior_rect: np.ndarray | None) -> np.ndarray:
        """Node j from the relocalisation: an odometry factor from the frame it was located against."""
        k = found.frame
        T_init = self.graph.estimate(k) @ found.T_k_j
        self.graph.add_frame(j, T_init)
        self.graph.add_odometry(k, j, found.T_k_j, found.align.covariance)
        if prior_rect is not None:
            self.graph.add_prior(j, prior_rect)
        self.graph.update(extra_iterations=self.cfg.odometry.extra_iterations)
        return T_init

    def _pin(self, rest: int, frames: list[int]) -> None:
        """An excursion returned: each of its frames at the rest frame's pose (static factors), graph updated."""
        log.info("frames %d..%d: the excursion from rest at frame %d returned (tissue motion); pinned to it",
                 frames[0], frames[-1], rest)
        for i in frames:
            self.graph.add_static(rest, i, kind="returned")
        self.graph.update(extra_iterations=max(2, self.cfg.odometry.extra_iterations))

    def _relabel(self, frames: list[int]) -> None:
        """The results of a returned excursion's frames: static, the gate closed (reason ``returned``)."""
        wanted, first = set(frames), min(frames)
        for r in reversed(self.results):  # the excursion is the latest run of frames
            if r.index < first:
                break
            if r.index in wanted:
                r.status = FrameStatus.STATIC
                r.T_w_c = np.ascontiguousarray(self.graph.estimate(r.index))
                if r.gate is not None:
                    r.gate.gate, r.gate.reason = False, "returned"
                    r.gate.status = STATUSES.index(FrameStatus.STATIC)

    def _align(self, j: int, corr: Correspondences, depth: np.ndarray, lifted: tuple | None
               ) -> tuple[FrameStatus, AlignResult | None, np.ndarray | None, int]:
        """Gate open: ``(status, align, T_ci_cj, n_lifted)`` of the robust alignment (eq. 2) of the lifted pairs."""
        a = self.cfg.align
        P_i, P_j, w, valid = lifted if lifted is not None else self._lift(corr, depth)
        n_lifted = int(valid.sum())
        try:
            # P_ci ≈ T_ci_cj P_cj: the alignment of frame-j points onto frame-i points is T_ci_cj.
            align = estimate_rigid_robust(
                P_j, P_i, w, threshold=a.threshold, max_iterations=a.max_iterations,
                confidence_level=a.confidence_level, kernel=a.kernel, irls_iterations=a.irls_iterations,
                min_inliers=a.min_inliers, sampler=a.sampler, seed=self._rng)
        except DegenerateError as exc:
            log.warning("frame %d: alignment failed (%s)", j, exc)
            return FrameStatus.HELD_DEGENERATE, None, None, n_lifted
        T_ci_cj = align.T_dst_src
        if a.refine == "reprojection":
            # frame-j points projected into frame i: one depth's error instead of two
            inl = valid & align.inliers
            T_ci_cj = refine_reprojection(T_ci_cj, P_j[inl], corr.prev[inl], self.K)
        return FrameStatus.MOVING, align, T_ci_cj, n_lifted

    def _add_to_graph(self, i: int, j: int, status: FrameStatus, T_w_ci: np.ndarray, T_ci_cj: np.ndarray | None,
                      align: AlignResult | None, prior_rect: np.ndarray | None) -> np.ndarray:
        """Node j with its factor (odometry, static, or a loose hold) and prior; iSAM2 update; returns j's init."""
        # The node's initial value (iSAM2's linearisation point): the chained measurement when
        # there is one — a noisy prior (heavy: ~1 cm) is a poor place to linearise, and the
        # mapper starts from this frame's estimate; the prior otherwise (held frames).
        if status == FrameStatus.MOVING:
            T_init = T_w_ci @ T_ci_cj
        elif status == FrameStatus.STATIC:
            T_init = T_w_ci.copy()
        else:
            T_init = prior_rect if prior_rect is not None else T_w_ci.copy()
        self.graph.add_frame(j, T_init)
        if status == FrameStatus.MOVING:
            self.graph.add_odometry(i, j, T_ci_cj, align.covariance)
        elif status == FrameStatus.STATIC:
            self.graph.add_static(i, j)
        else:
            # No measurement: a loose zero-motion factor keeps the graph connected.
            o = self.cfg.odometry
            sig = np.r_[[o.hold_sigma_trans] * 3, [o.hold_sigma_rot] * 3]
            self.graph.add_odometry(i, j, np.eye(4), np.diag(sig ** 2), robust=False)
        if prior_rect is not None:
            self.graph.add_prior(j, prior_rect)
        self.graph.update(extra_iterations=self.cfg.odometry.extra_iterations)
        return T_init

    def _lift(self, corr: Correspondences, depth: np.ndarray) -> tuple:
        """``lift_correspondences`` of the frame's pairs with the previous and the current depth."""
        a = self.cfg.align
        return lift_correspondences(corr.prev, corr.cur, self._prev_depth, depth, self.K, corr.confidence,
                                    min_depth=a.min_depth, max_depth=a.max_depth, max_depth_jump=a.max_depth_jump)

    def _gate(self, index: int, corr: Correspondences, depth: np.ndarray) -> tuple[GateResult, tuple | None]:
        """The frame's motion gate, and the lifted pairs when the rigid gate needed them (the alignment reuses them)."""
        if not self.gate.needs_points:
            return self.gate.decide(corr.prev, corr.cur, corr.confidence, frame=index), None
        lifted = self._lift(corr, depth)
        return self.gate.decide(corr.prev, corr.cur, corr.confidence, lifted[0], lifted[1], frame=index), lifted

    def _finish(self, index: int, T_init_rect: np.ndarray, status: FrameStatus, gate: GateResult | None,
                corr: Correspondences, align: AlignResult | None, n_lifted: int,
                seconds: dict[str, float], depth: np.ndarray) -> FrameResult:
        ids, uv, conf = self.tracker.live()
        self.tracks.add(index, ids, uv, conf, lift_pixels(uv, depth, self.K, self.cfg.align))
        # C order, as every pose t2m hands on (GTSAM's matrices are column-major; BLAS sums
        # the products of the two layouts in a different order, a last-bit difference downstream)
        if gate is not None:
            gate.status = STATUSES.index(status)
        survival = {**(getattr(self.tracker, "survival", None) or {}), "pairs": int(len(corr))}
        if align is not None:
            survival.update(lifted=int(n_lifted), inliers=int(np.asarray(align.inliers).sum()))
        result = FrameResult(index=index, T_w_c=np.ascontiguousarray(self.graph.estimate(index)),
                             T_w_c_init=T_init_rect, status=status, gate=gate,
                             correspondences=corr, align=align, n_lifted=n_lifted, seconds=seconds,
                             survival=survival)
        self.results.append(result)
        return result

    def add_measurement(self, index: int, T_w_c: np.ndarray, sigma_trans: float, sigma_rot: float) -> np.ndarray:
        """Feed a refined pose of frame ``index`` back as a prior-like measurement and update.

        The mapper's pose refinement (paper eq. 3) enters the graph this way, so
        later frames chain from the refined pose.

        Args:
            index: a frame already stepped.
            T_w_c: (4, 4) refined pose of the rectified left camera.
            sigma_trans, sigma_rot: its standard deviations (m, rad).

        Returns:
            the frame's new estimate.
        """
        T = as_pose(T_w_c, "T_w_c", "StereoOdometry.add_measurement")
        self.graph.add_prior(index, T, sigmas=np.r_[[sigma_trans] * 3, [sigma_rot] * 3], robust=False,
                            kind="refined")
        self.graph.update()
        return self.graph.estimate(index)

    def set_map_tracked(self, index: int, T_w_c: np.ndarray, sigma_trans: float, sigma_rot: float) -> np.ndarray:
        """A lost frame got its pose from the map (:meth:`t2m.pipeline.MappingStage.track`): enter it as a
        prior and re-label the frame ``map_tracked``; returns its estimate."""
        T = self.add_measurement(index, T_w_c, sigma_trans, sigma_rot)
        for r in reversed(self.results):  # the frame just stepped, as a rule
            if r.index == index:
                r.status, r.T_w_c = FrameStatus.MAP_TRACKED, np.ascontiguousarray(T)
                if r.gate is not None:
                    r.gate.status = STATUSES.index(FrameStatus.MAP_TRACKED)
                break
        return T

    def trajectory(self) -> Trajectory:
        """The current graph estimates (rectified left camera)."""
        frames, T_w_c = self.graph.estimates()
        return Trajectory(frames, T_w_c, "rect")
