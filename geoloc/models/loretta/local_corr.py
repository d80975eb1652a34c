"""Local correlation volume around a warp (DKM style)."""

from __future__ import annotations

import math

import torch


def local_correlation(f_ref: torch.Tensor, f_sen: torch.Tensor, grid: torch.Tensor, radius: int) -> torch.Tensor:
    """Correlate f_ref (B, C, h, w) with the *un-warped* sensed features f_sen (B, C, hs, ws) sampled (bilinear,
    align_corners=False, zero padding) at grid (B, h, w, 2) + each one-pixel offset (dx, dy) ∈ [-r, r]² →
    (B, K, h, w), K = (2r + 1)² ordered dy outer, dx inner, divided by √C.

    Bilinear sampling is linear and the offsets are whole pixels, so each output is the same 4-corner blend of the
    dot products with the (2r + 2)² integer pixels around floor(grid): those are computed once (one row gather per
    pixel instead of 4 per offset).
    """
    b, c, h, w = f_ref.shape
    hs, ws = f_sen.shape[-2:]
    n = 2 * radius + 2
    x = (grid[..., 0] + 1) * (ws / 2) - 0.5
    y = (grid[..., 1] + 1) * (hs / 2) - 0.5
    x0, y0 = x.detach().floor(), y.detach().floor()
    fx, fy = (x - x0)[..., None, None], (y - y0)[..., None, None]
    win = torch.arange(-radius, radius + 2, device=grid.device)
    xi = x0.long()[..., None, None] + win.view(1, 1, 1, 1, n)  # (B, h, w, 1, n)
    yi = y0.long()[..., None, None] + win.view(1, 1, 1, n, 1)  # (B, h, w, n, 1)
    valid = (xi >= 0) & (xi < ws) & (yi >= 0) & (yi < hs)  # (B, h, w, n, n)
    flat = yi.clamp(0, hs - 1) * ws + xi.clamp(0, ws - 1)
    flat = flat + torch.arange(b, device=grid.device).view(b, 1, 1, 1, 1) * (hs * ws)
    table = f_sen.permute(0, 2, 3, 1).reshape(b * hs * ws, c)
    rows = torch.index_select(table, 0, flat.reshape(-1)).view(b, h, w, n * n, c)
    dots = (rows @ f_ref.permute(0, 2, 3, 1)[..., None])[..., 0].view(b, h, w, n, n) * valid
    k = n - 1
    corr = (
        (1 - fx) * (1 - fy) * dots[..., :k, :k]
        + fx * (1 - fy) * dots[..., :k, 1:]
        + (1 - fx) * fy * dots[..., 1:, :k]
        + fx * fy * dots[..., 1:, 1:]
    )
    return corr.reshape(b, h, w, k * k).permute(0, 3, 1, 2) / math.sqrt(c)
