"""Image value conversions, each written once: float ↔ uint8, RGB → grey, RGB ↔ SH DC; the specular mask.

Inside t2m images are float RGB in [0, 1] (``DESIGN.md``); uint8 appears only
where a file or an OpenCV routine wants it, and grey only where a matcher or
tracker works on intensities.

:func:`to_uint8` keeps the rounding of each place that converts, named by
``rounding``, because the variants give different bytes on some inputs and
the outputs must stay bitwise what they were:

- ``"half_even"``: ``clip(rint(x · 255), 0, 255)``, ties to even (numpy).
  Synthetic frames, render PNGs, COLMAP export images.
- ``"half_up"``: ``clip(x · 255 + 0.5, 0, 255)`` truncated, ties up; the sum
  is rounded in the input's dtype first, so a float32 value just below a
  tie can round up. Rectification check images, COLMAP point colours.
- ``"floor"``: ``clip(x, 0, 1) · 255`` truncated. Open3D RGB-D baseline.
- ``"opencv"``: ``cv2.convertScaleAbs(x, alpha=255)``: ``|x · 255|`` rounded
  ties to even and saturated, in float32 arithmetic even for float64 input
  (OpenCV's SIMD path). Grey images for SGBM and the LK tracker. On float32
  values in [0, 1] it equals ``"half_even"`` bit for bit; on float64, NaN or
  negative values it does not.

References: the SH DC constant is the degree-0 real spherical harmonic
``1 / (2 sqrt(π))`` of the 3DGS colour model (Kerbl et al. 2023, Inria
``RGB2SH``).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from t2m.errors import InputError
from t2m.options import choices

__all__ = ["SH_C0", "rgb_to_sh", "sh_to_rgb", "Rounding", "to_uint8", "rgb_to_grey", "specular_mask"]

#: Degree-0 real spherical harmonic, 1 / (2 sqrt(π)): colour = 0.5 + SH_C0 · f_dc (3DGS).
SH_C0 = 0.28209479177387814

#: How :func:`to_uint8` rounds (see the module docstring).
Rounding = Literal["half_even", "half_up", "floor", "opencv"]


def rgb_to_sh(rgb: Any) -> Any:
    """RGB in [0, 1] → SH DC coefficient ``(rgb − 0.5) / SH_C0``.

    Args:
        rgb: (..., 3) numpy array or tensor; its dtype is kept.

    Example:
        >>> float(rgb_to_sh(np.array([0.5]))[0])
        0.0
    """
    return (rgb - 0.5) / SH_C0


def sh_to_rgb(f_dc: Any) -> Any:
    """SH DC coefficient → RGB ``0.5 + SH_C0 · f_dc`` (not clamped); numpy or torch, dtype kept."""
    return 0.5 + SH_C0 * f_dc


def to_uint8(image: Any, rounding: Rounding = "half_even") -> np.ndarray:
    """A float image in [0, 1] as uint8 0..255, clipped, rounded as ``rounding`` says.

    Args:
        image: float array, any shape (an image, or (N, 3) colours); the
            arithmetic runs in its dtype (cast first to fix it, e.g. float32).
        rounding: one of :data:`Rounding`; each call site keeps the one it
            always had (module docstring).

    Returns:
        uint8 array of the same shape.

    Example:
        >>> to_uint8(np.array([0.5 / 255, 1.5 / 255, 2.0], np.float32)).tolist()
        [0, 2, 255]
        >>> to_uint8(np.array([0.5 / 255, 1.5 / 255], np.float64), "half_up").tolist()
        [1, 2]
    """
    a = np.asarray(image)
    if rounding == "half_even":
        return np.clip(np.rint(a * 255.0), 0, 255).astype(np.uint8)
    if rounding == "half_up":
        return np.clip(a * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if rounding == "floor":
        return (np.clip(a, 0, 1) * 255).astype(np.uint8)
    if rounding == "opencv":
        import cv2  # here, so that the SH helpers do not load OpenCV

        return cv2.convertScaleAbs(a, alpha=255.0)
    raise InputError(f"to_uint8: rounding must be one of {choices(Rounding)}, got {rounding!r}")


def rgb_to_grey(image: Any) -> np.ndarray:
    """Luma ``0.299 R + 0.587 G + 0.114 B`` of an (H, W, 3) RGB image (``cv2.COLOR_RGB2GRAY``).

    uint8 and float32 images are converted as they are (uint8 → uint8, OpenCV
    rounds); any other dtype is cast to float32 first (float32 out).

    Args:
        image: (H, W, 3) RGB.

    Returns:
        (H, W) grey, uint8 or float32.
    """
    import cv2

    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"rgb_to_grey: image must be (H, W, 3) RGB, got {a.dtype} {tuple(a.shape)}")
    return cv2.cvtColor(a if a.dtype in (np.uint8, np.float32) else a.astype(np.float32), cv2.COLOR_RGB2GRAY)


def specular_mask(image: Any, value_min: float = 0.9, saturation_max: float = 0.3, dilate_px: int = 2
                  ) -> np.ndarray:
    """Specular highlights of an RGB image: bright and colourless pixels, grown by ``dilate_px``.

    A pixel is a highlight when its HSV value ``max(R, G, B)`` is at least
    ``value_min`` and its HSV saturation ``(max − min) / max`` at most
    ``saturation_max`` (tissue is red: saturated; a highlight on wet tissue is
    white and near clipping). The highlight moves with the light, not with the
    tissue, so it belongs neither in the photometric loss nor in stereo matching.

    Args:
        image: (H, W, 3) RGB, float in [0, 1] or uint8.
        value_min: HSV value threshold in [0, 1].
        saturation_max: HSV saturation threshold in [0, 1].
        dilate_px: grow the mask by this many pixels (a square window; the halo of a highlight is
            brighter than its tissue too); 0 = no growth.

    Returns:
        (H, W) bool, True = specular.

    Example:
        >>> img = np.zeros((3, 3, 3), np.float32); img[..., 0] = 0.6; img[1, 1] = 0.97
        >>> specular_mask(img, dilate_px=0).sum()
        1
    """
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"specular_mask: image must be (H, W, 3) RGB, got {a.dtype} {tuple(a.shape)}")
    a = a.astype(np.float32) / 255.0 if a.dtype == np.uint8 else a.astype(np.float32, copy=False)
    hi, lo = a.max(axis=2), a.min(axis=2)
    sat = (hi - lo) / np.maximum(hi, 1e-6)
    spec = (hi >= value_min) & (sat <= saturation_max)
    if dilate_px > 0 and spec.any():
        import cv2

        k = 2 * int(dilate_px) + 1
        spec = cv2.dilate(spec.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    return spec
