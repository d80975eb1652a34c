"""Global correlation of every reference token with all sensed tokens plus one learnable no-match candidate."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from geoloc.models.loretta.onednn import Linear, matmul_nt


class GlobalCorrelation(nn.Module):
    """Tokens (B, N_r, d), (B, N_s, d) → logits (B, N_r, N_s + 1); the last column is the no-match candidate.

    logit_ij = s·⟨a_i, b_j⟩/√d_corr with learned projections a, b and learned scale s; the no-match logit is
    s·⟨a_i, z⟩/√d_corr + β with a learnable vector z and bias β. Softmax over each row gives P.

    With ``descriptor_prior`` the match logits also get s_p·cos(f_i, g_j) of the backbone descriptors (learned
    s_p, initially 20) and the sensed projection starts at zero, so training starts from the pretrained
    descriptors' own similarity instead of a random one and learns the transformer's correction on top.
    """

    def __init__(self, d_model: int, d_corr: int, descriptor_prior: bool = False):
        super().__init__()
        self.proj_ref = Linear(d_model, d_corr)
        self.proj_sen = Linear(d_model, d_corr)
        self.no_match = nn.Parameter(torch.zeros(d_corr))
        self.no_match_bias = nn.Parameter(torch.zeros(()))
        self.log_scale = nn.Parameter(torch.tensor(math.log(10.0)))
        self.d_corr = d_corr
        self.descriptor_prior = descriptor_prior
        if descriptor_prior:
            nn.init.zeros_(self.proj_sen.weight)
            nn.init.zeros_(self.proj_sen.bias)
            self.log_prior_scale = nn.Parameter(torch.tensor(math.log(20.0)))

    def reference_operand(self, t_ref: torch.Tensor, f_ref: torch.Tensor | None = None) -> torch.Tensor:
        """The left operand (B, N_r, d_corr [+ C]) of the logits' product: the reference tokens' scaled projection,
        beside the weighted descriptors ``f_ref`` (B, N_r, C) with ``descriptor_prior``; it depends on the reference
        alone, so localizations against one reference can share it (:meth:`forward`'s ``left``)."""
        left = self.proj_ref(t_ref) * (self.log_scale.exp() / math.sqrt(self.d_corr))
        if self.descriptor_prior:
            left = torch.cat([left, self.log_prior_scale.exp() * F.normalize(f_ref, dim=-1)], dim=-1)
        return left

    def forward(
        self,
        t_ref: torch.Tensor | None,
        t_sen: torch.Tensor,
        f_ref: torch.Tensor | None = None,
        f_sen: torch.Tensor | None = None,
        left: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``f_ref``/``f_sen`` (B, N, C): the backbone descriptors, required with ``descriptor_prior``; ``left``:
        :meth:`reference_operand` of ``t_ref`` and ``f_ref``, computed before (neither is needed then).

        One matrix product gives every logit: the scaled projections and the weighted descriptors side by side,
        against the sensed tokens with the no-match vector appended as one more (its descriptor part zero)."""
        if left is None:
            left = self.reference_operand(t_ref, f_ref)
        right, no_match = self.proj_sen(t_sen), self.no_match
        if self.descriptor_prior:
            right = torch.cat([right, F.normalize(f_sen, dim=-1)], dim=-1)
            no_match = torch.cat([no_match, no_match.new_zeros(f_sen.shape[-1])])
        right = torch.cat([right, no_match.expand(right.shape[0], 1, -1)], dim=1)
        logits = matmul_nt(left, right)
        logits[..., -1] += self.no_match_bias
        return logits
