"""Metric depth from a rectified stereo pair, behind a small estimator interface.

* :class:`DepthEstimator` — the interface: ``estimate(left, right, mask)`` →
  :class:`DepthResult`; a learned stereo model plugs in by subclassing it.
* :class:`SGBMDepth` — OpenCV semi-global matching (``cv2.StereoSGBM``) with a
  right-view matcher and ``cv2.ximgproc.DisparityWLSFilter`` (opencv-contrib),
  a left-right consistency check, sub-pixel disparity (1/16 px) and metric depth
  ``z = fB / d`` with ``fB`` from the rectified projection matrices.
* :class:`PrecomputedDepth` — depth maps a user brings, one per frame, from a
  :class:`DepthMaps` reader (the files, a folder of ``NNNNNN.npy`` in **metres**
  or 16-bit ``NNNNNN.png`` in **millimetres**, are read by
  :class:`t2m.io.depth.DepthFolder`).

Depth follows DESIGN.md: (H, W) float32 metres in the rectified left camera,
0 = invalid. A pixel is valid when the matcher found a disparity, it passes the
left-right check, its depth lies in ``[min_depth, max_depth]`` and the tool mask
(if any) says tissue.
"""

from __future__ import annotations

import abc
import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from t2m.checks import as_mask
from t2m.config import MAX_IMAGE_SIDE, DepthConfig
from t2m.geometry.scale import concrete
from t2m.errors import InputError
from t2m.imageops import rgb_to_grey, to_uint8
from t2m.options import DepthMode

log = logging.getLogger(__name__)

#: cv2.StereoSGBM modes by config name (the keys are ``choices(DepthMode)``, in order).
SGBM_MODES: dict[DepthMode, int] = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}
#: OpenCV disparities are fixed point with this many steps per pixel.
DISP_SCALE = 16


@dataclass(frozen=True)
class DepthResult:
    """Depth of one frame in the rectified left camera.

    Attributes:
        depth: (H, W) float32 metres, 0 = invalid.
        disparity: (H, W) float32 px (left x minus right x), 0 where the
            matcher found none; may be nonzero where ``depth`` is invalid
            (failed the left-right, range or mask test).
        valid: (H, W) bool, ``depth > 0``.
    """

    depth: np.ndarray
    disparity: np.ndarray
    valid: np.ndarray

    @property
    def coverage(self) -> float:
        """Fraction of valid pixels."""
        return float(self.valid.mean()) if self.valid.size else 0.0


class DepthEstimator(abc.ABC):
    """Depth from a rectified stereo pair. Subclasses implement :meth:`estimate`."""

    @abc.abstractmethod
    def estimate(self, left: np.ndarray, right: np.ndarray, mask: np.ndarray | None = None) -> DepthResult:
        """Depth of the left view.

        Args:
            left, right: (H, W, 3) float32 RGB in [0, 1] (or uint8), rectified.
            mask: (H, W) bool, True = tissue; False pixels are invalid.
        """

    def estimate_frame(self, frame: Any) -> DepthResult:
        """Depth of a :class:`~t2m.geometry.rig.Frame` (rectified); by default :meth:`estimate`."""
        return self.estimate(frame.left, frame.right, frame.mask)


def _grey_u8(img: Any, name: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 3:
        a = rgb_to_grey(a)
    elif a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    elif a.ndim != 2:
        raise InputError(f"estimate: {name} must be (H, W, 3) RGB or (H, W) grey, got shape {a.shape}")
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a)
    if not np.issubdtype(a.dtype, np.floating):
        raise InputError(f"estimate: {name} must be float in [0, 1] or uint8, got {a.dtype}")
    return to_uint8(a, "opencv")  # |x| 255 rounded ties to even, saturated


def _check_mask(mask: Any, shape: tuple[int, int], fn: str) -> np.ndarray | None:
    return as_mask(mask, "mask", fn, shape, cast=True)


#: Frames narrower than this cannot hold a disparity search at all (SGBM matches blocks of 5 px and more).
MIN_STEREO_WIDTH = 8


