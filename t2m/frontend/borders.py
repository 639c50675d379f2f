"""Automatic image masks: black or constant borders and the endoscope's circular vignette.

Endoscope recordings (Hamlyn, da Vinci) often carry a frame of black (or constant:
an overlay) pixels around the image — a rectification border, the dark corners
outside the scope's circular field of view. Stereo matching gives fake depth
there, static tracks on the border's edge look like a resting camera to the
gate, and the mapper fits the black. :func:`detect_image_mask` finds it once
per sequence, from a few frames, and the front end treats it like the tool mask
(no depth, no tracks, no loss): :class:`~t2m.frontend.rectify.RectifiedSource`
ANDs it into every frame's mask.

The rule, over N frames (grey, [0, 1]):

1. a pixel is *border-like* when it is dark in every frame
   (``max_t I_t ≤ dark``) or constant and flat (its temporal spread and the
   local spatial spread of its mean are both ≤ ``flat``: an overlay, not
   textured tissue seen by a resting camera);
2. only the border-like regions connected to the image edge are masked (a dark
   vessel or shadow inside the view stays tissue);
3. when what is left is a disc (the scope's circular field of view: a circle
   fitted to the inner boundary of the masked region explains it to within
   ``circle_tol`` of the radius), the mask becomes that disc, so the dim
   vignette ring near its edge, brighter than ``dark``, goes too;
4. the valid region is eroded by ``margin`` px (the interpolated, blurred
   transition between border and image).

Less than ``min_fraction`` of the image masked: the mask is all valid (no
border). More than ``max_fraction``: the detection is refused (all valid and
``reason`` says so): an almost black sequence is not a border.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import cv2
import numpy as np

from t2m.errors import InputError
from t2m.imageops import rgb_to_grey

__all__ = ["BorderMask", "detect_image_mask", "fit_circle"]

#: Defaults of :func:`detect_image_mask`: dark level and flatness (grey in [0, 1]: 10/255, 1/255), the
#: circle fit's tolerance (fraction of the radius), the least and most image fraction masked.
DARK, FLAT, CIRCLE_TOL, MIN_FRACTION, MAX_FRACTION = 10 / 255, 1 / 255, 0.02, 0.002, 0.9


@dataclass
class BorderMask:
    """What :func:`detect_image_mask` found.

    Attributes:
        valid: (H, W) bool, True = image content (tissue), False = border / vignette.
        kind: ``"none"`` (all valid), ``"border"`` (black/constant regions at the edge) or
            ``"circle"`` (a circular field of view).
        circle: ``(cx, cy, r)`` px of the fitted field of view, or None.
        reason: why the mask is all valid when it is (``""`` otherwise).
    """

    valid: np.ndarray
    kind: str
    circle: tuple[float, float, float] | None = None
    reason: str = ""

    @property
    def fraction_masked(self) -> float:
        return float(1.0 - self.valid.mean())

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "fraction_masked": round(self.fraction_masked, 5),
                "circle": None if self.circle is None else [round(float(v), 2) for v in self.circle],
                "reason": self.reason}


def _grey_stack(frames: Sequence[Any]) -> np.ndarray:
    """(N, H, W) float32 grey in [0, 1] of RGB frames (float [0, 1] or uint8)."""
    out = []
    for i, f in enumerate(frames):
        a = np.asarray(f)
        if a.ndim != 3 or a.shape[2] != 3:
            raise InputError(f"detect_image_mask: frame {i} must be (H, W, 3) RGB, got {a.shape}")
        a = a.astype(np.float32) / 255.0 if a.dtype == np.uint8 else a.astype(np.float32)
        out.append(rgb_to_grey(a))
    if not out:
        raise InputError("detect_image_mask: no frames given")
    if len({g.shape for g in out}) != 1:
        raise InputError(f"detect_image_mask: frames of different sizes {sorted({g.shape for g in out})}")
    return np.stack(out)


def _edge_connected(candidate: np.ndarray) -> np.ndarray:
    """The pixels of ``candidate`` whose 8-connected component touches the image edge."""
    n, labels = cv2.connectedComponents(candidate.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(candidate)
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    edge = edge[edge > 0]
    return np.isin(labels, edge)


def fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares circle through points (Kåsa 1976): ``x² + y² = 2 a x + 2 b y + c``, ``r² = c + a² + b²``."""
    A = np.stack([2 * x, 2 * y, np.ones_like(x)], 1)
    sol, *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
    a, b, c = sol
    return float(a), float(b), float(np.sqrt(max(c + a * a + b * b, 0.0)))


