"""What a registration is given: the view search (angles, scale, guide, stops), what the caller expects of the
placement and the frame its result speaks of, each reaching the code that uses it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geoloc.aligners.classical import SiftAligner
from geoloc.config.match import MatchSettings
from geoloc.errors import InputError
from geoloc.geometry.verify import GeometricModel
from geoloc.imaging import PreparedImage
from geoloc.localization import localize, views
from geoloc.localization.core import CropFrame, Expectation, register
from geoloc.localization.views import Guide, QueryViews, Reference, ViewSearch
from geoloc.synthetic import PairCase, make_pair


@pytest.fixture(scope="module")
def pair():
    return make_pair(PairCase("register", rotation_deg=15.0, scale=0.9), 384)


def test_a_view_search_keeps_its_angles_in_the_circle_once_and_refuses_what_cannot_be_searched():
    assert ViewSearch([0, 360, -90, 270.0, 45]).angles == (0.0, 270.0, 45.0)
    with pytest.raises(InputError, match="at least one angle"):
        ViewSearch([])
    with pytest.raises(InputError, match="scale must be > 0"):
        ViewSearch([0.0], scale=0.0)
    with pytest.raises(InputError, match="≥ 0"):
        ViewSearch([0.0], stop_inliers=-1)


def test_a_guide_fixes_the_angle_of_the_search(monkeypatch):
    calls = []

    def fake_match_view(aligner, query, reference, angle_deg=0.0, scale=1.0, **kw):
        calls.append((angle_deg, kw.get("guide")))
        model = GeometricModel(np.eye(3), "homography", np.ones(40, bool), np.zeros(40))
        return views.ViewMatch(angle_deg, scale, np.zeros((40, 2)), np.zeros((40, 2)), model, None, 0.01)

    monkeypatch.setattr(views, "match_view", fake_match_view)
    image = np.zeros((64, 64), np.uint8)
    guide = Guide(np.eye(3), 8.0)
    m, tried = views.best_view(SiftAligner(), QueryViews(image), Reference(image), ViewSearch([90, 0], guide=guide))
    assert calls == [(90.0, guide)] and tried == {90.0: 40} and m.angle_deg == 90.0


def test_an_expectation_refuses_a_negative_footprint():
    assert Expectation() == Expectation(0.0, None, None, None)
    with pytest.raises(InputError, match="cannot be negative"):
        Expectation(side_px=-1.0)
    with pytest.raises(InputError, match="cannot be negative"):
        Expectation(area_px=-1.0)


def test_the_expected_area_and_tilt_reach_the_evidence(pair):
    sift = SiftAligner()
    q, ref = QueryViews(pair.query, pair.query_mask), Reference(pair.reference)
    plain = register(sift, q, ref, MatchSettings(), ViewSearch([0.0]))
    tilted = register(sift, q, ref, MatchSettings(), ViewSearch([0.0]), expected=Expectation(tilt_deg=60.0))
    small, large = (
        register(sift, q, ref, MatchSettings(), ViewSearch([0.0]), expected=Expectation(area_px=a)).evidence
        for a in (10_000.0, 20_000.0)
    )
    assert plain.evidence["area_log_ratio"] is None
    assert small["area_log_ratio"] - large["area_log_ratio"] == pytest.approx(math.log(2))
    # a 60° tilt predicts a stretch of 1/cos 60° = 2: the excess is that much lower
    assert plain.evidence["anisotropy_excess"] - tilted.evidence["anisotropy_excess"] == pytest.approx(math.log(2))


def test_a_crop_frame_expresses_the_result_in_the_larger_image(pair):
    sift = SiftAligner()
    q, ref = QueryViews(pair.query, pair.query_mask), Reference(pair.reference)
    plain = register(sift, q, ref, MatchSettings(), ViewSearch([0.0]))
    W = np.array([[1.0, 0.0, 100.0], [0.0, 1.0, 50.0], [0.0, 0.0, 1.0]])  # the crop at (100, 50) of its image
    framed = register(sift, q, ref, MatchSettings(), ViewSearch([0.0]), frame=CropFrame(W, 4 * 384 * 384))
    np.testing.assert_allclose(framed.H, W @ plain.H, atol=1e-9)
    np.testing.assert_allclose(framed.inliers_ref, plain.inliers_ref + [100.0, 50.0], atol=1e-9)
    np.testing.assert_array_equal(framed.inliers_query, plain.inliers_query)
    # the area gate bounds the footprint by the frame's area: a tiny one rules the same fit out
    tiny = register(sift, q, ref, MatchSettings(), ViewSearch([0.0]), frame=CropFrame(W, 100.0))
    assert tiny.status == "not_localized" and tiny.H is not None


def test_localize_searches_from_the_expected_rotation(pair):
    upright = SiftAligner({"upright": True})
    quarter = MatchSettings(rotation_search="quarter", coarse_size=0)
    query = PreparedImage(pair.query, pair.query_mask)
    loc = localize(upright, query, pair.reference, settings=quarter, expected=Expectation(rotation_deg=90.0))
    assert list(loc.inliers_by_rotation) == ["90", "180", "270", "0"]
