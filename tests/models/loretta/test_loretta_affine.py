"""Affine locator: weighted least squares, fallbacks, and the exact affine warp for a zero residual."""

import pytest
import torch

from geoloc.models.loretta import LorettaModel, preset
from geoloc.models.loretta.affine import AFFINE_IDENTITY, AFFINE_LOWERED, AFFINE_OK, locate_affine, weighted_affine_lsq
from geoloc.models.loretta.warp import apply_affine, invert_affine, pixel_centers


def _grid_points(n_side=32):
    return pixel_centers(n_side, n_side).reshape(1, -1, 2).double()


def test_weighted_lsq_recovers_affine_despite_heavy_outliers():
    g = torch.Generator().manual_seed(0)
    A = torch.tensor([[[0.9, -0.2, 0.1], [0.15, 1.1, -0.05]]], dtype=torch.float64)
    p = _grid_points()
    q = apply_affine(A, p) + 0.002 * torch.randn(p.shape, generator=g, dtype=torch.float64)
    n = p.shape[1]
    outliers = torch.rand(n, generator=g) < 0.4  # 40 % gross outliers
    q[0, outliers] = torch.rand((int(outliers.sum()), 2), generator=g, dtype=torch.float64) * 2 - 1
    m = torch.where(outliers, 0.2, 0.95).to(torch.float64)[None]  # low matchability on the outliers
    est, status = locate_affine(p, q, m, tau=0.3)
    assert status.item() == AFFINE_OK
    assert torch.allclose(est, A, atol=2e-3)
    # without the threshold the outliers (even at low weight) pull the fit away
    plain, ok = weighted_affine_lsq(p, q, m)
    assert ok.item() and (plain - A).abs().max() > 10 * (est - A).abs().max()


def test_exact_correspondences_give_the_exact_affine():
    A = torch.tensor([[[1.2, 0.3, -0.4], [-0.1, 0.8, 0.25]]], dtype=torch.float64)
    p = _grid_points(8)
    est, ok = weighted_affine_lsq(p, apply_affine(A, p), torch.ones(1, p.shape[1], dtype=torch.float64))
    assert ok.item()
    assert torch.allclose(est, A, atol=1e-12)
    assert torch.allclose(invert_affine(invert_affine(A)), A, atol=1e-12)


def test_fallbacks_are_flagged():
    p = _grid_points(8)
    A = torch.tensor([[[1.0, 0.0, 0.2], [0.0, 1.0, -0.1]]], dtype=torch.float64)
    q = apply_affine(A, p)
    low = torch.full((1, p.shape[1]), 0.1, dtype=torch.float64)  # nothing above τ = 0.3
    est, status = locate_affine(p, q, low, tau=0.3, tau_fallback=0.05)
    assert status.item() == AFFINE_LOWERED and torch.allclose(est, A, atol=1e-9)
    none = torch.zeros_like(low)
    est, status = locate_affine(p, q, none)
    assert status.item() == AFFINE_IDENTITY and torch.equal(est, torch.eye(2, 3, dtype=torch.float64)[None])
    collinear = low.clone()
    collinear[0, :8] = 0.9  # only the first row of points: degenerate
    est, status = locate_affine(p, q, collinear, tau=0.3, tau_fallback=0.5)
    assert status.item() == AFFINE_IDENTITY


def test_zero_residual_gives_exactly_the_affine_warp():
    torch.manual_seed(0)
    model = LorettaModel(preset("loretta-s")).eval()  # refiners start with a zero output layer: ΔW = 0
    ref, sen = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        out = model(ref, sen)
    A = out["affine"]
    for s, level in out["scales"].items():
        assert torch.count_nonzero(level["delta"]) == 0
        h, w = 64 // s, 96 // s
        expected = apply_affine(A, pixel_centers(h, w).expand(1, h, w, 2))
        assert torch.allclose(level["warp"], expected, atol=1e-6), s
    # and a hand-set affine goes through the composition unchanged
    A2 = torch.tensor([[[0.8, 0.1, 0.05], [-0.1, 0.9, 0.0]]])
    comp = model._compose(A2, torch.zeros(1, 2, 64, 96), torch.zeros(1, 1, 64, 96), (64, 96))
    assert torch.allclose(comp["warp"], apply_affine(A2, pixel_centers(64, 96)[None]), atol=1e-6)


