"""``geoloc align`` on a real Sentinel-2 pair with a known homography."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pyogrio
import pytest
import rasterio
import shapely
from pyproj import Transformer

from geoloc.geometry.verify import image_corners, project_points
from geoloc.localization.record import SCHEMA_VERSION

SCHEMA = json.loads((Path(__file__).resolve().parents[2] / "data_specs" / "footprints.schema.json").read_text())


def _expected_outline_lonlat(pair, n=400):
    """Query outline through the true homography → reference CRS → WGS84, computed with pyproj directly."""
    corners = project_points(pair["H"], image_corners(n, n))
    T = pair["reference_raster"].transform
    xy = np.array([T @ (u + 0.5, v + 0.5) for u, v in corners])
    lon, lat = Transformer.from_crs(32618, 4326, always_xy=True).transform(xy[:, 0], xy[:, 1])
    return shapely.Polygon(np.column_stack([lon, lat]))


def _corner_error_px(H, H_true, size=(400, 400)) -> float:
    corners = image_corners(*size)
    return float(np.abs(project_points(H, corners) - project_points(H_true, corners)).max())


@pytest.fixture(scope="module")
def json_result(s2_pair):
    from typer.testing import CliRunner

    from geoloc.cli.main import app

    res = CliRunner().invoke(
        app, ["align", str(s2_pair["query"]), str(s2_pair["reference"]), "--format", "json"], env={"GEOLOC_DEBUG": None}
    )
    assert res.exit_code == 0, res.stderr
    return json.loads(res.stdout)


def test_json_result_recovers_the_known_homography(json_result, s2_pair):
    r = json_result
    assert r["ok"] is True and r["aligner"] == "sift"
    assert r["query_size"] == [400, 400] and r["reference_size"] == [700, 700]
    assert r["matches"] >= r["inliers"] >= 200
    assert r["inlier_ratio"] == pytest.approx(r["inliers"] / r["matches"])
    assert r["inlier_ratio"] > 0.8
    assert _corner_error_px(np.array(r["homography"]), s2_pair["H"]) < 1.0
    assert set(r["timing"]) >= {"setup", "read", "align", "homography", "total", "aligner"}
    assert r["timing"]["total"] >= r["timing"]["align"] > 0


def test_json_result_has_the_common_record_fields(json_result, validate_spec):
    validate_spec(json_result, "record-common")
    assert json_result["status"] == "localized" and json_result["reason_code"] is None
    assert json_result["schema_version"] == SCHEMA_VERSION and json_result["uncertainty_m"] > 0


def test_json_footprint_matches_independent_projection(json_result, s2_pair):
    from geoloc.georef.footprint import iou

    feat = json_result["footprint"]
    assert feat["type"] == "Feature"
    expected = _expected_outline_lonlat(s2_pair)
    got = shapely.geometry.shape(feat["geometry"])
    assert iou(got, expected) > 0.995
    # The centre: the true homography applied to the query centre (199.5, 199.5), via pyproj.
    cu, cv = project_points(s2_pair["H"], [[199.5, 199.5]])[0]
    T = s2_pair["reference_raster"].transform
    lon, lat = Transformer.from_crs(32618, 4326, always_xy=True).transform(*(T @ (cu + 0.5, cv + 0.5)))
    props = feat["properties"]
    assert props["centre_lon"] == pytest.approx(lon, abs=2e-5) and props["centre_lat"] == pytest.approx(lat, abs=2e-5)
    assert json_result["centre"] == [props["centre_lon"], props["centre_lat"]]
    # 400 px × 12.5 m (10 m / 0.8) per side ≈ 25 km².
    assert props["area_m2"] == pytest.approx(25.0e6, rel=0.01)
    assert props["inliers"] == json_result["inliers"]
    jsonschema.Draft202012Validator(SCHEMA).validate({"type": "FeatureCollection", "features": [feat]})


def test_table_output_and_geojson_file(run_cli, s2_pair, tmp_path):
    out = tmp_path / "fp.geojson"
    res = run_cli(["align", s2_pair["query"], s2_pair["reference"], "--geojson", out])
    assert res.exit_code == 0, res.stderr
    for word in ("matches", "inliers", "inlier ratio", "homography", "footprint centre", "time"):
        assert word in res.stdout
    feature_line = [line for line in res.stdout.splitlines() if line.startswith('{"type": "Feature"')]
    assert len(feature_line) == 1 and json.loads(feature_line[0])["geometry"]["type"] == "Polygon"
    doc = json.loads(out.read_text())
    jsonschema.Draft202012Validator(SCHEMA).validate(doc)
    assert doc["type"] == "FeatureCollection" and len(doc["features"]) == 1
    meta, _, geoms, _ = pyogrio.raw.read(out)
    assert meta["crs"] == "EPSG:4326"
    assert shapely.equals_exact(
        shapely.normalize(shapely.from_wkb(geoms[0])),
        shapely.normalize(shapely.geometry.shape(doc["features"][0]["geometry"])),
        1e-6,
    )


def test_plot_shows_inliers_and_outline(run_cli, s2_pair, tmp_path):
    res = run_cli(["align", s2_pair["query"], s2_pair["reference"], "--plot", "--out", tmp_path, "--format", "json"])
    out = tmp_path / "plots" / f"{Path(s2_pair['query']).stem}.png"
    assert res.exit_code == 0, res.stderr
    json.loads(res.stdout)
    img = cv2.imread(str(out))[..., ::-1]
    assert img.shape == (700, 400 + 700, 3)
    from geoloc.plotting import INLIER, OUTLINE

    assert (img == INLIER).all(axis=2).sum() > 500
    # The projected outline is drawn on the reference half, along the true quadrilateral.
    outline_px = np.argwhere((img == OUTLINE).all(axis=2))
    assert len(outline_px) > 500 and outline_px[:, 1].min() >= 400
    quad = (project_points(s2_pair["H"], image_corners(400, 400)) + [400, 0]).astype(np.float32).reshape(-1, 1, 2)
    dist = [abs(cv2.pointPolygonTest(quad, (float(x), float(y)), True)) for y, x in outline_px]
    assert np.percentile(dist, 95) < 2.5


def test_ransac_threshold_and_non_georeferenced_reference(run_cli, s2_pair, tmp_path):
    ref_png = tmp_path / "ref.png"
    from geoloc.imaging import prepare_image

    cv2.imwrite(str(ref_png), prepare_image(s2_pair["reference_raster"]).image)
    res = run_cli(["align", s2_pair["query"], ref_png, "--method", "ransac", "--threshold", "2.5", "--format", "json"])
    assert res.exit_code == 0, res.stderr
    r = json.loads(res.stdout)
    assert (r["method"], r["threshold"], r["footprint"]) == ("ransac", 2.5, None)
    assert _corner_error_px(np.array(r["homography"]), s2_pair["H"]) < 1.5
    table = run_cli(["align", s2_pair["query"], ref_png])
    assert table.exit_code == 0 and "footprint" not in table.stdout


def test_multiband_16bit_inputs(run_cli, s2_path, tmp_path):
    from geoloc.georef.raster import GeoRaster
    from geoloc.sampledata import sentinel2_band

    bands = [GeoRaster.open(sentinel2_band(b)).crop(900, 900, 500, 500) for b in ("B04", "B03", "B02")]
    stack = np.concatenate([b.array for b in bands])
    ref = tmp_path / "rgb16.tif"
    with rasterio.open(
        ref,
        "w",
        driver="GTiff",
        width=500,
        height=500,
        count=3,
        dtype="uint16",
        crs=bands[0].crs,
        transform=bands[0].transform,
    ) as ds:
        ds.write(stack)
    query = tmp_path / "q16.tif"  # a 16-bit, 3-band, non-georeferenced crop: offset (100, 150) in the reference
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(query, "w", driver="GTiff", width=300, height=250, count=3, dtype="uint16") as ds:
            ds.write(stack[:, 150:400, 100:400])
    res = run_cli(["align", query, ref, "--format", "json"])
    assert res.exit_code == 0, res.stderr
    r = json.loads(res.stdout)
    H_true = np.array([[1.0, 0, 100], [0, 1.0, 150], [0, 0, 1]])
    assert _corner_error_px(np.array(r["homography"]), H_true, size=(300, 250)) < 1.0
    assert r["footprint"]["properties"]["area_m2"] == pytest.approx(3.0e6 * 2.5, rel=0.01)


def test_rotations_report_the_homography_in_the_given_query_frame(run_cli, s2_pair, tmp_path):
    query = cv2.imread(str(s2_pair["query"]), cv2.IMREAD_GRAYSCALE)
    turned = tmp_path / "turned.png"
    cv2.imwrite(str(turned), np.rot90(query, 1))  # counter-clockwise: original (x, y) is now at (y, 399 - x)
    back = np.array([[0.0, -1.0, 399.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # turned pixel → original pixel
    res = run_cli(["align", turned, s2_pair["reference"], "--rotation-search", "quarter", "--format", "json"])
    assert res.exit_code == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["rotation_deg"] in (0.0, 90.0, 180.0, 270.0)
    assert set(r["inliers_by_rotation"]) == {"0", "90", "180", "270"}
    # The search runs coarse (reference at 256 px); the turn with most inliers there is matched at full size.
    by_rot = r["inliers_by_rotation"]
    assert by_rot[f"{r['rotation_deg']:g}"] == max(by_rot.values()) and r["inliers"] > max(by_rot.values())
    assert _corner_error_px(np.array(r["homography"]), s2_pair["H"] @ back) < 1.0
    assert r["footprint"]["properties"]["rotation_deg"] == r["rotation_deg"]


def test_a_rotation_search_outside_the_vocabulary_is_a_usage_error(run_cli, s2_pair):
    for bad, words in (("all", "is now 'quarter'"), ("45", "not a multiple of 90")):
        res = run_cli(["align", s2_pair["query"], s2_pair["reference"], "--rotation-search", bad])
        assert res.exit_code == 2 and words in " ".join(res.stderr.replace("│", " ").split()), res.stderr
    res = run_cli(["align", s2_pair["query"], s2_pair["reference"], "--rotations"])
    assert res.exit_code == 2 and "--rotations" in res.stderr


def test_cascade_names_the_deciding_aligner_and_its_attempts(run_cli, s2_pair):
    res = run_cli(["align", s2_pair["query"], s2_pair["reference"], "--aligner", "sift+orb", "--format", "json"])
    assert res.exit_code == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["cascade"] == "sift+orb" and r["aligner"] == "sift"
    assert [a["aligner"] for a in r["attempts"]] == ["sift"]  # sift accepted: orb never ran
    assert r["footprint"]["properties"]["aligner"] == "sift"
    assert _corner_error_px(np.array(r["homography"]), s2_pair["H"]) < 1.0
