"""--export and the GIS layers through the commands: ``geoloc align`` and the UAV pipeline on generated data."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pyogrio
import pytest
import rasterio

from geoloc.config.protocol import resolve_protocol
from geoloc.export.item import ExportSettings
from geoloc.run.loop import RunOptions
from geoloc.uav.pipeline import GPKG_NAME, LOG_NAME, run_uav
from geoloc.uav.protocol import UavProtocol


def test_align_exports_the_query_and_reports_its_uncertainty(s2_pair, tmp_path):
    from typer.testing import CliRunner

    from geoloc.cli.main import app

    res = CliRunner().invoke(
        app,
        [
            "align",
            str(s2_pair["query"]),
            str(s2_pair["reference"]),
            "--format",
            "json",
            "--export",
            "geotiff",
            "--export-crs",
            "EPSG:3857",
            "--out",
            str(tmp_path),
        ],
        env={"GEOLOC_DEBUG": None},
    )
    assert res.exit_code == 0, res.stderr
    r = json.loads(res.stdout)
    stem = s2_pair["query"].stem
    assert r["export"] == {
        "geotiff": f"exports/{stem}.tif",
        "vrt": f"exports/{stem}.vrt",
        "points": f"exports/{stem}.points",
    }
    with rasterio.open(tmp_path / r["export"]["geotiff"]) as ds:
        assert ds.crs.to_epsg() == 3857 and ds.count == 2  # gray + alpha
    with rasterio.open(tmp_path / r["export"]["vrt"]) as ds:
        assert ds.gcps[1].to_epsg() == 4326 and len(ds.gcps[0]) == min(300, r["inliers"])
    # The true centre (the known homography) lies within the reported radius.
    from geoloc.geometry.verify import project_points

    centre = [[199.5, 199.5]]
    err_px = np.linalg.norm(project_points(np.array(r["homography"]), centre) - project_points(s2_pair["H"], centre))
    assert 0 < r["uncertainty_m"] and err_px * 10.0 <= r["uncertainty_m"]
    assert r["footprint"]["properties"]["uncertainty_m"] == r["uncertainty_m"]


def test_align_export_needs_a_georeferenced_reference(s2_pair, tmp_path):
    from typer.testing import CliRunner

    from geoloc.cli.main import app

    res = CliRunner().invoke(
        app,
        ["align", str(s2_pair["query"]), str(s2_pair["query"]), "--export", "geotiff", "--out", str(tmp_path)],
        env={"GEOLOC_DEBUG": None},
    )
    assert res.exit_code == 1 and "georeferenc" in res.stderr


@pytest.fixture(scope="module")
def flight(uav_demo):
    return uav_demo[0]


def test_uav_run_exports_frames_layers_and_resumes(flight, tmp_path, validate_spec):
    settings = resolve_protocol(
        UavProtocol, "uavloc-m3", {"aligner": "sift", "localize.crop_size": 640, "export.formats": "geotiff"}
    )
    assert settings.export == ExportSettings(formats=("geotiff",))
    out = tmp_path / "out"
    run_uav(flight, out, settings, options=RunOptions(device="cpu"))
    records = [json.loads(line) for line in (out / LOG_NAME).read_text().splitlines()]
    localized = [r for r in records if r.get("centre")]
    assert localized
    for r in records:
        validate_spec(r, "uav-frame")
    for r in localized:
        assert r["uncertainty_m"] > 0 and len(r["uncertainty_corners_m"]) == 4
        if r["status"] != "localized":  # weak: placed, not accepted, so not delivered
            assert "export" not in r
            continue
        assert set(r["export"]) == {"geotiff", "vrt", "points"}
        with rasterio.open(out / r["export"]["geotiff"]) as ds:
            assert ds.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG" and ds.tags()["item"] == r["key"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        layers = dict(map(tuple, pyogrio.list_layers(out / GPKG_NAME)))
        info = pyogrio.read_info(out / GPKG_NAME, layer="uncertainty")
    assert {"footprints", "centres", "uncertainty", "truth_centres"} <= set(layers)
    assert info["features"] == len(localized) and "semi_major_m" in info["fields"]
    assert json.loads(info["dataset_metadata"]["export"])["formats"] == ["geotiff"]
    geo = json.loads((out / "uav.geojson").read_text())
    assert any(f["properties"]["kind"] == "uncertainty" for f in geo["features"])
    # A killed run's second frame: its record and files gone, a stale temporary left; resume redoes only it.
    lines = (out / LOG_NAME).read_text().splitlines(keepends=True)
    (out / LOG_NAME).write_text(lines[0])
    last = records[-1]
    if last.get("export"):
        for rel in last["export"].values():
            (out / rel).unlink()
    (out / "exports" / ".stale.tif.x.tmp").write_bytes(b"half")
    first_tif = out / records[0]["export"]["geotiff"] if records[0].get("export") else None
    mtime = first_tif.stat().st_mtime_ns if first_tif else None
    run_uav(flight, out, settings, options=RunOptions(resume=True, device="cpu"))
    again = [json.loads(line) for line in (out / LOG_NAME).read_text().splitlines()]
    assert [r["key"] for r in again] == [r["key"] for r in records]
    assert not list((out / "exports").glob(".*.tmp"))
    if first_tif:
        assert first_tif.stat().st_mtime_ns == mtime
    if last.get("export"):
        assert all((out / rel).is_file() for rel in again[-1]["export"].values())


@pytest.fixture(scope="module")
def astro_run(astronaut_demo, tmp_path_factory):
    """:func:`astronaut_demo` localized by SIFT with --export geotiff in EPSG:4326."""
    from geoloc.astronaut.pipeline import run_astronaut
    from geoloc.localization.cascade import AlignerChain

    demo, protocol = astronaut_demo
    out = tmp_path_factory.mktemp("astro")
    protocol = protocol.replace(export=ExportSettings(formats=("geotiff",), crs="EPSG:4326"))
    run_astronaut(demo, protocol, out_dir=out, aligner=AlignerChain.from_spec("sift", protocol.aligners))
    return demo, out


def test_astronaut_exports_photos_in_their_own_pixels(astro_run, validate_spec):
    from geoloc.georef.raster import GeoRaster

    _, out = astro_run
    records = [json.loads(line) for line in (out / "queries.jsonl").read_text().splitlines()]
    assert records and all(r["status"] == "localized" for r in records)
    for r in records:
        validate_spec(r, "astronaut-query-record")
        assert r["centre_error_m"] <= r["uncertainty_m"] < 200  # the truth within the 95 % radius
        tif = out / r["export"]["geotiff"]
        assert tif.name == f"{r['query_id']}.tif"
        with rasterio.open(tif) as ds:
            assert ds.crs.to_epsg() == 4326
            west, south, east, north = ds.bounds
            fp = r["footprint"]["coordinates"][0]
            lon, lat = np.array(fp)[:, 0], np.array(fp)[:, 1]
            res = abs(ds.transform.a)
            assert abs(west - lon.min()) < res and abs(north - lat.max()) < res
            assert abs(east - lon.max()) < 2 * res and abs(south - lat.min()) < 2 * res
        with rasterio.open(out / r["export"]["vrt"]) as ds:  # GCPs over the photo as it is on disk
            photo = GeoRaster.open(ds.files[-1])
            assert ds.files[-1] != str(out / r["export"]["vrt"]) and (ds.width, ds.height) == (
                photo.width,
                photo.height,
            )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        layers = dict(map(tuple, pyogrio.list_layers(out / "footprints.gpkg")))
    assert {"footprints", "uncertainty", "truth_centres"} <= set(layers)


def test_uav_weak_frames_are_placed_but_not_exported(flight, tmp_path):
    settings = resolve_protocol(
        UavProtocol,
        "uavloc-m3",
        {"aligner": "sift", "localize.crop_size": 640, "export.formats": "geotiff", "acceptance.min_matches": 10**9},
    )
    out = tmp_path / "out"
    run_uav(flight, out, settings, options=RunOptions(device="cpu"))
    records = [json.loads(line) for line in (out / LOG_NAME).read_text().splitlines()]
    weak = [r for r in records if r["status"] == "weak"]
    assert weak and all(r.get("centre") and "export" not in r for r in weak)
    assert not list((out / "exports").glob("*.tif"))
