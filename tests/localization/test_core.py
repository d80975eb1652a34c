"""The localization core on generated pairs of real Sentinel-2 crops with known answers: cascades, rotation
search, scale normalization, and the homography speaking of the original query pixels."""

from __future__ import annotations

import numpy as np
import pytest

from geoloc.aligners.base import Aligner
from geoloc.aligners.classical import OrbAligner, SiftAligner
from geoloc.aligners.learned import XFeatAligner
from geoloc.aligners.registry import available
from geoloc.config.match import MatchSettings
from geoloc.errors import InputError
from geoloc.geometry.verify import project_points
from geoloc.imaging import PreparedImage
from geoloc.localization import AlignerChain, localize
from geoloc.localization.acceptance import AcceptancePolicy, FixedRule
from geoloc.localization.cascade import ChainEntry
from geoloc.localization.core import Expectation, placement_pose
from geoloc.localization.record import Status
from geoloc.localization.rotation import search_angles
from geoloc.synthetic import PairCase, corner_error, make_pair

AUTO = MatchSettings(rotation_search="auto", coarse_size=192)
FULL_SIZE = MatchSettings(coarse_size=0)  # every angle matched at full size
COARSE_128 = MatchSettings(coarse_size=128)


def _pair(rotation_deg=0.0, scale=1.0, size=384):
    return make_pair(PairCase(f"r{rotation_deg:g}-s{scale:g}", rotation_deg=rotation_deg, scale=scale), size)


def _query(pair) -> PreparedImage:
    """The pair's query with its valid mask (the turned crop's corners are not ground)."""
    return PreparedImage(pair.query, pair.query_mask)


class Counting(Aligner):
    """ORB behind a counter (not a DetectorAligner, so every use goes through ``align``)."""

    name = "counting-orb"
    rotation_period_deg = 0.0

    def __init__(self):
        super().__init__()
        self.inner = OrbAligner()
        self.calls = 0

    def _align(self, query, reference, query_mask, reference_mask):
        self.calls += 1
        return self.inner.align(query, reference, query_mask=query_mask, reference_mask=reference_mask)


class Broken(Aligner):
    name = "broken"

    def _align(self, query, reference, query_mask, reference_mask):
        raise InputError("these pixels are not for me")


def test_cascade_accepts_with_the_second_when_the_first_cannot_match():
    pair = _pair(135.0)
    chain = AlignerChain.from_spec("sift+orb", {"sift": {"upright": True}})  # upright: no rotation
    loc = localize(chain, _query(pair), pair.reference)
    assert loc.status == Status.LOCALIZED and loc.aligner == "orb"
    assert [a.aligner for a in loc.attempts] == ["sift", "orb"]
    assert loc.attempts[0].status != Status.LOCALIZED and loc.attempts[1].status == Status.LOCALIZED
    assert corner_error(loc.H, pair.H, pair.query_size).max() < 3.0


def test_cascade_stops_at_the_first_aligner_that_accepts():
    pair = _pair(20.0)
    second = Counting()
    chain = AlignerChain([ChainEntry("sift", SiftAligner()), ChainEntry(second.name, second)])
    loc = localize(chain, _query(pair), pair.reference)
    assert loc.status == Status.LOCALIZED and loc.aligner == "sift"
    assert second.calls == 0 and len(loc.attempts) == 1
    best = localize(AlignerChain(chain.entries, mode="best"), _query(pair), pair.reference)
    assert second.calls == 1 and len(best.attempts) == 2 and best.status == Status.LOCALIZED
    assert best.score == max(a.score for a in best.attempts)


