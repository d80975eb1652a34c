"""DKM-style convolutional refiner for one scale of the registration branch."""

from __future__ import annotations

import torch
from torch import nn

from geoloc.models.loretta.local_corr import local_correlation
from geoloc.models.loretta.warp import pixel_centers, sample


class _DWBlock(nn.Module):
    """Depthwise k×k conv → BatchNorm → ReLU → 1×1 conv, residual."""

    def __init__(self, c: int, k: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(c, c, k, padding=k // 2, groups=c), nn.BatchNorm2d(c), nn.ReLU(inplace=True), nn.Conv2d(c, c, 1)
        )

    def forward(self, x):
        return x + self.body(x)


class Refiner(nn.Module):
    """One refinement step on the affine-aligned (sensed) grid at one scale.

    Inputs: aligned-reference features f_a and sensed features f_s (B, C, h, w), residual warp ΔW (B, 2, h, w)
    in normalized units, matchability logits M (B, 1, h, w). It samples f_s at x + ΔW, builds the local correlation
    volume of radius r there, and predicts a displacement in pixels of this scale (converted to normalized units)
    and a matchability logit update. The output layer starts at zero, so an untrained refiner passes its inputs on.
    Returns (ΔW', M').
    """

    def __init__(self, feat_channels: int, radius: int, hidden: int, n_blocks: int, kernel: int = 5):
        super().__init__()
        self.radius = radius
        k = (2 * radius + 1) ** 2
        self.stem = nn.Sequential(
            nn.Conv2d(2 * feat_channels + k + 3, hidden, 1), nn.BatchNorm2d(hidden), nn.ReLU(inplace=True)
        )
        self.blocks = nn.Sequential(*(_DWBlock(hidden, kernel) for _ in range(n_blocks)))
        self.out = nn.Conv2d(hidden, 3, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, f_a: torch.Tensor, f_s: torch.Tensor, delta: torch.Tensor, m_logit: torch.Tensor):
        b, _, h, w = f_a.shape
        grid = pixel_centers(h, w, f_a.device, f_a.dtype) + delta.permute(0, 2, 3, 1)
        f_sw = sample(f_s, grid)
        corr = local_correlation(f_a, f_s, grid, self.radius)
        to_px = delta.new_tensor([w / 2, h / 2]).view(1, 2, 1, 1)
        x = torch.cat([f_a, f_sw, corr, delta * to_px, m_logit], dim=1)
        y = self.out(self.blocks(self.stem(x)))
        return delta + y[:, :2] / to_px, m_logit + y[:, 2:3]
