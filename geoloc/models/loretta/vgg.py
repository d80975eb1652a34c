"""VGG19-BN feature pyramid for the registration branch (our own layers; trained from scratch — torchvision and
its ImageNet weights are not available here)."""

from __future__ import annotations

import torch
from torch import nn

from geoloc.models.loretta.backbones import Normalize

# VGG19 blocks: (convs per block, base width); block b runs at 1/2^b and ends before its max-pool.
VGG19_BLOCKS = ((2, 64), (2, 128), (4, 256), (4, 512), (4, 512))


def vgg_channels(width: float) -> dict[int, int]:
    """Feature channels per scale (1, 2, 4, 8, 16) for a width multiplier."""
    return {2**b: max(4, int(round(c * width))) for b, (_, c) in enumerate(VGG19_BLOCKS)}


class VGG19Pyramid(nn.Module):
    """(B, 3, H, W) in [0, 1] → {scale: (B, C_scale, H/scale, W/scale)} for the requested scales.

    Conv 3×3 → BatchNorm → ReLU, as VGG19-BN; the pyramid level at 1/s is the output of the block that runs at
    1/s (before its pooling). Blocks past the coarsest requested scale are not built.
    """

    def __init__(self, width: float = 1.0, scales: tuple = (16, 8, 4), normalization: str = "imagenet"):
        super().__init__()
        self.normalize = Normalize(normalization)
        self.scales = tuple(sorted(scales))
        chans = vgg_channels(width)
        self.channels = {s: chans[s] for s in self.scales}
        self.blocks = nn.ModuleList()
        cin = 3
        for b, (n, _) in enumerate(VGG19_BLOCKS):
            if 2**b > max(self.scales):
                break
            layers: list[nn.Module] = [nn.MaxPool2d(2)] if b else []
            cout = chans[2**b]
            for _ in range(n):
                layers += [nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
                cin = cout
            self.blocks.append(nn.Sequential(*layers))

    def forward(self, img: torch.Tensor) -> dict[int, torch.Tensor]:
        x = self.normalize(img)
        out = {}
        for b, blk in enumerate(self.blocks):
            x = blk(x)
            if 2**b in self.scales:
                out[2**b] = x
        return out