def test_a_failing_or_unavailable_aligner_is_one_reason_and_the_cascade_goes_on():
    pair = _pair(20.0)
    chain = AlignerChain(
        [
            ChainEntry("missing", None, "weights not found"),
            ChainEntry("broken", Broken()),
            ChainEntry("sift", SiftAligner()),
        ]
    )
    loc = localize(chain, _query(pair), pair.reference)
    assert loc.status == Status.LOCALIZED and loc.aligner == "sift"
    assert [(a.aligner, a.status) for a in loc.attempts] == [
        ("missing", Status.SKIPPED),
        ("broken", Status.ERROR),
        ("sift", Status.LOCALIZED),
    ]
    assert "not for me" in loc.attempts[1].reason and loc.attempts[0].reason == "weights not found"


class Posing(Counting):
    """ORB behind a counter that, like loretta, searches its pose itself and can be given one (recorded)."""

    name = "posing-orb"
    known = None

    def at_known_pose(self, rotation_deg=0.0, reference_over_query=None):
        self.given = (rotation_deg, reference_over_query)
        return self


def test_an_aligner_that_searches_its_pose_starts_at_the_previous_placement_or_is_skipped_without_one():
    pair = _pair(200.0, 0.6)
    sift, posing = SiftAligner(), Posing()
    chain = AlignerChain([ChainEntry("sift", sift), ChainEntry(posing.name, posing)])
    never = AcceptancePolicy(FixedRule(min_inliers=10**9))  # sift places the query but is not accepted
    loc = localize(chain, _query(pair), pair.reference, policy=never)
    assert [(a.aligner, a.status) for a in loc.attempts] == [
        ("sift", Status.WEAK),
        ("posing-orb@sift", Status.WEAK),
        ("posing-orb", Status.WEAK),
    ]
    # the query shows the reference's ground turned by 200° and shrunk to 0.6: the reference spans 0.6 of its ground
    assert placement_pose(pair.H, pair.query_size, pair.query_size) == pytest.approx((200.0, 0.6))
    assert posing.given == pytest.approx((200.0, 0.6), rel=0.01)
    assert posing.calls == 2
    # accepted at that pose: the search does not run
    posing.calls = 0
    rules = AcceptancePolicy(FixedRule(min_inliers=10), {"sift": FixedRule(min_inliers=10**9)})
    loc = localize(chain, _query(pair), pair.reference, policy=rules)
    assert [a.aligner for a in loc.attempts] == ["sift", "posing-orb@sift"] and posing.calls == 1
    assert loc.status == Status.LOCALIZED and loc.aligner == "posing-orb"
    # nothing placed before it: skipped, with the reason; the setting off: no such attempt
    broken = AlignerChain([ChainEntry("broken", Broken()), ChainEntry(posing.name, posing)])
    loc = localize(broken, _query(pair), pair.reference, policy=rules)
    assert [(a.aligner, a.status) for a in loc.attempts][1:] == [
        ("posing-orb@broken", Status.SKIPPED),
        ("posing-orb", Status.LOCALIZED),
    ]
    assert loc.attempts[1].reason == "broken placed nothing to start from"
    off = localize(chain, _query(pair), pair.reference, settings=MatchSettings(placement_pose=False), policy=never)
    assert [a.aligner for a in off.attempts] == ["sift", "posing-orb"]


def test_loretta_after_sift_runs_at_the_pose_of_sifts_placement():
    """The real loretta on a real crop turned by 200° and scaled by 0.6: at sift's pose it is accepted, with no
    search, and its homography is within a pixel of the truth."""
    if not available("loretta"):
        pytest.skip(available("loretta").reason)
    pair = _pair(200.0, 0.6, size=512)
    chain = AlignerChain.from_spec("sift+loretta")
    rules = AcceptancePolicy(
        FixedRule(min_inliers=10, min_pair_confidence=0.05), {"sift": FixedRule(min_inliers=10**9)}
    )
    loc = localize(chain, _query(pair), pair.reference, policy=rules)
    assert [(a.aligner, a.status) for a in loc.attempts] == [("sift", Status.WEAK), ("loretta@sift", Status.LOCALIZED)]
    assert loc.aligner == "loretta" and corner_error(loc.H, pair.H, pair.query_size).max() < 1.0


