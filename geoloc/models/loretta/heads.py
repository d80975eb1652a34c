"""Match embedding E = P·π (+ no-match embedding) and the coarse warp / matchability heads."""

from __future__ import annotations

import torch
from torch import nn

from geoloc.models.loretta.onednn import Linear, linear
from geoloc.models.loretta.positional import fourier_dim, fourier_features
from geoloc.models.loretta.warp import pixel_centers


class MatchEmbedding(nn.Module):
    """P (B, N_r, N_s + 1) on a (hs, ws) sensed token grid → E (B, N_r, d_pos).

    E_i = Σ_j P_ij π_j + P_i∅ π_∅ with π_j a learned projection of the Fourier features of sensed token j's
    centre and π_∅ a learnable no-match embedding.
    """

    def __init__(self, d_pos: int, pos_frequencies: int):
        super().__init__()
        self.pos_frequencies = pos_frequencies
        self.pos = Linear(fourier_dim(pos_frequencies), d_pos)
        self.no_match = nn.Parameter(torch.zeros(d_pos))
        nn.init.normal_(self.no_match, std=0.02)
        self._kept: tuple[tuple, torch.Tensor] | None = None

    def forward(self, P: torch.Tensor, sensed_hw: tuple[int, int]) -> torch.Tensor:
        # P's columns against [π; π_∅]: one product over P as it is, without copying its sensed columns apart
        return linear(P, self.embeddings(sensed_hw, P.device, P.dtype))

    def embeddings(self, sensed_hw: tuple[int, int], device, dtype) -> torch.Tensor:
        """[π; π_∅]ᵀ (d_pos, hs·ws + 1) of a (hs, ws) sensed grid. Without autograd it is kept for the next call on
        the same grid until a parameter changes (their version counters are part of the key): the localizations of
        a search at one scale share their sensed grid."""
        hs, ws = sensed_hw
        key = (hs, ws, device, dtype, *(p._version for p in (self.pos.weight, self.pos.bias, self.no_match)))
        if self._kept is not None and self._kept[0] == key and not torch.is_grad_enabled():
            return self._kept[1]
        pi = self.pos(fourier_features(pixel_centers(hs, ws, device, dtype).reshape(hs * ws, 2), self.pos_frequencies))
        out = torch.cat([pi, self.no_match[None]]).T
        if not torch.is_grad_enabled():
            self._kept = (key, out)
        return out


def _mlp(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(Linear(d_in, hidden), nn.GELU(), Linear(hidden, hidden), nn.GELU(), Linear(hidden, d_out))


class WarpHead(nn.Module):
    """E (B, N, d_pos) → W_c (B, N, 2) normalized sensed coordinates (``residual``: an offset, zero at start,
    to be added to :func:`local_softargmax`)."""

    def __init__(self, d_pos: int, hidden: int, residual: bool = False):
        super().__init__()
        self.mlp = _mlp(d_pos, hidden, 2)
        if residual:
            nn.init.zeros_(self.mlp[-1].weight)
            nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, E: torch.Tensor) -> torch.Tensor:
        return self.mlp(E)


class MatchabilityHead(nn.Module):
    """E (B, N, d_pos) → M_c (B, N) matchability logits."""

    def __init__(self, d_pos: int, hidden: int):
        super().__init__()
        self.mlp = _mlp(d_pos, hidden, 1)

    def forward(self, E: torch.Tensor) -> torch.Tensor:
        return self.mlp(E)[..., 0]


def grid_max(x: torch.Tensor, grid_hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """``x.max(dim=-1)`` (values, indices; the first index of ties) of x (..., h·w) whose last axis is a row-major
    (h, w) grid: each grid row's maximum, the best row, then the best column of that row. Two maxima without
    indices and two small reductions cost less than half of one reduction that tracks indices, which torch runs
    unvectorized on the CPU."""
    h, w = grid_hw
    grid = x.unflatten(-1, (h, w))
    values, row = grid.amax(dim=-1).max(dim=-1)
    col = torch.gather(grid, -2, row[..., None, None].expand(*row.shape, 1, w))[..., 0, :].argmax(dim=-1)
    return values, row * w + col


def local_softargmax(
    P: torch.Tensor, sensed_hw: tuple[int, int], radius: int = 1, top: torch.Tensor | None = None
) -> torch.Tensor:
    """P (B, N_r, N_s + 1) → (B, N_r, 2) normalized sensed positions: the P-weighted mean of the sensed token
    centres within ``radius`` tokens (Chebyshev) of each row's most probable sensed token (no-match excluded;
    ``top`` (B, N_r): those tokens, when known). Unlike the full expectation it is not pulled to the image centre
    by a multi-modal P."""
    hs, ws = sensed_hw
    Pm = P[..., :-1]
    if top is None:
        top = grid_max(Pm, sensed_hw)[1]  # (B, N_r)
    off = torch.arange(-radius, radius + 1, device=P.device)
    ny = (top // ws)[..., None, None] + off[:, None]  # (B, N_r, k, 1)
    nx = (top % ws)[..., None, None] + off[None, :]  # (B, N_r, 1, k)
    valid = ((ny >= 0) & (ny < hs) & (nx >= 0) & (nx < ws)).flatten(-2)  # (B, N_r, k²)
    idx = (ny.clamp(0, hs - 1) * ws + nx.clamp(0, ws - 1)).flatten(-2)
    w = torch.gather(Pm, -1, idx) * valid  # only the k² neighbours
    centres = pixel_centers(hs, ws, P.device, P.dtype).reshape(hs * ws, 2)[idx]  # (B, N_r, k², 2)
    return (w[..., None] * centres).sum(-2) / w.sum(-1, keepdim=True).clamp_min(1e-12)
