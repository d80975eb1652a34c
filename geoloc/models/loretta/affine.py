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


SCORE_CHUNK = 256  # hypotheses scored at once: the (chunk, N) temporaries stay in the CPU cache
# hypotheses are first screened on every SCREEN_STRIDE-th token (a stride prime to the grid's power-of-two sides
# spreads them over every row and column); the SCREEN_KEEP best are scored on all tokens, and the POLISHED best of
# those polished
SCREEN_STRIDE, SCREEN_KEEP, POLISHED = 3, 64, 4


def _chunked_scores(sol: torch.Tensor, X: torch.Tensor, q: torch.Tensor, m: torch.Tensor, inlier: float):
    """:func:`footprint_score` (K,) of one pair's affines ``sol`` (K, 3, 2) = Aᵀ on its tokens X (N, 3) → q (N, 2)
    with matchability m (N,), :data:`SCORE_CHUNK` hypotheses at a time.

    Predictions per coordinate as (chunk, N) products, in place in buffers that every chunk reuses: much faster than
    a (K, N, 2) layout or fresh temporaries (each a fresh block from the allocator); both counts as products with a
    vector, which is faster than a sum over booleans."""
    k, n = sol.shape[0], X.shape[0]
    chunk = min(SCORE_CHUNK, k)  # the buffers' rows (none for no hypothesis)
    Xt, qx, qy = X.T.contiguous(), q[:, 0].contiguous(), q[:, 1].contiguous()
    sx, sy = sol[..., 0].contiguous(), sol[..., 1].contiguous()  # (K, 3) each
    px, py, big = (torch.empty(chunk, n, dtype=X.dtype, device=X.device) for _ in range(3))
    inside, mass = (torch.empty(k, 1, dtype=m.dtype, device=m.device) for _ in range(2))
    ones, weights = torch.ones(n, 1, dtype=m.dtype, device=m.device), m[:, None].contiguous()
    for lo in range(0, k, SCORE_CHUNK):
        hi = min(lo + SCORE_CHUNK, k)
        x, y, a = px[: hi - lo], py[: hi - lo], big[: hi - lo]
        torch.mm(sx[lo:hi], Xt, out=x)
        torch.mm(sy[lo:hi], Xt, out=y)
        torch.maximum(torch.abs(x, out=a), y.abs(), out=a)
        torch.mm(a.le_(1), ones, out=inside[lo:hi])  # tokens the affine maps inside the sensed image
        x.sub_(qx).square_()
        y.sub_(qy).square_()
        torch.mm(x.add_(y).lt_(inlier**2), weights, out=mass[lo:hi])  # matchability within ``inlier``
    return within_footprint_score(mass[:, 0], inside[:, 0], n)


