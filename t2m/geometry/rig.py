"""The stereo rig and its frames: the data types the front end, io and the synthetic scenes share.

* :class:`StereoCalibration` — intrinsics and extrinsics of a stereo rig in SI
  units, with :func:`make_calibration` (an ideal rectified rig) and
  :func:`validate_calibration` (its contract). Files: :mod:`t2m.io.calibration`.
* :class:`MonoCalibration` — one camera (the monocular mode, ``docs/monocular.md``).
* :class:`Frame` — one stereo frame as a source yields it. Files:
  :mod:`t2m.io.sources`.

Pure data: nothing here opens a file. Conventions in ``DESIGN.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from t2m.errors import CalibrationError, InputError

__all__ = ["StereoCalibration", "MonoCalibration", "Frame", "make_calibration", "validate_calibration",
           "validate_mono_calibration", "rig_problems", "calibration_warnings", "ROTATION_ORTHO_TOL",
           "RECTIFIED_R_TOL"]

#: Largest accepted ``max|R^T R - I|`` (files store R with a few digits only).
ROTATION_ORTHO_TOL = 1e-4
#: A focal length above this many times the larger image side (a field of view under 0.06 deg) is no lens: an error.
MAX_FOCAL_PER_SIDE = 1000.0
#: What an endoscope's rig looks like. Outside the baseline range :func:`rig_problems` reports it (the
#: readers refuse it unless the rig is declared another kind); outside the field of view range
#: :func:`calibration_warnings` warns (the values are still used).
PLAUSIBLE_BASELINE_M = (0.5e-3, 50e-3)
PLAUSIBLE_FOV_DEG = (10.0, 170.0)
#: Largest angle between the two cameras of a stereo endoscope, degrees: their axes are parallel or
#: toed in by a few degrees (a 150 deg "rotation" is a file in another convention or of another rig).
MAX_STEREO_ANGLE_DEG = 30.0
#: Largest ratio of the two cameras' focal lengths (either way): the two lenses of one endoscope are a pair.
MAX_FOCAL_RATIO = 1.5
#: Largest pixel aspect ratio fx / fy (either way): square pixels give 1, one field of an interlaced
#: video (half the lines) about 2.
MAX_ASPECT = 2.5
#: ``R`` closer than this to the identity (max abs entry difference) and no
#: distortion make a rig "rectified-looking".
RECTIFIED_R_TOL = 1e-6


@dataclass(frozen=True)
class StereoCalibration:
    """Intrinsics and extrinsics of a stereo rig, in SI units.

    Attributes:
        image_size: (width, height) in pixels of each view.
        K_left: (3, 3) float64 intrinsics of the left camera.
        dist_left: (n,) float64 OpenCV distortion coefficients
            (k1, k2, p1, p2[, k3[, k4, k5, k6]]) of the left camera.
        K_right: (3, 3) float64 intrinsics of the right camera.
        dist_right: (n,) float64 distortion of the right camera.
        R: (3, 3) float64 rotation, left camera to right camera.
        T: (3,) float64 translation in metres, ``X_right = R @ X_left + T``.
        source: the file the calibration was read from, if any.
    """

    image_size: tuple[int, int]
    K_left: np.ndarray
    dist_left: np.ndarray
    K_right: np.ndarray
    dist_right: np.ndarray
    R: np.ndarray
    T: np.ndarray
    source: Path | None = field(default=None, compare=False)

    @property
    def baseline(self) -> float:
        """Distance between the two optical centres, metres."""
        return float(np.linalg.norm(self.T))

    @property
    def T_right_left(self) -> np.ndarray:
        """(4, 4) float64 pose mapping left-camera points to the right camera."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.T
        return T

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient of either camera is nonzero."""
        return bool(np.any(np.asarray(self.dist_left) != 0) or np.any(np.asarray(self.dist_right) != 0))

    @property
    def looks_rectified(self) -> bool:
        """True when ``R`` is the identity (to :data:`RECTIFIED_R_TOL`) and there is no distortion.

        Such a rig needs no rectification maps beyond an identity remap.
        """
        return bool(np.max(np.abs(np.asarray(self.R) - np.eye(3))) <= RECTIFIED_R_TOL and not self.has_distortion)

    def resized(self, width: int, height: int) -> "StereoCalibration":
        """The same rig seen through images resized to ``width`` x ``height`` pixels.

        Intrinsics scale about pixel corners, with the OpenCV pixel-centre
        convention (a pixel's centre at integer coordinates):
        ``x' = s_x (x + 0.5) - 0.5``, ``f_x' = s_x f_x`` (same in y).
        Distortion (in normalised coordinates) and extrinsics are unchanged.

        Args:
            width: new image width, px (> 0).
            height: new image height, px (> 0).

        Returns:
            A new :class:`StereoCalibration` with ``image_size == (width, height)``.

        Example:
            >>> c = make_calibration((640, 480), fx=500.0, baseline=0.005)
            >>> float(c.resized(320, 240).K_left[0, 2])  # the image centre stays the centre
            159.5
        """
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise InputError(f"resized: width and height must be positive, got {width}x{height}")
        w0, h0 = self.image_size
        sx, sy = width / w0, height / h0

        def scale(K: np.ndarray) -> np.ndarray:
            K2 = np.array(K, dtype=np.float64, copy=True)
            K2[0, 0] *= sx
            K2[0, 1] *= sx
            K2[1, 1] *= sy
            K2[0, 2] = sx * (K[0, 2] + 0.5) - 0.5
            K2[1, 2] = sy * (K[1, 2] + 0.5) - 0.5
            return K2

        return replace(self, image_size=(width, height), K_left=scale(self.K_left), K_right=scale(self.K_right))

    def summary(self) -> dict[str, Any]:
        """A JSON-ready description of the rig (left camera intrinsics).

        Returns:
            dict with ``width``, ``height`` (px), ``fx``, ``fy``, ``cx``, ``cy``
            (px, left camera), ``baseline_m`` (m), ``fB_px_m`` (f_x times the
            baseline, px·m: disparity d px is depth ``fB_px_m / d`` m on a
            rectified rig), ``distortion`` (bool), ``rectified_like`` (bool,
            see :attr:`looks_rectified`) and ``source`` (str or None).
        """
        K = self.K_left
        return {
            "width": int(self.image_size[0]),
            "height": int(self.image_size[1]),
            "fx": float(K[0, 0]),
            "fy": float(K[1, 1]),
            "cx": float(K[0, 2]),
            "cy": float(K[1, 2]),
            "baseline_m": self.baseline,
            "fB_px_m": float(K[0, 0]) * self.baseline,
            "distortion": self.has_distortion,
            "rectified_like": self.looks_rectified,
            "source": None if self.source is None else str(self.source),
        }


def make_calibration(
    image_size: tuple[int, int],
    fx: float,
    baseline: float,
    fy: float | None = None,
    cx: float | None = None,
    cy: float | None = None,
) -> StereoCalibration:
    """An ideal rectified rig: identical pinhole cameras, no distortion, right camera at +x.

    Args:
        image_size: (width, height), px.
        fx: focal length, px; ``fy`` defaults to ``fx``.
        baseline: metres (> 0); ``T = (-baseline, 0, 0)`` (OpenCV convention).
        cx, cy: principal point, px; default the image centre ``(w - 1) / 2``.
    """
    w, h = int(image_size[0]), int(image_size[1])
    fy = fx if fy is None else fy
    cx = (w - 1) / 2.0 if cx is None else cx
    cy = (h - 1) / 2.0 if cy is None else cy
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    calib = StereoCalibration(
        image_size=(w, h),
        K_left=K,
        dist_left=np.zeros(5),
        K_right=K.copy(),
        dist_right=np.zeros(5),
        R=np.eye(3),
        T=np.array([-float(baseline), 0.0, 0.0]),
    )
    return validate_calibration(calib, "make_calibration")


def _complaint(calib: Any, where: str | Path | None) -> Callable[[str], CalibrationError]:
    """The error maker of a validation: ``CalibrationError("<where>: <problem>")``, where = the file if known."""
    where = where if where is not None else (calib.source if calib.source is not None else "calibration")
    return lambda problem: CalibrationError(f"{where}: {problem}")


def _checked_size(calib: Any, bad: Callable[[str], CalibrationError]) -> tuple[int, int]:
    """``calib.image_size`` as positive (width, height) ints."""
    try:
        w, h = (int(v) for v in calib.image_size)
    except (TypeError, ValueError):
        raise bad(f"image size must be (width, height), got {calib.image_size!r}") from None
    if w <= 0 or h <= 0:
        raise bad(f"image size must be positive, got {w}x{h}")
    return w, h


def validate_calibration(calib: StereoCalibration, where: str | Path | None = None) -> StereoCalibration:
    """Check a calibration's contract and return it with float64 arrays.

    Args:
        calib: the calibration to check.
        where: the file (or argument) named in error messages; defaults to
            ``calib.source``.

    Raises:
        CalibrationError: non-positive size or focal length, a focal length over
            :data:`MAX_FOCAL_PER_SIDE` x the image side, non-finite values, wrong
            shapes, or ``R`` not a rotation.
    """
    bad = _complaint(calib, where)
    w, h = _checked_size(calib, bad)
    arrays = _checked_arrays(calib, bad)
    for name in ("K_left", "K_right"):
        _check_intrinsics(name, arrays[name], max(w, h), bad)
    R = arrays["R"]
    ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if ortho > ROTATION_ORTHO_TOL:
        raise bad(f"R is not orthonormal (max |R^T R - I| = {ortho:.3g} > {ROTATION_ORTHO_TOL:g})")
    if np.linalg.det(R) <= 0:
        raise bad(f"R is a reflection, not a rotation (det R = {np.linalg.det(R):.6g})")
    if np.linalg.norm(arrays["T"]) == 0:
        raise bad("T is zero: the two cameras coincide (baseline 0)")
    return replace(calib, image_size=(w, h), **arrays)


def _checked_arrays(calib: StereoCalibration, bad: Any) -> dict[str, np.ndarray]:
    """K_left, K_right, R, T and the distortions as float64, shapes and finiteness checked."""
    arrays = {}
    for name, shape in (("K_left", (3, 3)), ("K_right", (3, 3)), ("R", (3, 3)), ("T", (3,))):
        a = np.asarray(getattr(calib, name), dtype=np.float64)
        if name == "T":
            a = a.reshape(-1) if a.size == 3 else a
        if a.shape != shape:
            raise bad(f"{name} must have shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise bad(f"{name} has non-finite values")
        arrays[name] = a
    for name in ("dist_left", "dist_right"):
        d = np.asarray(getattr(calib, name), dtype=np.float64).reshape(-1)
        if d.size not in (0, 4, 5, 8, 12, 14):
            raise bad(f"{name} must have 4, 5, 8, 12 or 14 coefficients (OpenCV), got {d.size}")
        if not np.all(np.isfinite(d)):
            raise bad(f"{name} has non-finite values")
        arrays[name] = d
    return arrays


def _check_intrinsics(name: str, K: np.ndarray, side: int, bad: Any) -> None:
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise bad(f"{name}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if max(K[0, 0], K[1, 1]) > MAX_FOCAL_PER_SIDE * side:
        raise bad(f"{name}: focal length fx={K[0, 0]:.6g}, fy={K[1, 1]:.6g} px is implausible for an image "
                  f"{side} px wide or high (more than {MAX_FOCAL_PER_SIDE:g} x its side)")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise bad(f"{name} must be upper triangular with last row [0, 0, 1], got {K.tolist()}")


def _aspect_problem(name: str, K: np.ndarray) -> str | None:
    aspect = float(K[0, 0] / K[1, 1])
    if not 1.0 / MAX_ASPECT <= aspect <= MAX_ASPECT:
        return (f"{name}: fx / fy = {K[0, 0]:.6g} / {K[1, 1]:.6g} = {aspect:.3g}, no camera's pixels are that far "
                f"from square (limit {1.0 / MAX_ASPECT:.2g}..{MAX_ASPECT:g})")
    return None


def rig_problems(calib: "StereoCalibration | MonoCalibration") -> list[str]:
    """What no stereo endoscope can be, in a calibration that passed :func:`validate_calibration`.

    Each a sentence naming the number (empty: nothing): the cameras rotated apart by more than
    :data:`MAX_STEREO_ANGLE_DEG`, focal lengths of the two cameras differing by more than
    :data:`MAX_FOCAL_RATIO`, a pixel aspect ratio fx / fy beyond :data:`MAX_ASPECT` either way, a
    baseline outside :data:`PLAUSIBLE_BASELINE_M`. A :class:`MonoCalibration` is checked for its
    aspect ratio only. The readers (:mod:`t2m.io.calibration`) refuse these for an endoscope and
    log them as warnings for another rig.

    Example:
        >>> rig_problems(make_calibration((640, 480), fx=500.0, baseline=0.005))
        []
        >>> rig_problems(make_calibration((640, 480), fx=500.0, baseline=6.0))[0][:31]
        'baseline 6000 mm is outside 0.5'
    """
    names = ("K_left", "K_right") if hasattr(calib, "K_right") else ("K",)
    Ks = {n: np.asarray(getattr(calib, n), np.float64) for n in names}
    out = [p for p in (_aspect_problem(n, K) for n, K in Ks.items()) if p is not None]
    if len(Ks) == 1:
        return out
    R = np.asarray(calib.R, np.float64)
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
    if angle > MAX_STEREO_ANGLE_DEG:
        out.append(f"R turns the right camera {angle:.4g} deg from the left, more than the {MAX_STEREO_ANGLE_DEG:g} "
                   "deg of any stereo endoscope")
    for i, axis in ((0, "fx"), (1, "fy")):
        ratio = float(Ks["K_right"][i, i] / Ks["K_left"][i, i])
        if not 1.0 / MAX_FOCAL_RATIO <= ratio <= MAX_FOCAL_RATIO:
            out.append(f"the right camera's {axis} ({Ks['K_right'][i, i]:.6g} px) is {ratio:.3g} x the left's "
                       f"({Ks['K_left'][i, i]:.6g} px), beyond the {MAX_FOCAL_RATIO:g} x of a lens pair")
            break
    b = float(np.linalg.norm(np.asarray(calib.T, np.float64)))
    lo, hi = PLAUSIBLE_BASELINE_M
    if not lo <= b <= hi:
        out.append(f"baseline {b * 1e3:.4g} mm is outside {lo * 1e3:g}..{hi * 1e3:g} mm, implausible for a stereo "
                   "endoscope (is T in mm?)")
    return out


def calibration_warnings(calib: StereoCalibration) -> list[str]:
    """What looks odd for a stereo endoscope in a valid calibration, yet may be right (each a sentence).

    A horizontal field of view outside :data:`PLAUSIBLE_FOV_DEG` (10..170 deg) or a principal
    point outside the image. The readers log these with the file's name; what cannot be right
    is in :func:`rig_problems`.
    """
    w, h = (int(v) for v in calib.image_size)
    out = []
    for name in ("K_left", "K_right"):
        K = np.asarray(getattr(calib, name), np.float64)
        fov = float(np.degrees(2.0 * np.arctan2(w / 2.0, K[0, 0])))
        if not PLAUSIBLE_FOV_DEG[0] <= fov <= PLAUSIBLE_FOV_DEG[1]:
            out.append(f"{name}: fx = {K[0, 0]:.6g} px gives a {fov:.3g} deg field of view over {w} px, implausible "
                       f"for an endoscope ({PLAUSIBLE_FOV_DEG[0]:g}..{PLAUSIBLE_FOV_DEG[1]:g} deg)")
        if not (0.0 <= K[0, 2] <= w and 0.0 <= K[1, 2] <= h):
            out.append(f"{name}: principal point ({K[0, 2]:.6g}, {K[1, 2]:.6g}) px is outside the {w}x{h} image")
    return out


@dataclass(frozen=True)
class MonoCalibration:
    """Intrinsics of one camera (the monocular mode: the left view alone), SI units.

    Attributes:
        image_size: (width, height) in pixels.
        K: (3, 3) float64 intrinsics.
        dist: (n,) float64 OpenCV distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
        source: the file it was read from, if any.

    ``K_left`` / ``dist_left`` name the same arrays, so code that reads the left camera of a
    :class:`StereoCalibration` reads this one too.
    """

    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    source: Path | None = field(default=None, compare=False)

    @property
    def K_left(self) -> np.ndarray:
        return self.K

    @property
    def dist_left(self) -> np.ndarray:
        return self.dist

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is nonzero."""
        return bool(np.any(np.asarray(self.dist) != 0))

    @classmethod
    def left_of(cls, calib: StereoCalibration) -> "MonoCalibration":
        """The left camera of a stereo rig."""
        return validate_mono_calibration(cls(tuple(calib.image_size), np.asarray(calib.K_left, np.float64).copy(),
                                             np.asarray(calib.dist_left, np.float64).copy(), calib.source))

    def resized(self, width: int, height: int) -> "MonoCalibration":
        """The camera seen through images resized to ``width`` x ``height`` (as :meth:`StereoCalibration.resized`)."""
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise InputError(f"resized: width and height must be positive, got {width}x{height}")
        sx, sy = width / self.image_size[0], height / self.image_size[1]
        K = np.array(self.K, dtype=np.float64, copy=True)
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = sx * (self.K[0, 2] + 0.5) - 0.5
        K[1, 2] = sy * (self.K[1, 2] + 0.5) - 0.5
        return replace(self, image_size=(width, height), K=K)

    def summary(self) -> dict[str, Any]:
        """width, height, fx, fy, cx, cy, distortion, source."""
        K = self.K
        return {"width": int(self.image_size[0]), "height": int(self.image_size[1]), "fx": float(K[0, 0]),
                "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                "distortion": self.has_distortion, "source": None if self.source is None else str(self.source)}


def validate_mono_calibration(calib: MonoCalibration, where: str | Path | None = None) -> MonoCalibration:
    """Check a :class:`MonoCalibration` (as :func:`validate_calibration`) and return it with float64 arrays.

    Raises:
        CalibrationError: non-positive size or focal length, non-finite values, wrong shapes.
    """
    bad = _complaint(calib, where)
    w, h = _checked_size(calib, bad)
    K = np.asarray(calib.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise bad(f"K must be a finite 3x3 matrix, got shape {K.shape}")
    _check_intrinsics("K", K, max(w, h), bad)
    d = np.asarray(calib.dist, dtype=np.float64).reshape(-1)
    if d.size not in (0, 4, 5, 8, 12, 14):
        raise bad(f"distortion must have 4, 5, 8, 12 or 14 coefficients (OpenCV), got {d.size}")
    if not np.all(np.isfinite(d)):
        raise bad("distortion has non-finite values")
    return replace(calib, image_size=(w, h), K=K, dist=d)


@dataclass(frozen=True)
class Frame:
    """One stereo frame.

    Attributes:
        index: position in the source, 0-based.
        left: (H, W, 3) float32 RGB in [0, 1], left view.
        right: (H, W, 3) float32 RGB in [0, 1], right view (None in the monocular mode).
        mask: (H, W) bool, True = tissue (usable pixel), or None without masks.
        timestamp: seconds or frame index (the frame index for every layout here).
    """

    index: int
    left: np.ndarray
    right: np.ndarray | None
    mask: np.ndarray | None
    timestamp: float
