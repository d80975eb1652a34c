"""LoRetta training losses.

- regression: Cauchy/Lorentzian ρ(r) = log(1 + ½(r/c)²), c = 0.1, r = end-point error in pixels of the scale,
  averaged over Ω_ℓ = {M̄_ℓ = 1};
- matchability: class-balanced BCE between MaxPool_k(M_ℓ) (stride 1, same size) and the soft target M̄_ℓ;
- coarse classification: cross-entropy of P against the bilinear 4-neighbour / no-match targets, summed over the
  valid tokens of an image (mean over the batch);
- affine: ‖A* − Ā‖²_F / 6.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from geoloc.errors import InputError
from geoloc.models.loretta.targets import build_targets

SCALES = (16, 8, 4, 2, 1)
ALPHA = {16: 0.1, 8: 0.1, 4: 0.1, 2: 0.2, 1: 0.5}
POOL_K = {16: 1, 8: 3, 4: 5, 2: 9, 1: 17}
LAMBDA_MAT, LAMBDA_CLS, LAMBDA_AFF = 0.01, 1e-4, 0.05
CAUCHY_C = 0.1
STAGES = ("localization", "registration", "joint")


def cauchy_regression(pred: torch.Tensor, target: torch.Tensor, omega: torch.Tensor, c: float = CAUCHY_C):
    """pred, target (B, h, w, 2) normalized; omega (B, h, w) bool → mean ρ over Ω (0 when Ω is empty)."""
    h, w = pred.shape[1:3]
    err = (pred - torch.nan_to_num(target)) * pred.new_tensor([w / 2, h / 2])
    rho = torch.log1p(0.5 * (err**2).sum(-1) / c**2)
    n = omega.sum()
    return (rho * omega).sum() / n.clamp_min(1)


def balanced_bce(logits: torch.Tensor, soft: torch.Tensor, k: int):
    """logits (B, h, w), soft targets (B, h, w) in [0, 1]; max-pool the prediction with kernel k, then
    BCE with positives weighted 0.5/mean(t) and negatives 0.5/mean(1 − t)."""
    z = F.max_pool2d(logits[:, None], k, stride=1, padding=k // 2)[:, 0] if k > 1 else logits
    t = soft.to(z.dtype)
    w_pos = 0.5 / t.mean().clamp_min(1e-6)
    w_neg = 0.5 / (1 - t).mean().clamp_min(1e-6)
    return (w_pos * t * F.softplus(-z) + w_neg * (1 - t) * F.softplus(z)).mean()


def classification_loss(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor):
    """logits, target (B, N_r, N_s + 1), valid (B, N_r) → cross-entropy summed over the valid tokens of each
    image, averaged over the batch (a sum, so that λ_cls = 1e-4 weighs ~10³ tokens like the other terms)."""
    ce = -(target * torch.log_softmax(logits, dim=-1)).sum(-1)
    return (ce * valid).sum() / logits.shape[0]


def affine_loss(A: torch.Tensor, A_gt: torch.Tensor):
    """(B, 2, 3) each → mean over the batch of ‖A − Ā‖²_F / 6."""
    return ((A - A_gt) ** 2).sum(dim=(1, 2)).mean() / 6


def loretta_loss(
    out: dict, targets: dict, stage: str = "joint", lambda_cls: float = LAMBDA_CLS
) -> tuple[torch.Tensor, dict]:
    """Total loss for a training stage and every part (detached floats); ``lambda_cls`` overrides the paper's
    classification weight.

    joint: Σ_ℓ α_ℓ (reg_ℓ + λ_mat mat_ℓ) + λ_cls cls + λ_aff aff;
    localization: α_16 (reg_c + λ_mat mat_c) + λ_cls cls + λ_aff aff (the coarse heads W_c, M_c at 1/16);
    registration: Σ_ℓ α_ℓ (reg_ℓ + λ_mat mat_ℓ).
    """
    if stage not in STAGES:
        raise InputError(f"unknown training stage {stage!r}", hint=f"one of: {', '.join(STAGES)}")
    has_reg = "scales" in out
    if stage != "localization" and not has_reg:
        raise InputError(f"stage {stage!r} needs the registration outputs (do not pass localization_only=True)")
    hs_ws = out.get("sensed_tokens_hw")
    t = build_targets(targets, SCALES if has_reg else (16,), hs_ws)
    parts: dict[str, torch.Tensor] = {}
    w16, soft16, omega16 = t[16]
    parts["reg_c"] = cauchy_regression(out["warp_coarse"], w16, omega16)
    parts["mat_c"] = balanced_bce(out["match_coarse"], soft16, POOL_K[16])
    parts["cls"] = classification_loss(out["logits"], *t["cls"])
    if t["affine"] is not None:
        parts["aff"] = affine_loss(out["affine"], t["affine"].to(out["affine"].dtype))
    else:
        parts["aff"] = out["affine"].sum() * 0
    if has_reg:
        for s in SCALES:
            ws_, soft, omega = t[s]
            parts[f"reg_{s}"] = cauchy_regression(out["scales"][s]["warp"], ws_, omega)
            parts[f"mat_{s}"] = balanced_bce(out["scales"][s]["match"], soft, POOL_K[s])
    loc = lambda_cls * parts["cls"] + LAMBDA_AFF * parts["aff"]
    if stage == "localization":
        total = ALPHA[16] * (parts["reg_c"] + LAMBDA_MAT * parts["mat_c"]) + loc
    else:
        total = sum(ALPHA[s] * (parts[f"reg_{s}"] + LAMBDA_MAT * parts[f"mat_{s}"]) for s in SCALES)
        if stage == "joint":
            total = total + loc
    return total, {k: float(v.detach()) for k, v in parts.items()} | {"total": float(total.detach())}
