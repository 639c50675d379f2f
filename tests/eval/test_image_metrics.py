"""Masked PSNR / SSIM: analytic values, agreement with skimage's SSIM map, bad input raises."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.eval.image_metrics import masked_mse, masked_psnr, masked_ssim, ssim_map

SKIMAGE_TOL = 1e-10


def _images(seed=0, h=40, w=48):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    target = np.stack([0.5 + 0.4 * np.sin(x / 3.0 + c) * np.cos(y / 5.0) for c in range(3)], axis=-1)
    pred = np.clip(target + rng.normal(scale=0.05, size=target.shape), 0, 1)
    mask = np.ones((h, w), bool)
    mask[10:25, 5:20] = False  # a "tool"
    return pred.astype(np.float32), target.astype(np.float32), mask


def test_psnr_is_the_masked_mse():
    pred, target, mask = _images()
    bad = pred.copy()
    bad[~mask] = 1.0 - target[~mask]  # tool pixels are wildly wrong and must not count
    mse = np.mean((pred[mask].astype(np.float64) - target[mask]) ** 2)
    assert masked_psnr(bad, target, mask) == pytest.approx(-10 * np.log10(mse), abs=1e-9)
    assert masked_mse(bad, target, mask) == pytest.approx(mse, rel=1e-12)
    assert masked_psnr(bad, target, mask) > masked_psnr(bad, target) + 3.0
    assert masked_psnr(target, target, mask) == float("inf")
    const = np.full((8, 8, 3), 0.5)
    assert masked_psnr(const + 0.1, const) == pytest.approx(20.0, abs=1e-9)
    u8 = (target * 255).round().astype(np.uint8)
    assert masked_psnr(u8, u8.astype(np.float64) / 255.0) == float("inf")


def test_ssim_map_matches_skimage():
    from skimage.metrics import structural_similarity

    pred, target, mask = _images(seed=1)
    _, S = structural_similarity(pred.astype(np.float64), target.astype(np.float64), gaussian_weights=True,
                                 sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1, full=True)
    ours = ssim_map(pred, target)
    assert np.abs(ours - S.mean(axis=-1)).max() < SKIMAGE_TOL
    assert masked_ssim(pred, target, mask) == pytest.approx(S.mean(axis=-1)[mask].mean(), abs=SKIMAGE_TOL)
    # grey images too
    _, Sg = structural_similarity(pred[..., 0].astype(np.float64), target[..., 0].astype(np.float64),
                                  gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1,
                                  full=True)
    assert np.abs(ssim_map(pred[..., 0], target[..., 0]) - Sg).max() < SKIMAGE_TOL


def test_ssim_is_one_for_identical_images_and_drops_with_noise():
    pred, target, mask = _images(seed=2)
    assert masked_ssim(target, target, mask) == pytest.approx(1.0, abs=1e-12)
    noisier = np.clip(target + np.random.default_rng(3).normal(scale=0.2, size=target.shape), 0, 1)
    assert masked_ssim(noisier, target, mask) < masked_ssim(pred, target, mask) < 1.0


def test_bad_input():
    pred, target, mask = _images()
    with pytest.raises(InputError, match="same shape"):
        masked_psnr(pred[:-1], target, mask)
    with pytest.raises(InputError, match="mask must have shape"):
        masked_ssim(pred, target, mask[:-1])
    with pytest.raises(InputError, match="no tissue"):
        masked_psnr(pred, target, np.zeros_like(mask))
    with pytest.raises(InputError, match="no tissue"):
        masked_ssim(pred, target, np.zeros_like(mask))
    with pytest.raises(InputError, match="non-finite"):
        masked_psnr(np.full_like(pred, np.nan), target)
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        masked_psnr(np.zeros((4, 4, 2)), np.zeros((4, 4, 2)))


def _sinusoid(omega: float, amp: float = 0.3, shape=(64, 96)) -> np.ndarray:
    x = np.arange(shape[1])
    row = 0.5 + amp * np.sin(omega * x)
    return np.repeat(np.repeat(row[None, :, None], shape[0], 0), 3, 2)


def test_gradient_energy_ratio_of_a_blur_is_exp_minus_sigma2_omega2():
    from scipy.ndimage import gaussian_filter

    from t2m.eval.image_metrics import gradient_energy_ratio

    omega = 2 * np.pi / 16  # 6 periods over 96 px: the wrap-around blur is exact
    target = _sinusoid(omega)
    for sigma in (1.0, 2.0, 3.0):
        blurred = gaussian_filter(target, sigma=(0, sigma, 0), mode="wrap", truncate=6.0)
        ratio = gradient_energy_ratio(blurred, target)
        assert ratio == pytest.approx(np.exp(-(sigma * omega) ** 2), rel=2e-3)
    assert gradient_energy_ratio(target, target) == pytest.approx(1.0)
    # the same on tissue only: a masked-out band of noise does not count
    mask = np.ones(target.shape[:2], bool)
    mask[:, 40:56] = False
    noisy = target.copy()
    noisy[:, 40:56] = np.random.default_rng(0).random((64, 16, 3))
    assert gradient_energy_ratio(noisy, target, mask) == pytest.approx(1.0)
    assert gradient_energy_ratio(noisy, target) > 1.5


def test_gradient_energy_ratio_edge_cases():
    from t2m.eval.image_metrics import gradient_energy, gradient_energy_ratio

    flat = np.full((8, 8, 3), 0.5)
    assert np.isnan(gradient_energy_ratio(flat, flat))
    assert gradient_energy_ratio(_sinusoid(1.0, shape=(8, 8)), flat) == np.inf
    lone = np.zeros((8, 8), bool)
    lone[3, 3] = True
    with pytest.raises(InputError, match="neighbouring"):
        gradient_energy(flat, lone)
    # uint8 is read as /255: the same energy
    img = _sinusoid(0.5, shape=(8, 16))
    u8 = np.rint(img * 255).astype(np.uint8)
    assert gradient_energy(u8) == pytest.approx(gradient_energy(u8.astype(np.float64) / 255.0))