@pytest.mark.parametrize("tau", [0.3, 0.6])
def test_selection_threshold_excludes_points(tau):
    p = _grid_points(8)
    A = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]], dtype=torch.float64)
    q = apply_affine(A, p)
    q[0, :10] += 0.5  # corrupted points
    m = torch.full((1, p.shape[1]), 0.9, dtype=torch.float64)
    m[0, :10] = (tau + 0.3) / 2 if tau > 0.3 else 0.29  # just under the threshold
    est, status = locate_affine(p, q, m, tau=tau)
    assert status.item() == AFFINE_OK and torch.allclose(est, A, atol=1e-9)


def test_robust_locator_ignores_wrong_matches_that_fool_the_weighted_fit():
    """60 % gross outliers with the same matchability as the inliers: plain weighting fails, consensus does not."""
    from geoloc.models.loretta.affine import consensus_weights, locate_affine_robust

    g = torch.Generator().manual_seed(1)
    A = torch.tensor([[[0.2, -0.9, 0.1], [0.95, 0.1, -0.05]]], dtype=torch.float64)
    p = _grid_points()
    q = apply_affine(A, p) + 0.003 * torch.randn(p.shape, generator=g, dtype=torch.float64)
    outliers = torch.rand(p.shape[1], generator=g) < 0.6
    q[0, outliers] = torch.rand((int(outliers.sum()), 2), generator=g, dtype=torch.float64) * 2 - 1
    m = torch.full(p.shape[:2], 0.8, dtype=torch.float64)
    plain, _ = locate_affine(p, q, m)
    est, status, score = locate_affine_robust(p, q, m, inlier=0.05)
    assert status.item() == AFFINE_OK and torch.allclose(est, A, atol=3e-3)
    assert (plain - A).abs().max() > 0.1
    w, s2 = consensus_weights(p, q, m, 0.05)
    assert w[0, ~outliers].min() > 0.5 and w[0, outliers].median() < 0.05
    # every reference token maps inside the sensed image: score = inlier mass / (N + N/8)
    n = p.shape[1]
    assert abs(score.item() - 0.8 * (~outliers).sum().item() / (n + n / 8)) < 0.02 and torch.equal(s2, score)
    # deterministic: the hypotheses come from a seeded generator, not the global RNG
    torch.manual_seed(123)
    again = locate_affine_robust(p, q, m, inlier=0.05)
    assert torch.equal(again[0], est)


def test_local_softargmax_keeps_the_strongest_mode():
    from geoloc.models.loretta.heads import local_softargmax

    hs, ws = 4, 6
    P = torch.zeros(1, 2, hs * ws + 1)
    P[0, 0, 1 * ws + 2] = 1.0  # one sharp match
    P[0, 1, 0] = 0.35  # two modes: corner token (0, 0) ...
    P[0, 1, 3 * ws + 5] = 0.25  # ... and the opposite corner
    P[0, 1, 1] = 0.15  # a neighbour of the strongest mode
    P[0, 1, -1] = 0.25  # no-match mass is ignored
    centres = pixel_centers(hs, ws).reshape(-1, 2)
    out = local_softargmax(P, (hs, ws))
    assert torch.allclose(out[0, 0], centres[1 * ws + 2])
    assert torch.allclose(out[0, 1], (0.35 * centres[0] + 0.15 * centres[1]) / 0.5)


