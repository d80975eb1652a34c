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
    M = Xw.transpose(1, 2) @ X  # (B, 3, 3)
    rhs = Xw.transpose(1, 2) @ q  # (B, 3, 2)
    total = w.sum(dim=1).clamp_min(1e-12)
    ok = torch.linalg.det(M / total[:, None, None]).abs() > 1e-6
    eye = torch.eye(3, device=p.device, dtype=p.dtype).expand_as(M)
    identity = torch.eye(2, 3, device=p.device, dtype=p.dtype).expand(p.shape[0], 2, 3)
    sol = torch.linalg.solve(torch.where(ok[:, None, None], M, eye), torch.where(ok[:, None, None], rhs, 0 * rhs))
    A = sol.transpose(1, 2)
    good = ok & torch.isfinite(A).flatten(1).all(dim=1)
    good = good & (torch.linalg.det(torch.where(good[:, None, None], A, identity)[:, :, :2]).abs() > 1e-4)
    return torch.where(good[:, None, None], A, identity), good


def locate_affine(
    p: torch.Tensor, q: torch.Tensor, m: torch.Tensor, tau: float = 0.3, tau_fallback: float = 0.05, min_points: int = 8
) -> tuple[torch.Tensor, torch.Tensor]:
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


# an affine between two views of the ground keeps orientation (no mirror image), stretches one axis at most this
# much more than the other (shear ±30° with a 60° tilt stays below it) and changes areas at most this much
MAX_ANISOTROPY = 4.0
MAX_AREA_RATIO = 100.0


def plausible(L: torch.Tensor) -> torch.Tensor:
    """(…,) bool: linear parts L (…, 2, 2) of a reference → sensed affine that two views of the ground can have:
    determinant > 0, singular-value ratio ≤ :data:`MAX_ANISOTROPY`, area ratio within 1/:data:`MAX_AREA_RATIO` …
    :data:`MAX_AREA_RATIO`."""
    det = L[..., 0, 0] * L[..., 1, 1] - L[..., 0, 1] * L[..., 1, 0]
    fro2 = (L**2).sum(dim=(-2, -1))
    # σ1/σ2 = r with r + 1/r = ‖L‖²_F / det: compare without square roots
    bound = MAX_ANISOTROPY + 1.0 / MAX_ANISOTROPY
    return (det > 0) & (fro2 <= bound * det) & (det <= MAX_AREA_RATIO) & (det >= 1.0 / MAX_AREA_RATIO)


def footprint_score(mass: torch.Tensor, pred: torch.Tensor, n: int) -> torch.Tensor:
    """Inlier matchability ``mass`` (…,) over the reference tokens that the affine maps inside the sensed image
    (``pred`` (…, N, 2) normalized), plus a prior of N/8 tokens.

    Dividing by the footprint rather than by N keeps the score of a right hypothesis comparable between a sensed
    image that covers the whole reference and one that covers a sixteenth of it (scale 4); the N/8 pseudo-count
    keeps a few chance agreements inside a tiny footprint from scoring high."""
    return within_footprint_score(mass, (pred.abs() <= 1).all(dim=-1).sum(dim=-1), n)


def within_footprint_score(mass: torch.Tensor, inside: torch.Tensor, n: int) -> torch.Tensor:
    """:func:`footprint_score` from the count of reference tokens ``inside`` the sensed image."""
    return mass / (inside.to(mass.dtype) + n / 8.0)


SCORE_CHUNK = 256  # hypotheses scored at once: (B, chunk, N) temporaries stay in the CPU cache


def _hypothesis_scores(sol: torch.Tensor, X: torch.Tensor, q: torch.Tensor, m: torch.Tensor, inlier: float):
    """:func:`footprint_score` (B, K) of the affines ``sol`` (B, K, 3, 2) = Aᵀ on tokens X (B, N, 3) → q (B, N, 2).
    Predictions per coordinate as (B, K, N) products, in place: much faster than a (B, K, N, 2) layout; both counts
    as products with a vector, which is faster than a sum over booleans."""
    px = sol[..., 0] @ X.transpose(1, 2)
    py = sol[..., 1] @ X.transpose(1, 2)
    inside = torch.maximum(px.abs(), py.abs()).le_(1) @ torch.ones_like(m)[..., None]  # (B, K, 1) token counts
    px.sub_(q[:, None, :, 0]).square_()
    py.sub_(q[:, None, :, 1]).square_()
    within = px.add_(py).lt_(inlier**2)  # (B, K, N) 0/1
    return within_footprint_score((within @ m[..., None])[..., 0], inside[..., 0], X.shape[1])


