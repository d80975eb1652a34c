"""GeoJSON output: RFC 7946 conventions, the footprint schema, and a round trip through GDAL (pyogrio)."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pyogrio
import pytest
import shapely
from affine import Affine
from shapely.geometry import Polygon, box

from geoloc.georef import geojson as gj
from geoloc.georef.footprint import footprint_from_bounds, footprint_from_homography

SCHEMA = json.loads((Path(__file__).resolve().parents[2] / "data_specs" / "footprints.schema.json").read_text())
S2_T = Affine(10.0, 0.0, 435730.0, 0.0, -10.0, 4179460.0)  # EPSG:32618, near 37.7° N, 75.7° W


def _signed_area(ring) -> float:
    x, y = np.asarray(ring, float).T
    return 0.5 * float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1]))


def _all_numbers(obj):
    if isinstance(obj, (list, tuple)):
        for o in obj:
            yield from _all_numbers(o)
    elif isinstance(obj, float):
        yield obj


def _validate(doc):
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    jsonschema.Draft202012Validator(SCHEMA).validate(doc)


@pytest.fixture
def s2_footprint():
    H = np.array([[0.8, 0.1, 200.0], [-0.1, 0.8, 300.0], [1e-5, 0.0, 1.0]])
    return footprint_from_homography(H, (800, 600), S2_T, "EPSG:32618")


def test_feature_is_rfc7946(s2_footprint):
    f = gj.footprint_feature(s2_footprint, {"aligner": "sift", "inliers": np.int64(42)})
    assert f["type"] == "Feature" and f["geometry"]["type"] == "Polygon"
    ring = f["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1]
    lon, lat = np.asarray(ring).T
    # [lon, lat] order: this place is at about 75.7° W, 37.7° N.
    assert np.all((lon > -76.5) & (lon < -75.0)) and np.all((lat > 37.0) & (lat < 38.5))
    assert _signed_area(ring) > 0  # counter-clockwise exterior
    assert f["bbox"] == [min(lon), min(lat), max(lon), max(lat)]
    for x in _all_numbers([f["bbox"], f["geometry"]["coordinates"]]):
        assert round(x, 7) == x
    assert f["properties"]["inliers"] == 42 and type(f["properties"]["inliers"]) is int
    assert f["properties"]["centre_lon"] == pytest.approx(s2_footprint.center[0], abs=1e-12)
    assert f["properties"]["area_m2"] == pytest.approx(s2_footprint.area_m2, rel=1e-12)


def test_clockwise_input_is_reoriented_and_holes_are_clockwise():
    shell = [(0, 0), (0, 2), (2, 2), (2, 0), (0, 0)]  # clockwise
    hole = [(0.5, 0.5), (1.5, 0.5), (1.5, 1.5), (0.5, 1.5), (0.5, 0.5)]  # counter-clockwise
    f = gj.feature(Polygon(shell, [hole]))
    ext, inner = f["geometry"]["coordinates"]
    assert _signed_area(ext) > 0 and _signed_area(inner) < 0


def test_non_finite_and_numpy_properties_are_json_safe():
    f = gj.feature(
        box(0, 0, 1, 1),
        {"score": float("nan"), "arr": np.arange(3), "x": np.float32(1.5), "nested": {"inf": float("inf")}},
    )
    assert f["properties"] == {"score": None, "arr": [0, 1, 2], "x": 1.5, "nested": {"inf": None}}
    json.dumps(f, allow_nan=False)


def test_antimeridian_feature_bbox_crosses(tmp_path):
    T = Affine(100.0, 0.0, 800000.0, 0.0, -100.0, 1000000.0)  # UTM 60 N, straddles 180°
    fp = footprint_from_bounds(T, "EPSG:32660", 700, 500)
    f = gj.footprint_feature(fp)
    assert f["geometry"]["type"] == "MultiPolygon"
    west, south, east, north = f["bbox"]
    assert 179 < west < 180 and -180 < east < -179 and west > east
    for poly in f["geometry"]["coordinates"]:
        assert _signed_area(poly[0]) > 0
    fc = gj.feature_collection([f, gj.feature(box(170.0, 0.0, 171.0, 1.0))])
    assert fc["bbox"][0] == 170.0 and fc["bbox"][2] == east
    _validate(fc)


def test_collection_bbox_and_empty_collection():
    fc = gj.feature_collection([gj.feature(box(1, 2, 3, 4)), gj.feature(box(-5, 0, 0, 1))])
    assert fc["bbox"] == [-5, 0, 3, 4]
    empty = gj.feature_collection([])
    assert empty == {"type": "FeatureCollection", "features": []}
    _validate(empty)


def test_written_collection_validates_and_reads_back_with_gdal(tmp_path, s2_footprint):
    feats = [
        gj.footprint_feature(
            s2_footprint,
            {
                "aligner": "sift",
                "inliers": 12,
                "matches": 40,
                "inlier_ratio": 0.3,
                "homography": np.eye(3),
                "pipeline_specific": {"anything": [1, 2]},
            },
        ),
        gj.footprint_feature(footprint_from_bounds(S2_T, "EPSG:32618", 1933, 1947)),
    ]
    path = gj.write_geojson(tmp_path / "sub" / "fp.geojson", feats)
    doc = json.loads(path.read_text(encoding="utf-8"))
    _validate(doc)
    assert not list(path.parent.glob(".*.tmp"))  # atomic write left no temporary file
    meta, _, geoms, fields = pyogrio.raw.read(path)
    assert meta["crs"] == "EPSG:4326"
    back = shapely.from_wkb(geoms)
    assert len(back) == 2
    for g, f in zip(back, feats):
        orig = shapely.geometry.shape(f["geometry"])
        assert shapely.equals_exact(shapely.normalize(g), shapely.normalize(orig), tolerance=1e-6)
    names = list(meta["fields"])
    assert fields[names.index("inliers")][0] == 12
    assert fields[names.index("centre_lat")][1] == pytest.approx(feats[1]["properties"]["centre_lat"], abs=1e-12)


@pytest.mark.parametrize(
    "bad",
    [
        {"type": "FeatureCollection"},
        {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}}]},
        {
            "type": "FeatureCollection",
            "features": [{"type": "Feature", "properties": {}, "geometry": {"type": "Point", "coordinates": [0, 0]}}],
        },
        {
            "type": "FeatureCollection",
            "features": [
                {
                    "type": "Feature",
                    "properties": {},
                    "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [0, 0]]]},
                }
            ],
        },
        {
            "type": "FeatureCollection",
            "features": [
                {
                    "type": "Feature",
                    "properties": {},
                    "geometry": {"type": "Polygon", "coordinates": [[[0, 95], [1, 95], [1, 96], [0, 95]]]},
                }
            ],
        },
        {
            "type": "FeatureCollection",
            "features": [{"type": "Feature", "geometry": None, "properties": {"inlier_ratio": 1.5}}],
        },
    ],
)
def test_schema_rejects_malformed_collections(bad):
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(SCHEMA).validate(bad)