def test_rotation_search_recovers_135_degrees_with_an_aligner_that_is_not_rotation_invariant():
    pair = _pair(135.0)
    upright = SiftAligner({"upright": True})
    assert upright.rotation_period_deg == 360.0
    hint_only = localize(upright, _query(pair), pair.reference)
    assert hint_only.status != Status.LOCALIZED  # without the search the upright descriptors cannot match
    loc = localize(upright, _query(pair), pair.reference, settings=AUTO)
    assert loc.status == Status.LOCALIZED, loc.reason
    assert loc.rotation_deg == pytest.approx(225.0)  # turning the query back by 135°
    assert corner_error(loc.H, pair.H, pair.query_size).max() < 3.0
    assert len(loc.inliers_by_rotation) == 8  # the whole circle at 45°


def test_search_angles_follow_the_hint_and_the_aligners_period():
    upright = SiftAligner({"upright": True})
    assert search_angles(upright, "auto", 90.0, 45.0)[:3] == [90.0, 135.0, 45.0]
    assert len(search_angles(upright, "auto", 0.0, 30.0)) == 12
    assert search_angles(SiftAligner(), "auto", 270.0) == [270.0]  # rotation invariant: the hint only


def test_each_rotation_mode_turns_the_query_as_documented():
    sift = SiftAligner()
    assert search_angles(sift, "none", 90.0) == [0.0]
    assert search_angles(sift, "hint", 90.0) == [90.0]
    assert search_angles(sift, "quarter", 90.0) == [90.0, 180.0, 270.0, 0.0]  # the hint first, then on from it
    assert search_angles(sift, "0,180", 90.0) == [90.0, 270.0]  # turns from the hint
    assert search_angles(sift, " 180, 0 ", -90.0) == [90.0, 270.0]


def test_scale_normalization_recovers_a_3x_scale_gap_with_xfeat():
    if not available("xfeat"):
        pytest.skip(f"xfeat unavailable: {available('xfeat').reason}")
    pair = _pair(10.0, scale=3.0, size=480)  # the query shows a third of the reference's width at 3× resolution
    xfeat = XFeatAligner()
    loc = localize(xfeat, _query(pair), pair.reference, expected=Expectation(side_px=480 / 3))
    assert loc.scale == pytest.approx(1 / 3)
    assert loc.status == Status.LOCALIZED, loc.reason
    assert corner_error(loc.H, pair.H, pair.query_size).max() < 3.0