def disparity_range(fB: float, min_depth: float, max_depth: float, width: int | None = None) -> tuple[int, int]:
    """SGBM ``(minDisparity, numDisparities)`` covering depths ``[min_depth, max_depth]``.

    ``minDisparity = floor(fB / max_depth)``; the largest disparity is
    ``ceil(fB / min_depth)``, capped at the image ``width`` (a nearer point is in
    one view only) or :data:`~t2m.config.MAX_IMAGE_SIDE` without one;
    ``numDisparities`` is rounded up to a multiple of 16.

    Raises:
        InputError: ``minDisparity`` reaches that cap: no depth of the range is
            seen by both cameras (a baseline in the wrong unit, e.g. metres read
            as millimetres), which would otherwise exhaust memory or hang SGBM.

    >>> disparity_range(1.1425, 0.03, 0.20)
    (5, 48)
    """
    if not (math.isfinite(fB) and fB > 0 and 0 < min_depth < max_depth):
        raise InputError(
            f"disparity_range: need fB > 0 and 0 < min_depth < max_depth, got {fB}, {min_depth}, {max_depth}"
        )
    cap = int(width) if width is not None else MAX_IMAGE_SIDE
    d_min_f, d_max_f = fB / max_depth, fB / min_depth
    if d_min_f >= cap and width is not None and cap < MIN_STEREO_WIDTH:
        raise InputError(f"depth: the frames are {cap} px wide, too narrow to match stereo views (at least "
                         f"{MIN_STEREO_WIDTH} px; is --size or the image size what was meant?)")
    if d_min_f >= cap:
        raise InputError(
            f"depth: f*B = {fB:.4g} px*m puts depth.min_depth..max_depth = {min_depth:g}..{max_depth:g} m at "
            f"disparities {d_min_f:.4g}..{d_max_f:.4g} px, beyond the "
            f"{'image width' if width is not None else 'largest image side'} ({cap} px): no point of the range is "
            "seen by both cameras; is the calibration's baseline in millimetres (an endoscope's is 0.5..50 mm)?"
        )
    d_min = int(math.floor(d_min_f))
    d_max = min(int(math.ceil(d_max_f)), cap)
    n = max(DISP_SCALE, int(math.ceil((d_max - d_min + 1) / DISP_SCALE)) * DISP_SCALE)
    return d_min, n


#: Degenerate-pair check (:func:`stereo_pair_check`): rows x columns of sampled pixels, tiles per axis, the
#: fraction of textured tiles whose best shift is <= 0 px that flags a pair, and the least textured tiles.
PAIR_ROWS, PAIR_COLS, PAIR_TILES, PAIR_FRACTION, PAIR_MIN_TILES = 48, 96, 8, 0.5, 8


