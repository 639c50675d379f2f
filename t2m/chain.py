"""The front-end chain, built in one place: sequence → rectifier → rectified frames → depth → odometry.

Every caller that runs the front end (``t2m run`` and ``t2m odometry``, the
benchmarks, the table reproduction, the examples) opens it here, so the chain
is spelled out once::

    with FrontEnd.open("seq/", cfg, size=(320, 256)) as fe:
        for t in range(len(fe)):
            step = fe.step(t, prior_T_w_craw=None)   # frame, depth, odometry result, seconds
        traj = fe.trajectory("raw")                  # as groundtruth.txt describes the camera

Poses inside are of the rectified left camera; :meth:`FrontEnd.step` takes a
raw-camera prior (what prior files hold) and :meth:`FrontEnd.trajectory`
converts at the edge. The depth estimator and the point tracker are
pluggable (any :class:`~t2m.frontend.depth.DepthEstimator` /
:class:`~t2m.frontend.tracking.PointTracker`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from t2m.config import Config
from t2m.errors import InputError
from t2m.frontend.borders import BorderMask, detect_image_mask
from t2m.frontend.depth import MIN_STEREO_WIDTH, DepthEstimator, disparity_range, make_estimator
from t2m.frontend.odometry import FrameResult, StereoOdometry
from t2m.frontend.rectify import RectifiedSource, StereoRectifier
from t2m.geometry.scale import (ScaleInfo, concrete, resolve_scale, search_mismatch,
                                wide_disparity_range)
from t2m.geometry.trajectory import Camera, Trajectory

__all__ = ["FrontEnd", "FrontEndStep", "MonoFrontEnd", "auto_image_mask", "resolve_config"]

log = logging.getLogger(__name__)

#: A sequence whose depth is valid on less than this fraction of the tissue (median over its frames) is warned
#: about: its tracks are mostly not lifted, so the odometry holds poses for want of points.
LOW_DEPTH_COVERAGE = 0.3


def depth_coverage(depth: np.ndarray, mask: np.ndarray | None) -> float:
    """The fraction of the tissue pixels (``mask``; all pixels when None) with a valid depth (> 0)."""
    valid = np.asarray(depth) > 0
    if mask is None:
        return float(valid.mean()) if valid.size else 0.0
    m = np.asarray(mask, bool)
    n = int(m.sum())
    return float(valid[m].sum() / n) if n else 0.0


def coverage_warning(coverage: list[float]) -> str | None:
    """A one-line warning when the median depth coverage of a run is below :data:`LOW_DEPTH_COVERAGE`."""
    if not coverage:
        return None
    med = float(np.median(coverage))
    if med >= LOW_DEPTH_COVERAGE:
        return None
    return (f"depth is valid on only {100 * med:.0f} % of the tissue (median over {len(coverage)} frames): "
            "most tracks get no 3D point; check the depth range (`t2m info` shows what is searched against what "
            "the first frame holds) or the stereo pair")


def auto_image_mask(source: RectifiedSource, config: Config) -> BorderMask | None:
    """The sequence's border mask from its first ``rectify.auto_mask_frames`` rectified left views.

    None when ``rectify.auto_mask`` is off. Deterministic for a sequence (the first frames,
    whatever range a run processes), so a resumed run finds the same mask.
    """
    if not config.rectify.auto_mask:
        return None
    n = min(len(source), int(config.rectify.auto_mask_frames))
    found = detect_image_mask([source.frame(i).left for i in range(n)])
    if found.kind != "none":
        log.info("image mask: %s, %.1f %% of the image masked (no depth, tracks or loss there)",
                 found.kind, 100 * found.fraction_masked)
    elif "refused" in found.reason:
        log.warning("image mask: %s", found.reason)
    return found


def resolve_config(source: RectifiedSource, config: Config, warn: bool = True) -> tuple[Config, ScaleInfo]:
    """``config`` with its ``auto`` depth range and alignment thresholds derived for the sequence's rig.

    The first frame is observed (its disparities) with SGBM over a wide search
    (:func:`~t2m.geometry.scale.wide_disparity_range`; a user's estimator is not called for it);
    see :func:`~t2m.geometry.scale.resolve_scale`. Logs what was derived and, with ``warn``, first-frame
    disparities outside the search (:func:`~t2m.geometry.scale.search_mismatch`).
    """
    fB, width = source.fB, source.size[0]
    if width < MIN_STEREO_WIDTH:  # before f*B (a rectification of such frames is not finite) is used
        raise InputError(f"{getattr(source, 'path', 'the sequence')}: the frames are {width} px wide, too narrow to "
                         f"match stereo views (at least {MIN_STEREO_WIDTH} px; is --size or the image size what was "
                         "meant?)")
    disparity = None
    if len(source):  # observed even when nothing is `auto`: an explicit range that misses the tissue is reported
        lo, hi = wide_disparity_range(fB, width)
        wide = make_estimator(dataclasses.replace(config.depth, min_depth=lo, max_depth=hi), fB, width=width)
        depth = wide.estimate_frame(source.frame(0)).depth
        with np.errstate(divide="ignore"):
            disparity = np.where(depth > 0, fB / np.maximum(depth, 1e-12), 0.0)
    resolved, info = resolve_scale(config, fB, width, disparity)
    if info.resolved:
        log.info("scale (f*B %.4g px*m, first-frame disparity %s px): %s", fB,
                 "none" if info.disparity_median_px is None else
                 f"{info.disparity_far_px:.1f}..{info.disparity_median_px:.1f} (far..median)",
                 ", ".join(f"{k} {v:.4g}" for k, v in info.resolved.items()))
    d_min, n = disparity_range(fB, resolved.depth.min_depth, resolved.depth.max_depth, width)
    problem = search_mismatch(info, d_min, d_min + n - 1)
    if problem and warn:  # `t2m info` prints it in its table instead
        log.warning("depth: %s", problem)
    return resolved, info


@dataclass
class FrontEndStep:
    """One frame through the front end.

    Attributes:
        frame: the rectified :class:`~t2m.geometry.rig.Frame` (left, right, mask).
        depth: (H, W) float32 metres, 0 = invalid.
        result: the odometry's :class:`~t2m.frontend.odometry.FrameResult` (rectified poses).
        seconds: wall time of ``read`` (read + rectify), ``depth`` and ``frontend``.
    """

    frame: Any
    depth: np.ndarray
    result: FrameResult
    seconds: dict[str, float] = field(default_factory=dict)


class FrontEnd:
    """An opened sequence with its rectifier, depth estimator and odometry.

    Args:
        raw: an opened raw stereo sequence (:func:`t2m.io.sources.open_sequence`).
        rectifier: its :class:`~t2m.frontend.rectify.StereoRectifier`.
        config: the run's configuration.
        estimator: a depth estimator, or a function of the rectifier that builds one (it knows
            ``fB``, ``K`` and the size); default: ``config.depth``'s, built for the rig.
        tracker: a point tracker (default: the LK tracker of ``config.tracking``).
        use_gate: None = ``config.odometry.use_gate``; False = the no-gate ablation.
        image_mask: (H, W) bool valid-image mask of the sequence (a recorded ``WS/image_mask.png``);
            None = detect it (:func:`auto_image_mask`, unless ``rectify.auto_mask`` is off).
    """

    def __init__(self, raw: Any, rectifier: StereoRectifier, config: Config, estimator: Any = None,
                 tracker: Any = None, use_gate: bool | None = None, image_mask: np.ndarray | None = None):
        self.raw, self.rectifier, self.cfg = raw, rectifier, config
        self.source = RectifiedSource(raw, rectifier)
        self._use_image_mask(image_mask, config)
        #: per stepped frame, the fraction of its tissue pixels with a valid depth (:func:`depth_coverage`)
        self.coverage: list[float] = []
        if estimator is not None and not isinstance(estimator, DepthEstimator) and callable(estimator):
            estimator = estimator(rectifier)
        # the auto depth range / thresholds, derived once for this rig (t2m/geometry/scale.py)
        config, self.scale = resolve_config(self.source, config)
        self.cfg = config
        if estimator is None:
            estimator = make_estimator(config.depth, rectifier.fB, width=rectifier.size[0])
        self.estimator = estimator
        # the world frame is the raw left camera of the first frame (as groundtruth.txt)
        self.odometry = StereoOdometry(rectifier.K, config, tracker=tracker, use_gate=use_gate,
                                       T_w_c0=rectifier.T_raw_rect)

    @classmethod
    def open(cls, data: str | Path, config: Config, size: tuple[int, int] | None = None,
             **kw: Any) -> "FrontEnd":
        """Open a sequence (any layout :func:`~t2m.io.sources.open_sequence` reads) and rectify it anew.

        With ``config.monocular.enabled`` the left view alone, through :class:`MonoFrontEnd`.
        """
        if config.monocular.enabled and cls is FrontEnd:
            return MonoFrontEnd.open(data, config, size=size, **kw)
        from t2m.io.sources import open_sequence

        raw = open_sequence(data, size=size, mask_polarity=mask_polarity(config))
        try:
            return cls(raw, StereoRectifier(raw.calibration, alpha=config.rectify.alpha), config, **kw)
        except BaseException:
            raw.close()
            raise

    @classmethod
    def from_workspace(cls, ws: str | Path, config: Config, **kw: Any) -> "FrontEnd":
        """Re-open the sequence of a workspace with the rectification the run recorded there."""
        from t2m.io.rectification import open_rectified

        rectified = open_rectified(ws)  # with the image mask the run recorded, if any
        if getattr(rectified, "layout", None) == "monocular" and cls is FrontEnd:
            cls = MonoFrontEnd  # a monocular workspace (rectification.json "camera": "monocular")
        kw.setdefault("image_mask", rectified.image_mask)
        try:
            return cls(rectified.source, rectified.rectifier, config, **kw)
        except BaseException:
            rectified.close()
            raise

    def _use_image_mask(self, image_mask: np.ndarray | None, config: Config) -> None:
        """Set the image mask on ``self.source``: the given one, or the detected one (:func:`auto_image_mask`)."""
        #: what the border detection found (None: a given mask, or detection off)
        self.border: BorderMask | None = None
        if image_mask is None:
            self.border = auto_image_mask(self.source, config)
            image_mask = None if self.border is None else self.border.valid
        self.source.set_image_mask(image_mask)

    # ------------------------------------------------------------------ frames
    def __len__(self) -> int:
        return len(self.source)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of the rectified left camera."""
        return self.rectifier.K

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the rectified frames."""
        return self.rectifier.size

    @property
    def image_mask(self) -> np.ndarray | None:
        """(H, W) bool valid-image mask ANDed into every frame's mask (None: no border; monocular: never)."""
        return getattr(self.source, "image_mask", None)

    def frame(self, t: int) -> Any:
        """The rectified frame ``t``."""
        return self.source.frame(t)

    def depth(self, frame: Any) -> np.ndarray:
        """(H, W) float32 depth of a rectified frame, metres, 0 = invalid."""
        return self.estimator.estimate_frame(frame).depth

    def step(self, t: int, prior_T_w_craw: np.ndarray | None = None, depth: np.ndarray | None = None,
             on_depth: Any = None) -> FrontEndStep:
        """Read frame ``t``, estimate its depth (unless given), run the odometry on it.

        Args:
            t: frame index (increasing from call to call).
            prior_T_w_craw: the frame's pose prior, raw left camera (as prior files hold it), or None.
            depth: a depth map to use instead of estimating one (a resumed run's saved maps).
            on_depth: called with ``(t, depth)`` once the depth exists (e.g. to save it), before the odometry.
        """
        t0 = time.perf_counter()
        frame = self.source.frame(t)
        t1 = time.perf_counter()
        if depth is None:
            depth = self.depth(frame)
        if on_depth is not None:
            on_depth(t, depth)
        t2 = time.perf_counter()
        prior = None if prior_T_w_craw is None else self.rectifier.to_rect(prior_T_w_craw)
        result = self.odometry.step(t, frame.left, depth, frame.mask, prior)
        t3 = time.perf_counter()
        self.coverage.append(depth_coverage(depth, frame.mask))
        return FrontEndStep(frame, depth, result, {"read": t1 - t0, "depth": t2 - t1, "frontend": t3 - t2})

    def coverage_summary(self) -> tuple[float | None, str | None]:
        """``(median depth coverage, warning or None)`` over the frames stepped so far (:func:`coverage_warning`)."""
        if not self.coverage:
            return None, None
        return float(np.median(self.coverage)), coverage_warning(self.coverage)

    def trajectory(self, camera: Camera = "rect") -> Trajectory:
        """The odometry's current estimates for ``camera`` (``"raw"``: as the files hold them)."""
        return self.odometry.trajectory().to(camera, self.rectifier.T_rect_raw, self.rectifier.T_raw_rect)

    def to_raw(self, T_w_crect: np.ndarray) -> np.ndarray:
        """Rectified-camera pose(s) → raw left camera."""
        return self.rectifier.to_raw(T_w_crect)

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        self.raw.close()

    def __enter__(self) -> "FrontEnd":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class MonoFrontEnd(FrontEnd):
    """The front end of the monocular mode: the left view, depth maps from an external model.

    ``sequence -> MonoRectifier (undistortion) -> MonoRectifiedSource -> raw map -> MonocularOdometry``
    (:mod:`t2m.frontend.monodepth`: the per-frame affine alignment, then the stereo front end on the
    aligned depth). Poses inside are the raw camera's (``T_raw_rect = I``). See ``docs/monocular.md``.

    Args:
        raw: an opened monocular sequence (:func:`t2m.io.monocular.open_mono_sequence`).
        rectifier: its :class:`~t2m.frontend.mono.MonoRectifier`.
        config: the run's configuration (``monocular``: depth kind, scale, fit).
        estimator: the raw maps, a reader with ``read(index)`` / ``path(index)`` (default: a
            :class:`t2m.io.depth.DepthFolder` on ``config.monocular.depth_dir``).
        tracker, use_gate, image_mask: as :class:`FrontEnd`.
    """

    def __init__(self, raw: Any, rectifier: Any, config: Config, estimator: Any = None,
                 tracker: Any = None, use_gate: bool | None = None, image_mask: np.ndarray | None = None):
        from t2m.frontend.mono import MonoRectifiedSource
        from t2m.frontend.monodepth import MonoDepthMaps, MonocularOdometry

        mc = config.monocular
        # no stereo rig to derive the `auto` ranges from (t2m/geometry/scale.py): the endoscope constants
        config = concrete(config)
        self.raw, self.rectifier, self.cfg = raw, rectifier, config
        self.scale = None
        self.source = MonoRectifiedSource(raw, rectifier)
        self._use_image_mask(image_mask, config)  # black borders / vignette, as in stereo
        self.coverage: list[float] = []
        if estimator is None:
            estimator = _depth_folder(config)
        metric = mc.depth_kind == "metric"
        # metric maps get the depth range of the stereo mode's precomputed maps; relative ones have no metres yet
        self.estimator = MonoDepthMaps(estimator, rectifier, mc.depth_kind,
                                       (config.depth.min_depth, config.depth.max_depth) if metric else None,
                                       metric_scale=mc.depth_scale if mc.depth_scale > 0 else 1.0)
        self.odometry = MonocularOdometry(rectifier.K, config, tracker=tracker, use_gate=use_gate,
                                          T_w_c0=rectifier.T_raw_rect)

    @classmethod
    def open(cls, data: str | Path, config: Config, size: tuple[int, int] | None = None,
             **kw: Any) -> "MonoFrontEnd":
        """Open the left view of a sequence (:func:`~t2m.io.monocular.open_mono_sequence`) and its depth maps."""
        from t2m.frontend.mono import MonoRectifier
        from t2m.io.monocular import open_mono_sequence

        if kw.get("estimator") is None:
            kw["estimator"] = _depth_folder(config)  # a missing folder fails before the sequence is opened
        raw = open_mono_sequence(data, size=size, mask_polarity=mask_polarity(config, None))
        try:
            return cls(raw, MonoRectifier(raw.calibration, alpha=config.rectify.alpha), config, **kw)
        except BaseException:
            raw.close()
            raise

    def check_frames(self, frames: list[int]) -> None:
        """Every frame of ``frames`` has a map, and the first one reads and fits the frames (InputError naming it)."""
        maps = self.estimator.maps
        if hasattr(maps, "check_frames"):
            maps.check_frames(frames)
        if frames:
            self.estimator.load(int(frames[0]))

    def depth(self, frame: Any) -> np.ndarray:
        """The raw map of a frame (undistorted, masked; the map's own units)."""
        return self.estimator.load(frame.index, frame.mask)

    def step(self, t: int, prior_T_w_craw: np.ndarray | None = None, depth: np.ndarray | None = None,
             on_depth: Any = None) -> FrontEndStep:
        """As :meth:`FrontEnd.step`; ``depth``: aligned depth (a resumed run's saved map), used as it is.

        ``on_depth`` gets the aligned depth, after the odometry (the alignment needs the frame's tracks).
        """
        t0 = time.perf_counter()
        frame = self.source.frame(t)
        t1 = time.perf_counter()
        given = depth is not None
        raw = depth if given else self.depth(frame)
        t2 = time.perf_counter()
        prior = None if prior_T_w_craw is None else self.rectifier.to_rect(prior_T_w_craw)
        result = self.odometry.step(t, frame.left, raw, frame.mask, prior, aligned=given)
        t3 = time.perf_counter()
        depth = self.odometry.last_depth
        self.coverage.append(depth_coverage(depth, frame.mask))
        if on_depth is not None:
            on_depth(t, depth)
        align = result.seconds.get("depth_align", 0.0)
        return FrontEndStep(frame, depth, result, {"read": t1 - t0, "depth": t2 - t1 + align,
                                                   "frontend": t3 - t2 - align})


def mask_polarity(config: Config, auto: str | None = "tissue") -> str | None:
    """``rectify.mask_polarity`` for a sequence reader; ``auto`` becomes the reader's ``auto`` value.

    The stereo reader takes ``tissue`` for it; the monocular one None, its layout's own polarity
    (``tool`` in an EndoNeRF folder).
    """
    p = config.rectify.mask_polarity
    return auto if p == "auto" else p


def _depth_folder(config: Config) -> Any:
    """The ``monocular.depth_dir`` maps (InputError naming the option when it is unset)."""
    from t2m.errors import InputError
    from t2m.io.depth import DepthFolder

    mc = config.monocular
    if not str(mc.depth_dir).strip():
        raise InputError("--monocular needs --depth-dir DIR (monocular.depth_dir): one depth map per frame")
    return DepthFolder(mc.depth_dir, kind=mc.depth_kind, png_scale=mc.png_scale)
