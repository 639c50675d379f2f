"""Stereo rectification: ``cv2.stereoRectify`` maps built once per sequence.

A :class:`StereoRectifier` turns a raw (distorted, unrectified) stereo pair into
a rectified one: both views share the intrinsics :attr:`StereoRectifier.K`, rows
are epipolar lines, and a disparity ``d`` px (left x minus right x) is the
depth ``fB / d`` m in the rectified left camera, with ``fB`` taken from the
projection matrices (``fB = -P2[0, 3]``), never re-derived from the raw rig.

The rectified left camera differs from the raw one by the rotation ``R1``
(``X_rect = R1 X_raw``); ground-truth poses and tracks of the raw camera are
mapped with :attr:`StereoRectifier.T_rect_raw` and
:meth:`StereoRectifier.rectify_points_left`.

Persistence: :meth:`StereoRectifier.to_dict` / :meth:`StereoRectifier.from_dict`
turn a rectifier into the plain record of ``WS/rectification.json`` and back;
the file itself is written and read by :mod:`t2m.io.rectification`
(``write_rectification``, ``load_rectifier``, ``open_rectified``, which
re-opens the sequence with the same maps). See ``docs/frontend-stereo.md``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Iterator

import cv2
import numpy as np

from t2m.checks import as_mask
from t2m.errors import CalibrationError, InputError
from t2m.geometry.rig import Frame, StereoCalibration, validate_calibration
from t2m.geometry.se3 import se3_inverse
from t2m.imageops import rgb_to_grey, to_uint8

log = logging.getLogger(__name__)

#: Format version of the :meth:`StereoRectifier.to_dict` record (``rectification.json``).
RECTIFICATION_VERSION = 1
#: Largest deviation (px) of a remap from the pixel grid for which it is skipped as an identity.
IDENTITY_MAP_TOL_PX = 1e-4
#: Relative tolerance when checking a rebuilt rectification against the stored one.
REBUILD_RTOL = 1e-6
#: Lowe's ratio for the feature matches of :func:`vertical_offset`.
MATCH_RATIO = 0.75
#: Fewest matches for which :func:`vertical_offset` reports a figure.
MIN_OFFSET_MATCHES = 8


def _check_image(img: Any, name: str, size: tuple[int, int] | None, fn: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3)):
        raise InputError(f"{fn}: {name} must be (H, W) or (H, W, 3), got shape {a.shape}")
    if size is not None and (a.shape[1], a.shape[0]) != tuple(size):
        raise InputError(f"{fn}: {name} is {a.shape[1]}x{a.shape[0]}, expected {size[0]}x{size[1]}")
    return a


class StereoRectifier:
    """Rectification of one stereo rig, maps built once.

    Args:
        calib: the raw rig (:class:`~t2m.geometry.rig.StereoCalibration`).
        size: (width, height) of the rectified output, px, or None for the
            calibration's size. The intrinsics are rescaled to ``size`` first
            (:meth:`StereoCalibration.resized`, same aspect ratio expected) and
            images at the calibration's size are resized with ``INTER_AREA``
            before the remap.
        alpha: ``cv2.stereoRectify`` free scaling, 0 (only valid pixels, the
            image is zoomed) to 1 (every source pixel kept, black borders).

    Attributes:
        calibration: the raw rig at ``size`` (what the maps are built from).
        input_size: (width, height) of the calibration as given, px.
        size: (width, height) of the rectified images, px.
        R1, R2: (3, 3) float64 rotations raw camera -> rectified camera.
        P1, P2: (3, 4) float64 rectified projection matrices (left, right).
        Q: (4, 4) float64 disparity-to-depth matrix.
        K: (3, 3) float64 rectified intrinsics of both views (``P1[:, :3]``).
        fB: float, px·m, ``-P2[0, 3]``: depth = fB / disparity.
        baseline: float, m, ``fB / K[0, 0]``.
        valid_region: (H, W) bool, rectified left pixels whose source lies
            inside the raw left image.
        is_identity: True when both maps are the pixel grid (an already
            rectified rig): images then pass through unchanged.

    Raises:
        CalibrationError: an invalid calibration, or a vertical stereo rig
            (the right camera displaced mostly along y).

    Example:
        >>> from t2m.geometry.rig import make_calibration
        >>> r = StereoRectifier(make_calibration((64, 48), fx=50.0, baseline=0.005))
        >>> bool(r.is_identity), round(r.fB, 4), round(r.baseline, 4)
        (True, 0.25, 0.005)
    """

    def __init__(self, calib: StereoCalibration, size: tuple[int, int] | None = None, alpha: float = 0.0):
        calib = validate_calibration(calib)
        alpha = float(alpha)
        if not 0.0 <= alpha <= 1.0:
            raise InputError(f"StereoRectifier: alpha must be in [0, 1], got {alpha}")
        self.input_size = (int(calib.image_size[0]), int(calib.image_size[1]))
        if size is not None:
            size = (int(size[0]), int(size[1]))
            if size[0] <= 0 or size[1] <= 0:
                raise InputError(f"StereoRectifier: size must be positive WxH, got {size[0]}x{size[1]}")
            iw, ih = self.input_size
            if abs(iw * size[1] / ih - size[0]) > 1.0:
                raise InputError(
                    f"StereoRectifier: size {size[0]}x{size[1]} has another aspect ratio than the "
                    f"calibration's {iw}x{ih}; intrinsics cannot be rescaled across a crop"
                )
            if size != self.input_size:
                calib = calib.resized(*size)
        self.calibration = calib
        self.size = (int(calib.image_size[0]), int(calib.image_size[1]))
        self.alpha = alpha
        w, h = self.size

        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
            calib.K_left, calib.dist_left, calib.K_right, calib.dist_right, self.size,
            calib.R, np.asarray(calib.T, np.float64).reshape(3, 1),  # OpenCV 5 wants T as (3, 1)
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha, newImageSize=self.size,
        )
        if abs(P2[1, 3]) > abs(P2[0, 3]):
            raise CalibrationError(
                f"{calib.source or 'calibration'}: the right camera is displaced mostly vertically "
                f"(T = {np.round(calib.T * 1e3, 3).tolist()} mm); t2m supports horizontal stereo only"
            )
        self.R1, self.R2, self.P1, self.P2, self.Q = (np.asarray(m, np.float64) for m in (R1, R2, P1, P2, Q))
        self.K = self.P1[:, :3].copy()
        # Rectified right = left shifted by the baseline: P2[0, 3] = -f B (OpenCV's Tx < 0).
        self.fB = float(-self.P2[0, 3])
        if self.fB <= 0:
            raise CalibrationError(
                f"{calib.source or 'calibration'}: the right camera is on the left of the left one "
                f"(P2[0, 3] = {self.P2[0, 3]:.4g} > 0): swap the views"
            )
        self.baseline = self.fB / float(self.K[0, 0])

        # Float maps: sub-pixel exact for images, and a nearest lookup that rounds (not floors) for masks.
        self._map_left = cv2.initUndistortRectifyMap(calib.K_left, calib.dist_left, self.R1, self.P1, self.size,
                                                     cv2.CV_32FC1)
        self._map_right = cv2.initUndistortRectifyMap(calib.K_right, calib.dist_right, self.R2, self.P2, self.size,
                                                      cv2.CV_32FC1)
        gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        dev = max(
            float(np.max(np.abs(m[0] - gx))) + float(np.max(np.abs(m[1] - gy)))
            for m in (self._map_left, self._map_right)
        )
        self.is_identity = dev <= IDENTITY_MAP_TOL_PX
        mx, my = self._map_left
        self.valid_region = (mx >= -0.5) & (mx <= w - 0.5) & (my >= -0.5) & (my <= h - 0.5)

    # ------------------------------------------------------------------ geometry
    @property
    def T_rect_raw(self) -> np.ndarray:
        """(4, 4) float64 pose mapping raw left-camera points to the rectified left camera (rotation R1)."""
        T = np.eye(4)
        T[:3, :3] = self.R1
        return T

    @property
    def T_raw_rect(self) -> np.ndarray:
        """(4, 4) inverse of :attr:`T_rect_raw` (rectified left-camera points to the raw left camera); a copy."""
        return self._inverse().copy()

    def _inverse(self) -> np.ndarray:
        # R1 is fixed at construction: the inverse is computed once, not per converted pose
        if getattr(self, "_T_raw_rect", None) is None:
            self._T_raw_rect = se3_inverse(self.T_rect_raw)
        return self._T_raw_rect

    def to_rect(self, T_w_craw: Any) -> np.ndarray:
        """Camera-to-world pose(s) of the raw left camera → the rectified one: ``T_w_craw · T_raw_rect``."""
        return np.asarray(T_w_craw, np.float64) @ self._inverse()

    def to_raw(self, T_w_crect: Any) -> np.ndarray:
        """Camera-to-world pose(s) of the rectified left camera → the raw one: ``T_w_crect · T_rect_raw``."""
        return np.asarray(T_w_crect, np.float64) @ self.T_rect_raw

    @property
    def rectified_calibration(self) -> StereoCalibration:
        """The rectified rig: both views ``K``, no distortion, ``R = I``, ``T = (-baseline, 0, 0)``."""
        return StereoCalibration(
            image_size=self.size,
            K_left=self.K.copy(),
            dist_left=np.zeros(5),
            K_right=self.K.copy(),
            dist_right=np.zeros(5),
            R=np.eye(3),
            T=np.array([-self.baseline, 0.0, 0.0]),
            source=self.calibration.source,
        )

    def summary(self) -> dict[str, Any]:
        """A JSON-ready description: size, rectified fx/fy/cx/cy, baseline (m and mm), fB, identity."""
        return {
            "width": self.size[0],
            "height": self.size[1],
            "fx": float(self.K[0, 0]),
            "fy": float(self.K[1, 1]),
            "cx": float(self.K[0, 2]),
            "cy": float(self.K[1, 2]),
            "baseline_m": self.baseline,
            "baseline_mm": self.baseline * 1e3,
            "fB_px_m": self.fB,
            "alpha": self.alpha,
            "identity": bool(self.is_identity),
            "valid_fraction": float(self.valid_region.mean()),
        }

    # ------------------------------------------------------------------ images
    def _prepare(self, img: Any, name: str, fn: str) -> np.ndarray:
        a = _check_image(img, name, None, fn)
        got = (a.shape[1], a.shape[0])
        if got == self.size:
            return a
        if got == self.input_size:
            return cv2.resize(a, self.size, interpolation=cv2.INTER_AREA)
        raise InputError(
            f"{fn}: {name} is {got[0]}x{got[1]}, expected {self.size[0]}x{self.size[1]} "
            f"(or the calibration's {self.input_size[0]}x{self.input_size[1]})"
        )

    def rectify_pair(self, left: Any, right: Any) -> tuple[np.ndarray, np.ndarray]:
        """Rectify one stereo pair (bilinear).

        Args:
            left, right: (H, W, 3) or (H, W) images (float32 RGB in [0, 1] by
                convention), at :attr:`size` or at :attr:`input_size`.

        Returns:
            (left, right) rectified, at :attr:`size`, same dtype; pixels whose
            source is outside the raw image are 0.
        """
        left = self._prepare(left, "left", "rectify_pair")
        right = self._prepare(right, "right", "rectify_pair")
        if self.is_identity:
            return np.array(left, copy=True), np.array(right, copy=True)
        out = []
        for img, (mx, my) in ((left, self._map_left), (right, self._map_right)):
            out.append(cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0))
        return out[0], out[1]

    def rectify_mask(self, mask: Any) -> np.ndarray:
        """Rectify a left-view mask with the left map, nearest neighbour.

        Args:
            mask: (H, W) bool (True = tissue), at :attr:`size` or :attr:`input_size`.

        Returns:
            (H, W) bool at :attr:`size`; False where the source is outside the raw image.
        """
        m = np.asarray(mask)
        as_mask(m, "mask", "rectify_mask", cast=True)  # (H, W); the dtype is cast to uint8 as before
        m8 = m.astype(np.uint8)
        if (m.shape[1], m.shape[0]) == self.input_size and self.input_size != self.size:
            m8 = cv2.resize(m8, self.size, interpolation=cv2.INTER_NEAREST)
        m8 = self._prepare(m8, "mask", "rectify_mask")
        if self.is_identity:
            return m8 != 0
        mx, my = self._map_left
        return cv2.remap(m8, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0) != 0

    def _rectify_points(self, uv: Any, K: np.ndarray, dist: np.ndarray, R: np.ndarray, P: np.ndarray,
                        fn: str) -> np.ndarray:
        a = np.asarray(uv, dtype=np.float64)
        if a.shape[-1:] != (2,):
            raise InputError(f"{fn}: uv must have shape (..., 2), got {a.shape}")
        flat = a.reshape(-1, 2)
        finite = np.all(np.isfinite(flat), axis=1)
        out = np.full_like(flat, np.nan)
        if self.input_size != self.size:  # raw pixels at the calibration's size -> at self.size
            s = np.array(self.size, np.float64) / np.array(self.input_size, np.float64)
            flat = s * (flat + 0.5) - 0.5
        if finite.any():
            pts = cv2.undistortPoints(flat[finite].reshape(-1, 1, 2), K, dist, R=R, P=P)
            out[finite] = pts.reshape(-1, 2)
        return out.reshape(a.shape)

    def rectify_points_left(self, uv: Any) -> np.ndarray:
        """Map raw left-image pixels to rectified left-image pixels.

        Args:
            uv: (..., 2) pixel coordinates (x, y) in the raw left image at
                :attr:`input_size` (e.g. ground-truth tracks); NaN rows pass through.

        Returns:
            (..., 2) float64 rectified pixel coordinates (lens model inverted exactly).
        """
        c = self.calibration
        return self._rectify_points(uv, c.K_left, c.dist_left, self.R1, self.P1, "rectify_points_left")

    def rectify_points_right(self, uv: Any) -> np.ndarray:
        """As :meth:`rectify_points_left`, for raw right-image pixels."""
        c = self.calibration
        return self._rectify_points(uv, c.K_right, c.dist_right, self.R2, self.P2, "rectify_points_right")

    # ------------------------------------------------------------------ persistence
    def to_dict(self, source: str | Path | None = None) -> dict[str, Any]:
        """The JSON record of ``rectification.json`` (see ``docs/frontend-stereo.md``).

        Args:
            source: the sequence path the rectifier is for (stored as a string).
        """
        c = self.calibration
        return {
            "version": RECTIFICATION_VERSION,
            "source": None if source is None else str(source),
            "size": list(self.size),
            "alpha": self.alpha,
            "K": self.K.tolist(),
            "baseline_m": self.baseline,
            "fB_px_m": self.fB,
            "R1": self.R1.tolist(),
            "R2": self.R2.tolist(),
            "P1": self.P1.tolist(),
            "P2": self.P2.tolist(),
            "Q": self.Q.tolist(),
            "identity": bool(self.is_identity),
            "calibration": {
                "image_size": list(c.image_size),
                "K_left": np.asarray(c.K_left).tolist(),
                "dist_left": np.asarray(c.dist_left).reshape(-1).tolist(),
                "K_right": np.asarray(c.K_right).tolist(),
                "dist_right": np.asarray(c.dist_right).reshape(-1).tolist(),
                "R": np.asarray(c.R).tolist(),
                "T_m": np.asarray(c.T).reshape(-1).tolist(),
                "file": None if c.source is None else str(c.source),
            },
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str | Path = "rectification.json") -> "StereoRectifier":
        """Rebuild the rectifier of a :meth:`to_dict` record and check it reproduces the stored K and fB.

        Raises:
            InputError: a missing key, a wrong version, or a rebuild that does
                not match the record (another OpenCV version); names ``where``.
        """
        try:
            if data.get("version") != RECTIFICATION_VERSION:
                raise InputError(f"{where}: unsupported version {data.get('version')!r} "
                                 f"(expected {RECTIFICATION_VERSION})")
            c = data["calibration"]
            calib = StereoCalibration(
                image_size=tuple(int(v) for v in c["image_size"]),
                K_left=np.array(c["K_left"], np.float64),
                dist_left=np.array(c["dist_left"], np.float64),
                K_right=np.array(c["K_right"], np.float64),
                dist_right=np.array(c["dist_right"], np.float64),
                R=np.array(c["R"], np.float64),
                T=np.array(c["T_m"], np.float64),
                source=None if c.get("file") is None else Path(c["file"]),
            )
            size = tuple(int(v) for v in data["size"])
            alpha = float(data["alpha"])
            K_stored, fB_stored = np.array(data["K"], np.float64), float(data["fB_px_m"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{where}: malformed rectification record ({exc.__class__.__name__}: {exc})") from None
        rect = cls(calib, size=size, alpha=alpha)
        if not (np.allclose(rect.K, K_stored, rtol=REBUILD_RTOL, atol=1e-9)
                and np.isclose(rect.fB, fB_stored, rtol=REBUILD_RTOL)):
            raise InputError(
                f"{where}: rebuilding the maps gives K/fB different from the stored ones "
                f"(fB {rect.fB:.6g} vs {fB_stored:.6g}); rerun `t2m rectify`"
            )
        return rect


class RectifiedSource:
    """A frame source whose frames are rectified on the fly (lazily, one at a time).

    Args:
        source: a :class:`~t2m.io.sources.FrameSource` (or anything with
            ``__len__``, ``frame(i)``, ``size`` and optionally ``poses``,
            ``path``, ``close``) yielding raw frames at the rectifier's
            ``size`` or ``input_size``.
        rectifier: the :class:`StereoRectifier` of its rig.

    Frames keep their index and timestamp; ``mask`` is the rectified tool mask
    AND the rectifier's valid region AND the :attr:`image_mask` (the sequence's
    black / constant border, :func:`t2m.frontend.borders.detect_image_mask`)
    — or whichever of them exist; None when none does.
    """

    layout = "rectified"

    def __init__(self, source: Any, rectifier: StereoRectifier):
        src_size = tuple(int(v) for v in source.size)
        if src_size not in (rectifier.size, rectifier.input_size):
            raise InputError(
                f"{type(self).__name__}: the source yields {src_size[0]}x{src_size[1]} frames but the rectifier "
                f"expects {rectifier.size[0]}x{rectifier.size[1]} "
                f"(or {rectifier.input_size[0]}x{rectifier.input_size[1]})"
            )
        self.source = source
        self.rectifier = rectifier
        self._full_region = bool(rectifier.valid_region.all())
        #: (H, W) bool valid-image mask of the sequence (its border masked), ANDed into every frame's mask
        self.image_mask: np.ndarray | None = None

    def set_image_mask(self, mask: Any) -> None:
        """Use ``mask`` ((H, W) bool, True = image content, at the rectified size; None = none) on every frame."""
        w, h = self.size
        m = as_mask(mask, "mask", "RectifiedSource.set_image_mask", (h, w), cast=True)
        self.image_mask = None if m is None or m.all() else m.copy()

    def __len__(self) -> int:
        return len(self.source)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the rectified frames, px."""
        return self.rectifier.size

    @property
    def path(self) -> Path | None:
        return getattr(self.source, "path", None)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) rectified intrinsics (both views)."""
        return self.rectifier.K.copy()

    @property
    def fB(self) -> float:
        """px·m; depth = fB / disparity."""
        return self.rectifier.fB

    @property
    def calibration(self) -> StereoCalibration:
        """The rectified rig (see :attr:`StereoRectifier.rectified_calibration`)."""
        return self.rectifier.rectified_calibration

    @property
    def has_masks(self) -> bool:
        return bool(getattr(self.source, "has_masks", False))

    @property
    def poses(self) -> np.ndarray | None:
        """(N, 4, 4) ground-truth ``T_w_c`` of the **rectified** left camera, or None.

        ``T_w_rect = T_w_raw @ inv(T_rect_raw)``: the optical centre is unchanged,
        the orientation turns by ``R1``.
        """
        raw = getattr(self.source, "poses", None)
        if raw is None:
            return None
        return np.asarray(raw) @ np.linalg.inv(self.rectifier.T_rect_raw)

    def frame(self, i: int) -> Frame:
        f = self.source.frame(i)
        left, right = self.rectifier.rectify_pair(f.left, f.right)
        return Frame(index=f.index, left=left, right=right, mask=self._mask(f.mask), timestamp=f.timestamp)

    def _mask(self, raw_mask: Any) -> np.ndarray | None:
        """A raw frame's tool mask rectified, AND the valid region, AND the image mask (None: all valid)."""
        if raw_mask is not None:
            mask = self.rectifier.rectify_mask(raw_mask) & self.rectifier.valid_region
        else:
            mask = None if self._full_region else self.rectifier.valid_region.copy()
        if self.image_mask is not None:
            mask = self.image_mask.copy() if mask is None else mask & self.image_mask
        return mask

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self.frame(i)

    def close(self) -> None:
        if hasattr(self.source, "close"):
            self.source.close()

    def __enter__(self) -> "RectifiedSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        w, h = self.size
        return f"RectifiedSource({self.source!r}, size={w}x{h}, fB={self.fB:.4g})"


