"""GeoPackage layers: one per kind, typed fields, nulls, run metadata; read back by pyogrio (and ogrinfo) cleanly."""

from __future__ import annotations

import shutil
import subprocess
import warnings

import numpy as np
import pyogrio
import pytest
import shapely

from geoloc.errors import InputError
from geoloc.export.gpkg import write_geopackage
from geoloc.georef.geojson import feature


@pytest.fixture
def run_features():
    square = shapely.Polygon([(10, 40), (10.1, 40), (10.1, 40.1), (10, 40.1)])
    split = shapely.MultiPolygon([shapely.box(179.9, 0, 180, 0.1), shapely.box(-180, 0, -179.9, 0.1)])
    return [
        feature(
            square,
            {
                "kind": "footprint",
                "key": "f1",
                "inliers": 120,
                "inlier_ratio": 0.9,
                "valid": True,
                "uncertainty_m": 3.5,
                "uncertainty_corners_m": [4.0, 5.0, 6.0, 7.0],
            },
        ),
        feature(
            split,
            {
                "kind": "footprint",
                "key": "f2",
                "inliers": None,
                "inlier_ratio": 1,
                "valid": False,
                "uncertainty_m": None,
                "uncertainty_corners_m": None,
            },
        ),
        feature(shapely.Point(10.05, 40.05), {"kind": "centre", "key": "f1"}),
        feature(shapely.Point(10.06, 40.05), {"kind": "truth", "key": "f1"}),
        feature(shapely.LineString([(10, 40), (10.1, 40.1)]), {"kind": "trajectory", "flight": "01", "frames": 2}),
        feature(shapely.Point(10.05, 40.05).buffer(0.001), {"kind": "uncertainty", "key": "f1", "uncertainty_m": 3.5}),
    ]


def test_one_layer_per_kind_typed_fields_and_metadata(tmp_path, run_features):
    path = write_geopackage(tmp_path / "run.gpkg", run_features, {"aligner": "sift", "preset": {"crop_size": 1024}})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        layers = dict(map(tuple, pyogrio.list_layers(path)))
        assert layers == {
            "footprints": "MultiPolygon",
            "centres": "Point",
            "truth_centres": "Point",
            "trajectories": "LineString",
            "uncertainty": "MultiPolygon",
        }
        info = pyogrio.read_info(path, layer="footprints")
        types = dict(zip(info["fields"], info["dtypes"]))
        assert types == {
            "key": "object",
            "inliers": "int64",
            "inlier_ratio": "float64",
            "valid": "bool",
            "uncertainty_m": "float64",
            "uncertainty_corners_m": "object",
        }
        assert info["crs"] == "EPSG:4326" and info["features"] == 2
        assert info["dataset_metadata"] == {"aligner": "sift", "preset": '{"crop_size": 1024}'}
        _, _, geometry, fields = pyogrio.raw.read(path, layer="footprints")
    names = list(info["fields"])
    assert np.isnan(fields[names.index("uncertainty_m")][1])  # null, not 0
    assert fields[names.index("uncertainty_corners_m")][0] == "[4.0,5.0,6.0,7.0]"
    assert len(shapely.from_wkb(geometry[1]).geoms) == 2  # the antimeridian split survives


def test_ogrinfo_reads_it_without_warnings(tmp_path, run_features):
    if shutil.which("ogrinfo") is None:
        pytest.skip("ogrinfo (gdal-bin) is not installed")
    path = write_geopackage(tmp_path / "run.gpkg", run_features, {"aligner": "sift"})
    out = subprocess.run(["ogrinfo", "-ro", "-al", "-so", str(path)], capture_output=True, text=True, check=True)
    assert "Warning" not in out.stderr and "ERROR" not in out.stderr, out.stderr
    assert "Layer name: footprints" in out.stdout and "inliers: Integer64" in out.stdout
    assert "valid: Integer(Boolean)" in out.stdout


def test_rewrite_replaces_the_file_and_leaves_no_temporary(tmp_path, run_features):
    path = write_geopackage(tmp_path / "run.gpkg", run_features)
    write_geopackage(path, run_features[:1])
    assert [p.name for p in tmp_path.iterdir()] == ["run.gpkg"]
    assert list(pyogrio.list_layers(path)[:, 0]) == ["footprints"]


def test_no_features_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no features"):
        write_geopackage(tmp_path / "run.gpkg", [])
    assert list(tmp_path.iterdir()) == []
