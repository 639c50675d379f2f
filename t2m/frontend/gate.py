"""Motion gate: the circular spread of flow directions (paper §2.1, eq. 1).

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
from dataclasses import dataclass
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.options import GateWeighting, choices

__all__ = [
    "GateResult",
    "GATE_WEIGHTINGS",
    "circular_std",
    "motion_gate",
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
            ``"no_flow"`` or ``"too_few_tracks"``.
        sigma_theta_uniform: eq. 1 exactly as printed (unweighted), NaN when undefined.
        frame: frame index, when given.
    """

    sigma_theta: float
    R: float
    gate: bool
    median_flow_px: float
    n_tracks: int
    reason: str
    sigma_theta_uniform: float = float("nan")
    frame: int | None = None

    def row(self) -> dict[str, Any]:
        """A ``WS/gate.csv`` row (:func:`t2m.io.gate.write_gate_csv`): frame, sigma_theta, gate (0/1), median_flow_px."""
        return {"frame": self.frame, "sigma_theta": self.sigma_theta, "gate": int(self.gate),
                "median_flow_px": self.median_flow_px}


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
    a = np.asarray(prev, dtype=np.float64)
    b = np.asarray(cur, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape != b.shape:
        raise InputError(f"{fn}: prev and cur must both have shape (M, 2), got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise InputError(f"{fn}: prev and cur must be finite")
    m = a.shape[0]
    if weights is None:
        conf = np.ones(m)
    else:
        conf = np.asarray(weights, dtype=np.float64).reshape(-1)
        if conf.shape != (m,) or not np.isfinite(conf).all() or (conf < 0).any():
            raise InputError(f"{fn}: weights must be ({m},) finite and >= 0")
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
