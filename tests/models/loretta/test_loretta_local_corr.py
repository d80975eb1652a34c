"""Local correlation against a brute-force computation with explicit bilinear interpolation."""

import math

import numpy as np
import torch

from geoloc.models.loretta.local_corr import local_correlation
from geoloc.models.loretta.warp import pixel_centers


def _bilinear(f, x, y):
    """f (C, H, W) at pixel coordinates (x, y), zero outside — the align_corners=False convention."""
    c, h, w = f.shape
    x0, y0 = math.floor(x), math.floor(y)
    out = np.zeros(c)
    for dx in (0, 1):
        for dy in (0, 1):
            xi, yi = x0 + dx, y0 + dy
            wgt = (1 - abs(x - xi)) * (1 - abs(y - yi))
            if 0 <= xi < w and 0 <= yi < h:
                out += wgt * f[:, yi, xi]
    return out


def test_local_correlation_matches_brute_force():
    g = torch.Generator().manual_seed(1)
    b, c, h, w, hs, ws, r = 1, 5, 4, 6, 7, 9, 2
    f_ref = torch.randn(b, c, h, w, generator=g, dtype=torch.float64)
    f_sen = torch.randn(b, c, hs, ws, generator=g, dtype=torch.float64)
    grid = pixel_centers(h, w, dtype=torch.float64)[None] + 0.3 * torch.randn(
        b, h, w, 2, generator=g, dtype=torch.float64
    )
    got = local_correlation(f_ref, f_sen, grid, r).numpy()
    assert got.shape == (b, (2 * r + 1) ** 2, h, w)
    fs, fr, gr = f_sen[0].numpy(), f_ref[0].numpy(), grid[0].numpy()
    for i in range(h):
        for j in range(w):
            x = (gr[i, j, 0] + 1) * ws / 2 - 0.5
            y = (gr[i, j, 1] + 1) * hs / 2 - 0.5
            k = 0
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    expected = fr[:, i, j] @ _bilinear(fs, x + dx, y + dy) / math.sqrt(c)
                    assert abs(got[0, k, i, j] - expected) < 1e-9, (i, j, dx, dy)
                    k += 1
