"""The calibrated acceptance rule: named inputs, a stated operating point, the base-rate correction, and the
p_correct model shipped with the package."""

import math

import numpy as np
import pytest

from geoloc.astronaut.protocol import load_protocol
from geoloc.errors import InputError
from geoloc.localization.acceptance import (
    CLASSIFIER_INPUTS,
    CalibratedRule,
    classifier_inputs,
    fit_rule,
    load_policy,
    never_accept,
)


def _draws(n_pos: int, n_neg: int, seed: int = 0):
    """Inliers of correct placements ~ lognormal around 60, of wrong ones around 8 (overlapping tails)."""
    rng = np.random.default_rng(seed)
    pos = np.exp(rng.normal(math.log(60), 0.8, n_pos))
    neg = np.exp(rng.normal(math.log(8), 0.5, n_neg))
    ev = [{"inliers": float(n), "matches": 3 * float(n), "inlier_ratio": 0.3} for n in np.r_[pos, neg]]
    return ev, [True] * n_pos + [False] * n_neg


def test_inputs_are_named_and_unknown_names_refused():
    ev = {"inliers": 20.0, "inlier_ratio": 0.5, "area_excess": 0.25, "look_tilt_gap_deg": None}
    assert classifier_inputs(ev, ("log_inliers", "area_excess", "look_tilt_gap_deg")) == [math.log1p(20.0), 0.25, None]
    assert set(CLASSIFIER_INPUTS) >= {"inlier_growth", "area_excess", "look_tilt_gap_deg"}
    with pytest.raises(InputError):
        classifier_inputs(ev, ("no_such_input",))


def test_a_stated_operating_point_is_kept_and_round_trips():
    ev, y = _draws(60, 300)
    rule = fit_rule(ev, y, features=("log_inliers",), threshold=0.99)
    assert rule.threshold == 0.99
    again = CalibratedRule.from_dict(rule.to_dict())
    assert again.features == ("log_inliers",)
    assert again.probability({"inliers": 40.0}) == pytest.approx(rule.probability({"inliers": 40.0}))
    assert rule.probability({"inliers": 200.0}) > 0.99 > rule.probability({"inliers": 8.0})


def test_base_rate_correction_matches_a_fit_on_the_real_mix():
    """Fitted on a sample with 5× extra negatives, then corrected to the base rate of the real mix, the rule gives
    about the probabilities of a rule fitted on the real mix itself."""
    ev_mix, y_mix = _draws(200, 200, seed=1)
    ev_cc, y_cc = _draws(200, 1000, seed=1)
    on_mix = fit_rule(ev_mix, y_mix, features=("log_inliers",), threshold=0.5)
    naive = fit_rule(ev_cc, y_cc, features=("log_inliers",), threshold=0.5)
    corrected = fit_rule(ev_cc, y_cc, features=("log_inliers",), threshold=0.5, base_rate=0.5)
    for n in (10.0, 15.0, 20.0):
        p_mix, p_naive, p_corr = (r.probability({"inliers": n}) for r in (on_mix, naive, corrected))
        assert p_naive < p_mix
        assert abs(p_corr - p_mix) < abs(p_naive - p_mix)
    with pytest.raises(InputError):
        fit_rule(ev_cc, y_cc, base_rate=1.0)


def test_calibration_runs_accept_nothing():
    rule = never_accept().rule("loretta")
    assert not rule.judge({"inliers": 1e6, "matches": 1e6, "inlier_ratio": 1.0, "pair_confidence": 0.99})[0]


def test_the_astronaut_preset_ships_its_p_correct_model():
    protocol = load_protocol("earthmatch-aims")
    policy = load_policy(protocol.acceptance.rules)
    for label in ("sift", "xfeat"):
        rule = policy.rule(label)
        assert isinstance(rule, CalibratedRule) and rule.threshold >= 0.99
        strong = {"inliers": 300.0, "inlier_ratio": 0.4, "spread": 0.5, "stability": 0.001, "structure": 0.3}
        weak = {"inliers": 6.0, "inlier_ratio": 0.02, "spread": 0.1, "stability": 0.5, "structure": 0.0}
        assert rule.probability(strong) > 0.99 > 0.5 > rule.probability(weak)
    # Aligners without a model keep the fixed rule.
    assert not isinstance(policy.rule("orb"), CalibratedRule)
