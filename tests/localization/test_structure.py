"""Structure agreement on real Sentinel-2 and Landsat-8 crops warped by known homographies: high for the true
warp (also with inverted contrast, across bands and at 3× scale), about 0 for shifted or unrelated ground, None
without overlap."""

from __future__ import annotations

import numpy as np
import pytest

from geoloc.localization.structure import structure_agreement
from geoloc.synthetic import PairCase, make_pair


def _shift(dx: float, dy: float = 0.0) -> np.ndarray:
    return np.array([[1.0, 0, dx], [0, 1.0, dy], [0, 0, 1.0]])


@pytest.fixture(scope="module")
def rotated():
    return make_pair(PairCase("rot30", rotation_deg=30.0), 384)


def test_the_true_warp_agrees_and_a_shifted_one_does_not(rotated):
    p = rotated
    true = structure_agreement(p.query, p.query_mask, p.reference, p.reference_mask, p.H)
    assert true > 0.9
    off = structure_agreement(p.query, p.query_mask, p.reference, p.reference_mask, _shift(40.0, 25.0) @ p.H)
    assert off < 0.3
    near = structure_agreement(p.query, p.query_mask, p.reference, p.reference_mask, _shift(2.0) @ p.H)
    assert off < near < true  # a small misalignment costs a little, a large one everything


def test_unrelated_ground_does_not_agree_and_inverted_contrast_does():
    p = make_pair(PairCase("id"), 384)
    other = make_pair(PairCase("id"), 384, rank=3).reference
    assert structure_agreement(p.query, p.query_mask, other, None, p.H) < 0.25
    inverted = structure_agreement(255 - p.query, p.query_mask, p.reference, None, p.H)
    assert inverted == pytest.approx(structure_agreement(p.query, p.query_mask, p.reference, None, p.H), abs=1e-3)
    assert inverted > 0.9


def test_another_band_and_a_three_times_finer_photo_still_agree():
    # Landsat-8 red (30 m, resampled) against its panchromatic band (15 m): another band and resolution.
    across = make_pair(PairCase("pan", rotation_deg=10.0, reference="l8-b8", query="l8-b4"), 384)
    assert structure_agreement(across.query, across.query_mask, across.reference, None, across.H) > 0.6
    fine = make_pair(PairCase("zoom", scale=3.0), 384)  # the query covers a third of the ground at 3× the detail
    assert fine.H[0, 0] == pytest.approx(1 / 3, rel=0.05)
    assert structure_agreement(fine.query, fine.query_mask, fine.reference, None, fine.H) > 0.8


def test_no_overlap_or_a_degenerate_warp_is_not_measured(rotated):
    p = rotated
    assert structure_agreement(p.query, p.query_mask, p.reference, None, _shift(5000.0) @ p.H) is None
    assert structure_agreement(p.query, p.query_mask, p.reference, None, np.diag([1e-6, 1e-6, 1.0])) is None


def test_the_fixed_rule_asks_dense_aligners_for_structure_and_leaves_sparse_ones_to_their_inliers():
    from geoloc.localization.acceptance import FixedRule

    rule = FixedRule(min_inliers=30, min_pair_confidence=0.1, min_structure=0.5)
    dense = {"inliers": 5000.0, "matches": 5000.0, "inlier_ratio": 1.0, "pair_confidence": 0.3}
    assert rule.judge({**dense, "structure": 0.7})[:2] == (True, "")
    assert rule.judge({**dense, "structure": 0.1})[:2] == (False, "structure agreement 0.100 < 0.5")
    assert rule.judge({**dense, "structure": None})[:2] == (False, "structure agreement not measured < 0.5")
    assert FixedRule(min_inliers=30, min_pair_confidence=0.1).judge({**dense, "structure": 0.1})[0]  # 0: off
    sparse = {"inliers": 40.0, "matches": 60.0, "inlier_ratio": 0.66, "pair_confidence": None, "structure": 0.1}
    assert rule.judge(sparse)[:2] == (True, "")
