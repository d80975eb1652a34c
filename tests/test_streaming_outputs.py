"""The pipelines' outputs are streamed from the run logs: the same files as from the records held in a list."""

import json
from collections import Counter

import numpy as np
import pyogrio
import pytest
from pyogrio.raw import read
from shapely.geometry import MultiPolygon, box

import geoloc.export.gpkg as gpkg
import geoloc.georef.geojson as gj
from geoloc.astronaut.outputs import FootprintFeatures, write_outputs
from geoloc.localization.record import Status
from geoloc.run.loop import Job, Output, run_job
from geoloc.uav.metrics import summarize as uav_summarize
from geoloc.uav.outputs import features as uav_features
from geoloc.uav.outputs import write_outputs as uav_write_outputs


def _boxes(rng, n):
    """Boxes all over the globe, some crossing the antimeridian (west > east), two touching."""
    out = []
    for _ in range(n):
        w, s = float(rng.uniform(-180, 180)), float(rng.uniform(-80, 70))
        e = w + float(rng.uniform(0, 30))
        out.append([w, s, e if e <= 180 else e - 360, s + 5.0])
    return out + [[10.0, 0.0, 20.0, 1.0], [20.0, 0.0, 30.0, 1.0]]


def _geometry(b):
    """A box, split in two at the antimeridian when it crosses it."""
    w, s, e, n = b
    return box(w, s, e, n) if w <= e else MultiPolygon([box(w, s, 180.0, n), box(-180.0, s, e, n)])


def test_bbox_union_in_batches_equals_one_batch(monkeypatch):
    boxes = _boxes(np.random.default_rng(0), 500)
    whole = gj.BBoxUnion()
    for b in boxes:
        whole.add(b)
    expected = whole.result()
    monkeypatch.setattr(gj.BBoxUnion, "_BATCH", 3)
    batched = gj.BBoxUnion()
    for b in boxes:
        batched.add(b)
    assert batched.result() == expected
    # Known answer: two boxes either side of the antimeridian give one box across it.
    assert gj._union_bbox([[170.0, 0.0, 180.0, 1.0], [-180.0, -2.0, -170.0, 0.5]]) == [170.0, -2.0, -170.0, 1.0]
    assert gj.BBoxUnion().result() is None


def test_streamed_geojson_is_the_bytes_of_the_whole_collection(tmp_path, monkeypatch):
    monkeypatch.setattr(gj.BBoxUnion, "_BATCH", 4)
    rng = np.random.default_rng(1)
    feats = [gj.feature(_geometry(b), {"i": i, "name": f"é{i}"}) for i, b in enumerate(_boxes(rng, 40))]
    assert any(f["bbox"][0] > f["bbox"][2] for f in feats)
    feats.append({"type": "Feature", "geometry": None, "properties": {"no": "bbox"}})
    path = gj.write_geojson(tmp_path / "f.geojson", iter(feats))
    assert path.read_bytes() == json.dumps(gj.feature_collection(feats), ensure_ascii=False).encode("utf-8")
    empty = gj.write_geojson(tmp_path / "e.geojson", [])
    assert json.loads(empty.read_text()) == {"type": "FeatureCollection", "features": []}
    assert not list(tmp_path.glob(".*"))  # no temporaries left


def _layers(path):
    out = {}
    for name, _ in pyogrio.list_layers(path):
        info = pyogrio.read_info(path, layer=name)
        meta, _, geoms, values = read(path, layer=name)
        out[name] = (
            list(info["fields"]),
            list(info["dtypes"]),
            info["geometry_type"],
            list(geoms),
            [[None if v is None or (isinstance(v, float) and np.isnan(v)) else v for v in col] for col in values],
        )
    return out


def test_geopackage_in_chunks_equals_one_write(tmp_path, monkeypatch):
    feats = []
    for i in range(23):
        # "n": ints in the first features, a float later (→ float64 everywhere); "t": missing first, text later
        props = {
            "kind": "footprint" if i % 3 else "centre",
            "n": i if i < 15 else i + 0.5,
            "t": None if i < 10 else f"x{i}",
            "flag": i % 2 == 0,
        }
        geom = box(i, 0, i + 1, 1) if i % 3 else box(i, 0, i + 1, 1).centroid
        feats.append(gj.feature(geom, props))
    one = gpkg.write_geopackage(tmp_path / "one.gpkg", feats, {"aligner": "sift"})
    monkeypatch.setattr(gpkg, "CHUNK", 2)
    chunked = gpkg.write_geopackage(tmp_path / "chunked.gpkg", iter(feats), {"aligner": "sift"})
    a, b = _layers(one), _layers(chunked)
    assert a == b and sorted(a) == ["centres", "footprints"]
    fields, dtypes, gtype, _, values = b["footprints"]
    assert dict(zip(fields, dtypes)) == {"n": "float64", "t": "object", "flag": "bool"} and gtype == "MultiPolygon"
    expected_n = [float(i if i < 15 else i + 0.5) for i in range(23) if i % 3]
    assert values[fields.index("n")] == expected_n
    assert pyogrio.read_info(chunked, layer="centres")["features"] == 8