def _zoomed_in_sensed(seed=0, scale=3.0, inlier_share=0.3):
    """Tokens of a reference of which a sensed image zoomed in ``scale``× shows a corner region: the tokens there
    match (``inlier_share`` of them correctly), every other token's coarse match is noise."""
    g = torch.Generator().manual_seed(seed)
    A = torch.tensor([[[scale * 0.94, -scale * 0.34, 1.2], [scale * 0.34, scale * 0.94, 1.6]]], dtype=torch.float64)
    p = _grid_points()
    q = apply_affine(A, p)
    inside = (q.abs() <= 1).all(-1)[0]
    right = inside & (torch.rand(p.shape[1], generator=g) < inlier_share)
    q[0, ~right] = torch.rand((int((~right).sum()), 2), generator=g, dtype=torch.float64) * 2 - 1
    m = torch.full(p.shape[:2], 0.5, dtype=torch.float64)
    return A, p, q, m, inside, right


def test_consensus_finds_a_sensed_image_that_covers_a_small_part_of_the_reference():
    """Scale 3: a ninth of the reference is matchable, and 30 % of that matches (3 % of all tokens). 128 plain
    draws rarely hit three inliers; 2048 draws, weighted towards the inliers as the mutual check does, do, and
    the footprint score stays well above what the same tokens score scattered at random."""
    from geoloc.models.loretta.affine import consensus_weights, locate_affine_robust

    A, p, q, m, inside, right = _zoomed_in_sensed()
    assert 0.08 < inside.double().mean() < 0.15 and right.double().mean() < 0.05
    mutual_like = torch.where(right, 1.0, 0.1).to(torch.float64)[None]  # a filter with one false pass in 3
    est, status, score = locate_affine_robust(p, q, m, inlier=3.0 / 32, sample_weight=mutual_like)
    assert status.item() == AFFINE_OK and torch.allclose(est, A, atol=1e-6)
    _, few = consensus_weights(p, q, m, 3.0 / 32, hypotheses=128)
    assert few.item() < 0.5 * score.item()
    shuffled = q[:, torch.randperm(q.shape[1], generator=torch.Generator().manual_seed(5))]
    _, chance = consensus_weights(p, shuffled, m, 3.0 / 32, sample_weight=mutual_like)
    assert score.item() > 3 * chance.item()