def test_the_homography_after_normalization_maps_the_original_query_pixels():
    pair = _pair(-100.0, scale=2.0)
    loc = localize(
        SiftAligner({"upright": True}),
        _query(pair),
        pair.reference,
        settings=AUTO,
        expected=Expectation(side_px=384 / 2),
    )
    assert loc.status == Status.LOCALIZED and loc.scale == pytest.approx(0.5) and loc.rotation_deg != 0.0
    ys, xs = np.nonzero(pair.query_mask)
    pts = np.column_stack([xs, ys])[:: max(1, len(xs) // 500)].astype(float)
    err = np.linalg.norm(project_points(loc.H, pts) - project_points(pair.H, pts), axis=1)
    assert err.max() < 2.0
    # The inliers are original-query / reference pairs of that homography.
    np.testing.assert_allclose(project_points(loc.H, loc.inliers_query), loc.inliers_ref, atol=3.5)


def test_rotation_search_stops_at_a_strong_sparse_fit():
    """Angles come nearest the hint first: a fit with ``stop_inliers`` inliers ends the search there."""
    from geoloc.localization.views import QueryViews, Reference, ViewSearch, best_view

    pair = _pair(0.0)
    upright = SiftAligner({"upright": True})
    views, ref = QueryViews(pair.query, pair.query_mask), Reference(pair.reference)
    angles = [0.0, 45.0, 90.0, 135.0]
    full, tried_all = best_view(upright, views, ref, ViewSearch(angles), settings=FULL_SIZE)
    stopped, tried = best_view(upright, views, ref, ViewSearch(angles, stop_inliers=30), settings=FULL_SIZE)
    assert list(tried_all) == angles and list(tried) == [0.0]
    assert stopped.angle_deg == full.angle_deg == 0.0 and stopped.model.n_inliers >= 30
    # A bar no fit reaches searches every angle.
    never = ViewSearch(angles, stop_inliers=10**6)
    assert list(best_view(upright, views, ref, never, settings=FULL_SIZE)[1]) == angles


def test_a_weak_best_coarse_angle_gets_the_next_ranked_angles_checked_at_full_resolution(monkeypatch):
    """The coarse ranking of weak fits is near noise: 90° ranks first on the coarse crop (9 inliers against 8) but
    keeps 4 at full size, where 0° has 60. Rechecking the next-ranked angle finds it; a strong first fit stops."""
    from geoloc.geometry.verify import GeometricModel
    from geoloc.localization import views

    coarse_inliers = {0.0: 8, 90.0: 9, 180.0: 3, 270.0: 2}
    full_inliers = {0.0: 60, 90.0: 4, 180.0: 2, 270.0: 1}
    full_calls = []

    def fake_match_view(aligner, query, reference, angle_deg=0.0, scale=1.0, **kw):
        full = max(reference.size) == 512
        n = (full_inliers if full else coarse_inliers)[angle_deg]
        if full:
            full_calls.append(angle_deg)
        model = GeometricModel(np.eye(3), "homography", np.arange(80) < n, np.zeros(80))
        return views.ViewMatch(angle_deg, scale, np.zeros((80, 2)), np.zeros((80, 2)), model, None, 0.01)

    monkeypatch.setattr(views, "match_view", fake_match_view)
    image = np.zeros((512, 512), np.uint8)
    q, ref = views.QueryViews(image), views.Reference(image)
    sift = SiftAligner()
    quarter = views.ViewSearch([0, 90, 180, 270])
    plain, _ = views.best_view(sift, q, ref, quarter, settings=COARSE_128)
    assert plain.angle_deg == 90.0 and full_calls == [90.0]  # without rechecks: the coarse winner only
    full_calls.clear()
    rechecked = views.ViewSearch(quarter.angles, recheck_below=12)
    m, tried = views.best_view(sift, q, ref, rechecked, settings=COARSE_128)
    assert m.angle_deg == 0.0 and m.model.n_inliers == 60 and full_calls == [90.0, 0.0]
    assert tried == coarse_inliers
    full_calls.clear()
    full_inliers[90.0] = 40  # a first full fit above the bar: nothing more is matched
    m, _ = views.best_view(sift, q, ref, rechecked, settings=COARSE_128)
    assert m.angle_deg == 90.0 and full_calls == [90.0]


def test_reference_features_given_by_the_caller_replace_the_extraction():
    """``reference_features`` gives sift its features of the reference (here those of the reference itself, from
    another extraction): the same localization without extracting them again; a provider that has none (None)
    leaves the extraction to the aligner."""
    pair = make_pair(PairCase("turned", rotation_deg=30, scale=0.9))
    sift = SiftAligner()
    given = sift.extract(pair.reference)
    asked = []

    def provider(aligner):
        asked.append(aligner)
        return given

    calls = []
    extract = sift.extract
    sift.extract = lambda image, mask=None: calls.append(image.shape) or extract(image, mask)
    loc = localize(sift, pair.query, pair.reference, reference_features=provider)
    assert asked == [sift] and calls == [pair.query.shape]  # the query's view only
    assert loc.status == Status.LOCALIZED and corner_error(loc.H, pair.H, pair.query_size).max() < 1.0
    calls.clear()
    localize(sift, pair.query, pair.reference, reference_features=lambda aligner: None)
    assert sorted(calls) == sorted([pair.query.shape, pair.reference.shape])
