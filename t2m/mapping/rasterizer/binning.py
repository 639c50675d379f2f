"""Tile binning: which Gaussians touch which 16×16-pixel tile, in depth order.

Vectorised torch (no Python loop over Gaussians or tiles), no gradients:

1. each visible Gaussian's footprint rectangle (from :mod:`.projection`) covers
   a block of ``nx × ny`` tiles;
2. Gaussians are sorted by camera depth (ties by index, so the order is
   deterministic);
3. ``repeat_interleave`` expands them into (tile, Gaussian) pairs, in depth order;
4. a stable sort by tile keeps depth order within each tile, and ``bincount``
   + ``cumsum`` give each tile's slice of the pair list.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["TILE_SIZE", "TileBins", "bin_gaussians"]

# Tile side in pixels. The C++ backend is compiled for this value (it checks).
TILE_SIZE = 16


@dataclass(frozen=True)
class TileBins:
    """Per-tile Gaussian lists.

    Attributes:
        offsets: (tiles + 1,) int32; tile ``i`` (row-major, ``tiles_x`` per
            row) owns ``gauss_ids[offsets[i]:offsets[i + 1]]``.
        gauss_ids: (pairs,) int32 Gaussian indices, front to back within a tile.
        tiles_x, tiles_y: tile grid size.
    """

    offsets: torch.Tensor
    gauss_ids: torch.Tensor
    tiles_x: int
    tiles_y: int

    @property
    def n_pairs(self) -> int:
        return int(self.gauss_ids.shape[0])


@torch.no_grad()
def bin_gaussians(depth: torch.Tensor, radii: torch.Tensor, rect: torch.Tensor,
                  width: int, height: int) -> TileBins:
    """Build the tile lists.

    Args:
        depth: (N,) camera depth of each centre, metres.
        radii: (N,) int radius, 0 for culled Gaussians (which get no pairs).
        rect: (N, 4) int64 inclusive pixel rectangle ``x0, y0, x1, y1`` inside the image.
        width, height: image size, pixels.

    Returns:
        The :class:`TileBins`.
    """
    device = depth.device
    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    n_tiles = tiles_x * tiles_y
    tx0, ty0 = rect[:, 0] // TILE_SIZE, rect[:, 1] // TILE_SIZE
    nx = rect[:, 2] // TILE_SIZE - tx0 + 1
    ny = rect[:, 3] // TILE_SIZE - ty0 + 1
    counts = torch.where(radii > 0, nx * ny, torch.zeros_like(nx))

    order = torch.argsort(depth.detach(), stable=True)
    counts_o = counts[order]
    n_pairs = int(counts_o.sum().item())
    if n_pairs == 0:
        return TileBins(torch.zeros(n_tiles + 1, dtype=torch.int32, device=device),
                        torch.zeros(0, dtype=torch.int32, device=device), tiles_x, tiles_y)
    gid = torch.repeat_interleave(order, counts_o, output_size=n_pairs)
    first = torch.cumsum(counts_o, 0) - counts_o
    local = torch.arange(n_pairs, device=device) - torch.repeat_interleave(
        first, counts_o, output_size=n_pairs)
    nx_g = nx[gid]
    tile = (ty0[gid] + local // nx_g) * tiles_x + tx0[gid] + local % nx_g
    tile_sorted, perm = torch.sort(tile, stable=True)
    offsets = torch.zeros(n_tiles + 1, dtype=torch.int64, device=device)
    offsets[1:] = torch.cumsum(torch.bincount(tile_sorted, minlength=n_tiles), 0)
    return TileBins(offsets.to(torch.int32), gid[perm].to(torch.int32), tiles_x, tiles_y)
