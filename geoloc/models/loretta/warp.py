"""Grid helpers: normalized coordinates (x first, align_corners=False) and backward warps.

A pixel with index i in an axis of n pixels has its centre at normalized (2i + 1)/n − 1, so the image spans
[-1, 1] edge to edge; in pixel-centre keypoint coordinates x_px = n/2·(x + 1) − 0.5.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def pixel_centers(h: int, w: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """(h, w, 2) normalized (x, y) pixel centres."""
    xs = torch.linspace(-1 + 1 / w, 1 - 1 / w, w, device=device, dtype=dtype)
    ys = torch.linspace(-1 + 1 / h, 1 - 1 / h, h, device=device, dtype=dtype)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy], dim=-1)


def normalized_to_pixels(xy, w: int, h: int):
    """Normalized (…, 2) → pixel-centre coordinates of a w × h image (torch or numpy)."""
    x = (xy[..., 0] + 1) * (w / 2) - 0.5
    y = (xy[..., 1] + 1) * (h / 2) - 0.5
    return _stack(xy, x, y)


def pixels_to_normalized(xy, w: int, h: int):
    """Pixel-centre coordinates (…, 2) of a w × h image → normalized."""
    x = (xy[..., 0] + 0.5) * (2 / w) - 1
    y = (xy[..., 1] + 0.5) * (2 / h) - 1
    return _stack(xy, x, y)


def _stack(like, x, y):
    if isinstance(like, torch.Tensor):
        return torch.stack([x, y], dim=-1)
    import numpy as np

    return np.stack([x, y], axis=-1)


def apply_affine(A: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """A (B, 2, 3), pts (B, …, 2) → A·(x, y, 1) with the same shape as ``pts``."""
    shape = pts.shape
    flat = pts.reshape(shape[0], -1, 2)
    out = flat @ A[:, :, :2].transpose(1, 2) + A[:, None, :, 2]
    return out.reshape(shape)


def invert_affine(A: torch.Tensor) -> torch.Tensor:
    """Inverse of (B, 2, 3) affines (their linear part must be invertible)."""
    lin_inv = torch.linalg.inv(A[:, :, :2])
    return torch.cat([lin_inv, -(lin_inv @ A[:, :, 2:])], dim=2)


def sample(img: torch.Tensor, grid: torch.Tensor, mode: str = "bilinear", padding: str = "zeros") -> torch.Tensor:
    """img (B, C, H, W) sampled at normalized grid (B, h, w, 2) → (B, C, h, w)."""
    return F.grid_sample(img, grid.to(img.dtype), mode=mode, padding_mode=padding, align_corners=False)


def inside(grid: torch.Tensor) -> torch.Tensor:
    """(B, h, w) bool: grid points within the image [-1, 1]²."""
    return (grid.abs() <= 1).all(dim=-1)


def affine_backward_warp(
    img: torch.Tensor, A: torch.Tensor, out_hw: tuple[int, int], mode: str = "bilinear", padding: str = "zeros"
) -> torch.Tensor:
    """Resample ``img`` (B, C, H, W) of the reference frame into the frame that A (reference → target) maps it to.

    Output pixel x (normalized, ``out_hw`` grid) takes the value of ``img`` at A⁻¹x → (B, C, *out_hw).
    """
    h, w = out_hw
    grid = pixel_centers(h, w, img.device, A.dtype).expand(img.shape[0], h, w, 2)
    return sample(img, apply_affine(invert_affine(A), grid), mode=mode, padding=padding)


def resize(x: torch.Tensor, hw: tuple[int, int], mode: str) -> torch.Tensor:
    """(B, C, h, w) → (B, C, *hw); ``bilinear`` (align_corners=False) or ``nearest`` — values are not rescaled."""
    if tuple(x.shape[-2:]) == tuple(hw):
        return x
    if mode == "nearest":
        return F.interpolate(x, size=hw, mode="nearest")
    return F.interpolate(x, size=hw, mode="bilinear", align_corners=False)
