"""Candidate verification: the one hard physical bound, shared work for repeated tiles, and ``p_correct``."""

import dataclasses
import json
import shutil

import pytest
from shapely.geometry import box

from geoloc.astronaut.camera import photo_prior
from geoloc.astronaut.dataset import load_dataset
from geoloc.astronaut.layout import parse_candidate_name
from geoloc.astronaut.specs import PhotoMetadata
from geoloc.astronaut.verify import CANDIDATE_REASON_CODES, reach_check, verify_query
from geoloc.localization.acceptance import AcceptancePolicy, FixedRule, fit_rule
from geoloc.localization.record import Status
from geoloc.run.schemas import SPECS


def test_only_ground_beyond_the_horizon_is_out_of_reach():
    prior = photo_prior(1150.0, 0.0, (-89.7, 45.9))  # tilt not recorded
    near = box(-88.0, 42.9, -87.8, 43.1)  # 352 km from the nadir point, as ISS055-E-115078
    assert reach_check(prior, near) == ""
    mid = box(-75.1, 45.9, -74.9, 46.1)  # ~1,140 km: oblique, yet visible
    assert reach_check(prior, mid) == ""
    far = box(-50.1, 45.9, -49.9, 46.1)  # ~3,000 km: past the horizon of the highest orbit
    assert "beyond the horizon" in reach_check(prior, far)


@pytest.fixture
def one_query_with_a_repeated_tile(small_demo, tmp_path):
    """The first demo query, its correct candidate given again under another rotation hint (as retrievals do)."""
    src = sorted(p for p in small_demo.iterdir() if p.is_dir())[0]
    dst = tmp_path / "set" / src.name
    shutil.copytree(src, dst)
    first = sorted(dst.glob("pred_0__*"))[0]
    name = parse_candidate_name(first.name)
    twin = dataclasses.replace(name, rank=9, rotation_deg=(name.rotation_deg + 90) % 360)
    shutil.copy(first, dst / twin.filename())
    return load_dataset(tmp_path / "set").queries[0]


def test_a_repeated_tile_is_registered_once(one_query_with_a_repeated_tile, every_candidate_protocol, sift):
    out = verify_query(one_query_with_a_repeated_tile, sift, every_candidate_protocol)
    by_rank = {c["rank"]: c for c in out.candidates}
    first, twin = by_rank[0], by_rank[9]
    assert twin["note"] == "the same tile as candidate 0"
    assert twin["aligner_s"] == 0.0 and first["aligner_s"] > 0
    for k in ("status", "inliers", "inliers_per_iteration", "centre"):
        assert twin[k] == first[k]


def test_p_correct_is_recorded_per_candidate_and_for_the_localized_query(small_demo, small_protocol, sift):
    spec = load_dataset(small_demo).queries[0]
    # A calibrated rule fitted on made-up evidence where inliers decide: strong fits correct, weak ones not.
    ev = [{"inliers": n, "matches": 2 * n, "inlier_ratio": 0.5} for n in (5, 6, 8, 9, 60, 80, 120, 200)]
    rule = fit_rule(ev, [False] * 4 + [True] * 4, features=("log_inliers",), threshold=0.8)
    policy = AcceptancePolicy(FixedRule(), {"sift": rule}, "test")
    out = verify_query(spec, sift, small_protocol, policy)
    judged = [c for c in out.candidates if c.get("evidence") is not None]
    assert judged
    for c in judged:
        assert 0.0 <= c["p_correct"] <= 1.0
        assert c["p_correct"] == pytest.approx(rule.probability(c["evidence"]), abs=1e-4)
        assert (c["status"] == Status.LOCALIZED) == (c["p_correct"] >= 0.8)
    assert out.record["status"] == "localized"
    assert out.record["p_correct"] == max(c["p_correct"] for c in judged)


def test_a_photo_whose_candidates_are_all_out_of_reach_says_why_once_per_cause(small_demo, small_protocol):
    from geoloc.localization.cascade import AlignerChain

    spec = load_dataset(small_demo).queries[0]
    lon, lat = spec.center
    far = dataclasses.replace(
        spec, physical_priors=True, metadata=PhotoMetadata(400.0, 10.0, spec.metadata.cloud_pct, (lon + 60.0, lat))
    )
    chain = AlignerChain.from_spec("orb+sift", small_protocol.aligners, mode=small_protocol.cascade)
    out = verify_query(far, chain, small_protocol)
    reason = out.record["reason"]
    assert out.record["status"] == "not_localized"
    n = len(spec.candidates)
    for name in ("orb", "sift"):
        assert f"{name}: no candidate placed ({n}× out of the camera's reach: beyond the horizon)" in reason
    assert reason.count("no candidate placed") == 2 and "could be processed" not in reason


def test_the_candidate_schema_holds_the_status_vocabulary_and_its_reason_codes():
    schema = json.loads((SPECS / "astronaut-candidate-record.schema.json").read_text())
    assert schema["properties"]["reason_code"]["enum"] == [None, *CANDIDATE_REASON_CODES]
    rules = {
        r["if"]["properties"]["status"]["const"]: r["then"]["properties"]["reason_code"]["enum"]
        for r in schema["allOf"]
    }
    assert list(rules) == list(Status)
    for status, codes in rules.items():
        expected = [c for c, s in CANDIDATE_REASON_CODES.items() if s == status]
        assert codes == ([None] if status == Status.LOCALIZED else expected)


def test_every_candidate_record_has_the_reason_code_of_its_status(
    small_demo, small_protocol, every_candidate_protocol, sift
):
    spec = load_dataset(small_demo).queries[0]
    lon, lat = spec.center
    cases = [
        spec,
        dataclasses.replace(
            spec, physical_priors=True, metadata=PhotoMetadata(400.0, 10.0, spec.metadata.cloud_pct, (lon + 60.0, lat))
        ),
    ]
    seen = set()
    for s, protocol in [(c, p) for c in cases for p in (small_protocol, every_candidate_protocol)]:
        for c in verify_query(s, sift, protocol, AcceptancePolicy.from_settings(protocol.acceptance)).candidates:
            code = c["reason_code"]
            assert (code is None) == (c["status"] == Status.LOCALIZED), c
            assert code is None or CANDIDATE_REASON_CODES[code] == c["status"], c
            seen.add(code)
    assert {None, "out_of_reach", "no_homography", "placement_found"} <= seen
