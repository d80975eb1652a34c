import json
import math

import numpy as np
import pytest

from geoloc.astronaut.calibrate import calibrate, check_disjoint, fit_logistic
from geoloc.astronaut.dataset import load_dataset
from geoloc.astronaut.pipeline import run_astronaut
from geoloc.errors import InputError


def test_logistic_fit_recovers_a_known_model():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 100, 4000)
    p = 1 / (1 + np.exp(-(0.2 * x - 8)))
    y = rng.random(4000) < p
    w, b = fit_logistic(x, y, l2=0.0)
    assert w == pytest.approx(0.2, rel=0.15) and b == pytest.approx(-8, rel=0.15)


def test_threshold_separates_wrong_from_correct_inlier_counts():
    wrong = [0, 4, 4, 5, 7, 9, 12, 6, 0, 4]
    right = [60, 120, 90, 300, 45, 80]
    cal = calibrate(wrong + right, [False] * len(wrong) + [True] * len(right))
    assert max(wrong) < cal.threshold
    p = 1 / (1 + math.exp(-(cal.weight * cal.threshold + cal.bias)))
    assert p == pytest.approx(0.999)
    with pytest.raises(InputError):
        calibrate([1, 2, 3], [True, True, True])  # one class only


def test_calibration_never_sees_the_evaluated_split(small_demo, small_calibration_demo, small_protocol, sift,
                                                    tmp_path):
    ev = load_dataset(small_demo)
    with pytest.raises(InputError, match="is the evaluated split"):
        check_disjoint(ev.root, ev.ids(), ev.root, ev.ids())
    with pytest.raises(InputError, match="share"):
        check_disjoint(tmp_path, {"demo-01", "x"}, ev.root, ev.ids())
    with pytest.raises(InputError):
        run_astronaut(small_demo, out_dir=tmp_path / "same", protocol=small_protocol, aligner=sift,
                      calibrate_on=small_demo, limit=0)

    res = run_astronaut(small_demo, out_dir=tmp_path / "run", protocol=small_protocol, aligner=sift,
                        calibrate_on=small_calibration_demo, limit=0)
    cal_log = [json.loads(l) for l in (tmp_path / "run" / "calibration" / "candidates.jsonl").read_text().splitlines()]
    cal_ids = load_dataset(small_calibration_demo).ids()
    assert {c["query_id"] for c in cal_log} == cal_ids and not cal_ids & ev.ids()
    scored = [c for c in cal_log if c["status"] != "error"]
    again = calibrate([c["inliers"] for c in scored], [bool(c.get("correct")) for c in scored])
    assert res.extra["calibration"].threshold == pytest.approx(again.threshold)
    assert res.summary["threshold"] == pytest.approx(again.threshold)
    assert res.summary["threshold_source"].startswith("calibrated on")