def vertical_offset(left: Any, right: Any, mask: Any = None, max_features: int = 2000) -> dict[str, Any]:
    """Vertical offset of SIFT matches on a rectified pair (a rectification check).

    Matches pass Lowe's ratio test (:data:`MATCH_RATIO`) and a mutual
    nearest-neighbour check; no epipolar filtering (that would hide the error
    being measured).

    Args:
        left, right: (H, W, 3) float32 RGB in [0, 1] (or uint8 / grey), rectified.
        mask: optional (H, W) bool, where left features may be detected.
        max_features: SIFT keypoints per view.

    Returns:
        dict with ``matches`` (int), ``median_px``, ``p90_px``, ``mean_px``
        (|y_left - y_right|, px; None with fewer than :data:`MIN_OFFSET_MATCHES` matches).
    """

    def grey(img: Any) -> np.ndarray:
        a = np.asarray(img)
        if a.dtype != np.uint8:
            a = to_uint8(np.asarray(a, np.float32), "half_up")
        return rgb_to_grey(a) if a.ndim == 3 else a

    gl, gr = grey(left), grey(right)
    sift = cv2.SIFT_create(nfeatures=int(max_features))
    m8 = None if mask is None else np.asarray(mask).astype(np.uint8) * 255
    kl, dl = sift.detectAndCompute(gl, m8)
    kr, dr = sift.detectAndCompute(gr, None)
    out: dict[str, Any] = {"matches": 0, "median_px": None, "p90_px": None, "mean_px": None}
    if dl is None or dr is None or len(kl) < 2 or len(kr) < 2:
        return out
    bf = cv2.BFMatcher(cv2.NORM_L2)
    fwd = bf.knnMatch(dl, dr, k=2)
    back = {m.queryIdx: m.trainIdx for m in bf.match(dr, dl)}
    dy = []
    for pair in fwd:
        if len(pair) < 2:
            continue
        m, n = pair
        if m.distance < MATCH_RATIO * n.distance and back.get(m.trainIdx) == m.queryIdx:
            dy.append(abs(kl[m.queryIdx].pt[1] - kr[m.trainIdx].pt[1]))
    out["matches"] = len(dy)
    if len(dy) >= MIN_OFFSET_MATCHES:
        a = np.asarray(dy)
        out.update(median_px=float(np.median(a)), p90_px=float(np.percentile(a, 90)), mean_px=float(a.mean()))
    return out