def _query(i: int) -> Output:
    """A generated query record with its candidates: every few queries errs, misses or has no ground truth."""
    lon, lat = -170.0 + (i % 340), -60.0 + (i % 120)
    status = "error" if i % 7 == 0 else "not_localized" if i % 5 == 0 else "localized"
    r = {
        "query_id": f"q{i:05d}",
        "mrf": f"M{i}",
        "status": status,
        "reason": f"bad input {i % 2}" if status == "error" else "",
        "aligner": "sift" if i % 2 else "orb",
        "rank": 0,
        "inliers": 10 + i,
        "inlier_ratio": 0.5,
        "iterations": 2,
        "localizable": i % 4 != 0,
        "success": None if i % 9 == 0 else i % 3 != 0,
        "tags": ["all", "focal<=200" if i % 2 else "focal>800", "tilt<40"],
        "seconds": 1.0 + i / 7,
        "aligner_s": 0.5 + i / 11,
    }
    if i % 9:
        r["truth"] = [lon + 0.01, lat + 0.01]
    if status == "localized":
        r.update(
            centre=[lon, lat],
            area_m2=4.0e6,
            iou=(i % 10) / 10,
            centre_error_m=i * 333.0,
            uncertainty_m=30.0 + i,
            uncertainty_ellipse={"semi_major_m": 40.0 + i, "semi_minor_m": 20.0, "azimuth_deg": float(i % 180)},
            footprint={
                "type": "Polygon",
                "coordinates": [
                    [
                        [lon - 0.05, lat - 0.05],
                        [lon + 0.05, lat - 0.05],
                        [lon + 0.05, lat + 0.05],
                        [lon - 0.05, lat + 0.05],
                        [lon - 0.05, lat - 0.05],
                    ]
                ],
            },
        )
    cands = [
        {
            "query_id": r["query_id"],
            "rank": k,
            "status": (Status.LOCALIZED, Status.NOT_LOCALIZED, Status.WEAK)[(i + k) % 3],
            "reason": f"iteration {k}: too few inliers" if (i + k) % 3 == 1 else "",
            "iterations": 1 + (i + k) % 4,
        }
        for k in range(3)
    ]
    return Output(r, (cands,))


def _run(tmp_path, n, task, finish, logs, key):
    job = Job(items=range(n), key=str, task=task, failed=lambda i, err: None, finish=finish)
    return run_job(job, out_dir=tmp_path, logs=logs, key_field=key, settings={"n": n})


def _astronaut_task(aligner, i):
    return _query(i)


def test_astronaut_outputs_streamed_from_the_logs(tmp_path):
    n = 60
    summary, records = _run(
        tmp_path,
        n,
        _astronaut_task,
        lambda recs: write_outputs(tmp_path, recs, {"run": 1}),
        ("queries.jsonl", "candidates.jsonl"),
        "query_id",
    )
    outs = [_query(i) for i in range(n)]
    recs, cands = [o.record for o in outs], [c for o in outs for c in o.related[0]]
    feats = list(FootprintFeatures(lambda: json.loads(json.dumps(recs))))
    assert (tmp_path / "footprints.geojson").read_bytes() == json.dumps(
        gj.feature_collection(feats), ensure_ascii=False
    ).encode("utf-8")
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    # known answers, computed here over the list
    assert summary["queries"] == n and summary["candidates"] == 3 * n
    assert summary["query_status"] == dict(Counter(r["status"] for r in recs))
    assert summary["query_errors"] == dict(Counter(r["reason"] for r in recs if r["status"] == "error"))
    assert summary["localized_by_aligner"] == dict(Counter(r["aligner"] for r in recs if r["status"] == "localized"))
    iou = [r["iou"] for r in recs if "iou" in r]
    assert summary["iou"] == {"n": len(iou), "mean": np.mean(iou), "median": np.median(iou), "max": max(iou)}
    assert summary["seconds_per_query"] == np.mean([r["seconds"] for r in recs])
    it = [c["iterations"] for c in cands if c["status"] in (Status.LOCALIZED, Status.WEAK)]
    assert summary["iterations_per_matched_candidate"]["median"] == np.median(it)
    focal = [r for r in recs if r["success"] is not None and "focal>800" in r["tags"]]
    row = next(s for s in summary["subsets"] if s["tag"] == "focal>800")
    assert row["all"]["n"] == len(focal) and row["all"]["success"] == sum(r["success"] for r in focal)
    assert row["localizable"]["n"] == sum(r["localizable"] for r in focal)
    layers = {name for name, _ in pyogrio.list_layers(tmp_path / "footprints.gpkg")}
    assert layers == {"footprints", "uncertainty", "truth_centres"}
    assert pyogrio.read_info(tmp_path / "footprints.gpkg", layer="footprints")["features"] == len(iou)


