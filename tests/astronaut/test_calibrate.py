import json

import numpy as np
import pytest

from geoloc.astronaut.calibrate import calibrate_candidates, check_disjoint
from geoloc.astronaut.dataset import load_dataset
from geoloc.astronaut.pipeline import run_astronaut
from geoloc.errors import InputError
from geoloc.localization.acceptance import AcceptancePolicy, FixedRule, fit_logistic, fit_rule
from geoloc.localization.record import Status
from geoloc.run.loop import RunOptions


def test_logistic_fit_recovers_a_known_model():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 100, (4000, 2))
    p = 1 / (1 + np.exp(-(0.2 * x[:, 0] - 0.1 * x[:, 1] - 3)))
    y = rng.random(4000) < p
    w, b = fit_logistic(x, y, l2=0.0)
    np.testing.assert_allclose(w, [0.2, -0.1], rtol=0.15)
    assert b == pytest.approx(-3, rel=0.15)


def _ev(inliers, stability, area):
    return {
        "inliers": inliers,
        "matches": inliers * 1.2,
        "inlier_ratio": 0.8,
        "spread": 0.4,
        "pair_confidence": None,
        "stability": stability,
        "area_log_ratio": area,
        "anisotropy_excess": 0.1,
    }


def test_calibrated_rule_uses_more_than_inliers_and_rejects_every_wrong_calibration_candidate():
    rng = np.random.default_rng(1)
    # Correct candidates: few to many inliers, a stable footprint of the expected size. Wrong ones: some with as
    # many inliers, but a wandering footprint of the wrong size.
    right = [
        _ev(float(n), float(s), float(a))
        for n, s, a in zip(rng.integers(12, 200, 30), rng.uniform(1e-4, 3e-3, 30), rng.normal(0, 0.2, 30))
    ]
    wrong = [
        _ev(float(n), float(s), float(a))
        for n, s, a in zip(rng.integers(5, 60, 30), rng.uniform(0.05, 0.5, 30), rng.normal(0, 1.5, 30) + 2.0)
    ]
    rule = fit_rule(right + wrong, [True] * 30 + [False] * 30)
    op = rule.operating_point
    assert op["false_accepted"] == 0 and op["true_accepted"] + op["true_rejected"] == 30
    assert op["true_accepted"] >= 27  # the evidence separates what inliers alone cannot
    assert rule.judge(_ev(15.0, 5e-4, 0.05))[0]  # few inliers, stable and plausible: accepted
    assert not rule.judge(_ev(50.0, 0.3, 2.5))[0]  # many inliers, wandering, wrong size: rejected
    weights = dict(zip(rule.features, rule.weights))
    assert weights["log_stability"] < 0 and weights["abs_area_log_ratio"] < 0
    assert weights["pair_confidence"] == 0.0  # never measured (sparse aligner)
    with pytest.raises(InputError):
        fit_rule(right, [True] * 30)  # one class only


def test_calibrate_candidates_fits_each_aligner_and_falls_back_for_the_rest():
    rng = np.random.default_rng(2)
    cands = [
        {"aligner": "sift", "evidence": _ev(float(n), 1e-3, 0.0), "correct": True} for n in rng.integers(20, 90, 8)
    ]
    cands += [
        {"aligner": "sift", "evidence": _ev(float(n), 0.3, 2.0), "correct": False} for n in rng.integers(5, 30, 8)
    ]
    cands += [{"aligner": "orb", "evidence": _ev(40.0, 1e-3, 0.0), "correct": True}]  # one class: not calibrated
    cands += [{"aligner": "sift", "status": Status.NOT_LOCALIZED}]  # no footprint: not a calibration sample
    policy = calibrate_candidates(cands, FixedRule(min_inliers=30), "calibrated on x")
    assert set(policy.rules) == {"sift"} and policy.rule("orb") == FixedRule(min_inliers=30)
    assert policy.to_dict()["aligners"]["sift"]["operating_point"]["n_true"] == 8
    with pytest.raises(InputError, match="orb: 1 correct of 1"):
        calibrate_candidates(cands[-2:], FixedRule())