def _circle_of(valid: np.ndarray, tol: float) -> tuple[float, float, float] | None:
    """The disc that ``valid`` is, when the inner boundary of the masked region is a circle; else None."""
    H, W = valid.shape
    inner = valid.astype(np.uint8)
    boundary = inner - cv2.erode(inner, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=1)
    ys, xs = np.nonzero(boundary)
    keep = (xs > 1) & (xs < W - 2) & (ys > 1) & (ys < H - 2)  # the image edge is not the scope's
    xs, ys = xs[keep].astype(np.float64), ys[keep].astype(np.float64)
    if len(xs) < 20:
        return None
    cx, cy, r = fit_circle(xs, ys)
    if not r > 0:
        return None
    res = np.abs(np.hypot(xs - cx, ys - cy) - r)
    # a circle, and one that spans a real arc (a straight rectification edge fits a huge circle)
    if np.median(res) > tol * r or r > 2.0 * max(H, W):
        return None
    bins = np.unique(np.floor((np.arctan2(ys - cy, xs - cx) + np.pi) / (2 * np.pi) * 36).astype(int))
    if len(bins) < 9:  # less than a quarter of the circle seen
        return None
    return cx, cy, r


def detect_image_mask(frames: Sequence[Any], *, dark: float = DARK, flat: float = FLAT, margin: int = 2,
                      circle_tol: float = CIRCLE_TOL, min_fraction: float = MIN_FRACTION,
                      max_fraction: float = MAX_FRACTION) -> BorderMask:
    """The valid-image mask of a sequence from a few of its frames (see the module docstring).

    Args:
        frames: N >= 1 (H, W, 3) RGB frames, float in [0, 1] or uint8 (the first frames of the
            sequence, rectified left view).
        dark: a pixel dark in every frame (max grey <= this, [0, 1]) is border-like.
        flat: a pixel whose temporal spread and local spatial spread are both <= this is constant.
        margin: px the valid region is eroded by.
        circle_tol: the circle fit's median residual, as a fraction of the radius, below which the
            valid region is taken as the scope's circular field of view.
        min_fraction, max_fraction: masked fractions below which there is no border, above which
            the detection is refused.

    Returns:
        a :class:`BorderMask`.

    Example:
        >>> img = np.full((40, 60, 3), 0.5, np.float32); img[:, :6] = 0.0
        >>> m = detect_image_mask([img], flat=0.0)
        >>> m.kind, bool(m.valid[:, :6].any()), bool(m.valid[:, 10:].all())
        ('border', False, True)
    """
    g = _grey_stack(frames)
    H, W = g.shape[1:]
    black = g.max(0) <= dark
    mean = g.mean(0)
    local_sd = np.sqrt(np.maximum(cv2.blur(mean * mean, (5, 5)) - cv2.blur(mean, (5, 5)) ** 2, 0.0))
    constant = (np.ptp(g, axis=0) <= flat) & (local_sd <= flat) if len(g) > 1 else np.zeros_like(black)
    border = _edge_connected(black | constant)
    frac = float(border.mean())
    all_valid = np.ones((H, W), bool)
    if frac < min_fraction:
        return BorderMask(all_valid, "none", reason=f"{100 * frac:.2f} % border-like at the edge: no border")
    if frac > max_fraction:
        return BorderMask(all_valid, "none", reason=f"{100 * frac:.0f} % of the image dark or constant: "
                                                    "not a border, detection refused")
    # the tissue region: the largest component of what is not border (fill its holes: specular
    # highlights, dark vessels inside are tissue)
    valid = ~border
    n, labels, stats, _ = cv2.connectedComponentsWithStats(valid.astype(np.uint8), connectivity=4)
    if n > 2:
        valid = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    circle = _circle_of(valid, circle_tol)
    kind = "border"
    if circle is not None:
        cx, cy, r = circle
        yy, xx = np.mgrid[0:H, 0:W]
        valid = np.hypot(xx - cx, yy - cy) <= r  # the vignette ring brighter than `dark` goes too
        kind = "circle"
    if margin > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1, 2 * margin + 1))
        # the image edge itself is no border: erode only away from masked pixels
        valid = cv2.erode(valid.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=1).astype(bool)
    return BorderMask(valid, kind, circle)
