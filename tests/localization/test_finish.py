"""The one finish step: georeferencing, the pipeline's evidence on the footprint, the impossible-placement check
and the acceptance, on results with known answers."""

import numpy as np
import pytest
from affine import Affine

from geoloc.georef.transform import Georeference
from geoloc.localization.acceptance import FixedRule, fit_rule
from geoloc.localization.core import Localization, finish, judge
from geoloc.localization.record import Status

GEOREF = Georeference(Affine(10.0, 0.0, 500000.0, 0.0, -10.0, 5000000.0), "EPSG:32633")  # 10 m pixels


def _placed(inliers: int = 40, H=None) -> Localization:
    ev = {"inliers": inliers, "matches": 2 * inliers, "inlier_ratio": 0.5}
    H = np.diag([0.5, 0.5, 1.0]) if H is None else H
    return Localization(Status.WEAK, "", judged=False, H=H, query_size=(200, 100), evidence=ev, n_inliers=inliers)


def test_a_placement_is_georeferenced_then_judged():
    loc = finish(_placed(), FixedRule(min_inliers=30), georef=GEOREF)
    assert loc.status == Status.LOCALIZED and loc.judged and loc.reason == ""
    assert loc.georef == GEOREF
    # the query's 200×100 px at half scale: 100×50 reference pixels of 10 m, 1000 m × 500 m
    assert loc.footprint.area_m2 == pytest.approx(500_000, rel=1e-3)
    assert loc.to_record()["reason_code"] is None
    weak = finish(_placed(12), FixedRule(min_inliers=30), georef=GEOREF)
    assert weak.status == Status.WEAK and weak.reason_code == "below_threshold" and "12 inliers" in weak.reason


def test_the_pipeline_s_evidence_joins_and_an_impossible_placement_is_never_accepted():
    rule = fit_rule(
        [{"inliers": n, "matches": 2 * n, "inlier_ratio": 0.5} for n in (5, 6, 8, 9, 60, 80, 120, 200)],
        [False] * 4 + [True] * 4,
        features=("log_inliers",),
        threshold=0.8,
    )
    seen = []

    def evidence(fp, ev):
        seen.append(fp.area_m2)
        return {**ev, "extra": 1.0}

    loc = finish(_placed(150), rule, georef=GEOREF, evidence=evidence, impossible=lambda fp: "")
    assert loc.status == Status.LOCALIZED and loc.evidence["extra"] == 1.0 and 0.8 <= loc.p_correct <= 1.0
    assert seen == [pytest.approx(500_000, rel=1e-3)]  # 1000 m × 500 m
    far = finish(_placed(150), rule, georef=GEOREF, impossible=lambda fp: "beyond the horizon")
    assert far.status == Status.WEAK and far.reason_code == "beyond_horizon" and far.p_correct == 0.0
    assert far.reason == "physically impossible: beyond the horizon"
    again = judge(far, rule)  # judged anew (new evidence, nothing impossible): accepted
    assert again.status == Status.LOCALIZED and again.reason_code is None


def test_a_footprint_that_cannot_be_made_is_not_localized_and_an_unusable_fit_is_left_alone():
    behind = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -0.02, 1.0]])  # the horizon crosses the photo
    loc = finish(_placed(H=behind), FixedRule(min_inliers=30), georef=GEOREF)
    assert (
        loc.status == Status.NOT_LOCALIZED and loc.reason_code == "no_footprint" and loc.reason.startswith("footprint")
    )
    with pytest.raises(ValueError, match="vocabulary"):
        loc.to_record()  # no_footprint is a candidate's code, not an item's
    failed = Localization(Status.NOT_LOCALIZED, "only 3 inliers")
    assert finish(failed, FixedRule(), georef=GEOREF) is failed and failed.footprint is None