def stereo_pair_check(left: np.ndarray, right: np.ndarray, max_disparity: int) -> str | None:
    """Is a rectified pair degenerate? ``"identical"``, ``"swapped"`` or None (looks like a stereo pair).

    A coarse disparity histogram: the image is cut into ``PAIR_TILES`` x ``PAIR_TILES`` tiles,
    each votes for the horizontal shift ``s`` in ``[-D, D]`` (``D = max_disparity``) that
    minimises the mean ``|left(x) - right(x - s)|`` over its sampled pixels. A real pair
    votes for positive disparities (the scene is in front of the rig); when most textured
    tiles vote 0 the two views are the same image, when they vote negative the views are
    swapped. Tiles whose cost hardly changes with ``s`` (no texture) abstain. Costs a few
    ms (``PAIR_ROWS`` x ``PAIR_COLS`` pixels x ``2 D + 1`` shifts).

    Args:
        left, right: (H, W) uint8 grey, rectified.
        max_disparity: the largest disparity searched, px.
    """
    H, W = left.shape
    D = int(min(max_disparity, (W - 2 * PAIR_TILES) // 3))
    if D < 1 or H < PAIR_TILES:
        return None
    rows = np.linspace(0, H - 1, min(H, PAIR_ROWS)).astype(np.intp)
    n_rows = len(rows) // PAIR_TILES * PAIR_TILES
    cols = np.linspace(D, W - 1 - D, min(W - 2 * D, PAIR_COLS)).astype(np.intp)
    n_cols = len(cols) // PAIR_TILES * PAIR_TILES
    rows, cols = rows[:n_rows], cols[:n_cols]
    L = left[rows][:, cols].astype(np.int16)
    shifts = np.arange(-D, D + 1)
    R = right[rows][:, cols[None, :] - shifts[:, None]].astype(np.int16)  # (rows, S, cols)
    cost = np.abs(R - L[:, None, :])  # int16, (rows, S, cols)
    cost = cost.reshape(n_rows, len(shifts), PAIR_TILES, n_cols // PAIR_TILES).sum(axis=3, dtype=np.int32)
    cost = cost.reshape(PAIR_TILES, n_rows // PAIR_TILES, len(shifts), PAIR_TILES).sum(axis=1)
    tiles = cost.transpose(1, 0, 2).reshape(len(shifts), -1) / float(n_rows * n_cols // PAIR_TILES**2)  # (S, tiles)
    textured = tiles.max(axis=0) - tiles.min(axis=0) > 2.0  # grey levels
    if int(textured.sum()) < PAIR_MIN_TILES:
        return None
    best = shifts[np.argmin(tiles[:, textured], axis=0)]
    if float(np.mean(best <= 0)) < PAIR_FRACTION:
        return None
    return "identical" if float(np.median(best[best <= 0])) == 0 else "swapped"


_PAIR_PROBLEMS = {
    "identical": "the left and right views are identical (zero disparity everywhere)",
    "swapped": "the left and right views look swapped (negative disparities)",
}


class SGBMDepth(DepthEstimator):
    """Semi-global matching, left-right check, WLS filter; built once, reused per frame.

    Args:
        fB: focal length times baseline of the rectified rig, px·m
            (:attr:`~t2m.frontend.rectify.StereoRectifier.fB`).
        config: the ``depth`` section (:class:`~t2m.config.DepthConfig`).

    The disparity search range follows from ``fB`` and the depth range
    (:func:`disparity_range`). Images are padded by the search range (left for
    the left matcher, right for the right one) so that pixels near the border,
    whose match is inside the other view, still get a disparity.

    Example:
        >>> est = SGBMDepth(1.14)
        >>> est.disparity_range
        (5, 48)
    """

    def __init__(self, fB: float, config: DepthConfig | None = None, width: int | None = None):
        cfg = concrete(config if config is not None else DepthConfig())  # `auto` unresolved: the endoscope's
        cfg.validate()
        fB = float(fB)
        if not (np.isfinite(fB) and fB > 0):
            raise InputError(f"SGBMDepth: fB must be a positive number (px·m), got {fB}")
        self.fB = fB
        self.config = cfg
        self.width = None if width is None else int(width)
        self.disparity_range = disparity_range(fB, cfg.min_depth, cfg.max_depth, self.width)
        d_min, n = self.disparity_range
        self._pad = d_min + n
        bs = cfg.block_size
        self._left = cv2.StereoSGBM.create(
            minDisparity=d_min,
            numDisparities=n,
            blockSize=bs,
            P1=int(round(cfg.p1 * bs * bs)),
            P2=int(round(cfg.p2 * bs * bs)),
            # "right": the explicit check below replaces SGBM's internal one.
            disp12MaxDiff=int(math.ceil(cfg.lr_max_diff)) if cfg.lr_check == "internal" else -1,
            preFilterCap=cfg.pre_filter_cap,
            uniquenessRatio=cfg.uniqueness,
            speckleWindowSize=cfg.speckle_window,
            speckleRange=cfg.speckle_range,
            mode=SGBM_MODES[cfg.mode],
        )
        self._right = cv2.ximgproc.createRightMatcher(self._left) if cfg.lr_check == "right" else None
        self._wls = None
        if cfg.wls:
            # With a right view the filter also builds a left-right confidence map; without one
            # it must be the generic (confidence-free) variant.
            self._wls = (
                cv2.ximgproc.createDisparityWLSFilter(self._left)
                if self._right is not None
                else cv2.ximgproc.createDisparityWLSFilterGeneric(False)
            )
            self._wls.setLambda(cfg.wls_lambda)
            self._wls.setSigmaColor(cfg.wls_sigma)
        self._invalid = (d_min - 1) * DISP_SCALE  # what OpenCV writes where it finds no disparity
        self._invalid_right = (self._right.getMinDisparity() - 1) * DISP_SCALE if self._right is not None else None

    @classmethod
    def from_rectifier(cls, rectifier: Any, config: DepthConfig | None = None) -> "SGBMDepth":
        """An estimator for the rig of a :class:`~t2m.frontend.rectify.StereoRectifier` (its ``fB``)."""
        return cls(rectifier.fB, config, width=rectifier.size[0])

    def disparity(self, left: Any, right: Any) -> tuple[np.ndarray, np.ndarray]:
        """Sub-pixel disparity of the left view and the left-right consistency mask.

        Args:
            left, right: rectified views, (H, W, 3) float32 RGB in [0, 1] or uint8 (or grey).

        Returns:
            ``(disparity, consistent)``: (H, W) float32 px (WLS-filtered when
            enabled; 0 where the matcher found none) and (H, W) bool, where the
            raw left disparity exists and agrees with the right view's to
            ``lr_max_diff`` px (``lr_check = "right"``); with ``"internal"`` SGBM
            has already dropped inconsistent pixels, with ``"off"`` every found
            disparity counts.
        """
        gl, gr = _grey_u8(left, "left"), _grey_u8(right, "right")
        if gl.shape != gr.shape:
            raise InputError(f"estimate: left {gl.shape[::-1]} and right {gr.shape[::-1]} differ in size")
        H, W = gl.shape
        if self.width is None and self.disparity_range[0] >= W:
            disparity_range(self.fB, self.config.min_depth, self.config.max_depth, W)  # raises, naming W
        P = self._pad
        dl = self._left.compute(
            cv2.copyMakeBorder(gl, 0, 0, P, 0, cv2.BORDER_REPLICATE),
            cv2.copyMakeBorder(gr, 0, 0, P, 0, cv2.BORDER_REPLICATE),
        )
        dl = np.ascontiguousarray(dl[:, P:])
        found = dl > self._invalid
        raw = dl.astype(np.float32) * np.float32(1.0 / DISP_SCALE)
        dr = None
        consistent = found
        if self._right is not None:
            dr = self._right.compute(
                cv2.copyMakeBorder(gr, 0, 0, 0, P, cv2.BORDER_REPLICATE),
                cv2.copyMakeBorder(gl, 0, 0, 0, P, cv2.BORDER_REPLICATE),
            )
            dr = np.ascontiguousarray(dr[:, :W])
            # Left-right check: the right view's disparity at x - d(x) must be d(x) again
            # (the right matcher reports it negated).
            xr = np.rint(np.arange(W, dtype=np.float32)[None, :] - raw).astype(np.int32)
            inside = (xr >= 0) & (xr < W)
            back = np.take_along_axis(dr, np.clip(xr, 0, W - 1), axis=1)
            back_ok = back > self._invalid_right
            diff = np.abs(raw + back.astype(np.float32) * np.float32(1.0 / DISP_SCALE))
            consistent = found & inside & back_ok & (diff <= self.config.lr_max_diff)
        if self._wls is not None:
            kw = {"disparity_map_right": dr, "right_view": gr} if dr is not None else {}
            filt = self._wls.filter(dl, gl, ROI=(0, 0, W, H), **kw)
            disp = filt.astype(np.float32) * np.float32(1.0 / DISP_SCALE)
        else:
            disp = raw
        disp = np.where(found & (disp > 0), disp, np.float32(0.0)).astype(np.float32)
        return disp, consistent

    def estimate(self, left: np.ndarray, right: np.ndarray, mask: np.ndarray | None = None) -> DepthResult:
        """Depth of the left view: ``fB / d`` where valid (see the module docstring).

        Args:
            left, right: (H, W, 3) float32 RGB in [0, 1] (or uint8), rectified, same size.
            mask: (H, W) bool, True = tissue, or None.

        Returns:
            :class:`DepthResult` at the input size; no valid pixel (and a warning) when
            ``depth.pair_check`` finds the views identical or swapped (:func:`stereo_pair_check`).
        """
        return self._estimate(left, right, mask, "SGBMDepth")

    def estimate_frame(self, frame: Any) -> DepthResult:
        """:meth:`estimate` of a frame; a degenerate pair's warning names the frame."""
        return self._estimate(frame.left, frame.right, frame.mask, f"frame {frame.index}")

    def _estimate(self, left: Any, right: Any, mask: Any, where: str) -> DepthResult:
        cfg = self.config
        if cfg.pair_check:
            gl, gr = _grey_u8(left, "left"), _grey_u8(right, "right")
            problem = stereo_pair_check(gl, gr, sum(self.disparity_range)) if gl.shape == gr.shape else None
            if problem is not None:
                log.warning("%s: %s; depth skipped (depth.pair_check)", where, _PAIR_PROBLEMS[problem])
                _check_mask(mask, gl.shape, "SGBMDepth.estimate")  # the contract holds all the same
                zero = np.zeros(gl.shape, np.float32)
                return DepthResult(depth=zero, disparity=zero.copy(), valid=np.zeros(gl.shape, bool))
        disp, consistent = self.disparity(left, right)
        m = _check_mask(mask, disp.shape, "SGBMDepth.estimate")
        with np.errstate(divide="ignore"):
            z = np.where(disp > 0, np.float32(self.fB) / np.maximum(disp, np.float32(1e-6)), np.float32(0.0))
        valid = consistent & (disp > 0) & (z >= cfg.min_depth) & (z <= cfg.max_depth)
        if m is not None:
            valid &= m
        depth = np.where(valid, z, np.float32(0.0)).astype(np.float32)
        return DepthResult(depth=depth, disparity=disp, valid=valid)


class DepthMaps(Protocol):
    """Where :class:`PrecomputedDepth` gets its maps (:class:`t2m.io.depth.DepthFolder` reads them from files)."""

    def read(self, index: int) -> np.ndarray:
        """The map of frame ``index``: (H, W) float32 metres, 0 = invalid (no range or mask applied)."""

    def path(self, index: int) -> Any:
        """What names the map of frame ``index`` in messages (its file)."""


class PrecomputedDepth(DepthEstimator):
    """Depth maps a user brings, one per frame, by frame index.

    Maps must be in the rectified left camera at the processed size. The tool
    mask and the depth range ``[min_depth, max_depth]`` are applied as for SGBM.

    Args:
        maps: the maps (:class:`DepthMaps`; for a folder of ``NNNNNN.npy`` /
            ``NNNNNN.png`` files, :class:`t2m.io.depth.DepthFolder`).
        fB: px·m of the rectified rig, to report a disparity (``fB / z``); None: disparity 0.
        config: the ``depth`` section (depth range), or None for the defaults.
    """

    def __init__(self, maps: DepthMaps, fB: float | None = None, config: DepthConfig | None = None):
        self.maps = maps
        self.fB = None if fB is None else float(fB)
        self.config = concrete(config if config is not None else DepthConfig()).validate()

    def load(self, index: int, shape: tuple[int, int] | None = None, mask: np.ndarray | None = None) -> DepthResult:
        """Frame ``index`` as a :class:`DepthResult`, checked against ``shape`` (H, W) and masked."""
        z = self.maps.read(index)
        if shape is not None and z.shape != tuple(shape):
            raise InputError(
                f"{self.maps.path(index)}: depth map is {z.shape[1]}x{z.shape[0]} "
                f"but the frames are {shape[1]}x{shape[0]}"
            )
        m = _check_mask(mask, z.shape, "PrecomputedDepth.load")
        cfg = self.config
        valid = (z >= cfg.min_depth) & (z <= cfg.max_depth)
        if m is not None:
            valid &= m
        depth = np.where(valid, z, np.float32(0.0)).astype(np.float32)
        if self.fB is not None:
            with np.errstate(divide="ignore"):
                disp = np.where(z > 0, np.float32(self.fB) / np.maximum(z, np.float32(1e-9)), 0.0).astype(np.float32)
        else:
            disp = np.zeros_like(depth)
        return DepthResult(depth=depth, disparity=disp, valid=valid)

    def estimate(self, left: np.ndarray, right: np.ndarray, mask: np.ndarray | None = None) -> DepthResult:
        raise InputError("PrecomputedDepth needs the frame index: call estimate_frame(frame) or load(index)")

    def estimate_frame(self, frame: Any) -> DepthResult:
        return self.load(frame.index, shape=np.asarray(frame.left).shape[:2], mask=frame.mask)


def make_estimator(config: DepthConfig, fB: float, precomputed: DepthMaps | None = None,
                   width: int | None = None) -> DepthEstimator:
    """The estimator a run asks for: :class:`PrecomputedDepth` when maps are given, else :class:`SGBMDepth`.

    Args:
        config: the ``depth`` section.
        fB: px·m of the rectified rig.
        precomputed: precomputed maps (e.g. ``t2m.io.depth.DepthFolder(DIR)``), or None for SGBM.
        width: the rectified image width, px: bounds SGBM's disparity range (:func:`disparity_range`).
    """
    if precomputed is not None:
        return PrecomputedDepth(precomputed, fB=fB, config=config)
    return SGBMDepth(fB, config, width=width)
