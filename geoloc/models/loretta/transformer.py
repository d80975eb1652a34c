"""Multi-view Transformer: per-view context encoding, then global attention over the tokens of both views."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from geoloc.models.loretta.onednn import Linear
from geoloc.models.loretta.positional import fourier_dim, fourier_features
from geoloc.models.loretta.warp import pixel_centers


class TransformerBlock(nn.Module):
    """Pre-norm multi-head self-attention + MLP over (B, N, d) tokens."""

    def __init__(self, d: int, n_heads: int, mlp_ratio: float):
        super().__init__()
        self.n_heads = n_heads
        self.norm1 = nn.LayerNorm(d)
        self.qkv = Linear(d, 3 * d)
        self.proj = Linear(d, d)
        self.norm2 = nn.LayerNorm(d)
        hidden = int(d * mlp_ratio)
        self.mlp = nn.Sequential(Linear(d, hidden), nn.GELU(), Linear(hidden, d))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(self.norm1(x)).view(b, n, 3, self.n_heads, d // self.n_heads).permute(2, 0, 3, 1, 4)
        x = x + self.proj(F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, d))
        return x + self.mlp(self.norm2(x))


class MultiViewTransformer(nn.Module):
    """(B, C, hr, wr) reference and (B, C, hs, ws) sensed descriptors → tokens (B, hr·wr, d), (B, hs·ws, d).

    Tokens get a learned projection of Fourier positional features; context layers attend within each view
    (shared weights); global layers attend over the concatenation of both views, told apart by a view embedding.
    Without layers the tokens are the projected descriptors alone: positions serve the attention, and in a
    correlation of the tokens themselves they would be a same-position shortcut.
    """

    def __init__(
        self,
        in_channels: int,
        d_model: int,
        n_heads: int,
        n_context: int,
        n_global: int,
        mlp_ratio: float,
        pos_frequencies: int,
    ):
        super().__init__()
        self.pos_frequencies = pos_frequencies
        self.input = nn.Sequential(Linear(in_channels, d_model), nn.LayerNorm(d_model))
        self.pos = Linear(fourier_dim(pos_frequencies), d_model) if n_context + n_global else None
        self.view = nn.Parameter(torch.zeros(2, d_model))
        nn.init.normal_(self.view, std=0.02)
        self.context = nn.ModuleList(TransformerBlock(d_model, n_heads, mlp_ratio) for _ in range(n_context))
        self.glob = nn.ModuleList(TransformerBlock(d_model, n_heads, mlp_ratio) for _ in range(n_global))
        self.norm = nn.LayerNorm(d_model)

    def _tokens(self, f: torch.Tensor) -> torch.Tensor:
        b, c, h, w = f.shape
        tokens = self.input(f.flatten(2).transpose(1, 2))
        if self.pos is None:
            return tokens
        pos = fourier_features(pixel_centers(h, w, f.device, f.dtype).reshape(1, h * w, 2), self.pos_frequencies)
        return tokens + self.pos(pos)

    @property
    def views_independent(self) -> bool:
        """No layer attends across tokens: each view's tokens depend on its own descriptors alone
        (:meth:`view_tokens`)."""
        return not self.context and not self.glob

    def view_tokens(self, f: torch.Tensor, view: int) -> torch.Tensor:
        """The tokens (B, h·w, d) of one view's descriptors f (B, C, h, w) (0: the reference, 1: the sensed image),
        what :meth:`forward` gives for that view; only where :attr:`views_independent`."""
        if not self.views_independent:
            raise ValueError("a view's tokens depend on the other view's where layers attend")
        return self.norm(self._tokens(f) + self.view[view])

    def forward(self, f_ref: torch.Tensor, f_sen: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.views_independent:
            return self.view_tokens(f_ref, 0), self.view_tokens(f_sen, 1)
        t_r, t_s = self._tokens(f_ref), self._tokens(f_sen)
        n_r = t_r.shape[1]
        for blk in self.context:
            if t_r.shape == t_s.shape:  # one batched call for both views
                t_r, t_s = blk(torch.cat([t_r, t_s])).chunk(2)
            else:
                t_r, t_s = blk(t_r), blk(t_s)
        x = torch.cat([t_r + self.view[0], t_s + self.view[1]], dim=1)
        for blk in self.glob:
            x = blk(x)
        x = self.norm(x)
        return x[:, :n_r], x[:, n_r:]
