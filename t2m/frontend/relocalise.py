"""Relocalisation: the camera's pose from descriptor matches against recent frames when the tracks fail.

The LK tracks of the front end die where the image changes too much between
frames (fast motion, frames far apart in time, a tool sweeping the view,
exposure jumps), and the odometry has nothing to align. :class:`Relocaliser`
keeps the last few frames whose pose was
measured (image, depth, mask) and, when asked, matches SIFT
descriptors of the new frame against each of them (Lowe's ratio test and a
mutual check), lifts the matches with both depth maps and solves the same
RANSAC + confidence-weighted Umeyama fit as the odometry (eq. 2), refined on
the 2D error. The frame with the most inliers wins; below ``min_inliers`` there
is no answer, and the caller reports the frame as lost.

SIFT (OpenCV's, float descriptors) is used rather than ORB or AKAZE: it locates
the most frame pairs where the views differ most (``tools/bench_relocalise.py``,
docs/frontend-motion.md: hamlyn6 frames 6 s apart, 17 of 22 pairs against ORB's
13 and AKAZE's 11), at 4–8× ORB's cost, paid only on the frames that need it.
"""

from __future__ import annotations

import collections
import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from t2m.errors import DegenerateError
from t2m.geometry.align import AlignResult, estimate_rigid_robust, lift_correspondences, refine_reprojection
from t2m.imageops import rgb_to_grey, to_uint8

__all__ = ["Relocaliser", "Relocalisation"]

log = logging.getLogger(__name__)

#: Lowe's ratio test on the two nearest descriptors; SIFT features kept per frame.
RATIO, N_FEATURES = 0.8, 2000


@dataclass
class Relocalisation:
    """The answer of :meth:`Relocaliser.locate`.

    Attributes:
        frame: the remembered frame the new one was located against.
        T_k_j: (4, 4) pose of the new camera in that frame's camera.
        align: the robust fit (covariance, inliers).
        n_matches: descriptor matches before the fit.
    """

    frame: int
    T_k_j: np.ndarray
    align: AlignResult
    n_matches: int


class _Remembered:
    """A frame kept to relocalise against; its features are computed the first time they are needed."""

    def __init__(self, index: int, image: np.ndarray, depth: np.ndarray, mask: np.ndarray | None):
        self.index, self.image, self.depth, self.mask = index, image, depth, mask
        self._features: tuple[np.ndarray, np.ndarray] | None = None

    def features(self, sift: Any) -> tuple[np.ndarray, np.ndarray]:
        if self._features is None:
            self._features = _detect(sift, _grey(self.image), self.mask)
        return self._features


def _grey(image: np.ndarray) -> np.ndarray:
    return to_uint8(rgb_to_grey(np.asarray(image, np.float32)))


def _detect(sift: Any, grey: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    m = None if mask is None else np.asarray(mask, np.uint8) * 255
    kp, desc = sift.detectAndCompute(grey, m)
    if desc is None or not kp:
        return np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32)
    return np.array([k.pt for k in kp], np.float32), desc


class Relocaliser:
    """Locate a frame against the last ``keep`` frames with a measured pose (module docstring).

    Args:
        K: (3, 3) intrinsics of the rectified left camera.
        align_cfg: :class:`~t2m.config.AlignConfig` (resolved: no ``auto`` left).
        keep: how many recent frames are remembered.
        seed: RANSAC seed of the relocalisation's own fits.
    """

    def __init__(self, K: np.ndarray, align_cfg: Any, keep: int = 4, seed: int = 0):
        self.K = np.asarray(K, np.float64)
        self.cfg = align_cfg
        self._frames: collections.deque[_Remembered] = collections.deque(maxlen=max(1, int(keep)))
        self._sift = cv2.SIFT_create(nfeatures=N_FEATURES)
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self._frames)

    def remember(self, index: int, image: np.ndarray, depth: np.ndarray, mask: np.ndarray | None) -> None:
        """Keep frame ``index`` (its pose measured) as a place to relocalise against; the oldest is dropped.

        Nothing is computed here (most frames are never relocalised against): the arrays are kept as given.
        """
        self._frames.append(_Remembered(int(index), image, np.asarray(depth), mask))

    def locate(self, image: np.ndarray, depth: np.ndarray, mask: np.ndarray | None) -> Relocalisation | None:
        """The new frame's pose against the remembered frame with the most inliers, or None."""
        if not self._frames:
            return None
        uv_j, desc_j = _detect(self._sift, _grey(image), mask)
        if len(uv_j) < int(self.cfg.min_inliers):
            return None
        best: Relocalisation | None = None
        for f in reversed(self._frames):  # newest first: a tie keeps the nearest in time
            found = self._against(f, uv_j, desc_j, depth)
            if found is not None and (best is None or found.align.inliers.sum() > best.align.inliers.sum()):
                best = found
        return best

    def _against(self, f: _Remembered, uv_j: np.ndarray, desc_j: np.ndarray, depth: np.ndarray
                 ) -> Relocalisation | None:
        uv_k, desc_k = f.features(self._sift)
        if len(uv_k) < 2 or len(uv_j) < 2:
            return None
        ik, ij = _mutual_ratio_matches(desc_k, desc_j)
        a = self.cfg
        if len(ik) < int(a.min_inliers):
            return None
        P_k, P_j, _, valid = lift_correspondences(uv_k[ik], uv_j[ij], f.depth, depth, self.K, None,
                                                  min_depth=a.min_depth, max_depth=a.max_depth,
                                                  max_depth_jump=a.max_depth_jump)
        try:
            fit = estimate_rigid_robust(P_j, P_k, valid.astype(np.float64), threshold=a.threshold,
                                        max_iterations=a.max_iterations, confidence_level=a.confidence_level,
                                        kernel=a.kernel, irls_iterations=a.irls_iterations,
                                        min_inliers=a.min_inliers, sampler=a.sampler, seed=self._rng)
        except DegenerateError as exc:
            log.debug("relocalisation against frame %d: %s", f.index, exc)
            return None
        T = fit.T_dst_src
        if a.refine == "reprojection":
            inl = valid & fit.inliers
            T = refine_reprojection(T, P_j[inl], uv_k[ik][inl], self.K)
        return Relocalisation(f.index, T, fit, int(len(ik)))


def _mutual_ratio_matches(desc_a: np.ndarray, desc_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (into a, into b) of matches passing Lowe's ratio test both ways and mutually nearest."""
    bf = cv2.BFMatcher(cv2.NORM_L2)

    def one_way(q: np.ndarray, t: np.ndarray) -> dict[int, int]:
        out = {}
        for pair in bf.knnMatch(q, t, k=2):
            if len(pair) == 2 and pair[0].distance < RATIO * pair[1].distance:
                out[pair[0].queryIdx] = pair[0].trainIdx
        return out

    ab, ba = one_way(desc_a, desc_b), one_way(desc_b, desc_a)
    pairs = [(i, j) for i, j in ab.items() if ba.get(j) == i]
    if not pairs:
        return np.zeros(0, int), np.zeros(0, int)
    ia, ib = np.array(pairs).T
    return ia, ib
