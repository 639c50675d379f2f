"""Motion gate: did the camera move between two frames? (paper §2.1, eq. 1, and t2m's rigid test)

Two modes (``gate.mode``); :class:`MotionGate` runs the configured one per frame.

**rigid** (the default, docs/frontend-motion.md): the tracks lifted with the two
depth maps are aligned by the same robust RANSAC + IRLS fit as the odometry
(eq. 2); the fitted motion ΔT is then judged by what it does to the image:

- ``rigid_flow_px``: median ‖π(K X_j) − π(K ΔT X_j)‖ over the inliers — the
  camera-induced flow that the fitted rigid motion explains, px;
- ``residual_flow_px``: median ‖observed flow − rigid flow‖ — what is left
  for deformation, tools and tracking noise, px (reported);
- ``motion_chi2``: ξᵀ Σ⁻¹ ξ with ξ = log ΔT and Σ the fit's covariance — is
  the fit significantly better than the identity (χ², 6 dof)?

The gate opens when the motion is significant *and* its flow exceeds
``open_angle · f`` (an angle: the same physical rule at every resolution and
focal length); once open it stays open down to ``hysteresis · open_angle``, so
the slow ends of a move are not cut off. Tissue that breathes moves in bulk
and can look like a small rigid motion (significant, but slow: ~10× below the
camera's in t2m's scenes and in vivo at 25 fps); a rest frame is therefore
told by the *size* of the rigid motion, not by the shape of the flow, which
radial (forward/backward) camera motion spreads as much as breathing does.
Without lifted points (no depth) the median observed flow stands in for the
rigid flow (``reason`` ends in ``_2d``).

**sigma_theta**: the paper's circular spread of flow directions, eq. 1, unchanged:

With the flow ``f_k = q_k^t − q_k^{t−1}`` of the tracked points and its
direction ``θ_k = atan2(f_y, f_x)``::

    c̄ = Σ w_k cos θ_k / Σ w_k,  s̄ = Σ w_k sin θ_k / Σ w_k,  R = √(c̄² + s̄²)   (eq. 1)
    σθ = √(−2 ln R),  g_t = [σθ ≤ τ]

with ``w_k = 1`` in the paper (``weighting="uniform"``, the default). A moving
camera gives a coherent flow field (R → 1, small σθ); a resting camera sees
only tissue deformation and tools (spread directions, large σθ).

Two cases the equation leaves open, defined here:

- **No flow** (median ``‖f‖`` < ``min_flow_px``): directions are noise, R is
  meaningless; the camera is taken as static and the gate is closed
  (``reason="no_flow"``). This is the common case of a still endoscope over
  still tissue, where σθ of pure noise would be large anyway but is not
  evidence of anything.
- **Too few tracks** (fewer than ``min_tracks`` correspondences): the gate is
  closed (``reason="too_few_tracks"``); the caller holds the pose and warns.

Other weightings: ``magnitude`` weights each direction by ``‖f_k‖`` (what the
public Track2Map code does with RAFT flow), which lets the dominant, large
camera-induced flow win over small tissue jitter; ``confidence`` by the
tracker's ω; ``magnitude_confidence`` by both. The unweighted eq. 1 statistic
is always reported as ``sigma_theta_uniform``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from t2m.errors import DegenerateError, InputError
from t2m.options import GateMode, GateWeighting, choices

__all__ = [
    "GateResult",
    "MotionGate",
    "rigid_motion_gate",
    "GATE_WEIGHTINGS",
    "circular_std",
    "motion_gate",
    "TissueReturn",
    "judge_return",
]

log = logging.getLogger(__name__)

GATE_WEIGHTINGS = choices(GateWeighting)

# Flow vectors shorter than this have no direction at all (px); they are
# dropped from the direction statistics.
_ZERO_FLOW_PX = 1e-6


@dataclass
class GateResult:
    """The motion gate of one frame.

    Attributes:
        sigma_theta: circular std σθ (rad) with the configured weighting; NaN
            when undefined (too few tracks or no flow). ``inf`` when R = 0.
        R: mean resultant length in [0, 1] (NaN when undefined).
        gate: g_t — True: camera motion, update the pose; False: hold it.
        median_flow_px: median flow magnitude (px); NaN with no tracks.
        n_tracks: correspondences used.
        reason: ``"moving"`` (σθ ≤ τ), ``"dispersed"`` (σθ > τ),
            ``"no_flow"`` or ``"too_few_tracks"``; rigid mode: ``"moving"``,
            ``"slow"`` (below the flow threshold), ``"insignificant"`` (χ² below
            ``significance``), with ``_2d`` appended when no lifted points were usable.
        sigma_theta_uniform: eq. 1 exactly as printed (unweighted), NaN when undefined.
        frame: frame index, when given.
        mode: the gate mode that decided (``rigid`` or ``sigma_theta``).
        rigid_flow_px: rigid mode: camera-induced flow of the fitted motion, px (median).
        residual_flow_px: rigid mode: observed minus rigid flow, px (median); NaN in 2D.
        motion_chi2: rigid mode: χ² of the fitted motion against identity; NaN in 2D.
        threshold_px: rigid mode: the flow the gate needed this frame, px (with hysteresis).
        flow_direction: rigid mode: (2,) mean camera-induced flow, px (the hysteresis' direction test).
        gate_online: the decision when the frame was processed (None: ``gate``); ``gate`` is the final one,
            which differs where :class:`TissueReturn` found afterwards that an excursion returned.
        return_px: median displacement of the tracks alive since the rest frame, px (NaN: not measured).
        envelope_px: the tissue-excursion envelope in force, px (NaN: none learned yet).
        status: where the frame's pose came from: the index of its status in
            :data:`t2m.frontend.odometry.STATUSES` (-1: the gate run alone, no odometry).
    """

    sigma_theta: float
    R: float
    gate: bool
    median_flow_px: float
    n_tracks: int
    reason: str
    sigma_theta_uniform: float = float("nan")
    frame: int | None = None
    mode: str = "sigma_theta"
    rigid_flow_px: float = float("nan")
    residual_flow_px: float = float("nan")
    motion_chi2: float = float("nan")
    threshold_px: float = float("nan")
    flow_direction: Any = field(default=None, compare=False, repr=False)
    gate_online: bool | None = None
    return_px: float = float("nan")
    envelope_px: float = float("nan")
    status: int = -1

    @property
    def nonrigid(self) -> float:
        """Residual / rigid flow of the frame's fit (NaN where not measured): how far from rigid the motion was."""
        r = self.rigid_flow_px
        return float(self.residual_flow_px / r) if np.isfinite(r) and r > 0 else float("nan")

    def row(self) -> dict[str, Any]:
        """A ``WS/gate.csv`` row (:func:`t2m.io.gate.write_gate_csv`)."""
        return {"frame": self.frame, "sigma_theta": self.sigma_theta, "gate": int(self.gate),
                "median_flow_px": self.median_flow_px, "n_tracks": self.n_tracks, "rigid_flow_px": self.rigid_flow_px,
                "residual_flow_px": self.residual_flow_px, "motion_chi2": self.motion_chi2,
                "threshold_px": self.threshold_px,
                "gate_online": int(self.gate if self.gate_online is None else self.gate_online),
                "return_px": self.return_px, "envelope_px": self.envelope_px, "status": self.status}


def circular_std(theta: Any, weights: Any = None) -> tuple[float, float]:
    """Mean resultant length R and circular std ``σ = √(−2 ln R)`` of angles (eq. 1).

    Args:
        theta: (K,) angles, rad.
        weights: (K,) non-negative weights, None = uniform.

    Returns:
        ``(sigma, R)``; sigma is ``inf`` when R = 0 (e.g. two opposite angles).

    Example:
        >>> circular_std([0.1, 0.1, 0.1])[0] < 1e-6
        True
    """
    th = np.asarray(theta, dtype=np.float64).reshape(-1)
    if th.size == 0:
        raise InputError("circular_std: needs at least one angle")
    w = np.ones_like(th) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != th.shape or (w < 0).any() or w.sum() <= 0:
        raise InputError("circular_std: weights must be (K,) non-negative with a positive sum")
    c = float(w @ np.cos(th)) / float(w.sum())
    s = float(w @ np.sin(th)) / float(w.sum())
    R = min(float(np.hypot(c, s)), 1.0)
    sigma = float(np.sqrt(max(-2.0 * np.log(R), 0.0) + 0.0)) if R > 0 else float("inf")  # no -0.0 at R = 1
    return sigma, R


def motion_gate(prev: Any, cur: Any, weights: Any = None, tau: float = 0.38, *,
                weighting: GateWeighting = "uniform", min_flow_px: float = 0.1, min_tracks: int = 10,
                frame: int | None = None) -> GateResult:
    """Paper eq. 1: gate the pose update on the spread of the flow directions.

    Args:
        prev: (M, 2) pixels q^{t−1}.
        cur: (M, 2) pixels q^t.
        weights: (M,) tracker confidences ω ≥ 0 (used by the ``confidence``
            weightings; None = 1).
        tau: threshold τ on σθ, rad (paper: 0.38).
        weighting: one of ``GATE_WEIGHTINGS`` (see the module docstring).
        min_flow_px: median flow below this means a static camera (gate closed).
        min_tracks: fewer correspondences than this close the gate.
        frame: frame index recorded in the result.

    Returns:
        GateResult.

    Raises:
        InputError: shapes, non-finite values, negative weights or bad options.

    Example:
        >>> prev = np.random.default_rng(0).uniform(0, 300, (50, 2))
        >>> motion_gate(prev, prev + [2.0, 0.5]).gate
        True
    """
    fn = "motion_gate"
    a, b, conf = _as_pairs(fn, prev, cur, weights)
    m = a.shape[0]
    if weighting not in GATE_WEIGHTINGS:
        raise InputError(f"{fn}: weighting must be one of {GATE_WEIGHTINGS}, got {weighting!r}")
    if not tau > 0 or min_flow_px < 0 or min_tracks < 1:
        raise InputError(f"{fn}: need tau > 0, min_flow_px >= 0 and min_tracks >= 1, got "
                         f"{tau}, {min_flow_px}, {min_tracks}")
    nan = float("nan")
    f = b - a
    mag = np.hypot(f[:, 0], f[:, 1])
    median_flow = float(np.median(mag)) if m else nan
    if m < min_tracks:
        return GateResult(nan, nan, False, median_flow, m, "too_few_tracks", nan, frame)
    if median_flow < min_flow_px:
        return GateResult(nan, nan, False, median_flow, m, "no_flow", nan, frame)
    has_dir = mag > _ZERO_FLOW_PX
    theta = np.arctan2(f[has_dir, 1], f[has_dir, 0])
    w = {"uniform": np.ones(m), "magnitude": mag, "confidence": conf,
         "magnitude_confidence": mag * conf}[weighting][has_dir]
    if w.sum() <= 0:  # every confidence 0: nothing to measure
        return GateResult(nan, nan, False, median_flow, m, "too_few_tracks", nan, frame)
    sigma_u, _ = circular_std(theta)
    sigma, R = circular_std(theta, w)
    gate = bool(sigma <= tau)
    return GateResult(sigma, R, gate, median_flow, m, "moving" if gate else "dispersed", sigma_u, frame)


def _as_pairs(fn: str, prev: Any, cur: Any, weights: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.asarray(prev, dtype=np.float64)
    b = np.asarray(cur, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape != b.shape:
        raise InputError(f"{fn}: prev and cur must both have shape (M, 2), got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise InputError(f"{fn}: prev and cur must be finite")
    conf = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if conf.shape != (len(a),) or not np.isfinite(conf).all() or (conf < 0).any():
        raise InputError(f"{fn}: weights must be ({len(a)},) finite and >= 0")
    return a, b, conf


def _rigid_flow(P_prev: np.ndarray, P_cur: np.ndarray, conf: np.ndarray, flow: np.ndarray, K: np.ndarray,
                align: Any, rng: np.random.Generator) -> tuple[float, float, float, np.ndarray] | None:
    """(rigid flow px, residual flow px, χ², mean flow direction (2,)) of the robust rigid fit, or None."""
    from t2m.geometry.align import estimate_rigid_robust
    from t2m.geometry.camera import project, transform_points
    from t2m.geometry.se3 import se3_log

    valid = np.isfinite(P_prev).all(1) & np.isfinite(P_cur).all(1) & (conf > 0)
    if valid.sum() < max(int(align.min_inliers), 6):
        return None
    try:
        # P_prev ≈ ΔT P_cur (the odometry's eq. 2 fit)
        fit = estimate_rigid_robust(
            P_cur[valid], P_prev[valid], conf[valid], threshold=align.threshold,
            max_iterations=align.max_iterations, confidence_level=align.confidence_level, kernel=align.kernel,
            irls_iterations=align.irls_iterations, min_inliers=align.min_inliers, sampler=align.sampler, seed=rng)
    except DegenerateError:
        return None
    inl = fit.inliers
    X_j = P_cur[valid][inl]
    uv_j, _ = project(X_j, K)
    uv_i, _ = project(transform_points(fit.T_dst_src, X_j), K)
    rigid = uv_j - uv_i  # the flow q^t − q^{t−1} that the fitted camera motion alone would cause
    rigid_px = float(np.nanmedian(np.hypot(rigid[:, 0], rigid[:, 1])))
    res = flow[valid][inl] - rigid
    residual_px = float(np.nanmedian(np.hypot(res[:, 0], res[:, 1])))
    xi = se3_log(fit.T_dst_src)
    try:
        chi2 = float(xi @ np.linalg.solve(fit.covariance, xi))
    except np.linalg.LinAlgError:
        chi2 = float("inf")
    return rigid_px, residual_px, chi2, np.nanmean(rigid, axis=0)


def rigid_motion_gate(prev: Any, cur: Any, weights: Any, P_prev: Any, P_cur: Any, K: Any, gate_cfg: Any,
                      align_cfg: Any, *, was_open: bool = False, rng: np.random.Generator | None = None,
                      frame: int | None = None, previous_direction: Any = None) -> GateResult:
    """The ``rigid`` gate of one frame (module docstring): is the robust rigid fit a significant camera move?

    Args:
        prev, cur: (M, 2) pixels q^{t−1}, q^t.
        weights: (M,) tracker confidences ω ≥ 0 (None = 1).
        P_prev, P_cur: (M, 3) the same tracks lifted in frames t−1 and t (camera frames, metres;
            NaN rows where depth is invalid), or None: the 2D fallback (median flow as the rigid flow).
        K: (3, 3) intrinsics of the images.
        gate_cfg: :class:`~t2m.config.GateConfig` (open_angle, hysteresis, significance, min_flow_px, min_tracks).
        align_cfg: :class:`~t2m.config.AlignConfig` of the fit (the odometry's).
        was_open: the previous frame opened on the full threshold (hysteresis: this frame needs
            only ``hysteresis · open_angle`` if its flow continues that frame's direction).
        previous_direction: (2,) mean rigid flow of that frame, px (None: any direction).
        rng: RANSAC sampling generator (None: seeded 0).
        frame: frame index recorded in the result.

    Returns:
        GateResult with ``mode="rigid"`` and the statistics filled.
    """
    from t2m.geometry.scale import concrete

    fn = "rigid_motion_gate"
    align_cfg = concrete(align_cfg)  # `auto` unresolved (no FrontEnd): the endoscopic constants
    a, b, conf = _as_pairs(fn, prev, cur, weights)
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise InputError(f"{fn}: K must be (3, 3), got {K.shape}")
    g = gate_cfg
    nan = float("nan")
    m = len(a)
    flow = b - a
    mag = np.hypot(flow[:, 0], flow[:, 1])
    median_flow = float(np.median(mag)) if m else nan
    full = float(g.open_angle * K[0, 0])
    eq1 = motion_gate(a, b, conf, tau=g.tau, weighting=g.weighting, min_flow_px=g.min_flow_px,
                      min_tracks=g.min_tracks)  # reported beside the decision (gate.csv keeps sigma_theta)
    base = {"frame": frame, "mode": "rigid", "threshold_px": full, "sigma_theta": eq1.sigma_theta, "R": eq1.R,
            "sigma_theta_uniform": eq1.sigma_theta_uniform, "median_flow_px": median_flow, "n_tracks": m}
    if m < g.min_tracks or conf.sum() <= 0:
        return GateResult(gate=False, reason="too_few_tracks", **base)
    if median_flow < g.min_flow_px:
        return GateResult(gate=False, reason="no_flow", **base)
    stats = None
    if P_prev is not None and P_cur is not None:
        Pp, Pc = np.asarray(P_prev, dtype=np.float64), np.asarray(P_cur, dtype=np.float64)
        if Pp.shape != (m, 3) or Pc.shape != (m, 3):
            raise InputError(f"{fn}: P_prev and P_cur must be ({m}, 3), got {Pp.shape} and {Pc.shape}")
        stats = _rigid_flow(Pp, Pc, conf, flow, K, align_cfg, rng if rng is not None else np.random.default_rng(0))
    if stats is None:  # no usable depth: the observed flow stands for the camera's
        rigid_px, residual_px, chi2, direction, suffix = median_flow, nan, nan, np.mean(flow, axis=0), "_2d"
        significant = True
    else:
        (rigid_px, residual_px, chi2, direction), suffix = stats, ""
        significant = chi2 >= g.significance
    if was_open and _continues(direction, previous_direction):
        base["threshold_px"] = full * g.hysteresis
    gate = bool(significant and rigid_px >= base["threshold_px"])
    reason = "moving" if gate else ("insignificant" if not significant else "slow")
    return GateResult(gate=gate, reason=reason + suffix, rigid_flow_px=rigid_px, residual_flow_px=residual_px,
                      motion_chi2=chi2, flow_direction=direction, **base)


# The hysteresis holds for a frame whose mean rigid flow points within ~45° of the previous
# frame's: a decelerating camera keeps its direction; tissue moving after an abrupt stop need not.
_CONTINUES_COS = 0.7


def _continues(direction: Any, previous: Any) -> bool:
    if previous is None:
        return True
    a, b = np.asarray(direction, float), np.asarray(previous, float)
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    return bool(na > 0 and nb > 0 and float(a @ b) / (na * nb) >= _CONTINUES_COS)


class MotionGate:
    """The configured gate over a sequence (it keeps the state the hysteresis needs).

    Args:
        gate_cfg: :class:`~t2m.config.GateConfig`.
        align_cfg: :class:`~t2m.config.AlignConfig` of the rigid fit (rigid mode).
        K: (3, 3) intrinsics of the tracked images.
        seed: RANSAC seed of the gate's own fits (separate from the odometry's stream,
            so the gate does not change the odometry's alignment).

    Example::

        gate = MotionGate(cfg.gate, cfg.align, K)
        result = gate.decide(corr.prev, corr.cur, corr.confidence, P_prev, P_cur, frame=t)
    """

    def __init__(self, gate_cfg: Any, align_cfg: Any, K: Any, seed: int = 0):
        mode: GateMode = gate_cfg.mode
        if mode not in choices(GateMode):
            raise InputError(f"MotionGate: mode must be one of {choices(GateMode)}, got {mode!r}")
        from t2m.geometry.scale import concrete

        # `auto` alignment values unresolved (no FrontEnd): the endoscopic constants
        self.cfg, self.align_cfg, self.K = gate_cfg, concrete(align_cfg), np.asarray(K, dtype=np.float64)
        self._rng = np.random.default_rng(seed)
        self._open = False
        self._direction = None

    @property
    def needs_points(self) -> bool:
        """True when :meth:`decide` uses lifted points (rigid mode)."""
        return self.cfg.mode == "rigid"

    def reset(self) -> None:
        """Forget the previous decision (a new sequence)."""
        self._open = False
        self._direction = None

    def close(self) -> None:
        """The caller closed this frame's gate after all (no hysteresis from it)."""
        self._open = False

    def decide(self, prev: Any, cur: Any, weights: Any = None, P_prev: Any = None, P_cur: Any = None,
               frame: int | None = None) -> GateResult:
        """The gate of the next frame (shapes as :func:`rigid_motion_gate`; P_* ignored by sigma_theta)."""
        g = self.cfg
        if g.mode == "sigma_theta":
            result = motion_gate(prev, cur, weights, tau=g.tau, weighting=g.weighting, min_flow_px=g.min_flow_px,
                                 min_tracks=g.min_tracks, frame=frame)
        else:
            result = rigid_motion_gate(prev, cur, weights, P_prev, P_cur, self.K, g, self.align_cfg,
                                       was_open=self._open, rng=self._rng, frame=frame,
                                       previous_direction=self._direction)
        # hysteresis for one frame only: after a frame that opened on the full threshold. A gate
        # kept open by the lower one does not lower it again, so slow tissue motion after a move
        # cannot hold the gate open frame after frame. Nor does a frame opened on the 2D flow alone
        # (no usable depth: a jump, tracks across a cut): its flow is not a camera motion to continue.
        self._open = bool(result.gate and not result.reason.endswith("_2d")
                          and result.rigid_flow_px >= g.open_angle * self.K[0, 0])
        self._direction = result.flow_direction
        return result


class TissueReturn:
    """Camera motion accumulates; the motion of a beating or breathing tissue returns.

    A heart under a still endoscope moves coherently, by several millimetres, and a
    rigid fit explains most of its flow: frame by frame it looks like camera motion
    (docs/frontend-motion.md, "Camera or tissue"). What tells the two apart is time:
    within a beat the tissue comes back to where it was, while a camera that moved
    stays moved. This keeps the **rest frame** r — the last frame the camera is
    known to rest at, with the pixels of its live tracks — and per frame the median
    displacement of the tracks alive since r (``return_px``). An **excursion** is the
    run of frames since r on which the gate opened. It has *returned* when
    ``return_px`` falls back to at most ``return_fraction`` of its peak (and to at
    least ``open_angle · f`` of the peak) within ``return_window`` frames of its start:
    and it moved like tissue — not rigidly (the median residual / rigid flow of its
    opened frames at least ``return_min_nonrigid``) and out and back rather than
    round a loop (its displacement path encloses at most ``return_max_loop`` ×
    peak²: a camera circling back traces a loop) —
    its frames were tissue motion, the odometry pins them to r (static factors) and
    re-labels them, and the **envelope** — ``envelope_margin`` × the largest returned
    peak — keeps later excursions of that size closed as they happen.

    Failure modes: a camera that moves out and back along a line to within
    ``return_fraction`` of its excursion inside the window, over tissue that
    deforms enough to look non-rigid, is taken for tissue; a camera motion that
    stays inside the learned envelope is held until it leaves it (the displacement
    up to the envelope is lost, not drifted into); without tracks that live from r
    (fewer than ``return_min_tracks``) nothing is learned and the frame gate alone
    decides.

    Args:
        gate_cfg: :class:`~t2m.config.GateConfig` (``return_window`` 0 switches this off).
        focal: focal length of the tracked images, px (the floor ``open_angle · f``).
    """

    def __init__(self, gate_cfg: Any, focal: float):
        self.cfg = gate_cfg
        self.floor_px = float(gate_cfg.open_angle * focal)
        self.enabled = int(gate_cfg.return_window) > 0
        self.envelope_px = float("nan")
        self._rest: tuple[int, np.ndarray, np.ndarray] | None = None  # (frame, track ids, their pixels)
        self._excursion: list[int] = []  # frames since the rest frame (the first one opened the gate)
        self._peak = 0.0
        self._accepted = False  # the current excursion outlived the window (or was rigid, or looped): camera motion
        self._vector = np.full(2, np.nan)  # the last measured median displacement vector from rest, px
        self._path: list[np.ndarray] = []  # the excursion's displacement vectors
        self._nonrigid: list[float] = []  # residual / rigid flow of its opened frames

    @property
    def rest_frame(self) -> int | None:
        """The rest frame r (None before the first frame)."""
        return None if self._rest is None else self._rest[0]

    def measure(self, ids: Any, uv: Any) -> float:
        """``return_px`` of the current frame: median displacement of the tracks alive since r (NaN: too few)."""
        self._vector = np.full(2, np.nan)
        if self._rest is None or not self.enabled:
            return float("nan")
        i_rest, i_cur = self._alive(ids)
        if len(i_cur) < int(self.cfg.return_min_tracks):
            return float("nan")
        d = np.asarray(uv, np.float64)[i_cur] - self._rest[2][i_rest]
        self._vector = np.median(d, axis=0)
        return float(np.median(np.hypot(d[:, 0], d[:, 1])))

    def _alive(self, ids: Any) -> tuple[np.ndarray, np.ndarray]:
        """Indices into the rest frame's tracks and into ``ids`` of the tracks alive in both."""
        _, i_rest, i_cur = np.intersect1d(self._rest[1], np.asarray(ids, np.int64), assume_unique=True,
                                          return_indices=True)
        return i_rest, i_cur

    def within_envelope(self, return_px: float) -> bool:
        """The frame's displacement from rest is inside the learned envelope (no excursion under way)."""
        return bool(not self._excursion and np.isfinite(self.envelope_px) and np.isfinite(return_px)
                    and return_px < self.envelope_px)

    def update(self, frame: int, moving: bool, ids: Any, uv: Any, return_px: float,
               nonrigid: float = float("nan")) -> list[int]:
        """Record frame ``frame`` (its final-for-now decision); returns the frames of an excursion that returned.

        ``nonrigid``: the frame's residual / rigid flow (:class:`GateResult`), NaN when not measured. The caller
        pins the frames returned to :attr:`rest_frame` (read before this call) and re-labels them.
        """
        if not self.enabled:
            return []
        if self._rest is None:
            self._set_rest(frame, ids, uv)
            return []
        if self._excursion:
            return self._follow(frame, moving, ids, uv, return_px, nonrigid)
        if moving:
            self._excursion, self._peak, self._accepted = [frame], _finite(return_px), False
            self._path, self._nonrigid = [self._vector.copy()], [nonrigid]
            return []
        # at rest: move the rest frame forward while its tracks run out (never while an excursion is open)
        alive = np.isfinite(return_px)
        if not alive or return_px <= self._close_px(self._largest_returned()):
            self._maybe_refresh(frame, ids, uv, alive)
        return []

    def _follow(self, frame: int, moving: bool, ids: Any, uv: Any, return_px: float, nonrigid: float) -> list[int]:
        self._excursion.append(frame)
        self._path.append(self._vector.copy())
        if moving:
            self._nonrigid.append(nonrigid)
        if not np.isfinite(return_px) or frame - self._excursion[0] >= int(self.cfg.return_window):
            self._accepted = True  # no return measured in time: the excursion stands as camera motion
        if self._accepted:
            if not moving:  # the camera rests again: a new rest frame
                self._excursion, self._peak = [], 0.0
                self._set_rest(frame, ids, uv)
            return []
        self._peak = max(self._peak, return_px)
        if self._peak >= 2.0 * self.floor_px and return_px <= self._close_px(self._peak):
            if not self._tissue_like():  # a rigid motion, or a loop: a camera that came back
                self._accepted = True
                return []
            frames = self._excursion
            peak = self._peak
            self.envelope_px = max(_finite(self.envelope_px), float(self.cfg.envelope_margin) * peak)
            self._excursion, self._peak = [], 0.0
            return frames
        return []

    def _tissue_like(self) -> bool:
        """The returned excursion moved like tissue: not rigid (residual / rigid flow at least
        ``return_min_nonrigid``, where measured) and out and back, not round a loop (the area its displacement
        path encloses at most ``return_max_loop`` × its peak²)."""
        ratios = np.asarray(self._nonrigid, np.float64)
        ratios = ratios[np.isfinite(ratios)]
        if ratios.size and float(np.median(ratios)) < float(self.cfg.return_min_nonrigid):
            return False
        path = np.array([np.zeros(2)] + [v for v in self._path if np.isfinite(v).all()] + [np.zeros(2)])
        area = 0.5 * abs(float(np.sum(path[:-1, 0] * path[1:, 1] - path[1:, 0] * path[:-1, 1])))
        return area <= float(self.cfg.return_max_loop) * self._peak ** 2

    def _close_px(self, peak: float) -> float:
        return max(self.floor_px, float(self.cfg.return_fraction) * peak)

    def _largest_returned(self) -> float:
        """The largest peak of the excursions that returned so far, px (0 before the first)."""
        return self.envelope_px / float(self.cfg.envelope_margin) if np.isfinite(self.envelope_px) else 0.0

    def _maybe_refresh(self, frame: int, ids: Any, uv: Any, alive: bool) -> None:
        n_alive = len(self._alive(ids)[1])
        if not alive or n_alive < max(2 * int(self.cfg.return_min_tracks), len(self._rest[1]) // 3):
            self._set_rest(frame, ids, uv)

    def _set_rest(self, frame: int, ids: Any, uv: Any) -> None:
        self._rest = (int(frame), np.array(ids, np.int64), np.array(uv, np.float64).reshape(-1, 2))


def judge_return(returns: TissueReturn, gate: MotionGate, result: GateResult, ids: Any, uv: Any) -> None:
    """Fill ``result``'s displacement from rest and envelope; close a gate opened inside the envelope.

    ``ids``, ``uv``: the frame's live tracks. Sets ``result.gate_online`` (the decision as it stands now).
    """
    result.return_px = returns.measure(ids, uv)
    result.envelope_px = returns.envelope_px
    if result.gate and returns.within_envelope(result.return_px):
        result.gate, result.reason = False, "within_envelope"
        gate.close()
    result.gate_online = result.gate


def _finite(x: float) -> float:
    return float(x) if np.isfinite(x) else 0.0
