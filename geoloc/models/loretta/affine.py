"""Affine locator: matchability-weighted least squares A* = argmin Σ_{m_i > τ} m_i ‖q_i − A p̃_i‖² in closed form,
optionally made robust to wrong coarse matches by a consensus step (:func:`locate_affine_robust`)."""

from __future__ import annotations

import torch

AFFINE_OK, AFFINE_LOWERED, AFFINE_IDENTITY = 0, 1, 2


def weighted_affine_lsq(p: torch.Tensor, q: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Closed-form weighted LSQ affine from p (B, N, 2) to q (B, N, 2) with weights w (B, N) ≥ 0.

    Returns A (B, 2, 3) and a (B,) bool telling whether the normal matrix was well conditioned (where it was not,
    A is the identity). Normal equations: (Xᵀ W X) Aᵀ = Xᵀ W q with X = [p, 1].
    """
    X = torch.cat([p, torch.ones_like(p[..., :1])], dim=-1)
    Xw = X * w[..., None]
    M = Xw.transpose(1, 2) @ X                      # (B, 3, 3)
    rhs = Xw.transpose(1, 2) @ q                    # (B, 3, 2)
    total = w.sum(dim=1).clamp_min(1e-12)
    ok = torch.linalg.det(M / total[:, None, None]).abs() > 1e-6
    eye = torch.eye(3, device=p.device, dtype=p.dtype).expand_as(M)
    identity = torch.eye(2, 3, device=p.device, dtype=p.dtype).expand(p.shape[0], 2, 3)
    sol = torch.linalg.solve(torch.where(ok[:, None, None], M, eye), torch.where(ok[:, None, None], rhs, 0 * rhs))
    A = sol.transpose(1, 2)
    good = ok & torch.isfinite(A).flatten(1).all(dim=1)
    good = good & (torch.linalg.det(torch.where(good[:, None, None], A, identity)[:, :, :2]).abs() > 1e-4)
    return torch.where(good[:, None, None], A, identity), good


def locate_affine(p: torch.Tensor, q: torch.Tensor, m: torch.Tensor, tau: float = 0.3, tau_fallback: float = 0.05,
                  min_points: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
    """A* from token centres p (B, N, 2) to their coarse warps q (B, N, 2), matchability m (B, N) in [0, 1].

    Tokens with m > tau count, weighted by m. With fewer than ``min_points`` of them (or a degenerate layout) the
    threshold drops to ``tau_fallback`` (status 1); failing that A* is the identity (status 2).
    Returns (A (B, 2, 3), status (B,) long).
    """
    status = torch.full((p.shape[0],), AFFINE_IDENTITY, dtype=torch.long, device=p.device)
    A = torch.eye(2, 3, device=p.device, dtype=p.dtype).expand(p.shape[0], 2, 3)
    for code, thr in ((AFFINE_LOWERED, tau_fallback), (AFFINE_OK, tau)):  # the stricter result wins when it works
        sel = m > thr
        w = m * sel
        A_t, good = weighted_affine_lsq(p, q, w)
        good = good & (sel.sum(dim=1) >= min_points)
        A = torch.where(good[:, None, None], A_t, A)
        status = torch.where(good, torch.full_like(status, code), status)
    return A, status


@torch.no_grad()
def consensus_weights(p: torch.Tensor, q: torch.Tensor, m: torch.Tensor, inlier: float, hypotheses: int = 128,
                      iterations: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Outlier-robust weights for the affine locator (no gradient): (w (B, N) in [0, 1], score (B,)).

    ``hypotheses`` affines from random minimal triples of tokens (drawn ∝ m with a generator seeded by ``seed``,
    so the result is deterministic and leaves the global RNG alone) are scored by the matchability mass
    within ``inlier`` (normalized units) of their prediction; the best one is polished by ``iterations`` rounds
    of weighted least squares over its inliers. w_i = Cauchy weight 1 / (1 + (r_i / inlier)²) of the final
    residual; score = Σ m_i·[r_i < inlier] / N, the matchability-weighted inlier fraction (how much of the
    reference agrees with one affine: high for the right pair orientation, low for a wrong one).
    """
    b, n, _ = p.shape
    X = torch.cat([p, torch.ones_like(p[..., :1])], dim=-1)                     # (B, N, 3)
    probs = m.clamp_min(1e-6)
    generator = torch.Generator(device=p.device).manual_seed(seed)
    idx = torch.multinomial(probs.repeat_interleave(hypotheses, 0), 3, generator=generator).view(b, hypotheses, 3)
    Xs = torch.gather(X[:, None].expand(b, hypotheses, n, 3), 2, idx[..., None].expand(-1, -1, -1, 3))
    qs = torch.gather(q[:, None].expand(b, hypotheses, n, 2), 2, idx[..., None].expand(-1, -1, -1, 2))
    det = torch.linalg.det(Xs)
    ok = det.abs() > 1e-6
    eye = torch.eye(3, device=p.device, dtype=p.dtype)
    sol = torch.linalg.solve(torch.where(ok[..., None, None], Xs, eye), torch.where(ok[..., None, None], qs, 0 * qs))
    res = (X[:, None] @ sol - q[:, None]).norm(dim=-1)                           # (B, K, N)
    score = ((res < inlier) * m[:, None]).sum(-1) * ok
    best = score.argmax(dim=1)
    r = res[torch.arange(b), best]
    for _ in range(iterations):
        A, good = weighted_affine_lsq(p, q, m * (r < inlier))
        r_new = (X @ A.transpose(1, 2) - q).norm(dim=-1)
        r = torch.where(good[:, None], r_new, r)
    return 1.0 / (1.0 + (r / inlier) ** 2), ((r < inlier) * m).sum(-1) / n


def locate_affine_robust(p: torch.Tensor, q: torch.Tensor, m: torch.Tensor, inlier: float, tau: float = 0.3,
                         tau_fallback: float = 0.05, min_points: int = 8):
    """:func:`locate_affine` with the matchability multiplied by :func:`consensus_weights` (so wrong coarse
    matches no longer pull the fit). Returns (A (B, 2, 3), status (B,), consensus score (B,))."""
    w, score = consensus_weights(p.detach(), q.detach(), m.detach(), inlier)
    A, status = locate_affine(p, q, m * w, tau, tau_fallback, min_points)
    return A, status, score