@torch.no_grad()
def consensus_weights(
    p: torch.Tensor,
    q: torch.Tensor,
    m: torch.Tensor,
    inlier: float,
    hypotheses: int = 2048,
    iterations: int = 3,
    seed: int = 0,
    sample_weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Outlier-robust weights for the affine locator (no gradient): (w (B, N) in [0, 1], score (B,)).

    ``hypotheses`` affines from random minimal triples of tokens (drawn ∝ m·``sample_weight`` with a generator
    seeded by ``seed``, so the result is deterministic and leaves the global RNG alone; ``sample_weight`` (B, N),
    e.g. 1 for mutual nearest neighbours and less for the rest, concentrates the draws on likely inliers) are
    scored by :func:`footprint_score` of the matchability mass within ``inlier`` (normalized units) of their
    prediction; implausible ones (:func:`plausible`) score 0. The best is polished by ``iterations`` rounds of
    weighted least squares over its inliers. w_i = Cauchy weight 1 / (1 + (r_i / inlier)²) of the final residual;
    score = the final affine's :func:`footprint_score` (0 if implausible): how much of the reference that the
    sensed image covers agrees with one affine — high for the right pair orientation, low for a wrong one.
    """
    b, n, _ = p.shape
    X = torch.cat([p, torch.ones_like(p[..., :1])], dim=-1)  # (B, N, 3)
    probs = m if sample_weight is None else m * sample_weight
    generator = torch.Generator(device=p.device).manual_seed(seed)
    # with replacement (one draw of 3K indices per pair, much cheaper than K draws without): a triple that repeats
    # a token is degenerate and discarded below
    idx = torch.multinomial(probs.clamp_min(1e-6), 3 * hypotheses, replacement=True, generator=generator).view(
        b, hypotheses, 3
    )
    Xs = torch.gather(X[:, None].expand(b, hypotheses, n, 3), 2, idx[..., None].expand(-1, -1, -1, 3))
    qs = torch.gather(q[:, None].expand(b, hypotheses, n, 2), 2, idx[..., None].expand(-1, -1, -1, 2))
    ok = torch.linalg.det(Xs).abs() > 1e-6
    eye = torch.eye(3, device=p.device, dtype=p.dtype)
    sol = torch.linalg.solve(torch.where(ok[..., None, None], Xs, eye), torch.where(ok[..., None, None], qs, 0 * qs))
    ok = ok & plausible(sol[..., :2, :].transpose(-2, -1))  # sol = Aᵀ (3, 2)
    # only the plausible hypotheses are scored (about a third of them on LEVIR-GM val pairs); the others score 0
    score = torch.zeros(b, hypotheses, dtype=p.dtype, device=p.device)
    for i in range(b):
        keep = ok[i].nonzero()[:, 0]
        if keep.numel():
            score[i, keep] = torch.cat(
                [
                    _hypothesis_scores(
                        sol[i : i + 1, keep[k : k + SCORE_CHUNK]], X[i : i + 1], q[i : i + 1], m[i : i + 1], inlier
                    )
                    for k in range(0, keep.numel(), SCORE_CHUNK)
                ],
                dim=1,
            )[0]
    best = score.argmax(dim=1)
    r = (X @ sol[torch.arange(b), best] - q).norm(dim=-1)
    A = sol[torch.arange(b), best].transpose(1, 2)
    for _ in range(iterations):
        A_new, good = weighted_affine_lsq(p, q, m * (r < inlier))
        good = good & plausible(A_new[:, :, :2])
        A = torch.where(good[:, None, None], A_new, A)
        r = torch.where(good[:, None], (X @ A.transpose(1, 2) - q).norm(dim=-1), r)
    final = footprint_score(((r < inlier) * m).sum(-1), X @ A.transpose(1, 2), n)
    return 1.0 / (1.0 + (r / inlier) ** 2), final * plausible(A[:, :, :2]) * ok[torch.arange(b), best]


def locate_affine_robust(
    p: torch.Tensor,
    q: torch.Tensor,
    m: torch.Tensor,
    inlier: float,
    tau: float = 0.3,
    tau_fallback: float = 0.05,
    min_points: int = 8,
    hypotheses: int = 2048,
    sample_weight: torch.Tensor | None = None,
):
    """:func:`locate_affine` with the matchability multiplied by :func:`consensus_weights` (so wrong coarse
    matches no longer pull the fit). Returns (A (B, 2, 3), status (B,), consensus score (B,))."""
    w, score = consensus_weights(
        p.detach(),
        q.detach(),
        m.detach(),
        inlier,
        hypotheses,
        sample_weight=None if sample_weight is None else sample_weight.detach(),
    )
    A, status = locate_affine(p, q, m * w, tau, tau_fallback, min_points)
    return A, status, score