def test_a_mirror_image_or_a_collapsed_affine_is_no_hypothesis():
    from geoloc.models.loretta.affine import consensus_weights, plausible

    mirror = torch.tensor([[1.0, 0.0], [0.0, -1.0]], dtype=torch.float64)
    needle = torch.tensor([[5.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    tilted = torch.tensor([[1.0, 0.58], [0.0, 0.5]], dtype=torch.float64)  # shear 30°, then a 60° tilt
    tiny = torch.eye(2, dtype=torch.float64) * 0.05
    assert plausible(torch.stack([mirror, needle, tilted, tiny])).tolist() == [False, False, True, False]
    p = _grid_points()
    q = p * torch.tensor([1.0, -1.0], dtype=torch.float64)  # every token agrees on a mirror
    m = torch.full(p.shape[:2], 0.9, dtype=torch.float64)
    _, score = consensus_weights(p, q, m, 0.05)
    assert score.item() == 0.0


def test_mutual_weight_keeps_pairs_that_choose_each_other():
    from geoloc.models.loretta.model import mutual_weight

    logits = torch.tensor(
        [
            [
                [5.0, 1.0, 0.0, 9.0],  # ref 0 → sensed 0, and sensed 0's best is ref 0
                [4.0, 0.0, 2.0, 9.0],  # ref 1 → sensed 0, but sensed 0 prefers ref 0
                [0.0, 1.0, 3.0, -9.0],
            ]
        ]
    )  # ref 2 → sensed 2 (the no-match column is ignored)
    weight = mutual_weight(*logits[..., :-1].max(dim=-1), logits.amax(dim=1), 0.1)
    assert torch.allclose(weight, torch.tensor([[1.0, 0.1, 1.0]]))


def test_mutual_checks_agree_with_argmaxes_both_ways_ties_included():
    """The mutual checks compare values instead of taking column argmaxes: on random scores with flat areas (exact
    ties, as nodata gives) they mark exactly the tokens that a row and a column argmax pair up."""
    from geoloc.models.loretta.model import mutual_rate, mutual_weight

    g = torch.Generator().manual_seed(0)
    f_r, f_s = torch.rand(2, 8, 12, 10, generator=g), torch.rand(2, 8, 9, 11, generator=g)
    f_r[:, :, :4], f_s[:, :, 5:] = 1.0, 1.0  # flat areas: many identical descriptors
    a = torch.nn.functional.normalize(f_r.flatten(2), dim=1).transpose(1, 2)
    b = torch.nn.functional.normalize(f_s.flatten(2), dim=1)
    cos = a @ b
    best_s, best_r = cos.argmax(dim=2), cos.argmax(dim=1)
    expect = torch.gather(best_r, 1, best_s) == torch.arange(cos.shape[1])
    assert 0 < int(expect.sum()) < expect.numel()
    assert torch.equal(mutual_rate(f_r, f_s), expect.float().mean(dim=1))
    logits = torch.cat([cos, torch.full_like(cos[..., :1], 5.0)], dim=2)  # a no-match column above every match
    weight = mutual_weight(*logits[..., :-1].max(dim=-1), logits.amax(dim=1), 0.1)
    assert torch.equal(weight, torch.where(expect, 1.0, 0.1))


def test_triple_affines_solve_each_triple_and_flag_degenerate_ones():
    from geoloc.models.loretta.affine import _triple_affines

    g = torch.Generator().manual_seed(3)
    Xs = torch.ones(50, 3, 3, dtype=torch.float64)
    Xs[..., :2] = torch.rand(50, 3, 2, generator=g, dtype=torch.float64) * 2 - 1
    qs = torch.rand(50, 3, 2, generator=g, dtype=torch.float64) * 2 - 1
    Xs[0, 2] = Xs[0, 1]  # a token drawn twice
    Xs[1, 2, :2] = (Xs[1, 0, :2] + Xs[1, 1, :2]) / 2  # three tokens on a line
    sol, ok = _triple_affines(Xs, qs)
    assert ok.tolist() == [False, False] + [True] * 48
    assert torch.allclose(sol[2:], torch.linalg.solve(Xs[2:], qs[2:]), atol=1e-9)


def test_many_draws_find_an_affine_that_few_inliers_support_whatever_the_seed():
    """A sensed image zoomed in 2× on a reference corner, 8.5 % of the tokens right and no mutual filter: 1,024
    draws miss the affine for some seeds, 4,096 (screened on a third of the tokens) find it for every one."""
    from geoloc.models.loretta.affine import consensus_weights

    A, p, q, m, inside, right = _zoomed_in_sensed(seed=2, scale=2.0, inlier_share=0.5)
    assert 0.07 < right.double().mean() < 0.1

    def found(hypotheses, seed):
        w, _ = consensus_weights(p, q, m, 3.0 / 32, hypotheses, seed=seed)
        return torch.allclose(locate_affine(p, q, m * w)[0], A, atol=1e-3)

    assert all(found(4096, s) for s in range(10))
    assert not all(found(1024, s) for s in range(10))


def test_screening_keeps_the_hypothesis_that_scoring_all_of_them_on_every_token_keeps(monkeypatch):
    from geoloc.models.loretta import affine

    A, p, q, m, inside, right = _zoomed_in_sensed(seed=4, scale=2.0, inlier_share=0.5)
    screened = affine.consensus_weights(p, q, m, 3.0 / 32, 4096)
    monkeypatch.setattr(affine, "SCREEN_KEEP", 10**9)
    everything = affine.consensus_weights(p, q, m, 3.0 / 32, 4096)
    assert torch.equal(screened[1], everything[1]) and torch.equal(screened[0], everything[0])
    # polishing the best few keeps a score at least that of polishing the best alone
    monkeypatch.setattr(affine, "POLISHED", 1)
    assert screened[1].item() >= affine.consensus_weights(p, q, m, 3.0 / 32, 4096)[1].item()
