"""The monocular camera: undistortion only, in the place of stereo rectification.

In the monocular mode (``docs/monocular.md``) the sequence has one view. Its
"rectified" camera is the raw left camera undistorted: no rotation (``R1 = I``,
``T_raw_rect = I``), intrinsics :attr:`MonoRectifier.K`. So everything after
the rectifier — depth, tracks, the odometry, the pose graph, the mapper — runs
on the same kind of frames as in stereo, and the poses inside are the raw
camera's.

* :class:`MonoRectifier` — the undistortion maps, built once (``K`` from
  ``cv2.getOptimalNewCameraMatrix`` with the stereo ``alpha``; an undistorted
  camera passes through unchanged), and the same pose and persistence interface
  as :class:`~t2m.frontend.rectify.StereoRectifier` (``to_dict`` / ``from_dict``
  with ``"camera": "monocular"``, read by :mod:`t2m.io.rectification`).
* :class:`MonoRectifiedSource` — frames undistorted on the fly, ``right = None``.

Depth maps from an external network are of the raw frames; :meth:`MonoRectifier.rectify_depth`
undistorts them with the same map (nearest neighbour: depth values are not mixed across edges;
the z of a point does not change, the rotation being the identity).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from t2m.checks import as_mask
from t2m.errors import InputError
from t2m.frontend.rectify import RectifiedSource
from t2m.geometry.rig import Frame, MonoCalibration, validate_mono_calibration

__all__ = ["MonoRectifier", "MonoRectifiedSource", "MONO_RECTIFICATION_VERSION", "CAMERA_MONOCULAR"]

#: Format version of the :meth:`MonoRectifier.to_dict` record.
MONO_RECTIFICATION_VERSION = 1
#: ``rectification.json``'s ``camera`` of a monocular workspace (a stereo record has none).
CAMERA_MONOCULAR = "monocular"
#: Relative tolerance when checking a rebuilt undistortion against the stored one.
REBUILD_RTOL = 1e-6


class MonoRectifier:
    """Undistortion of one camera, maps built once.

    Args:
        calib: the raw camera (:class:`~t2m.geometry.rig.MonoCalibration`).
        size: (width, height) of the output, px, or None for the calibration's (same aspect ratio).
        alpha: free scaling as ``cv2.getOptimalNewCameraMatrix`` (0: only valid pixels; 1: all kept).

    Attributes (as :class:`~t2m.frontend.rectify.StereoRectifier`): ``calibration``, ``input_size``,
    ``size``, ``alpha``, ``K``, ``R1`` (identity), ``valid_region``, ``is_identity``; ``fB`` is None
    (no baseline).

    Example:
        >>> c = MonoCalibration((64, 48), np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]), np.zeros(5))
        >>> r = MonoRectifier(c)
        >>> bool(r.is_identity), r.T_raw_rect.tolist() == np.eye(4).tolist()
        (True, True)
    """

    fB = None
    baseline = 0.0

    def __init__(self, calib: MonoCalibration, size: tuple[int, int] | None = None, alpha: float = 0.0):
        calib = validate_mono_calibration(calib)
        alpha = float(alpha)
        if not 0.0 <= alpha <= 1.0:
            raise InputError(f"MonoRectifier: alpha must be in [0, 1], got {alpha}")
        self.input_size = (int(calib.image_size[0]), int(calib.image_size[1]))
        if size is not None:
            size = (int(size[0]), int(size[1]))
            iw, ih = self.input_size
            if size[0] <= 0 or size[1] <= 0 or abs(iw * size[1] / ih - size[0]) > 1.0:
                raise InputError(f"MonoRectifier: size {size[0]}x{size[1]} is not a rescaling of the "
                                 f"calibration's {iw}x{ih}")
            if size != self.input_size:
                calib = calib.resized(*size)
        self.calibration, self.alpha = calib, alpha
        self.size = (int(calib.image_size[0]), int(calib.image_size[1]))
        self.R1 = np.eye(3)
        w, h = self.size
        if not calib.has_distortion:
            self.K = np.array(calib.K, np.float64, copy=True)
            self._map = None
        else:
            K_new, _ = cv2.getOptimalNewCameraMatrix(calib.K, calib.dist, self.size, alpha, self.size)
            self.K = np.asarray(K_new, np.float64)
            self._map = cv2.initUndistortRectifyMap(calib.K, calib.dist, np.eye(3), self.K, self.size, cv2.CV_32FC1)
        self.is_identity = self._map is None
        if self._map is None:
            self.valid_region = np.ones((h, w), bool)
        else:
            mx, my = self._map
            self.valid_region = (mx >= -0.5) & (mx <= w - 0.5) & (my >= -0.5) & (my <= h - 0.5)

    # ------------------------------------------------------------------ geometry (the identity)
    @property
    def T_rect_raw(self) -> np.ndarray:
        """(4, 4) identity: the undistorted camera is the raw one."""
        return np.eye(4)

    @property
    def T_raw_rect(self) -> np.ndarray:
        return np.eye(4)

    def to_rect(self, T_w_craw: Any) -> np.ndarray:
        return np.array(T_w_craw, np.float64, copy=True)

    def to_raw(self, T_w_crect: Any) -> np.ndarray:
        return np.array(T_w_crect, np.float64, copy=True)

    def summary(self) -> dict[str, Any]:
        """JSON-ready: size, undistorted fx/fy/cx/cy, alpha, identity, valid fraction, ``camera``."""
        return {"camera": CAMERA_MONOCULAR, "width": self.size[0], "height": self.size[1],
                "fx": float(self.K[0, 0]), "fy": float(self.K[1, 1]), "cx": float(self.K[0, 2]),
                "cy": float(self.K[1, 2]), "alpha": self.alpha, "identity": bool(self.is_identity),
                "valid_fraction": float(self.valid_region.mean())}

    # ------------------------------------------------------------------ images
    def _prepare(self, a: np.ndarray, name: str, interp: int) -> np.ndarray:
        got = (a.shape[1], a.shape[0])
        if got == self.size:
            return a
        if got == self.input_size:
            return cv2.resize(a, self.size, interpolation=interp)
        raise InputError(f"MonoRectifier: {name} is {got[0]}x{got[1]}, expected {self.size[0]}x{self.size[1]} "
                         f"(or the calibration's {self.input_size[0]}x{self.input_size[1]})")

    def rectify_image(self, img: Any) -> np.ndarray:
        """Undistort an (H, W[, 3]) image (bilinear), at :attr:`size` or :attr:`input_size`; 0 outside."""
        a = self._prepare(np.asarray(img), "image", cv2.INTER_AREA)
        if self._map is None:
            return np.array(a, copy=True)
        return cv2.remap(a, *self._map, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def rectify_mask(self, mask: Any) -> np.ndarray:
        """Undistort an (H, W) bool mask (nearest); False outside the raw image."""
        m = np.asarray(mask)
        as_mask(m, "mask", "MonoRectifier.rectify_mask", cast=True)
        m8 = self._prepare(m.astype(np.uint8), "mask", cv2.INTER_NEAREST)
        if self._map is None:
            return m8 != 0
        return cv2.remap(m8, *self._map, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0) != 0

    def rectify_depth(self, depth: Any) -> np.ndarray:
        """Undistort an (H, W) float32 map of the raw frame (nearest, 0 = invalid outside), at either size."""
        a = self._prepare(np.asarray(depth, np.float32), "depth map", cv2.INTER_NEAREST)
        if self._map is None:
            return np.array(a, copy=True)
        return cv2.remap(a, *self._map, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    # ------------------------------------------------------------------ persistence
    def to_dict(self, source: str | Path | None = None) -> dict[str, Any]:
        """The record of ``WS/rectification.json`` for a monocular workspace (``"camera": "monocular"``)."""
        c = self.calibration
        return {"version": MONO_RECTIFICATION_VERSION, "camera": CAMERA_MONOCULAR,
                "source": None if source is None else str(source), "size": list(self.size), "alpha": self.alpha,
                "K": self.K.tolist(), "identity": bool(self.is_identity),
                "calibration": {"image_size": list(c.image_size), "K": np.asarray(c.K).tolist(),
                                "dist": np.asarray(c.dist).reshape(-1).tolist(),
                                "file": None if c.source is None else str(c.source)}}

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str | Path = "rectification.json") -> "MonoRectifier":
        """Rebuild from a :meth:`to_dict` record and check it reproduces the stored K.

        Raises:
            InputError: a missing key, a wrong version or camera, or a rebuild with another K; names ``where``.
        """
        try:
            if data.get("camera") != CAMERA_MONOCULAR or data.get("version") != MONO_RECTIFICATION_VERSION:
                raise InputError(f"{where}: not a monocular record of version {MONO_RECTIFICATION_VERSION} "
                                 f"(camera {data.get('camera')!r}, version {data.get('version')!r})")
            c = data["calibration"]
            calib = MonoCalibration(tuple(int(v) for v in c["image_size"]), np.array(c["K"], np.float64),
                                    np.array(c["dist"], np.float64),
                                    None if c.get("file") is None else Path(c["file"]))
            size = tuple(int(v) for v in data["size"])
            alpha, K_stored = float(data["alpha"]), np.array(data["K"], np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{where}: malformed rectification record ({exc.__class__.__name__}: {exc})") from None
        rect = cls(calib, size=size, alpha=alpha)
        if not np.allclose(rect.K, K_stored, rtol=REBUILD_RTOL, atol=1e-9):
            raise InputError(f"{where}: rebuilding the undistortion gives another K than the stored one; "
                             "rerun the monocular `t2m odometry` / `t2m run`")
        return rect


class MonoRectifiedSource(RectifiedSource):
    """A one-view frame source undistorted on the fly (as :class:`~t2m.frontend.rectify.RectifiedSource`).

    Args:
        source: a monocular source (:func:`t2m.io.monocular.open_mono_sequence`): ``__len__``, ``frame(i)``
            (``right`` None), ``size``, optionally ``poses``, ``path``, ``has_masks``, ``close``.
        rectifier: its :class:`MonoRectifier`.

    Frames keep their index and timestamp, ``right`` is None, ``mask`` is the undistorted tool mask AND
    the valid region (or the region alone where it is not the whole image; else None) AND the
    :attr:`image_mask`, if one is set. Length, size, path, K, masks, iteration and closing are
    :class:`RectifiedSource`'s.
    """

    layout = "monocular"

    @property
    def fB(self) -> None:
        return None

    @property
    def calibration(self) -> MonoCalibration:
        """The undistorted camera: ``K``, no distortion."""
        return MonoCalibration(self.rectifier.size, self.rectifier.K.copy(), np.zeros(5),
                               self.rectifier.calibration.source)

    @property
    def poses(self) -> np.ndarray | None:
        """Ground-truth ``T_w_c`` of the camera (the undistorted camera is the raw one), or None."""
        return getattr(self.source, "poses", None)

    def frame(self, i: int) -> Frame:
        f = self.source.frame(i)
        left = self.rectifier.rectify_image(f.left)
        return Frame(index=f.index, left=left, right=None, mask=self._mask(f.mask), timestamp=f.timestamp)

    def __repr__(self) -> str:
        return f"MonoRectifiedSource({self.source!r}, size={self.size[0]}x{self.size[1]})"
