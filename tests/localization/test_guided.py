"""Guided matching on real Sentinel-2 pairs with known warps: matches stay inside the windows a placement
predicts, agree with the truth, and a placement far from the truth confirms nothing."""

from __future__ import annotations

import numpy as np
import pytest

from geoloc.aligners.classical import SiftAligner
from geoloc.aligners.registry import get_aligner_class
from geoloc.config.match import MatchSettings
from geoloc.geometry.verify import estimate_homography, project_points
from geoloc.imaging import PreparedImage
from geoloc.localization import AlignerChain, localize
from geoloc.localization.guided import guided_match
from geoloc.synthetic import PairCase, corner_error, make_pair


def _pair(name="guided", **kw):
    return make_pair(PairCase(name, **kw), 384)


def _shifted(H, dx, dy):
    T = np.array([[1.0, 0, dx], [0, 1.0, dy], [0, 0, 1.0]])
    return T @ H


@pytest.mark.parametrize("aligner", ["sift", "orb"])
def test_guided_matches_lie_in_their_windows_and_agree_with_the_truth(aligner):
    pair = _pair(rotation_deg=20.0, scale=0.9)
    al = get_aligner_class(aligner)()
    fq, fr = al.extract(pair.query, pair.query_mask), al.extract(pair.reference)
    guess = _shifted(pair.H, 6.0, -5.0)  # a first placement 8 px off
    corr = guided_match(fq, fr, guess, radius=24.0, ratio=0.8)
    assert len(corr) > 50
    err_guess = np.linalg.norm(project_points(guess, corr.kpts_query) - corr.kpts_ref, axis=1)
    assert err_guess.max() <= 24.0 + 1e-4
    err_true = np.linalg.norm(project_points(pair.H, corr.kpts_query) - corr.kpts_ref, axis=1)
    assert np.mean(err_true < 3.0) > 0.8


def test_guided_matching_finds_more_true_matches_than_the_global_ratio_test():
    # Near-infrared query, red reference: descriptors differ, so the global ratio test among all keypoints
    # loses matches that the windows keep.
    pair = make_pair(PairCase("nir-red", rotation_deg=-35.0, scale=0.8, reference="s2-b04", query="s2-b08"), 384)
    al = SiftAligner()
    fq, fr = al.extract(pair.query, pair.query_mask), al.extract(pair.reference)

    def true_matches(corr):
        e = np.linalg.norm(project_points(pair.H, corr.kpts_query) - corr.kpts_ref, axis=1)
        return int((e < 3.0).sum())

    assert true_matches(guided_match(fq, fr, pair.H, 16.0)) > 1.2 * true_matches(al.match(fq, fr))


def test_a_wrong_placement_confirms_nothing():
    pair = _pair(rotation_deg=10.0)
    al = SiftAligner()
    fq, fr = al.extract(pair.query, pair.query_mask), al.extract(pair.reference)
    corr = guided_match(fq, fr, _shifted(pair.H, 90.0, 70.0), radius=24.0)
    model = estimate_homography(corr.kpts_query, corr.kpts_ref)
    assert model.n_inliers < 20


def test_empty_features_give_an_empty_result():
    al = SiftAligner()
    flat = np.full((128, 128), 90, np.uint8)
    f = al.extract(flat)
    assert len(guided_match(f, f, np.eye(3), 10.0)) == 0


def test_localize_then_register_cascade_in_the_core():
    """``orb>sift``: ORB places the query, SIFT confirms inside windows around the placement; the result is
    SIFT's, at least as accurate as the placement."""
    pair = _pair(rotation_deg=40.0, scale=0.8)
    chain = AlignerChain.from_spec("orb>sift")
    assert chain.name == "orb>sift" and [e.guided for e in chain.entries] == [False, True]
    placed = localize(
        chain.entries[0].aligner,
        PreparedImage(pair.query, pair.query_mask),
        pair.reference,
        settings=MatchSettings(min_inliers=4),
    )
    res = localize(
        AlignerChain.from_spec("orb>sift", mode="best"),
        PreparedImage(pair.query, pair.query_mask),
        pair.reference,
        settings=MatchSettings(min_inliers=4),
    )
    assert [a.aligner for a in res.attempts] == ["orb", "sift"]
    size = pair.query.shape[::-1]
    assert res.usable and corner_error(res.H, pair.H, size).max() < 1.0
    assert corner_error(res.H, pair.H, size).max() <= corner_error(placed.H, pair.H, size).max() + 0.2
