"""Sliding-window 2D point tracking (paper §2.1: the correspondences q^{t−1}, q^t, ω).

The paper runs CoTracker3 online on a sliding window of 8 frames. t2m's default
tracker is classical: pyramidal Lucas–Kanade frame to frame with a
forward–backward check (:class:`LKTracker`), behind the :class:`PointTracker`
interface so that a learned tracker (CoTracker3 with local weights) can replace
it without touching the gate, the alignment or the pose graph.

The online contract, one call per frame::

    tracker = LKTracker(cfg.tracking)
    log = TrackLog()
    for t, (image, mask) in enumerate(frames):
        corr = tracker.step(t, image, mask)   # Correspondences of frame t vs t−1
        log.add(t, *tracker.live())           # every observation, for WS/tracks.npz
        tracks = tracker.window()             # Tracks of the last `window` frames

Memory: the tracker keeps only the live tracks and the last ``window`` frames.
:class:`TrackLog` stores each observation once (frame, track id, x, y,
confidence: 20 bytes), i.e. O(observations), not O(frames × all tracks ever
seeded); :meth:`TrackLog.to_tracks` densifies to the ``Tracks`` convention
only on request (and refuses above a cell budget), and
:meth:`TrackLog.arrays` gives the sparse arrays to save as they are.

Confidence of a correspondence (in [0, 1]) is
``exp(−½ (e_fb / fb_scale_px)²) · exp(−e_photo / photo_scale)``, with ``e_fb``
the forward–backward error in pixels and ``e_photo`` the LK mean absolute
intensity residual over the window (grey in [0, 1]).
"""

from __future__ import annotations

import abc
import collections
import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from t2m.checks import as_image, as_mask
from t2m.errors import InputError
from t2m.imageops import rgb_to_grey, to_uint8

__all__ = [
    "Correspondences",
    "Tracks",
    "PointTracker",
    "LKTracker",
    "TrackLog",
    "check_frame",
    "local_contrast",
    "wide_blur",
]

log = logging.getLogger(__name__)

# LK termination: whichever comes first (OpenCV's criteria; eps in pixels).
_LK_MAX_ITER = 30
_LK_EPS = 0.01


@dataclass
class Correspondences:
    """Tracked point pairs of one frame against the previous processed frame.

    Attributes:
        frame: index of the current frame t.
        prev_frame: index of the previous frame (None at the first frame).
        prev: (M, 2) float32 pixels (x, y) at the previous frame, q^{t−1}.
        cur: (M, 2) float32 pixels at frame t, q^t.
        confidence: (M,) float32 ω in [0, 1].
        track_id: (M,) int64 ids (unique over the tracker's life until reset).
        n_lost: tracks alive at t−1 that were not tracked into t.
        n_seeded: new tracks started at frame t (they have no pair yet).
    """

    frame: int
    prev_frame: int | None
    prev: np.ndarray
    cur: np.ndarray
    confidence: np.ndarray
    track_id: np.ndarray
    n_lost: int = 0
    n_seeded: int = 0

    def __len__(self) -> int:
        return int(self.track_id.shape[0])

    @property
    def flow(self) -> np.ndarray:
        """(M, 2) float32 flow ``f = q^t − q^{t−1}``, pixels."""
        return self.cur - self.prev


@dataclass
class Tracks:
    """Point tracks over a span of frames (DESIGN.md "Tracks").

    Attributes:
        points: (T, N, 2) float32 pixels (x, y); NaN where the track is not observed.
        visible: (T, N) bool, observed (tracked and not on the tool).
        confidence: (T, N) float32 in [0, 1]; 0 where not visible.
        frames: (T,) int64 frame indices.
        track_id: (N,) int64 ids of the columns.
    """

    points: np.ndarray
    visible: np.ndarray
    confidence: np.ndarray
    frames: np.ndarray
    track_id: np.ndarray


