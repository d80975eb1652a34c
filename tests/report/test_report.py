"""The report's content and page without a browser: what it carries from the run, that it is self-contained,
the bench chart, the command."""

from __future__ import annotations

import base64
import io
import json
import re
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import shapely

from geoloc.localization.record import Status
from geoloc.report.chart import HEIGHT, LEFT, TOP, pck_svg
from geoloc.report.collect import Limits, collect
from geoloc.report.page import REPORT_FILE, leaflet_version, render, write_report
from geoloc.run.log import iter_records

SPECS = Path(__file__).resolve().parents[2] / "data_specs"


def _embedded(html: str) -> dict:
    return json.loads(
        re.search(r'<script type="application/json" id="geoloc-data">(.*?)</script>', html, re.S).group(1)
    )


def test_uav_content_carries_every_geojson_feature_and_exported_photo(uav_export_run):
    out, opened = uav_export_run
    content = collect(out, references=[t.raster for r in opened.regions for t in r.tiles.tiles])
    geo = json.loads((out / "uav.geojson").read_text())["features"]
    records = list(iter_records(out / "frames.jsonl"))
    assert content["geojson_features"] == len(geo)
    carried = Counter()
    for layer in content["features"]:
        assert len(layer["items"]) == len(layer["coords"])
        if layer["geojson"]:
            carried[layer["kind"]] += len(layer["items"])
    assert carried == Counter(f["properties"]["kind"] for f in geo)
    assert content["items"]["id"] == [r["key"] for r in records]
    assert content["items"]["status"] == [r["status"] for r in records]
    tracks = [layer for layer in content["features"] if layer["kind"] == "localized_track"]
    assert len(tracks) == 1 and len(tracks[0]["items"]) == 1
    assert len(tracks[0]["coords"][0]) == 2 * sum(bool(r.get("centre")) for r in records)  # x, y per centre
    assert len(content["photos"]) == sum(bool((r.get("export") or {}).get("geotiff")) for r in records)
    assert len(content["references"]) == 1 and content["references"][0]["url"].startswith("data:image/")
    assert content["tables"][0]["columns"] == ["metric", "TestFlight"]
    assert ["aligner", "sift"] in content["settings"]


def test_astronaut_content_has_candidates_centres_and_the_subset_table(astronaut_export_run):
    out = astronaut_export_run
    content = collect(out)
    summary = json.loads((out / "summary.json").read_text())
    candidates = list(iter_records(out / "candidates.jsonl"))
    kinds = Counter()
    for layer in content["features"]:
        kinds[layer["kind"]] += len(layer["items"])
    assert kinds["candidate_accepted"] == sum(c["status"] == Status.LOCALIZED for c in candidates)
    assert kinds["candidate_accepted"] + kinds["candidate_rejected"] == len(candidates)
    assert kinds["centre"] == summary["localized"]
    subsets = content["tables"][0]
    assert subsets["title"] == "Success rate by AIMS subset" and len(subsets["rows"]) == len(summary["subsets"])
    assert len(content["references"]) == len(candidates)  # every candidate surround as a basemap quicklook


def test_large_runs_are_thinned_and_say_so(uav_export_run):
    out, _ = uav_export_run
    content = collect(out, references=[], limits=Limits(max_photos=2, small_photos_above=1))
    assert len(content["photos"]) == 2
    assert any("2 of 4 exported photos" in n for n in content["notes"])
    assert any("at 128 px" in n for n in content["notes"])


def test_the_page_is_self_contained(uav_export_run):
    out, _ = uav_export_run
    html = write_report(out, references=[]).read_text()
    assert f"Leaflet {leaflet_version()}" in html and leaflet_version() == "1.9.4"
    # Nothing that loads: no remote src, no remote CSS url(), no <link>, no @import (links to click are fine).
    assert not re.search(r"""src\s*=\s*["']?https?:|url\(\s*["']?https?:|<link\b|@import""", html, re.I)
    assert _embedded(html)["tiles"] is None
    with_tiles = render(collect(out, references=[]), tiles="https://tiles.example/{z}/{x}/{y}.png")
    assert _embedded(with_tiles)["tiles"] == "https://tiles.example/{z}/{x}/{y}.png"


def _decoded(flat: list[int]) -> np.ndarray:
    return np.cumsum(np.array(flat, float).reshape(-1, 2), axis=0) * 1e-6


def test_embedded_content_follows_its_schema_and_decodes_to_the_records(uav_export_run, astronaut_export_run):
    schema = json.loads((SPECS / "report-content.schema.json").read_text())
    out, opened = uav_export_run
    uav = _embedded(write_report(out, [t.raster for r in opened.regions for t in r.tiles.tiles]).read_text())
    astronaut = _embedded(render(collect(astronaut_export_run)))
    for content in (uav, astronaut):
        jsonschema.validate(content, schema)
        assert len({len(column) for column in content["items"].values()}) == 1
    records = list(iter_records(out / "frames.jsonl"))
    footprints = next(layer for layer in uav["features"] if layer["kind"] == "footprint")
    for i, coords in zip(footprints["items"], footprints["coords"]):
        ring = _decoded(coords[0])
        assert np.abs(ring - np.array(records[i]["footprint"]["coordinates"][0])).max() < 1e-6  # 1e-6°, no drift
        x, y = ring[:, 0], ring[:, 1]
        assert (x * np.roll(y, -1) - np.roll(x, -1) * y).sum() > 0  # counter-clockwise, as every polygon
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**uav, "features": [{**footprints, "type": "Circle"}]}, schema)


