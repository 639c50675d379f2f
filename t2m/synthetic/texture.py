"""Procedural tissue texture in material coordinates.

The texture is an RGB image over the material (u, v) rectangle of the tissue
patch, precomputed once per scene and sampled bilinearly at the material
coordinates of each ray hit, so it moves with the material when the tissue
deforms. It is band-limited by construction:

* multi-scale noise is built in the Fourier domain with a 1/f amplitude
  spectrum between ``min_wavelength`` and ``max_wavelength`` and a steep
  ``exp(-(f/f_max)^4)`` roll-off, so nothing finer than ``min_wavelength``
  reaches the screen (no aliasing with one ray per pixel);
* vessels are smooth random curves blurred with a Gaussian profile whose sigma
  is at least ``min_wavelength / 5`` (≈ 1.2 px for the default 6 px).

Wavelengths are given in texels; :class:`~t2m.synthetic.scene.SyntheticScene`
chooses the texel size from the screen footprint of the patch at rest, so a
feature of ``n`` texels spans about ``n / oversample`` pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from t2m.errors import InputError

# Tissue colours, linear RGB in [0, 1].
TISSUE_BASE_RGB = np.array([0.78, 0.40, 0.37], dtype=np.float32)  # pinkish red parenchyma
# low-frequency hue shift per unit noise (x brightness)
TISSUE_HUE_RGB = np.array([0.035, -0.02, -0.015], dtype=np.float32)
VESSEL_RGB = np.array([0.50, 0.10, 0.14], dtype=np.float32)  # dark red vessels
LUMINANCE_CONTRAST = 0.18  # relative brightness std of the multi-scale noise
VESSEL_OPACITY = 0.75  # blend weight of a vessel core over the parenchyma
VESSEL_DENSITY = 30.0  # vessels per (100 min-wavelengths)^2 of texture


def bandlimited_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    min_wavelength: float,
    max_wavelength: float,
    slope: float = 1.0,
) -> np.ndarray:
    """Zero-mean, unit-std noise with a ``1/f^slope`` amplitude spectrum in a band.

    Args:
        rng: the random generator (consumed).
        shape: (rows, cols) of the output.
        min_wavelength: shortest wavelength, texels (the spectrum rolls off
            steeply above ``1 / min_wavelength``).
        max_wavelength: longest wavelength, texels (a smooth high-pass below).
        slope: amplitude spectrum exponent (1 = pink-like, natural images).

    Returns:
        (rows, cols) float32 noise, periodic over the array.
    """
    if min_wavelength < 2.0 or max_wavelength <= min_wavelength:
        raise InputError(
            f"bandlimited_noise: need 2 <= min_wavelength < max_wavelength texels, got "
            f"{min_wavelength}, {max_wavelength}"
        )
    rows, cols = shape
    white = rng.standard_normal((rows, cols)).astype(np.float32)
    spec = np.fft.rfft2(white)
    fy = np.fft.fftfreq(rows)[:, None]
    fx = np.fft.rfftfreq(cols)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f_max = 1.0 / min_wavelength
    f_min = 1.0 / max_wavelength
    with np.errstate(divide="ignore"):
        envelope = np.where(f > 0, f, np.inf) ** (-slope)
    envelope *= np.exp(-((f / f_max) ** 4))  # low-pass: exp(-16) at 2 f_max
    envelope *= 1.0 - np.exp(-((f / f_min) ** 4))  # high-pass, zero at DC
    noise = np.fft.irfft2(spec * envelope, s=(rows, cols)).astype(np.float32)
    noise -= noise.mean()
    std = float(noise.std())
    return noise / std if std > 0 else noise


def vessel_map(
    rng: np.random.Generator,
    shape: tuple[int, int],
    count: int,
    min_sigma: float,
    max_sigma: float,
) -> np.ndarray:
    """Soft vessel coverage in [0, 1]: smooth random curves with Gaussian profiles.

    Each vessel is a polyline whose heading follows a smoothed random walk
    (curvature radius of tens of widths), drawn one texel wide with
    anti-aliasing and blurred with a Gaussian of its own sigma, then scaled so a
    straight vessel's core reaches 1.

    Args:
        rng: the random generator (consumed).
        shape: (rows, cols).
        count: number of vessels.
        min_sigma, max_sigma: range of the Gaussian profile sigma, texels.

    Returns:
        (rows, cols) float32 coverage.
    """
    rows, cols = shape
    # Group vessels by width so each group needs one blur.
    n_groups = 3
    sigmas = np.geomspace(min_sigma, max_sigma, n_groups)
    total = np.zeros((rows, cols), np.float32)
    diag = float(np.hypot(rows, cols))
    for g, sigma in enumerate(sigmas):
        canvas = np.zeros((rows, cols), np.float32)
        n = (int(np.ceil(count / n_groups)) if g < n_groups - 1
             else count - int(np.ceil(count / n_groups)) * (n_groups - 1))
        for _ in range(max(n, 0)):
            step = max(1.0, sigma)
            length = rng.uniform(0.25, 0.75) * diag
            n_steps = int(length / step)
            heading0 = rng.uniform(0, 2 * np.pi)
            turn = rng.standard_normal(n_steps)
            # Smooth the turn rate over ~40 widths: gently curving vessels.
            k = max(3, int(40 * sigma / step) | 1)
            turn = np.convolve(turn, np.hanning(k) / np.hanning(k).sum(), mode="same")
            heading = heading0 + np.cumsum(turn) * (3.0 * step / (sigma * 40))
            start = rng.uniform([0, 0], [cols, rows])
            xy = start + np.cumsum(np.stack([np.cos(heading), np.sin(heading)], 1) * step, axis=0)
            pts = np.round(xy * 16).astype(np.int32).reshape(-1, 1, 2)  # 4 fractional bits
            cv2.polylines(canvas, [pts], False, 1.0, thickness=1, lineType=cv2.LINE_AA, shift=4)
        blurred = cv2.GaussianBlur(canvas, (0, 0), sigmaX=float(sigma), borderType=cv2.BORDER_REFLECT)
        total += blurred * float(np.sqrt(2 * np.pi) * sigma)  # a 1-texel line peaks at ~1
    return 1.0 - np.exp(-2.0 * total)  # soft union of overlapping vessels


def make_tissue_texture(
    rng: np.random.Generator,
    shape: tuple[int, int],
    min_wavelength: float,
    vessels: int | None = None,
) -> np.ndarray:
    """RGB tissue albedo: parenchyma noise at several scales plus vessels.

    Args:
        rng: the random generator (consumed).
        shape: (rows, cols) of the texture, texels.
        min_wavelength: shortest feature wavelength, texels (≥ 2).
        vessels: number of vessel curves; None = ``VESSEL_DENSITY`` per
            (100 ``min_wavelength``)^2 of texture.

    Returns:
        (rows, cols, 3) float32 RGB in [0, 1].
    """
    rows, cols = shape
    lam = float(min_wavelength)
    if vessels is None:
        vessels = max(1, int(round(VESSEL_DENSITY * rows * cols / (100.0 * lam) ** 2)))
    lum = bandlimited_noise(rng, shape, lam, 20.0 * lam, slope=0.9)  # features of ~1-20 min wavelengths
    hue = bandlimited_noise(rng, shape, 8.0 * lam, 80.0 * lam, slope=1.0)  # slow colour variation
    blotch = bandlimited_noise(rng, shape, 3.0 * lam, 40.0 * lam, slope=1.2)  # mid-scale mottling
    ves = vessel_map(rng, shape, vessels, min_sigma=lam / 5.0, max_sigma=lam / 2.0)

    brightness = 1.0 + LUMINANCE_CONTRAST * (0.8 * lum + 0.6 * blotch) / np.hypot(0.8, 0.6)
    # The hue shift scales with brightness, so dark tissue stays red (G/R < 0.7), never tool-grey.
    rgb = (TISSUE_BASE_RGB[None, None, :] + TISSUE_HUE_RGB[None, None, :] * hue[..., None]) * brightness[..., None]
    a = (VESSEL_OPACITY * ves)[..., None]
    rgb = rgb * (1.0 - a) + VESSEL_RGB[None, None, :] * a
    return np.clip(rgb, 0.02, 0.98).astype(np.float32)


def sample_texture(texture: np.ndarray, tx: np.ndarray, ty: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``texture`` at texel coordinates (texel centres at integers).

    Args:
        texture: (rows, cols, 3) float32.
        tx, ty: same-shape float32 arrays of column / row coordinates.

    Returns:
        (*tx.shape, 3) float32; coordinates outside are clamped to the border.
    """
    shp = tx.shape
    mx = np.ascontiguousarray(tx, dtype=np.float32).reshape(1, -1)
    my = np.ascontiguousarray(ty, dtype=np.float32).reshape(1, -1)
    # cv2.remap is limited to 32767 columns per map row; split long maps.
    n = mx.shape[1]
    out = np.empty((n, texture.shape[2]), np.float32)
    chunk = 32000
    for s in range(0, n, chunk):
        out[s : s + chunk] = cv2.remap(
            texture, mx[:, s : s + chunk], my[:, s : s + chunk], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )[0]
    return out.reshape(*shp, texture.shape[2])