def _frame(i: int) -> dict:
    """A generated frame record: two regions, two flights, repeated and missing ids (trajectory ties)."""
    region, flight = ("A", "B")[i % 2], ("f1", "f2")[(i // 2) % 2]
    status = ("localized", "weak", "not_localized", "skipped")[(i // 3) % 4]
    fid = None if i % 11 == 0 else (i * 7) % 5  # few distinct ids: many ties, broken by key
    r = {
        "key": f"{region}/{flight}/k{(i * 13) % 29:02d}-{i}",
        "region": region,
        "flight": flight,
        "id": fid,
        "aligner": "sift",
        "decided_by": "orb" if i % 3 else None,
        "status": status,
        "matches": 100 + i,
        "inlier_ratio": (i % 10) / 10,
        "seconds": 0.25 + i / 100,
    }
    if status != "skipped":
        r["gps"] = [24.0 + i * 1e-3, 60.0 + i * 5e-4]
        r["gps_error_m"] = float(i % 17)
    if i % 5:
        r["truth"] = [24.0 + i * 1e-3, 60.0]
        if status in ("localized", "weak"):
            r["centre_error_m"] = float((i * 37) % 400)
    if status in ("localized", "weak"):
        c = [24.0 + i * 1e-3, 60.0 + i * 5e-4]
        r.update(
            centre=c,
            uncertainty_m=12.0,
            uncertainty_ellipse={"semi_major_m": 15.0, "semi_minor_m": 9.0, "azimuth_deg": 30.0},
            footprint={
                "type": "Polygon",
                "coordinates": [
                    [
                        [c[0] - 1e-3, c[1] - 1e-3],
                        [c[0] + 1e-3, c[1] - 1e-3],
                        [c[0] + 1e-3, c[1] + 1e-3],
                        [c[0] - 1e-3, c[1] + 1e-3],
                        [c[0] - 1e-3, c[1] - 1e-3],
                    ]
                ],
            },
        )
    return r


def _uav_task(aligner, i):
    return Output(_frame(i))


def _uav_finish(tmp_path):
    def finish(recs):
        uav_write_outputs(tmp_path / "uav.geojson", tmp_path / "uav.gpkg", recs, {"run": 1})
        return uav_summarize(recs.records())

    return finish


def test_uav_outputs_streamed_from_the_logs(tmp_path):
    n = 90
    summary, _ = _run(tmp_path, n, _uav_task, _uav_finish(tmp_path), ("frames.jsonl",), "key")
    recs = [_frame(i) for i in range(n)]
    feats = uav_features(recs)
    assert (tmp_path / "uav.geojson").read_bytes() == json.dumps(
        gj.feature_collection(feats), ensure_ascii=False
    ).encode("utf-8")
    # trajectories: GPS positions ordered by (no id, id, key), whatever the order the frames came in
    trajectories = [f for f in feats if f["properties"]["kind"] == "trajectory"]
    assert [(f["properties"]["region"], f["properties"]["flight"]) for f in trajectories] == [
        ("A", "f1"),
        ("A", "f2"),
        ("B", "f1"),
        ("B", "f2"),
    ]
    for f in trajectories:
        rs = sorted(
            (
                r
                for r in recs
                if "gps" in r and (r["region"], r["flight"]) == (f["properties"]["region"], f["properties"]["flight"])
            ),
            key=lambda r: (r["id"] is None, r["id"] or 0, r["key"]),
        )
        assert f["geometry"]["coordinates"] == [[round(x, 7) for x in r["gps"]] for r in rs]
        assert f["properties"]["frames"] == len(rs)
    # per-region and overall numbers against the list
    assert sorted(summary) == ["A", "B", "all"]
    for name, rs in (("A", [r for r in recs if r["region"] == "A"]), ("all", recs)):
        s = summary[name]
        errors = [r["centre_error_m"] for r in rs if "truth" in r and "centre_error_m" in r]
        assert s["centre_error"]["median_m"] == np.median(errors) and s["centre_error"]["mean_m"] == np.mean(errors)
        truth = [r for r in rs if "truth" in r]
        assert s["accuracy_pct"]["100"] == pytest.approx(
            100 * sum(r.get("centre_error_m", 1e9) <= 100 for r in truth) / len(truth)
        )
        attempted = [r for r in rs if r["status"] != "skipped"]
        assert s["median_correspondences"] == np.median([r["matches"] for r in attempted])
        assert s["fps"] == len(attempted) / sum(r["seconds"] for r in attempted)
        assert s["valid_by_aligner"] == dict(
            Counter(r["decided_by"] or r["aligner"] for r in rs if r["status"] == "localized")
        )