def test_pck_chart_draws_each_curve_at_its_values():
    pck = {
        "thresholds": [0, 5, 10],
        "methods": {
            "sift": {"curve": [0.0, 50.0, 100.0], "auc": 48.2},
            "orb": {"curve": [0.0, 20.0, 40.0], "auc": None},
        },
    }
    svg = pck_svg(pck)
    curves = dict(re.findall(r'data-method="(\w+)" points="([^"]+)"', svg))
    pts = [tuple(map(float, p.split(","))) for p in curves["sift"].split()]
    assert pts[0] == (LEFT, HEIGHT - 48) and pts[2][1] == TOP  # PCK 0 on the axis, 100 at the top
    assert pts[1][1] == pytest.approx((TOP + HEIGHT - 48) / 2)
    assert "sift (48.2)" in svg and "orb (–)" in svg


def test_report_command(uav_export_run, run_cli, tmp_path):
    out, _ = uav_export_run
    res = run_cli(["report", out, "--format", "json"])
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["report"] == str(out / REPORT_FILE) and doc["bytes"] == (out / REPORT_FILE).stat().st_size
    res = run_cli(["report", tmp_path])
    assert res.exit_code == 1 and "not a geoloc run folder" in res.stderr and "hint:" in res.stderr


def test_every_localized_photo_is_draped_along_its_footprint_without_exports(uav_export_run, tmp_path):
    """The drape comes from the photo's own file and its footprint: the same with or without --export; a weak
    placement is not draped."""
    import shutil

    from PIL import Image

    out, _ = uav_export_run
    bare = tmp_path / "run"
    shutil.copytree(out, bare, ignore=shutil.ignore_patterns("exports"))
    records = [{k: v for k, v in r.items() if k != "export"} for r in iter_records(bare / "frames.jsonl")]
    (bare / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    content = collect(bare, references=[])
    assert content["photos"] == []  # no COG to show
    localized = [i for i, r in enumerate(records) if r.get("footprint") and r["status"] == "localized"]
    assert localized and [d["i"] for d in content["drapes"]] == localized
    for d in content["drapes"]:
        ring = np.array(records[d["i"]]["footprint"]["coordinates"][0])
        (south, west), (north, east) = d["bounds"]
        assert west == pytest.approx(ring[:, 0].min(), abs=1e-7) and north == pytest.approx(ring[:, 1].max(), abs=1e-7)
        img = Image.open(io.BytesIO(base64.b64decode(d["url"].split(",", 1)[1])))
        assert img.mode == "RGBA" and max(img.size) <= 512
        alpha = np.asarray(img)[..., 3]
        assert alpha[0, 0] == 0 and alpha[alpha.shape[0] // 2, alpha.shape[1] // 2] == 255  # a rotated photo
    shutil.rmtree(bare / "matches")  # a run that kept no evidence: the records' homographies on their tiles
    again = collect(bare, references=[])
    assert [d["i"] for d in again["drapes"]] == [d["i"] for d in content["drapes"]] and again["matches"] == []
    for d, e in zip(content["drapes"], again["drapes"]):
        assert np.allclose(d["bounds"], e["bounds"], atol=1e-7)


def test_smoothed_track_and_p_correct_reach_the_page(uav_export_run, tmp_path):
    out, _ = uav_export_run
    content = collect(out, references=[])
    records = list(iter_records(out / "frames.jsonl"))
    assert content["items"]["placed_by"] == [r["smoothed"]["placed_by"] for r in records]
    (track,) = [layer for layer in content["features"] if layer["kind"] == "smoothed_track"]
    assert len(track["coords"][0]) == 2 * len(records)
    assert "risk_coverage" not in content and content["items"]["p_correct"] == [None] * len(records)


def test_risk_coverage_sorts_by_p_correct(astronaut_export_run, tmp_path):
    """Records with p_correct: accepting by decreasing p_correct, the error rate among the accepted."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(astronaut_export_run, run)
    lines = (run / "queries.jsonl").read_text().splitlines()
    recs = [json.loads(line) for line in lines]
    for r, (p, ok) in zip(recs, [(0.9, True), (0.2, False), (0.6, False)]):
        r.update(p_correct=p, success=ok)
    (run / "queries.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    content = collect(run)
    assert content["risk_coverage"] == {"coverage": [1 / 3, 2 / 3, 1.0], "risk": [0.0, 0.5, 2 / 3], "n": 3}
    assert content["items"]["p_correct"] == [0.9, 0.2, 0.6]
    html = render(content)
    assert 'class="risk-curve"' in html


@pytest.mark.parametrize("pipeline", ["uav", "astronaut"])
def test_match_views_of_the_shown_items_from_their_kept_inliers(pipeline, uav_export_run, astronaut_export_run):
    """Each placed item kept a sample of its inliers at run time, their reference points on its footprint; the
    report draws a small JPEG per shown item from it."""
    from PIL import Image

    from geoloc.export.matches import MAX_PAIRS, read_inliers

    out = uav_export_run[0] if pipeline == "uav" else astronaut_export_run
    log, key = ("frames.jsonl", "key") if pipeline == "uav" else ("queries.jsonl", "query_id")
    records = list(iter_records(out / log))
    content = collect(out, references=[] if pipeline == "uav" else None)
    placed = [i for i, r in enumerate(records) if r.get("footprint")]
    assert placed and sorted(m["i"] for m in content["matches"]) == placed
    for m in content["matches"]:
        r = records[m["i"]]
        doc = read_inliers(out, r[key])
        assert doc["inliers"] == m["inliers"] == r["inliers"] and len(doc["query_px"]) == min(MAX_PAIRS, r["inliers"])
        footprint = shapely.geometry.shape(r["footprint"]).buffer(1e-5)
        assert all(footprint.covers(shapely.Point(p)) for p in doc["reference_lonlat"])
        path = out / m["href"]
        assert "match" in path.name and path.stat().st_size <= 200_000
        with Image.open(path) as img:
            assert img.format == "JPEG" and img.width <= 1024


@pytest.mark.parametrize("pipeline", ["uav", "astronaut"])
def test_a_drape_shows_the_photo_where_its_cog_does(pipeline, uav_export_run, astronaut_export_run):
    """Off-centre points of the exported COG (the placement written by the homography itself) have the same
    colour in the drape, which is warped from the photo's own file along its footprint."""
    import rasterio
    from PIL import Image
    from pyproj import Transformer

    out = uav_export_run[0] if pipeline == "uav" else astronaut_export_run
    records = list(iter_records(out / ("frames.jsonl" if pipeline == "uav" else "queries.jsonl")))
    content = collect(out, references=[] if pipeline == "uav" else None)
    to_merc = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
    checked = 0
    for d in content["drapes"]:
        cog = (records[d["i"]].get("export") or {}).get("geotiff")
        if not cog:
            continue
        img = np.asarray(Image.open(io.BytesIO(base64.b64decode(d["url"].split(",", 1)[1]))).convert("RGBA"), float)
        (south, west), (north, east) = d["bounds"]
        (x0, x1), (y0, y1) = to_merc.transform([west, east], [south, north])
        with rasterio.open(out / cog) as src:
            pixels = src.read()
            to_lonlat = Transformer.from_crs(src.crs, "EPSG:4326", always_xy=True)
            for fr, fc in [(0.3, 0.3), (0.35, 0.7), (0.7, 0.4), (0.65, 0.65)]:
                row, col = int(src.height * fr), int(src.width * fc)
                r0, c0 = max(row - 4, 0), max(col - 4, 0)
                if pixels[-1, r0 : row + 5, c0 : col + 5].min() < 255:
                    continue  # outside the photo
                expected = pixels[:-1, r0 : row + 5, c0 : col + 5].reshape(pixels.shape[0] - 1, -1).mean(axis=1)
                mx, my = to_merc.transform(*to_lonlat.transform(*src.xy(row, col)))
                u, v = round((mx - x0) / (x1 - x0) * img.shape[1]), round((y1 - my) / (y1 - y0) * img.shape[0])
                seen = img[v - 4 : v + 5, u - 4 : u + 5]  # the same ground as the COG's window (same pixel size)
                assert seen[..., 3].min() == 255
                assert np.abs(seen[..., :3].mean(axis=(0, 1)) - np.broadcast_to(expected, 3)).max() < 25
                checked += 1
    assert checked >= 4


def test_a_photo_not_localized_shows_its_best_rejected_attempt(astronaut_demo, tmp_path):
    """Nothing is accepted (an unreachable inlier threshold, no p_correct rules): each photo keeps its best
    attempt's inliers, marked not accepted, and the report draws that attempt's match view, marked rejected."""
    import dataclasses

    from PIL import Image

    from geoloc.astronaut.pipeline import run_astronaut
    from geoloc.export.matches import read_inliers
    from geoloc.localization.cascade import AlignerChain

    demo, protocol = astronaut_demo
    strict = dataclasses.replace(protocol, acceptance=protocol.acceptance.replace(rules="", min_inliers=1e6))
    out = tmp_path / "run"
    res = run_astronaut(demo, strict, out_dir=out, aligner=AlignerChain.from_spec("sift", strict.aligners))
    records = res.records
    assert records and all(r["status"] == "not_localized" for r in records)
    content = collect(out, references=None)
    views = {m["i"]: m for m in content["matches"]}
    assert views and all(m.get("rejected") for m in views.values())
    for i, m in views.items():
        doc = read_inliers(out, records[i]["query_id"])
        assert doc["accepted"] is False and doc["inliers"] == m["inliers"] > 0
        assert isinstance(doc["candidate_rank"], int)
        with Image.open(out / m["href"]) as img:
            assert img.format == "JPEG" and img.width <= 1024
    assert content["drapes"] == []  # a rejected placement is not draped
