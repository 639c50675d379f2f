"""Reference compositing backend: pure torch, device-agnostic, the test oracle.

It evaluates every (pixel, Gaussian) pair of each tile's list densely — tiles
are padded to the longest list of their chunk, shape ``(tiles, 256, K)`` — and
lets autograd do the backward pass. It follows exactly the rules of the C++
backend (``csrc/rasterize.cpp``):

- ``σ = ½ dᵀ conic d`` with ``d = pixel − mean2d``; ``α = min(ALPHA_MAX, o e^{−σ})``;
- a pair is skipped when ``σ < 0`` or ``α < ALPHA_MIN``;
- a pixel stops before the first Gaussian that would take its transmittance
  below ``T_MIN``. Transmittance only decreases, so the pairs kept are a
  prefix: those whose running product ``∏(1 − α)`` is still ``≥ T_MIN``;
- ``C = Σ f_i α_i T_i`` with ``T_i = ∏_{j<i} (1 − α_j)``.

Memory grows with tiles × 256 × K (autograd keeps about a dozen such tensors),
so it is meant for small scenes and as an oracle; ``max_elements`` bounds the
size of one chunk of tiles, not the total.
"""

from __future__ import annotations

import torch

from t2m.mapping.rasterizer.binning import TILE_SIZE, TileBins
from t2m.mapping.rasterizer.projection import ALPHA_MAX, ALPHA_MIN, T_MIN

__all__ = ["composite_reference"]

# Pairs evaluated per chunk of tiles (about 16 M: ~1 GB of autograd state in float32).
DEFAULT_MAX_ELEMENTS = 1 << 24


def composite_reference(means2d: torch.Tensor, conics: torch.Tensor, opacity: torch.Tensor,
                        features: torch.Tensor, bins: TileBins, width: int, height: int,
                        max_elements: int = DEFAULT_MAX_ELEMENTS,
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Composite per-tile Gaussian lists front to back.

    Args:
        means2d: (N, 2) pixel centres; conics: (N, 3); opacity: (N,);
        features: (N, F) values to composite (colour and depth).
        bins: tile lists from :func:`~t2m.mapping.rasterizer.binning.bin_gaussians`.
        width, height: image size, pixels.
        max_elements: budget of (pixel, pair) elements per chunk of tiles.

    Returns:
        ``(image, T_final)``: (H, W, F) composited features (no background) and
        (H, W) final transmittance.
    """
    dev, dt = means2d.device, means2d.dtype
    F = features.shape[1]
    P = TILE_SIZE * TILE_SIZE
    n_tiles = bins.tiles_x * bins.tiles_y
    offsets = bins.offsets.long()
    counts = offsets[1:] - offsets[:-1]
    tile_order = torch.argsort(counts, descending=True, stable=True)
    counts_sorted = counts[tile_order].tolist()
    ids = bins.gauss_ids.long()

    lx = torch.arange(TILE_SIZE, device=dev).repeat(TILE_SIZE)         # (P,) column in tile
    ly = torch.arange(TILE_SIZE, device=dev).repeat_interleave(TILE_SIZE)  # (P,) row in tile

    outs, trans_out = [], []
    start = 0
    while start < n_tiles:  # a few chunks of tiles with similar list lengths
        k_max = counts_sorted[start]
        if k_max == 0:
            rest = n_tiles - start
            outs.append(torch.zeros(rest, P, F, dtype=dt, device=dev))
            trans_out.append(torch.ones(rest, P, dtype=dt, device=dev))
            break
        n_chunk = max(1, min(n_tiles - start, max_elements // (P * k_max)))
        tiles = tile_order[start:start + n_chunk]
        start += n_chunk
        kk = torch.arange(k_max, device=dev)
        valid = kk < counts[tiles, None]                                  # (t, K)
        pos = torch.clamp(offsets[tiles, None] + kk, max=max(ids.shape[0] - 1, 0))
        g = torch.where(valid, ids[pos], torch.zeros_like(pos))           # (t, K)
        px = ((tiles % bins.tiles_x) * TILE_SIZE)[:, None] + lx           # (t, P)
        py = ((tiles // bins.tiles_x) * TILE_SIZE)[:, None] + ly
        mu, con = means2d[g], conics[g]                                   # (t, K, 2), (t, K, 3)
        dx = px.to(dt)[:, :, None] - mu[:, None, :, 0]                    # (t, P, K)
        dy = py.to(dt)[:, :, None] - mu[:, None, :, 1]
        a, b, c = (con[:, None, :, i] for i in range(3))
        sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
        alpha = torch.clamp(opacity[g][:, None, :] * torch.exp(-sigma), max=ALPHA_MAX)
        ok = valid[:, None, :] & (sigma >= 0) & (alpha >= ALPHA_MIN)
        alpha = torch.where(ok, alpha, torch.zeros_like(alpha))
        with torch.no_grad():  # early termination: the kept pairs are a prefix
            keep = torch.cumprod(1.0 - alpha, -1) >= T_MIN
        alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
        trans = torch.cumprod(1.0 - alpha, -1)
        t_before = torch.cat([torch.ones_like(trans[..., :1]), trans[..., :-1]], -1)
        outs.append((alpha * t_before) @ features[g])                     # (t, P, F)
        trans_out.append(trans[..., -1])
    # Back to row-major tile order, then to an image.
    inverse = torch.argsort(tile_order)
    out = torch.cat(outs, 0)[inverse]
    t_final = torch.cat(trans_out, 0)[inverse]
    ty, tx = bins.tiles_y, bins.tiles_x
    image = out.reshape(ty, tx, TILE_SIZE, TILE_SIZE, F).permute(0, 2, 1, 3, 4)
    image = image.reshape(ty * TILE_SIZE, tx * TILE_SIZE, F)[:height, :width]
    t_img = t_final.reshape(ty, tx, TILE_SIZE, TILE_SIZE).permute(0, 2, 1, 3)
    t_img = t_img.reshape(ty * TILE_SIZE, tx * TILE_SIZE)[:height, :width]
    return image, t_img
