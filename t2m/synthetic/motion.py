"""Camera trajectories and tissue deformation of the synthetic scene (pure math).

Camera: the left camera's pose ``T_w_c(t)`` is a fixed smooth curve
``pose_at(s)`` evaluated at a *progress* ``s(t)`` (metres travelled):

* ``static``: ``s(t) = 0`` for every frame;
* ``moving``: ``s(t) = speed * t`` (constant speed along the curve);
* ``intermittent``: alternating segments of ``segment_frames`` frames, first
  static then moving; in a static segment ``s`` does not change at all (the
  poses are bitwise identical), in a moving segment it advances by
  ``speed * segment_frames`` with a velocity that ramps in and out smoothly
  (``g(x) = x - sin(2πx) / 2π``, zero velocity at both ends).

The curve is an ellipse in x, y with a z bob (amplitudes ``TRAVEL_AMPLITUDE``)
plus small rotations (``ROTATION_AMPLITUDE_DEG``), reparametrised by arc
length, starting at the identity: the world frame is the left camera of
frame 0 (OpenCV axes, the tissue lies ahead along +z).

Tissue: a material point with rest position ``X0`` and base-surface normal ``n0``
(the normal of the smooth curved surface under the bumps, so breathing hardly strains the tissue)
moves to ``X0 + d(X0, t)``:

* ``none``: ``d = 0`` exactly;
* ``breathing``: ``d = A sin(2π t / P) s(u, v) (cos α n0 + sin α e_u)``, with
  a smooth spatial gain ``s`` in [0.8, 1] and a 15° tangential tilt, so the
  largest displacement is ``A``;
* ``tool``: breathing plus a Gaussian dent ``-D(t) exp(-|uv - c|² / 2r²) n0``
  pressed by the tool tip, ``D(t) = dent_depth (0.6 - 0.4 cos(2π t / period))``;
* ``heartbeat``: a large patch (a rigid core of radius ``R`` around the image
  centre's material point, fading to rest over ``HEARTBEAT_RIM`` beyond it)
  slides along the surface and back once a beat,
  ``d = A (1 - cos(2π t / P)) / 2 · w(|uv|) · (cos β e_u + sin β n0)``: the
  coherent, returning motion of a heart under a still endoscope, with the rim
  of the view at rest.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from t2m.errors import InputError

TRAVEL_AMPLITUDE = np.array([0.008, 0.006, 0.004])  # ellipse semi-axes (x, y) and z bob amplitude of the camera path, m
ROTATION_AMPLITUDE_DEG = np.array([2.0, 2.0, 1.5])  # amplitude of each rotation-vector component, degrees
CURVE_SIGMA_STEP = 1e-3  # base-parameter step of the arc-length table (< 10 um of path)
BREATHING_TILT_DEG = 15.0  # tangential share of the breathing direction
BREATHING_GAIN_MIN = 0.8  # spatial gain of breathing varies in [min, 1] (~2 % strain at 2 mm)
BREATHING_GAIN_WAVELENGTH = 0.06  # m, wavelength of the spatial gain variation
DENT_MIN_FRACTION = 0.2  # the dent depth oscillates between this fraction of dent_depth and 1
HEARTBEAT_RIM = 0.008  # m, width over which the beating patch fades to rest
HEARTBEAT_LIFT_DEG = 20.0  # share of the beat along the normal (the patch bulges as it slides)


def smooth_ramp(x: np.ndarray | float) -> np.ndarray:
    """``g(x) = x - sin(2πx) / 2π`` on [0, 1]: g(0) = 0, g(1) = 1, g'(0) = g'(1) = 0."""
    x = np.asarray(x, dtype=np.float64)
    return x - np.sin(2.0 * np.pi * x) / (2.0 * np.pi)


def camera_progress(motion: str, frames: int, speed: float, segment_frames: int) -> np.ndarray:
    """Progress ``s(t)`` along the camera curve, metres, for each frame.

    Args:
        motion: ``static`` | ``moving`` | ``intermittent``.
        frames: number of frames T.
        speed: metres per frame while moving (mean over a moving segment).
        segment_frames: length of each static / moving segment (intermittent).

    Returns:
        (T,) float64, non-decreasing, ``s[0] = 0``; for ``intermittent`` the
        values within a static segment are identical (copied, not recomputed).
    """
    if frames < 1:
        raise InputError(f"camera_progress: frames must be >= 1, got {frames}")
    t = np.arange(frames, dtype=np.float64)
    if motion == "static":
        return np.zeros(frames)
    if motion == "moving":
        return speed * t
    if motion != "intermittent":
        raise InputError(f"camera_progress: unknown motion {motion!r}")
    if segment_frames < 1:
        raise InputError(f"camera_progress: segment_frames must be >= 1, got {segment_frames}")
    L = segment_frames
    s = np.zeros(frames)
    base = 0.0
    for i in range(1, frames):
        seg = i // L
        if seg % 2 == 0:  # static segment: exactly the previous value
            s[i] = s[i - 1]
            continue
        k = i - seg * L + 1  # 1..L inside the moving segment
        if k == 1:
            base = s[i - 1]
        s[i] = base + speed * L * float(smooth_ramp(k / L))
    return s


class CameraCurve:
    """Smooth left-camera path ``pose_at(s)`` parametrised by arc length ``s`` (m).

    Translation: an ellipse in a randomly oriented plane direction (semi-axes
    ``TRAVEL_AMPLITUDE[0]`` and ``[1]``) plus a slower bob along z
    (``TRAVEL_AMPLITUDE[2]``); its speed in the base parameter never drops below
    the short semi-axis, so after arc-length reparametrisation the path has no
    sharp turns (curvature radius >= ~4 mm). Rotation: a rotation vector with
    sinusoidal components of ``ROTATION_AMPLITUDE_DEG``. Both start at the identity.

    Args:
        rng: draws the orientation, phases and frequency ratios (consumed).
        length: the longest progress that will be asked for, metres.
    """

    def __init__(self, rng: np.random.Generator, length: float):
        self.theta = rng.uniform(0.0, np.pi)  # orientation of the ellipse in the image plane
        self.direction = rng.choice([-1.0, 1.0])  # clockwise or not
        self.phase = rng.uniform(0.0, 2.0 * np.pi, size=5)  # ellipse, z bob, 3 rotation components
        self.freq = np.concatenate([[1.0], rng.uniform(1.3, 1.9, size=1), rng.uniform(0.7, 1.6, size=3)])
        # Arc-length table on a fixed base-parameter grid, extended one turn at a time, so
        # the poses at a progress value do not depend on `length` (bitwise).
        per_turn = int(round(2.0 * np.pi / CURVE_SIGMA_STEP))
        turns = 1
        while True:
            sig = np.arange(turns * per_turn + 1) * CURVE_SIGMA_STEP
            p = self._translation_sigma(sig)
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            if arc[-1] >= length:
                break
            turns *= 2
        self._sigma = sig
        self._arc = arc

    def _translation_sigma(self, sig: np.ndarray) -> np.ndarray:
        ax, ay, az = TRAVEL_AMPLITUDE
        a = self.direction * sig + self.phase[0]
        a0 = self.phase[0]
        ex = ax * (np.cos(a) - np.cos(a0))
        ey = ay * (np.sin(a) - np.sin(a0))
        c, s = np.cos(self.theta), np.sin(self.theta)
        z = az * (np.sin(self.freq[1] * sig + self.phase[1]) - np.sin(self.phase[1]))
        return np.stack([c * ex - s * ey, s * ex + c * ey, z], axis=-1)

    def _rotvec_sigma(self, sig: np.ndarray) -> np.ndarray:
        a = np.deg2rad(ROTATION_AMPLITUDE_DEG)[None, :]
        w = self.freq[None, 2:]
        ph = self.phase[None, 2:]
        return a * (np.sin(w * sig[:, None] + ph) - np.sin(ph))

    def poses(self, progress: np.ndarray) -> np.ndarray:
        """Left-camera poses at arc lengths ``progress``.

        Args:
            progress: (T,) float64 metres.

        Returns:
            (T, 4, 4) float64 ``T_w_c``; equal progress values give bitwise
            equal poses.
        """
        progress = np.asarray(progress, dtype=np.float64)
        sig = np.interp(progress, self._arc, self._sigma)
        T = np.tile(np.eye(4), (len(sig), 1, 1))
        T[:, :3, :3] = Rotation.from_rotvec(self._rotvec_sigma(sig)).as_matrix()
        T[:, :3, 3] = self._translation_sigma(sig)
        # Copy poses of repeated progress values so static segments are bitwise identical
        # whatever the library does internally.
        for i in range(1, len(sig)):
            if progress[i] == progress[i - 1]:
                T[i] = T[i - 1]
        return T


def camera_moving_flags(T_w_c: np.ndarray) -> np.ndarray:
    """``moving[t] = T_w_c[t] != T_w_c[t-1]`` (any element), ``moving[0] = False``.

    Args:
        T_w_c: (T, 4, 4) float64.

    Returns:
        (T,) bool.
    """
    T_w_c = np.asarray(T_w_c)
    moving = np.zeros(len(T_w_c), dtype=bool)
    if len(T_w_c) > 1:
        moving[1:] = np.any(T_w_c[1:] != T_w_c[:-1], axis=(1, 2))
    return moving


def breathing_displacement(
    uv: np.ndarray,
    normal: np.ndarray,
    tangent: np.ndarray,
    t: float,
    amplitude: float,
    period: float,
    phase: np.ndarray,
) -> np.ndarray:
    """Breathing displacement of material points at frame ``t``.

    Args:
        uv: (..., 2) float64 material coordinates, m.
        normal: (..., 3) unit normals of the smooth base surface (towards the camera side).
        tangent: (..., 3) unit base-surface tangents along u.
        t: frame index (may be fractional).
        amplitude: peak displacement A, m.
        period: breathing period, frames.
        phase: (2,) phases of the spatial gain.

    Returns:
        (..., 3) float64 displacement, m; ``|d| <= amplitude``.
    """
    k = 2.0 * np.pi / BREATHING_GAIN_WAVELENGTH
    wave = 0.5 + 0.5 * np.sin(k * uv[..., 0] + phase[0]) * np.cos(0.8 * k * uv[..., 1] + phase[1])
    gain = BREATHING_GAIN_MIN + (1.0 - BREATHING_GAIN_MIN) * wave
    tilt = np.deg2rad(BREATHING_TILT_DEG)
    direction = np.cos(tilt) * normal + np.sin(tilt) * tangent
    b = np.sin(2.0 * np.pi * t / period)
    return (amplitude * b) * gain[..., None] * direction


def dent_depth_at(t: float, dent_depth: float, period: float) -> float:
    """Depth of the tool dent at frame ``t``, metres, in [DENT_MIN_FRACTION, 1] x dent_depth."""
    lo = DENT_MIN_FRACTION
    mid, half = (1.0 + lo) / 2.0, (1.0 - lo) / 2.0
    return float(dent_depth * (mid - half * np.cos(2.0 * np.pi * t / period)))


def dent_displacement(
    uv: np.ndarray, normal: np.ndarray, center_uv: np.ndarray, radius: float, depth: float
) -> np.ndarray:
    """Gaussian dent ``-depth exp(-|uv - c|² / 2 r²) n0`` (pressed away from the camera).

    Args:
        uv: (..., 2) material coordinates, m.
        normal: (..., 3) unit rest normals (towards the camera side).
        center_uv: (2,) dent centre, material coordinates.
        radius: Gaussian sigma r, m.
        depth: dent depth at the centre, m.

    Returns:
        (..., 3) float64 displacement, m.
    """
    r2 = np.sum((uv - center_uv) ** 2, axis=-1)
    return -(depth * np.exp(-r2 / (2.0 * radius * radius)))[..., None] * normal


def heartbeat_displacement(uv: np.ndarray, normal: np.ndarray, tangent: np.ndarray, t: float, amplitude: float,
                           period: float, radius: float) -> np.ndarray:
    """Heartbeat displacement of material points at frame ``t`` (module docstring), m; ``|d| <= amplitude``.

    Args:
        uv: (..., 2) material coordinates, m (the patch is centred on (0, 0)).
        normal, tangent: (..., 3) unit base-surface normals and u-tangents.
        t: frame index; ``d = 0`` at t = 0 and every ``period`` frames.
        amplitude: peak slide A, m.
        period: frames per beat.
        radius: radius of the rigid core, m.
    """
    r = np.hypot(uv[..., 0], uv[..., 1])
    x = np.clip((r - radius) / HEARTBEAT_RIM, 0.0, 1.0)
    window = 1.0 - x * x * (3.0 - 2.0 * x)  # 1 in the core, smoothstep to 0 across the rim
    beat = 0.5 * (1.0 - np.cos(2.0 * np.pi * t / period))
    lift = np.deg2rad(HEARTBEAT_LIFT_DEG)
    direction = np.cos(lift) * tangent + np.sin(lift) * normal
    return (amplitude * beat) * window[..., None] * direction