def _triple_affines(Xs: torch.Tensor, qs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The affines through point triples: rows Xs (…, 3, 3) = [x, y, 1] → targets qs (…, 3, 2), solved in closed
    form (adjugate over determinant: a batched LU costs several times more for 3 × 3 systems) → (sol (…, 3, 2) =
    Aᵀ, ok (…,) bool: the triple is not degenerate, |det| > 1e-6)."""
    a, b, c = Xs.unbind(-2)  # the three rows (…, 3)
    bc = torch.linalg.cross(b, c)
    det = (a * bc).sum(-1)
    ok = det.abs() > 1e-6
    adjugate = torch.stack([bc, torch.linalg.cross(c, a), torch.linalg.cross(a, b)], dim=-1)  # columns: the crosses
    return adjugate / torch.where(ok, det, torch.ones_like(det))[..., None, None] @ qs, ok


@torch.no_grad()
def consensus_weights(
    p: torch.Tensor,
    q: torch.Tensor,
    m: torch.Tensor,
    inlier: float,
    hypotheses: int = 4096,
    iterations: int = 3,
    seed: int = 0,
    sample_weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Outlier-robust weights for the affine locator (no gradient): (w (B, N) in [0, 1], score (B,)).

    ``hypotheses`` affines from random minimal triples of tokens (drawn ∝ m·``sample_weight`` with a generator
    seeded by ``seed``, so the result is deterministic and leaves the global RNG alone; ``sample_weight`` (B, N),
    e.g. 1 for mutual nearest neighbours and less for the rest, concentrates the draws on likely inliers) are
    scored by :func:`footprint_score` of the matchability mass within ``inlier`` (normalized units) of their
    prediction; implausible ones (:func:`plausible`) score 0. The plausible ones are screened on every
    :data:`SCREEN_STRIDE`-th token and the :data:`SCREEN_KEEP` best scored on all: at a low inlier share few
    triples are all inliers, so many draws find the right affine far more reliably than a few, and the screen keeps
    that cheap. The :data:`POLISHED` best are each polished by ``iterations`` rounds of weighted least squares over
    their inliers, and the one with the highest final score is kept (ties: the best before polishing). w_i = Cauchy
    weight 1 / (1 + (r_i / inlier)²) of its final residual; score = its :func:`footprint_score` (0 if implausible):
    how much of the reference that the sensed image covers agrees with one affine — high for the right pair
    orientation, low for a wrong one.
    """
    b, n, _ = p.shape
    X = torch.cat([p, torch.ones_like(p[..., :1])], dim=-1)  # (B, N, 3)
    probs = (m if sample_weight is None else m * sample_weight).clamp_min(1e-6)
    generator = torch.Generator(device=p.device).manual_seed(seed)
    # with replacement, by inverse transform sampling (a triple that repeats a token is degenerate and discarded
    # below): the uniforms come sorted (normalized sums of exponentials), so that the lookups walk the CDF in order
    # (several times faster than lookups in random order), and a random permutation restores independent draws
    cdf = probs.cumsum(dim=1)
    draws = torch.rand(b, 3 * hypotheses + 1, generator=generator, device=p.device, dtype=p.dtype)
    draws = draws.neg_().log1p_().neg_().cumsum_(dim=1)  # −log(1 − u): exponential, finite for u in [0, 1)
    u = draws[:, :-1] * (cdf[:, -1:] / draws[:, -1:])
    order = torch.randperm(3 * hypotheses, generator=generator, device=p.device)
    idx = torch.searchsorted(cdf, u).clamp_max_(n - 1)[:, order].view(b, hypotheses, 3)
    batch = torch.arange(b, device=p.device)
    sol, ok = _triple_affines(X[batch[:, None, None], idx], q[batch[:, None, None], idx])
    ok = ok & plausible(sol[..., :2, :].transpose(-2, -1))  # sol = Aᵀ (3, 2)
    score = torch.zeros(b, hypotheses, dtype=p.dtype, device=p.device)
    screen = torch.arange(0, n, SCREEN_STRIDE, device=p.device)
    for i in range(b):
        keep = ok[i].nonzero()[:, 0]
        if keep.numel() > SCREEN_KEEP:
            pre = _chunked_scores(sol[i, keep], X[i, screen], q[i, screen], m[i, screen], inlier)
            keep = keep[pre.topk(SCREEN_KEEP).indices.sort().values]
        if keep.numel():
            score[i, keep] = _chunked_scores(sol[i, keep], X[i], q[i], m[i], inlier)
    k = min(POLISHED, hypotheses)
    top = score.topk(k, dim=1).indices  # (B, k), the best first
    Xk, qk, mk, pk = (t.repeat_interleave(k, dim=0) for t in (X, q, m, p))
    S = sol[batch[:, None], top].flatten(0, 1)  # (B·k, 3, 2)
    r = (Xk @ S - qk).norm(dim=-1)
    A = S.transpose(1, 2)
    for _ in range(iterations):
        A_new, good = weighted_affine_lsq(pk, qk, mk * (r < inlier))
        good = good & plausible(A_new[:, :, :2])
        A = torch.where(good[:, None, None], A_new, A)
        r = torch.where(good[:, None], (Xk @ A.transpose(1, 2) - qk).norm(dim=-1), r)
    final = footprint_score(((r < inlier) * mk).sum(-1), Xk @ A.transpose(1, 2), n)
    final = (final * plausible(A[:, :, :2]) * ok[batch[:, None], top].flatten()).view(b, k)
    pick = final.argmax(dim=1)
    r = r.view(b, k, n)[batch, pick]
    return 1.0 / (1.0 + (r / inlier) ** 2), final[batch, pick]


def locate_affine_robust(
    p: torch.Tensor,
    q: torch.Tensor,
    m: torch.Tensor,
    inlier: float,
    tau: float = 0.3,
    tau_fallback: float = 0.05,
    min_points: int = 8,
    hypotheses: int = 4096,
    sample_weight: torch.Tensor | None = None,
    seed: int = 0,
):
    """:func:`locate_affine` with the matchability multiplied by :func:`consensus_weights` (so wrong coarse
    matches no longer pull the fit; ``seed``: its draws'). Returns (A (B, 2, 3), status (B,), consensus score
    (B,))."""
    w, score = consensus_weights(
        p.detach(),
        q.detach(),
        m.detach(),
        inlier,
        hypotheses,
        seed=seed,
        sample_weight=None if sample_weight is None else sample_weight.detach(),
    )
    A, status = locate_affine(p, q, m * w, tau, tau_fallback, min_points)
    return A, status, score