def test_calibration_never_sees_the_evaluated_split(small_demo, small_calibration_demo, small_protocol, sift, tmp_path):
    ev = load_dataset(small_demo)
    with pytest.raises(InputError, match="is the evaluated split"):
        check_disjoint(ev.root, ev.ids(), ev.root, ev.ids())
    with pytest.raises(InputError, match="share"):
        check_disjoint(tmp_path, {"demo-01", "x"}, ev.root, ev.ids())
    with pytest.raises(InputError):
        run_astronaut(
            small_demo,
            out_dir=tmp_path / "same",
            protocol=small_protocol,
            aligner=sift,
            calibrate_on=small_demo,
            options=RunOptions(limit=0),
        )

    res = run_astronaut(
        small_demo, out_dir=tmp_path / "run", protocol=small_protocol, aligner=sift, calibrate_on=small_calibration_demo
    )
    cal_log = [
        json.loads(line) for line in (tmp_path / "run" / "calibration" / "candidates.jsonl").read_text().splitlines()
    ]
    cal_ids = load_dataset(small_calibration_demo).ids()
    assert {c["query_id"] for c in cal_log} == cal_ids and not cal_ids & ev.ids()
    policy = res.extra["calibration"]
    assert any(c.get("evidence") for c in cal_log) and any(c["status"] == Status.NOT_LOCALIZED for c in cal_log)
    again = calibrate_candidates(cal_log, policy.default)
    assert again.rules["sift"] == policy.rules["sift"]  # fitted on the calibration split's candidates only
    assert res.summary["threshold_source"].startswith("calibrated on")
    assert res.summary["acceptance"]["aligners"]["sift"]["operating_point"]["false_accepted"] == 0
    cands = [json.loads(line) for line in (tmp_path / "run" / "candidates.jsonl").read_text().splitlines()]
    judged = [c for c in cands if c["status"] in (Status.LOCALIZED, Status.WEAK)]
    assert judged and all(0.0 <= c["score"] <= 1.0 for c in judged)  # calibrated probabilities
    assert all((c["status"] == Status.LOCALIZED) == (c["score"] >= policy.rules["sift"].threshold) for c in judged)


def test_acceptance_rules_from_a_calibration_file(small_demo, small_calibration_demo, small_protocol, sift, tmp_path):
    """``[acceptance] rules`` names a calibration.json: its rules judge the aligners it names, the fixed rule
    the others; a missing file is one clear error."""
    import json

    from geoloc.astronaut.pipeline import run_calibration
    from geoloc.localization.acceptance import load_policy

    fitted = run_calibration(load_dataset(small_calibration_demo), sift, small_protocol, tmp_path / "cal")
    path = tmp_path / "cal" / "calibration.json"
    assert json.loads(path.read_text())["aligners"]["sift"]["threshold"] == fitted.rules["sift"].threshold
    protocol = small_protocol.replace(acceptance=small_protocol.acceptance.replace(rules=str(path)))
    policy = AcceptancePolicy.from_settings(protocol.acceptance)
    assert policy.rule("sift") == fitted.rules["sift"]
    assert policy.rule("orb") == FixedRule(
        min_inliers=30.0, min_pair_confidence=protocol.acceptance.min_pair_confidence
    )
    res = run_astronaut(small_demo, out_dir=tmp_path / "run", protocol=protocol, aligner=sift)
    judged = [c for c in res.related() if c["status"] in (Status.LOCALIZED, Status.WEAK)]
    assert judged and all(0.0 <= c["score"] <= 1.0 for c in judged)  # calibrated probabilities
    with pytest.raises(InputError, match="acceptance rules not found"):
        load_policy(str(tmp_path / "nowhere.json"))
