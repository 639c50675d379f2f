"""Pose-prior perturbation: the noisy priors of the paper's robustness experiment.

The paper perturbs the ground-truth poses "per frame, first frame clean" at two
levels: **light** σ_t = 0.6 mm, σ_r = 0.6°; **heavy** σ_t = 6 mm, σ_r = 0.6°.
:func:`perturb_poses` implements the model of the public Track2Map code
(``scripts/perturb_stereomis_groundtruth.py``, configs ``noisy_pose_1x`` /
``noisy_pose_10x``), which is what produced the published numbers:

``model="uniform"`` (default, the public code)
    For every frame i > 0, independently (i.i.d., no drift):

    - translation: ``t_i' = t_i + δ``, each component of δ (world frame)
      uniform in ``[-2 σ_t, +2 σ_t]`` (``motion_iid_trans_scale`` = 2.0);
    - rotation: ``R_i' = R(a, θ) · R_i`` (left-multiplied, i.e. a rotation
      about an axis in world coordinates applied to the camera-to-world
      rotation), axis ``a`` uniform on the unit sphere, angle θ uniform in
      ``[-1.8 σ_r, +1.8 σ_r]`` (``motion_iid_rot_scale`` = 1.8).

    So **σ here is a range scale, not a Gaussian standard deviation**: the
    per-axis translation noise has standard deviation ``2 σ_t / √3 ≈ 1.155 σ_t``
    and the rotation angle ``|θ|`` is uniform on ``[0, 1.8 σ_r]`` (mean
    ``0.9 σ_r``, at most 1.08° for σ_r = 0.6°).

``model="gaussian"`` (an alternative, the textbook reading of "σ")
    translation components ~ N(0, σ_t²) and a rotation vector with components
    ~ N(0, σ_r²) (world frame), ``R_i' = Exp(φ) · R_i``.

Both models share the public code's motion handling, decided on the **clean**
consecutive poses (thresholds in metres and degrees):

- frame 0 is kept clean;
- a *stationary* frame (``‖t_i − t_{i-1}‖ ≤ 5e-5 m`` and rotation change
  ``≤ 0.02°``) repeats the previous **noisy** pose exactly and draws nothing, so
  the prior of a static camera does not jitter;
- a *pure rotation* (translation change ``≤ 5e-5 m``, rotation change
  ``> 0.02°``) keeps the previous noisy translation and only gets rotation
  noise.

Differences from the public script: the random numbers come from a seeded
:class:`numpy.random.Generator` (the script uses Python's ``random`` with a
per-sequence seed), so the same seed gives the same poses here but not the
script's exact values; the distribution and the per-frame logic are the same.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.geometry.se3 import so3_exp, so3_log
from t2m.options import NoiseLevel, NoiseModel, choices

NOISE_MODELS = choices(NoiseModel)


@dataclass(frozen=True)
class NoiseSpec:
    """A pose-noise setting (defaults: the public code's light level).

    Attributes:
        sigma_t: translation scale σ_t, m.
        sigma_r_deg: rotation scale σ_r, degrees.
        model: ``uniform`` (public code) or ``gaussian`` (see the module docstring).
        trans_range_scale: uniform translation half-range in units of σ_t (public: 2.0).
        rot_range_scale: uniform angle half-range in units of σ_r (public: 1.8).
        noise_first: also perturb frame 0 (the paper keeps it clean).
        freeze_stationary: a stationary frame repeats the previous noisy pose.
        stationary_trans: translation change at or below which a frame is stationary, m.
        stationary_rot_deg: rotation change at or below which a frame is stationary, degrees.
        lock_pure_rotation: a pure rotation keeps the previous noisy translation.
        pure_rotation_trans: translation change at or below which a rotating frame is a pure rotation, m.
        pure_rotation_rot_deg: rotation change above which a still frame is a pure rotation, degrees.
    """

    sigma_t: float = 0.0006
    sigma_r_deg: float = 0.6
    model: NoiseModel = "uniform"
    trans_range_scale: float = 2.0
    rot_range_scale: float = 1.8
    noise_first: bool = False
    freeze_stationary: bool = True
    stationary_trans: float = 5e-5
    stationary_rot_deg: float = 0.02
    lock_pure_rotation: bool = True
    pure_rotation_trans: float = 5e-5
    pure_rotation_rot_deg: float = 0.02

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


#: The paper's levels (public configs noisy_pose_1x / noisy_pose_10x).
NOISE_LEVELS: dict[NoiseLevel, NoiseSpec] = {
    "light": NoiseSpec(sigma_t=0.0006, sigma_r_deg=0.6),
    "heavy": NoiseSpec(sigma_t=0.006, sigma_r_deg=0.6),
}


def noise_spec(level: str | NoiseSpec, model: str | None = None, **overrides: Any) -> NoiseSpec:
    """A :class:`NoiseSpec` from a level name (``light`` | ``heavy``) or a spec, with overrides.

    Raises:
        InputError: an unknown level or model, a negative scale.
    """
    if isinstance(level, NoiseSpec):
        spec = level
    elif level in NOISE_LEVELS:
        spec = NOISE_LEVELS[level]
    else:
        raise InputError(f"noise level {level!r}: expected one of {', '.join(NOISE_LEVELS)}")
    if model is not None:
        overrides["model"] = model
    spec = replace(spec, **{k: v for k, v in overrides.items() if v is not None})
    if spec.model not in NOISE_MODELS:
        raise InputError(f"noise model {spec.model!r}: expected one of {', '.join(NOISE_MODELS)}")
    for name in ("sigma_t", "sigma_r_deg", "trans_range_scale", "rot_range_scale"):
        v = float(getattr(spec, name))
        if not np.isfinite(v) or v < 0:
            raise InputError(f"noise {name} must be a finite number >= 0, got {v}")
    return spec


def _random_axis(rng: np.random.Generator) -> np.ndarray:
    """Uniform on the unit sphere (z uniform, azimuth uniform: Archimedes)."""
    z = rng.uniform(-1.0, 1.0)
    theta = rng.uniform(0.0, 2.0 * np.pi)
    r = np.sqrt(max(0.0, 1.0 - z * z))
    return np.array([r * np.cos(theta), r * np.sin(theta), z])


def perturb_poses(T_w_c: Any, level: str | NoiseSpec = "light", seed: int | np.random.Generator = 0,
                  model: str | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Add the paper's per-frame pose noise to a trajectory.

    Args:
        T_w_c: (N, 4, 4) float64 clean camera-to-world poses, metres.
        level: ``"light"``, ``"heavy"`` or a :class:`NoiseSpec`.
        seed: an int seed or a :class:`numpy.random.Generator` (consumed).
        model: ``"uniform"`` | ``"gaussian"``; None keeps the level's (uniform).

    Returns:
        T_w_c_noisy: (N, 4, 4) float64.
        info: ``stationary`` (N,) bool (frames that repeat the previous noisy
        pose), ``pure_rotation`` (N,) bool, ``trans_err_m`` (N,) and
        ``rot_err_deg`` (N,) of each noisy pose against the clean one, and
        ``spec`` (the :class:`NoiseSpec` as a dict).

    Raises:
        InputError: poses of the wrong shape or not finite, a bad level/model.

    Example:
        >>> T = np.tile(np.eye(4), (3, 1, 1)); T[:, 0, 3] = [0.0, 0.001, 0.002]
        >>> noisy, info = perturb_poses(T, "light", seed=1)
        >>> bool(np.array_equal(noisy[0], T[0]))
        True
    """
    spec = noise_spec(level, model)
    T = np.asarray(T_w_c, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
        raise InputError(f"perturb_poses: T_w_c must have shape (N, 4, 4) with N >= 1, got {np.shape(T_w_c)}")
    if not np.all(np.isfinite(T)):
        raise InputError("perturb_poses: T_w_c has non-finite values")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    n = len(T)
    sig_r = np.radians(spec.sigma_r_deg)
    out = T.copy()
    # motion between consecutive clean poses decides stationary / pure-rotation frames
    dt = np.r_[np.inf, np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)]
    dr = np.r_[np.inf, np.degrees(np.linalg.norm(
        so3_log(np.einsum("nij,nkj->nik", T[1:, :3, :3], T[:-1, :3, :3])), axis=1))] if n > 1 else np.full(1, np.inf)
    stationary = spec.freeze_stationary & (dt <= spec.stationary_trans) & (dr <= spec.stationary_rot_deg)
    pure_rot = (spec.lock_pure_rotation & ~stationary & (dt <= spec.pure_rotation_trans)
                & (dr > spec.pure_rotation_rot_deg) & np.isfinite(dr))
    for i in range(n):
        if i == 0 and not spec.noise_first:
            continue
        if stationary[i]:
            out[i] = out[i - 1]
            continue
        # draw order as the public script: translation (unless locked), then rotation
        if pure_rot[i]:
            out[i, :3, 3] = out[i - 1, :3, 3]
        elif spec.model == "uniform":
            a = spec.trans_range_scale * spec.sigma_t
            out[i, :3, 3] = T[i, :3, 3] + rng.uniform(-a, a, size=3)
        else:
            out[i, :3, 3] = T[i, :3, 3] + rng.normal(0.0, spec.sigma_t, size=3)
        if spec.model == "uniform":
            b = spec.rot_range_scale * sig_r
            angle = rng.uniform(-b, b) if b > 0 else 0.0
            R_noise = so3_exp(_random_axis(rng) * angle) if angle != 0.0 else np.eye(3)
        else:
            R_noise = so3_exp(rng.normal(0.0, sig_r, size=3))
        out[i, :3, :3] = R_noise @ T[i, :3, :3]  # left-multiplied, as the public code
    trans_err = np.linalg.norm(out[:, :3, 3] - T[:, :3, 3], axis=1)
    rot_err = np.degrees(np.linalg.norm(so3_log(np.einsum("nij,nkj->nik", out[:, :3, :3], T[:, :3, :3])), axis=1))
    info = {"stationary": stationary, "pure_rotation": pure_rot, "trans_err_m": trans_err,
            "rot_err_deg": rot_err, "spec": spec.as_dict()}
    return out, info
