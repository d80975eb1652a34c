"""Ground truth at every scale from the full-resolution LEVIR-GM targets.

Input (batched torch tensors): ``warp`` (B, H, W, 2) normalized reference → sensed (NaN allowed where not
matchable), ``matchability`` (B, H, W) in {0, 1}, ``affine`` (B, 2, 3).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from geoloc.errors import InputError
from geoloc.models.loretta.warp import pixel_centers, sample


def scale_targets(warp: torch.Tensor, match: torch.Tensor, scale: int):
    """Targets at 1/scale: (W̄ (B, h, w, 2), soft M̄ (B, h, w) = block mean of M̄, Ω (B, h, w) bool = block all 1).

    W̄ is the full-resolution warp sampled (bilinear, align_corners=False) at the scale's pixel centres; inside Ω
    the sample only touches matchable pixels.
    """
    b, H, W, _ = warp.shape
    if H % scale or W % scale:
        raise InputError(f"target size {W}×{H} is not a multiple of scale {scale}")
    match = match.to(warp.dtype)
    if scale == 1:
        soft, w_s = match, warp
    else:
        h, w = H // scale, W // scale
        soft = F.avg_pool2d(match[:, None], scale)[:, 0]
        grid = pixel_centers(h, w, warp.device, warp.dtype).expand(b, h, w, 2)
        w_s = sample(torch.nan_to_num(warp).permute(0, 3, 1, 2), grid, padding="border").permute(0, 2, 3, 1)
    omega = soft >= 1 - 1e-6
    return w_s, soft, omega


def classification_targets(warp16: torch.Tensor, soft16: torch.Tensor, sensed_hw: tuple[int, int]):
    """Coarse classification targets: (T (B, N_r, N_s + 1), valid (B, N_r) bool).

    A fully matchable token (soft M̄ = 1) spreads its target over the 4 sensed tokens around W̄_16 with bilinear
    weights (positions clamped to the token-centre range); a fully unmatchable one (soft M̄ = 0) targets the
    no-match bin; tokens with a fractional soft M̄ are not valid.
    """
    b, hr, wr, _ = warp16.shape
    hs, ws = sensed_hw
    n_r, n_s = hr * wr, hs * ws
    xy = torch.nan_to_num(warp16).reshape(b, n_r, 2)
    u = ((xy[..., 0] + 1) * ws / 2 - 0.5).clamp(0, ws - 1)
    v = ((xy[..., 1] + 1) * hs / 2 - 0.5).clamp(0, hs - 1)
    u0 = u.floor().clamp(max=ws - 2) if ws > 1 else u.floor()
    v0 = v.floor().clamp(max=hs - 2) if hs > 1 else v.floor()
    fu, fv = u - u0, v - v0
    soft = soft16.reshape(b, n_r)
    pos = (soft >= 1 - 1e-6).to(xy.dtype)
    T = torch.zeros(b, n_r, n_s + 1, device=xy.device, dtype=xy.dtype)
    for du, dv, wgt in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)), (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
        iu = (u0 + du).clamp(0, ws - 1).long()
        iv = (v0 + dv).clamp(0, hs - 1).long()
        T.scatter_add_(2, (iv * ws + iu)[..., None], (wgt * pos)[..., None])
    T[..., -1] = (soft <= 1e-6).to(xy.dtype)
    valid = (soft <= 1e-6) | (soft >= 1 - 1e-6)
    return T, valid


def build_targets(targets: dict, scales=(16, 8, 4, 2, 1), sensed_tokens_hw: tuple[int, int] | None = None) -> dict:
    """{scale: (W̄, soft M̄, Ω)} plus ``cls`` = classification targets at 1/16 and ``affine``."""
    warp, match = targets["warp"], targets["matchability"]
    if warp.ndim != 4 or warp.shape[-1] != 2 or match.shape != warp.shape[:3]:
        raise InputError(
            f"targets need warp (B, H, W, 2) and matchability (B, H, W); got {tuple(warp.shape)}, {tuple(match.shape)}"
        )
    out = {s: scale_targets(warp, match, s) for s in scales}
    if 16 not in out:
        out[16] = scale_targets(warp, match, 16)
    hs = sensed_tokens_hw or out[16][1].shape[1:]
    out["cls"] = classification_targets(out[16][0], out[16][1], tuple(hs))
    out["affine"] = targets.get("affine")
    return out