class PointTracker(abc.ABC):
    """Online point tracker: one :meth:`step` per frame, a sliding window of tracks."""

    window_size: int = 8

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget every track and frame (ids restart at 0)."""

    @abc.abstractmethod
    def step(self, index: int, image: np.ndarray, mask: np.ndarray | None = None) -> Correspondences:
        """Track into frame ``index``.

        Args:
            index: frame index (strictly increasing between calls).
            image: (H, W, 3) float32 RGB in [0, 1].
            mask: (H, W) bool, True = tissue; None = all tissue. Points on the
                tool (False, dilated) are not visible.

        Returns:
            the Correspondences of frame ``index`` vs the previous frame.
        """

    @abc.abstractmethod
    def live(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(track_id (K,), points (K, 2) float32, confidence (K,) float32)`` at the last frame."""

    @abc.abstractmethod
    def window(self) -> Tracks:
        """Tracks over the last ``window_size`` processed frames."""

    def add_queries(self, points: Any) -> np.ndarray:
        """Start tracks at given pixels of the last frame; returns their ids (−1 = refused)."""
        raise NotImplementedError(f"{type(self).__name__} does not take external queries")


def check_frame(image: Any, mask: Any, fn: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Check a float RGB image (H, W, 3) and an optional (H, W) bool mask; raise InputError."""
    img = as_image(image, "image", fn)
    return img, as_mask(mask, "mask", fn, img.shape[:2])


#: :func:`local_contrast`: the normalised image's contrast (grey levels per local std) and its noise floor (grey
#: levels: a flat patch keeps its noise instead of being stretched to full contrast).
_CONTRAST_GAIN, _CONTRAST_FLOOR = 40.0, 2.0


#: :func:`wide_blur` computes a blur at 1/f of the size (f a power of 2) while sigma / f stays at least this, px.
_BLUR_MIN_SIGMA = 8.0


def wide_blur(x: np.ndarray, sigma: float) -> np.ndarray:
    """(H, W) float32 Gaussian blur of ``x`` with sigma px, mirrored at the image edges (``BORDER_REFLECT``).

    A wide blur is computed on the image reduced f× by area averaging (f the largest power of 2
    with sigma / f >= 8 px and a reduced side of at least 16 px), then enlarged bilinearly:
    the reduction keeps what a blur that wide passes (its own variance, (f² − 1) / 12 px², is
    taken off sigma). At sigma 128 px on hamlyn6's 640×480 frame 0 (f = 8) it differs from the
    full-size blur by at most 0.03 grey levels (0.08 at a sharp step at the edge) and costs
    ≈ 1–3 ms instead of ≈ 75.
    """
    x = np.ascontiguousarray(x, np.float32)
    H, W = x.shape
    f = 1
    while sigma / (2 * f) >= _BLUR_MIN_SIGMA and min(H, W) // (2 * f) >= 16:
        f *= 2
    if f == 1:
        return cv2.GaussianBlur(x, (0, 0), float(sigma), borderType=cv2.BORDER_REFLECT)
    small = cv2.resize(x, (W // f, H // f), interpolation=cv2.INTER_AREA)
    s = float(np.sqrt(sigma ** 2 - (f * f - 1) / 12.0)) / f
    small = cv2.GaussianBlur(small, (0, 0), s, borderType=cv2.BORDER_REFLECT)
    return cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)


def local_contrast(grey: np.ndarray, sigma: float) -> np.ndarray:
    """(H, W) uint8 grey with its local mean removed and its local contrast equalised.

    ``(I − G_σ * I) / sqrt(G_σ * (I − G_σ * I)² + floor²)``, mapped around 128: a brightness
    change (exposure, the light source's distance) or a slow shading gradient leaves it
    unchanged, so Lucas–Kanade's brightness constancy holds again (the census/ZNCC idea).
    The blurs are :func:`wide_blur`.

    Args:
        grey: (H, W) uint8 grey image.
        sigma: Gaussian sigma of the local statistics, px (> 0).
    """
    g = grey.astype(np.float32)
    mean = wide_blur(g, float(sigma))
    d = g - mean
    var = wide_blur(d * d, float(sigma))
    out = d / np.sqrt(var + _CONTRAST_FLOOR ** 2) * _CONTRAST_GAIN + 128.0
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


class _WindowBuffer:
    """The live tracks of the last W frames, assembled into Tracks on demand."""

    def __init__(self, size: int):
        self.frames: collections.deque = collections.deque(maxlen=size)

    def push(self, frame: int, ids: np.ndarray, pts: np.ndarray, conf: np.ndarray) -> None:
        self.frames.append((frame, ids.copy(), pts.copy(), conf.copy()))

    def tracks(self) -> Tracks:
        if not self.frames:
            return Tracks(np.zeros((0, 0, 2), np.float32), np.zeros((0, 0), bool),
                          np.zeros((0, 0), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64))
        all_ids = np.unique(np.concatenate([f[1] for f in self.frames]))
        T, N = len(self.frames), all_ids.size
        points = np.full((T, N, 2), np.nan, np.float32)
        visible = np.zeros((T, N), bool)
        confidence = np.zeros((T, N), np.float32)
        for i, (_, ids, pts, conf) in enumerate(self.frames):
            col = np.searchsorted(all_ids, ids)
            points[i, col] = pts
            visible[i, col] = True
            confidence[i, col] = conf
        frames = np.array([f[0] for f in self.frames], np.int64)
        return Tracks(points, visible, confidence, frames, all_ids)


class LKTracker(PointTracker):
    """Pyramidal Lucas–Kanade tracker with a forward–backward check.

    Per frame: one greyscale conversion and its local-contrast normalisation
    (:func:`local_contrast`, ``normalize_sigma`` × the width; LK runs on it,
    seeding on the grey; both reused as the previous image next frame);
    forward LK of the live tracks, backward LK from the results (initialised
    at the start points), then the checks: both LK runs
    converged, forward–backward error ≤ ``fb_max_px``, mean intensity residual
    ≤ ``photo_max``, inside the image by ``border_px``, and on tissue (the tool
    mask grown by ``mask_dilate_px``). Failing tracks die (ids are never reused).
    Then cells of a ``cell_px`` grid without a live track are re-seeded with
    their strongest Shi–Tomasi corner (minimum eigenvalue of the structure
    tensor), or their centre (a grid query) when the cell has no corner above
    ``corner_quality`` × the frame's strongest.

    Args:
        config: a :class:`t2m.config.TrackingConfig` (None = defaults).
    """

    def __init__(self, config: Any = None):
        from t2m.config import TrackingConfig

        self.cfg = config if config is not None else TrackingConfig()
        c = self.cfg
        if c.window < 2 or c.cell_px < 4 or c.win_size < 5 or c.win_size % 2 == 0 or c.pyramid_levels < 0:
            raise InputError(f"LKTracker: need window >= 2, cell_px >= 4, an odd win_size >= 5 and "
                             f"pyramid_levels >= 0, got {c.window}, {c.cell_px}, {c.win_size}, "
                             f"{c.pyramid_levels}")
        self.window_size = int(c.window)
        self._win = (int(c.win_size), int(c.win_size))
        self._criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, _LK_MAX_ITER, _LK_EPS)
        r = int(c.mask_dilate_px)
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)) if r > 0 else None
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self._pyr: Any = None
        self._grey: np.ndarray | None = None
        self._usable: np.ndarray | None = None
        self._shape: tuple[int, int] | None = None
        self._index: int | None = None
        self._ids = np.zeros(0, np.int64)
        self._pts = np.zeros((0, 2), np.float32)
        self._conf = np.zeros(0, np.float32)
        self._next_id = 0
        self._buffer = _WindowBuffer(self.window_size)

    def live(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._ids.copy(), self._pts.copy(), self._conf.copy()

    def window(self) -> Tracks:
        return self._buffer.tracks()

    # ------------------------------------------------------------------ per frame
    def _prepare(self, image: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, Any, np.ndarray]:
        grey = to_uint8(rgb_to_grey(image), "opencv")  # float32 grey, |x| 255 rounded ties to even, saturated
        # The Python binding of calcOpticalFlowPyrLK does not accept the pyramid
        # list of cv2.buildOpticalFlowPyramid, so OpenCV builds the pyramids
        # inside each call; the grey image is still converted once per frame.
        H, W = grey.shape
        sigma = float(self.cfg.normalize_sigma) * W
        pyr = local_contrast(grey, sigma) if sigma > 0 else grey
        usable = np.ones((H, W), np.uint8)
        if mask is not None:
            usable = mask.astype(np.uint8)
            if self._kernel is not None:
                usable = cv2.erode(usable, self._kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1)
        b = int(self.cfg.border_px)
        if 2 * b >= min(H, W):
            raise InputError(f"tracking.border_px = {b}: no pixel of a {W}x{H} image is farther than that from "
                             f"its edges (at most {(min(H, W) - 1) // 2})")
        if b > 0:
            usable[:b], usable[-b:], usable[:, :b], usable[:, -b:] = 0, 0, 0, 0
        return grey, pyr, usable.astype(bool)

    def _on_usable(self, pts: np.ndarray, usable: np.ndarray) -> np.ndarray:
        H, W = usable.shape
        ix = np.floor(pts[:, 0] + 0.5).astype(np.intp)
        iy = np.floor(pts[:, 1] + 0.5).astype(np.intp)
        inside = (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H)
        ok = np.zeros(len(pts), bool)
        ok[inside] = usable[iy[inside], ix[inside]]
        return ok

    def _track(self, pyr_prev: Any, pyr_cur: Any, p0: np.ndarray, usable: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forward–backward LK; returns (p1, ok, confidence)."""
        c = self.cfg
        levels = int(c.pyramid_levels)
        p0c = np.ascontiguousarray(p0.reshape(-1, 1, 2), np.float32)
        p1, st1, err1 = cv2.calcOpticalFlowPyrLK(pyr_prev, pyr_cur, p0c, None, winSize=self._win,
                                                 maxLevel=levels, criteria=self._criteria,
                                                 minEigThreshold=c.min_eig)
        p0b, st2, _ = cv2.calcOpticalFlowPyrLK(pyr_cur, pyr_prev, p1, p0c.copy(), winSize=self._win,
                                               maxLevel=levels, criteria=self._criteria,
                                               flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                               minEigThreshold=c.min_eig)
        p1 = p1.reshape(-1, 2)
        # Lost points can come back with garbage (huge or inf) coordinates and errors; they are
        # rejected by `ok` below, so silence the float warnings their arithmetic raises.
        with np.errstate(over="ignore", invalid="ignore"):
            fb = np.linalg.norm(p0b.reshape(-1, 2).astype(np.float64) - p0, axis=1)
            photo = err1.reshape(-1).astype(np.float64) / 255.0  # mean |I1(x+d) − I0(x)|, grey in [0, 1]
        ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1) & np.isfinite(p1).all(1)
        n_lk = int(ok.sum())
        ok &= fb <= c.fb_max_px
        n_fb = int(ok.sum())
        ok &= photo <= c.photo_max
        n_photo = int(ok.sum())
        ok &= self._on_usable(np.where(np.isfinite(p1), p1, -1.0), usable)
        self.survival = {"tracked": len(p0), "lk": n_lk, "forward_backward": n_fb, "photometric": n_photo,
                         "mask": int(ok.sum())}
        fb_c = np.clip(np.nan_to_num(fb, nan=1e3), 0.0, 1e3)  # failed LK can return garbage values
        photo_c = np.clip(np.nan_to_num(photo, nan=1e3), 0.0, 1e3)
        conf = np.exp(-0.5 * (fb_c / c.fb_scale_px) ** 2) * np.exp(-photo_c / c.photo_scale)
        return p1.astype(np.float32), ok, np.where(ok, conf, 0.0).astype(np.float32)

    #: the tracks left after each test of the last frame's tracking (``tracked``: alive before it; ``lk``:
    #: both LK passes converged; then the forward-backward, photometric and mask tests), empty before a pair
    survival: dict[str, int] = {}

    def _seed(self, grey: np.ndarray, usable: np.ndarray) -> np.ndarray:
        """One new point per grid cell that has no live track (see the class docstring)."""
        c = self.cfg
        cs = int(c.cell_px)
        H, W = grey.shape
        ny, nx = H // cs, W // cs
        if ny == 0 or nx == 0:
            return np.zeros((0, 2), np.float32)
        occupied = np.zeros((ny, nx), bool)
        if len(self._pts):
            cx = np.clip((self._pts[:, 0] // cs).astype(np.intp), 0, nx - 1)
            cy = np.clip((self._pts[:, 1] // cs).astype(np.intp), 0, ny - 1)
            occupied[cy, cx] = True
        if occupied.all():
            return np.zeros((0, 2), np.float32)
        eig = cv2.cornerMinEigenVal(grey, int(c.corner_block)).astype(np.float32)
        eig[~usable] = -1.0
        cells = eig[: ny * cs, : nx * cs].reshape(ny, cs, nx, cs).transpose(0, 2, 1, 3).reshape(ny, nx, cs * cs)
        best = cells.argmax(2)
        best_val = np.take_along_axis(cells, best[..., None], 2)[..., 0]
        strong = best_val >= c.corner_quality * max(float(eig.max()), 1e-12)
        gy, gx = np.mgrid[0:ny, 0:nx]
        corner_xy = np.stack([gx * cs + best % cs, gy * cs + best // cs], -1).astype(np.float32)
        centre_xy = np.stack([gx * cs + (cs - 1) / 2.0, gy * cs + (cs - 1) / 2.0], -1).astype(np.float32)
        use_corner = ~occupied & strong
        pts = [corner_xy[use_corner]]
        if c.grid_queries:
            cand = ~occupied & ~strong & (best_val >= 0)  # the cell has some tissue
            centres = centre_xy[cand]
            pts.append(centres[self._on_usable(centres, usable)])
        return np.concatenate(pts, 0)

    def _add(self, pts: np.ndarray, conf: float = 1.0) -> np.ndarray:
        ids = np.arange(self._next_id, self._next_id + len(pts), dtype=np.int64)
        self._next_id += len(pts)
        self._ids = np.concatenate([self._ids, ids])
        self._pts = np.concatenate([self._pts, pts.astype(np.float32)], 0)
        self._conf = np.concatenate([self._conf, np.full(len(pts), conf, np.float32)])
        return ids

    def step(self, index: int, image: np.ndarray, mask: np.ndarray | None = None) -> Correspondences:
        img, m = check_frame(image, mask, "LKTracker.step")
        index = int(index)
        if self._index is not None and index <= self._index:
            raise InputError(f"LKTracker.step: frame indices must increase, got {index} after {self._index}")
        if self._shape is not None and img.shape[:2] != self._shape:
            raise InputError(f"LKTracker.step: frame {index} is {img.shape[1]}x{img.shape[0]}, the "
                             f"previous frames {self._shape[1]}x{self._shape[0]}; call reset() first")
        grey, pyr, usable = self._prepare(img, m)
        self.survival = {}
        prev_index = self._index
        n_lost = 0
        empty2 = np.zeros((0, 2), np.float32)
        corr = Correspondences(index, prev_index, empty2, empty2, np.zeros(0, np.float32),
                               np.zeros(0, np.int64))
        if self._pyr is not None and len(self._pts):
            p1, ok, conf = self._track(self._pyr, pyr, self._pts, usable)
            n_lost = int((~ok).sum())
            corr = Correspondences(index, prev_index, self._pts[ok].copy(), p1[ok].copy(), conf[ok],
                                   self._ids[ok].copy())
            self._ids, self._pts, self._conf = self._ids[ok], p1[ok], conf[ok]
        elif len(self._pts):  # queries were added before the first frame: nothing to track from
            n_lost = len(self._pts)
            self._ids, self._pts, self._conf = self._ids[:0], self._pts[:0], self._conf[:0]
        seeds = self._seed(grey, usable)
        self._add(seeds)
        corr.n_lost, corr.n_seeded = n_lost, len(seeds)
        self._pyr, self._grey, self._usable, self._shape, self._index = pyr, grey, usable, grey.shape, index
        self._buffer.push(index, self._ids, self._pts, self._conf)
        if len(corr) == 0 and prev_index is not None:
            log.debug("frame %d: no track survived from frame %d", index, prev_index)
        return corr

    def add_queries(self, points: Any) -> np.ndarray:
        """Start tracks at pixels of the last frame (e.g. ground-truth query points).

        Args:
            points: (Q, 2) pixels (x, y) in the last frame given to :meth:`step`.

        Returns:
            (Q,) int64 track ids; −1 where the point is off tissue or outside the image.
        """
        if self._usable is None:
            raise InputError("LKTracker.add_queries: call step() with a frame first")
        q = np.asarray(points, dtype=np.float32)
        if q.ndim != 2 or q.shape[1] != 2 or not np.isfinite(q).all():
            raise InputError(f"LKTracker.add_queries: points must be finite (Q, 2), got {q.shape}")
        ok = self._on_usable(q, self._usable)
        out = np.full(len(q), -1, np.int64)
        out[ok] = self._add(q[ok])
        # the last window frame gains the new tracks
        frame = self._buffer.frames.pop()
        self._buffer.push(frame[0], self._ids, self._pts, self._conf)
        return out


class TrackLog:
    """Every observation of an online run, stored sparsely (for ``WS/tracks.npz``).

    One row per (frame, live track): O(observations) memory, about 32 bytes
    each with the lifted point — a 10 000-frame run with 300 live tracks is
    ~100 MB, where a dense (T, N_all) array would be T × all tracks ever seeded.
    """

    def __init__(self) -> None:
        self._chunks: list[tuple[np.ndarray, ...]] = []
        self._frames: list[int] = []

    def add(self, frame: int, track_id: np.ndarray, points: np.ndarray, confidence: np.ndarray,
            P_c: np.ndarray | None = None) -> None:
        """Record the live tracks of ``frame`` (as returned by :meth:`PointTracker.live`).

        Args:
            P_c: (n, 3) the points lifted with the frame's depth, metres, in that
                frame's (rectified left) camera; NaN rows or None where not lifted.
        """
        n = len(track_id)
        P = np.full((n, 3), np.nan, np.float32) if P_c is None else np.asarray(P_c, np.float32).reshape(n, 3)
        self._frames.append(int(frame))
        self._chunks.append((np.full(n, frame, np.int64), np.asarray(track_id, np.int64),
                             np.asarray(points, np.float32).reshape(n, 2),
                             np.asarray(confidence, np.float32).reshape(n), P))

    def arrays(self) -> dict[str, np.ndarray]:
        """Sparse arrays: ``obs_frame`` (K,), ``obs_track`` (K,), ``obs_points`` (K, 2),
        ``obs_confidence`` (K,), ``obs_P_c`` (K, 3), ``frames`` (T,)."""
        if not self._chunks:
            return {"obs_frame": np.zeros(0, np.int64), "obs_track": np.zeros(0, np.int64),
                    "obs_points": np.zeros((0, 2), np.float32), "obs_confidence": np.zeros(0, np.float32),
                    "obs_P_c": np.zeros((0, 3), np.float32), "frames": np.zeros(0, np.int64)}
        f, i, p, c, P = (np.concatenate(x, 0) for x in zip(*self._chunks))
        return {"obs_frame": f, "obs_track": i, "obs_points": p, "obs_confidence": c, "obs_P_c": P,
                "frames": np.array(self._frames, np.int64)}

    def to_tracks(self, max_cells: int = 50_000_000) -> Tracks:
        """Dense Tracks over all logged frames (see :func:`densify`)."""
        return densify(self.arrays(), max_cells=max_cells)


def densify(arrays: dict[str, np.ndarray], frames: Any = None, max_cells: int = 50_000_000) -> Tracks:
    """Dense :class:`Tracks` from the sparse arrays of :meth:`TrackLog.arrays` (or ``tracks.npz``).

    Args:
        arrays: ``obs_frame``, ``obs_track``, ``obs_points``, ``obs_confidence``, ``frames``.
        frames: the frames to include (default: all); columns are the tracks
            observed at least once in them, sorted by id.
        max_cells: refuse T × N above this (InputError); use the sparse arrays instead.
    """
    fr = np.asarray(arrays["frames"] if frames is None else frames, np.int64)
    sel = np.isin(arrays["obs_frame"], fr)
    ids = np.unique(arrays["obs_track"][sel])
    T, N = fr.size, ids.size
    if T * N > max_cells:
        raise InputError(f"densify: {T} frames × {N} tracks exceeds {max_cells} cells; "
                         f"use the sparse arrays instead")
    points = np.full((T, N, 2), np.nan, np.float32)
    visible = np.zeros((T, N), bool)
    conf = np.zeros((T, N), np.float32)
    row = np.searchsorted(fr, arrays["obs_frame"][sel])
    col = np.searchsorted(ids, arrays["obs_track"][sel])
    points[row, col] = arrays["obs_points"][sel]
    visible[row, col] = True
    conf[row, col] = arrays["obs_confidence"][sel]
    return Tracks(points, visible, conf, fr, ids)
