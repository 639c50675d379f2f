"""PSNR and SSIM over tissue pixels (the evaluation protocol of Track2Map's public code).

- **PSNR** (:func:`masked_psnr`): ``-10 log10(MSE)`` with the MSE over the
  tissue pixels and all channels, images in [0, 1] (data range 1).
- **SSIM** (:func:`masked_ssim`): the SSIM map of Wang et al. 2004 (11-px
  Gaussian window, σ = 1.5 px, K1 = 0.01, K2 = 0.03, population covariances,
  reflect padding), computed per channel on the **whole** image, averaged over
  channels, then averaged over the tissue pixels only. Tool pixels therefore
  still enter the local statistics of tissue pixels within 5 px of a tool edge,
  as in the public code and in skimage's ``structural_similarity(...,
  full=True)`` map (cross-checked in the tests); SSIM is not cropped at the
  image border (the mask decides which pixels count).

- **Sharpness** (:func:`gradient_energy_ratio`): the image-gradient energy of
  the render over that of the input on tissue (1 = as sharp as the input, a
  blur lowers it). On real tissue PSNR rewards blur (a blurred render of a
  noisy, slightly misregistered input scores higher), so this ratio sits
  beside PSNR in ``tools/bench_real.py``.

Images are float RGB (H, W, 3) or grey (H, W) in [0, 1]; uint8 is accepted and
divided by 255. Masks are bool (H, W), True = tissue; None = every pixel.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter

from t2m.checks import as_mask
from t2m.errors import InputError

#: Gaussian window of SSIM: σ in px, and the truncation (3.5 σ → radius 5, an 11-px window).
SSIM_SIGMA = 1.5
SSIM_TRUNCATE = 3.5
#: SSIM stabilisers (Wang et al. 2004), for data range 1.
SSIM_K1 = 0.01
SSIM_K2 = 0.03


def _prepare(pred: Any, target: Any, mask: Any, fn: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    def as_float(a: Any, name: str) -> np.ndarray:
        arr = np.asarray(a)
        if arr.dtype == np.uint8:
            arr = arr.astype(np.float64) / 255.0
        elif not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer) or arr.dtype == bool):
            raise InputError(f"{fn}: {name} must be a float image in [0, 1] or uint8, got dtype {arr.dtype}")
        arr = arr.astype(np.float64, copy=False)
        if arr.ndim == 2:
            arr = arr[..., None]
        if arr.ndim != 3 or arr.shape[2] not in (1, 3):
            raise InputError(f"{fn}: {name} must have shape (H, W, 3) or (H, W), got {np.shape(a)}")
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{fn}: {name} has non-finite values")
        return arr

    p, t = as_float(pred, "pred"), as_float(target, "target")
    if p.shape != t.shape:
        raise InputError(f"{fn}: pred {np.shape(pred)} and target {np.shape(target)} must have the same shape")
    if mask is None:
        m = np.ones(p.shape[:2], bool)
    else:
        m = as_mask(mask, "mask", fn, p.shape[:2], cast=True)
    if not m.any():
        raise InputError(f"{fn}: the mask has no tissue pixels")
    return p, t, m


def masked_mse(pred: Any, target: Any, mask: Any = None) -> float:
    """Mean squared error over the tissue pixels and all channels.

    Args:
        pred, target: (H, W, 3) or (H, W) images in [0, 1] (or uint8).
        mask: (H, W) bool, True = tissue; None = all pixels.
    """
    p, t, m = _prepare(pred, target, mask, "masked_mse")
    return float(np.mean((p[m] - t[m]) ** 2))


def masked_psnr(pred: Any, target: Any, mask: Any = None) -> float:
    """PSNR in dB over the tissue pixels, data range 1.

    Args:
        pred: (H, W, 3) rendered image in [0, 1] (or uint8, or (H, W) grey).
        target: the same shape, the observed image.
        mask: (H, W) bool, True = tissue; None = all pixels.

    Returns:
        ``-10 log10(MSE)``; ``inf`` when the images agree exactly on the mask.

    Raises:
        InputError: shape mismatch, a mask of the wrong shape or without
            tissue pixels, non-finite values.

    Example:
        >>> a = np.zeros((4, 4, 3)); b = a + 0.1
        >>> round(masked_psnr(a, b), 6)
        20.0
    """
    p, t, m = _prepare(pred, target, mask, "masked_psnr")
    mse = float(np.mean((p[m] - t[m]) ** 2))
    return float("inf") if mse == 0.0 else float(-10.0 * np.log10(mse))


def ssim_map(pred: Any, target: Any) -> np.ndarray:
    """The SSIM map, averaged over channels (see the module docstring).

    Args:
        pred, target: (H, W, 3) or (H, W) images in [0, 1] (or uint8).

    Returns:
        (H, W) float64 local SSIM.
    """
    p, t, _ = _prepare(pred, target, None, "ssim_map")
    c1, c2 = SSIM_K1 ** 2, SSIM_K2 ** 2  # data range 1

    def blur(a: np.ndarray) -> np.ndarray:
        return gaussian_filter(a, sigma=SSIM_SIGMA, truncate=SSIM_TRUNCATE, mode="reflect")

    out = np.zeros(p.shape[:2])
    for c in range(p.shape[2]):
        x, y = p[..., c], t[..., c]
        ux, uy = blur(x), blur(y)
        vx = blur(x * x) - ux * ux  # population (co)variances, Wang et al. 2004
        vy = blur(y * y) - uy * uy
        vxy = blur(x * y) - ux * uy
        out += ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    return out / p.shape[2]


def masked_ssim(pred: Any, target: Any, mask: Any = None) -> float:
    """SSIM averaged over the tissue pixels (11-px Gaussian window, σ 1.5).

    Args:
        pred: (H, W, 3) rendered image in [0, 1] (or uint8, or (H, W) grey).
        target: the same shape, the observed image.
        mask: (H, W) bool, True = tissue; None = all pixels.

    Returns:
        Mean of :func:`ssim_map` over the mask, in [-1, 1] (1 = identical).

    Raises:
        InputError: shape mismatch, a mask of the wrong shape or without
            tissue pixels, non-finite values.
    """
    p, t, m = _prepare(pred, target, mask, "masked_ssim")
    return float(ssim_map(p, t)[m].mean())


def _grey(a: np.ndarray) -> np.ndarray:
    """Luma 0.299 R + 0.587 G + 0.114 B of (H, W, 3); (H, W, 1) as it is."""
    if a.shape[2] == 1:
        return a[..., 0]
    return a[..., 0] * 0.299 + a[..., 1] * 0.587 + a[..., 2] * 0.114


def gradient_energy(image: Any, mask: Any = None) -> float:
    """Mean squared forward difference of the grey image over tissue pixel pairs.

    A pair (a pixel and its right, or lower, neighbour) counts when both are
    tissue, so tool and image borders add nothing. Mean over the pairs of both
    directions, grey 0..1 units per px squared.
    """
    g, _, m = _prepare(image, image, mask, "gradient_energy")
    y = _grey(g)
    dx, mx = y[:, 1:] - y[:, :-1], m[:, 1:] & m[:, :-1]
    dy, my = y[1:, :] - y[:-1, :], m[1:, :] & m[:-1, :]
    n = int(mx.sum()) + int(my.sum())
    if n == 0:
        raise InputError("gradient_energy: the mask has no pair of neighbouring tissue pixels")
    return float(((dx[mx] ** 2).sum() + (dy[my] ** 2).sum()) / n)


def gradient_energy_ratio(pred: Any, target: Any, mask: Any = None) -> float:
    """Sharpness of a render: :func:`gradient_energy` of ``pred`` / that of ``target`` on tissue.

    1 = as much fine structure as the input; a Gaussian blur of σ px lowers a
    sinusoid of angular frequency ω (rad/px) by exactly ``exp(-σ² ω²)`` (its
    amplitude by ``exp(-σ² ω² / 2)``, tested); more than 1 = speckle or noise
    the input does not have.

    Args:
        pred: (H, W, 3) render in [0, 1] (or uint8, or grey).
        target: the same shape, the input image.
        mask: (H, W) bool, True = tissue; None = all pixels.

    Returns:
        the ratio (``inf`` when the target is flat on tissue and the render is not, nan when both are).
    """
    p, t, m = _prepare(pred, target, mask, "gradient_energy_ratio")
    ep, et = gradient_energy(p, m), gradient_energy(t, m)
    if et == 0.0:
        return float("nan") if ep == 0.0 else float("inf")
    return ep / et
