import json
from pathlib import Path

import jsonschema
import pytest

from geoloc.uav.metrics import Summary, summarize
from geoloc.uav.outputs import features, write_run_geojson

SPECS = Path(__file__).resolve().parents[2] / "data_specs"


def _rec(
    key, status, region="R", err=None, gps_err=None, corr=0, ratio=0.0, truth=True, flight="", fid=None, seconds=0.5
):
    code = {
        "localized": None,
        "weak": "below_threshold",
        "not_localized": "no_homography",
        "skipped": "no_gps",
        "error": "corrupt_frame",
    }.get(status, status)
    r = {
        "key": key,
        "region": region,
        "id": fid,
        "flight": flight,
        "image": f"/x/{key}.jpg",
        "aligner": "sift",
        "status": status,
        "reason_code": code,
        "reason": "" if status == "localized" else "why",
        "valid": status == "localized",
        "matches": corr,
        "inlier_ratio": ratio,
        "seconds": seconds,
        "gps": [10.0 + (fid or 0) * 1e-3, 50.0],
        "gps_error_m": gps_err,
        "centre_error_m": err,
    }
    if truth:
        r["truth"] = [10.0005, 50.0005]
    if status in ("localized", "weak"):
        r["centre"] = [10.0004, 50.0004]
        ring = [[10.0, 50.0], [10.001, 50.0], [10.001, 50.001], [10.0, 50.001], [10.0, 50.0]]
        r["footprint"] = {"type": "Polygon", "coordinates": [ring]}
    return r


def _one_group(records) -> dict:
    summary = Summary()
    for r in records:
        summary.add(r)
    return summary.group(None)


def test_a_group_summary_on_hand_built_records():
    recs = [
        _rec("a", "localized", err=50.0, gps_err=150.0, corr=1500, ratio=0.9, fid=1),
        _rec("b", "localized", err=150.0, gps_err=250.0, corr=1200, ratio=0.85, fid=2),
        _rec("c", "weak", err=250.0, gps_err=350.0, corr=400, ratio=0.95, fid=3),
        _rec("d", "not_localized", err=None, gps_err=90.0, corr=20, ratio=0.3, fid=4),
        _rec("e", "skipped", truth=False, seconds=0.0),
        _rec("f", "error", gps_err=120.0, seconds=0.0),
    ]
    s = _one_group(recs)
    assert s["frames"] == 6 and s["attempted"] == 4 and s["valid"] == 2 and s["placed"] == 3
    assert s["valid_rate"] == pytest.approx(50.0) and s["valid_rate_all"] == pytest.approx(100 * 2 / 6)
    assert s["status"] == {"error": 1, "localized": 2, "not_localized": 1, "skipped": 1, "weak": 1}
    # accuracy over the 5 frames with an annotated centre; a frame without a prediction is a miss
    assert s["with_truth"] == 5
    assert s["accuracy_pct"] == {"100": pytest.approx(20.0), "200": pytest.approx(40.0), "300": pytest.approx(60.0)}
    assert s["gps_accuracy_pct"] == {"100": pytest.approx(20.0), "200": pytest.approx(60.0), "300": pytest.approx(80.0)}
    assert s["centre_error"]["median_m"] == pytest.approx(150.0)
    assert s["centre_error"]["rmse_m"] == pytest.approx(((50**2 + 150**2 + 250**2) / 3) ** 0.5)
    assert s["centre_error_valid"]["n"] == 2 and s["centre_error_valid"]["mean_m"] == pytest.approx(100.0)
    assert s["median_correspondences"] == pytest.approx(800.0)
    assert s["fps"] == pytest.approx(2.0)
    both = summarize(recs + [_rec("z", "localized", region="Q", err=1.0)])
    assert set(both) == {"Q", "R", "all"} and both["all"]["frames"] == 7


def test_empty_summary_has_no_rates():
    s = _one_group([])
    assert s["valid_rate"] is None and s["accuracy_pct"]["100"] is None and s["fps"] is None


def test_geojson_from_hand_built_records(tmp_path):
    recs = [
        _rec("a", "localized", err=5.0, fid=1, flight="f1"),
        _rec("b", "weak", err=7.0, fid=2, flight="f1"),
        _rec("c", "not_localized", fid=3, flight="f1"),
        _rec("d", "skipped", truth=False, fid=4, flight="f2"),
    ]
    recs[3]["gps"] = None
    feats = features(recs)
    kinds = [f["properties"]["kind"] for f in feats]
    assert kinds.count("footprint") == 2 and kinds.count("centre") == 2 and kinds.count("truth") == 3
    (traj,) = [f for f in feats if f["properties"]["kind"] == "trajectory"]
    assert traj["geometry"]["type"] == "LineString" and len(traj["geometry"]["coordinates"]) == 3
    fp = next(f for f in feats if f["properties"]["kind"] == "footprint")
    assert fp["geometry"]["type"] == "Polygon"
    for k in ("id", "region", "tile", "aligner", "matches", "inlier_ratio", "valid", "centre_error_m"):
        assert k in fp["properties"]
    assert fp["properties"]["valid"] is True and fp["properties"]["centre_error_m"] == 5.0
    path = write_run_geojson(tmp_path / "uav.geojson", recs)
    fc = json.loads(path.read_text())
    assert fc["type"] == "FeatureCollection" and len(fc["features"]) == len(feats)
    assert fc["bbox"][0] <= 10.0 and fc["bbox"][2] >= 10.001


def test_schemas_accept_shipped_table_and_reject_bad_records(validate_spec):
    from importlib.resources import files

    tiles_schema = json.loads((SPECS / "uav-tiles.schema.json").read_text())
    table = json.loads((files("geoloc") / "data" / "uavloc_m3_tiles.json").read_text())
    jsonschema.validate(table, tiles_schema)
    validate_spec(_rec("a", "localized", err=5.0, fid=1), "uav-frame")
    for bad in (
        {"status": "great"},
        {"status": "valid"},
        {"reason_code": "no-gps"},  # the old spellings
        {"status": "weak", "reason_code": "no_gps"},
        {"reason_code": None, "status": "skipped"},
    ):
        with pytest.raises(jsonschema.ValidationError):
            validate_spec({**_rec("a", "localized"), **bad}, "uav-frame")
