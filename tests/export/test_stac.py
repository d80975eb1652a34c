"""STAC Items and Collection of a run's exports, read back with pystac and checked against the COGs (rasterio)."""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path

import numpy as np
import piexif
import pystac
import pytest
import rasterio
from PIL import Image
from shapely.geometry import shape

from geoloc.cli.report import write_stac_for_run
from geoloc.export.stac import capture_time, exif_datetime, name_datetime, write_run_stac
from geoloc.run.log import iter_records
from geoloc.run.pipelines import pipeline_spec

EPOCH = pipeline_spec("uav").earliest


@pytest.fixture(scope="module", params=["astronaut", "uav"])
def stac_run(request, astronaut_export_run, uav_export_run):
    out = astronaut_export_run if request.param == "astronaut" else uav_export_run[0]
    log, key = ("queries.jsonl", "query_id") if request.param == "astronaut" else ("frames.jsonl", "key")
    records = list(iter_records(out / log))
    collection = write_stac_for_run(out)
    return request.param, out, collection, {r[key]: r for r in records if (r.get("export") or {}).get("geotiff")}


def test_every_exported_photo_has_an_item_that_reads_back(stac_run):
    pipeline, out, path, exported = stac_run
    assert exported and path == out / "stac" / "collection.json"
    collection = pystac.Collection.from_file(str(path))
    items = list(collection.get_items())
    assert sorted(i.properties["geoloc:item"] for i in items) == sorted(exported)
    for item in items:
        r = exported[item.properties["geoloc:item"]]
        assert item.collection_id == collection.id
        assert item.properties["geoloc:status"] == r["status"]
        assert item.properties["geoloc:inliers"] == r["inliers"]
        assert item.properties["geoloc:uncertainty_m"] == pytest.approx(r["uncertainty_m"])
        fp = shape(r["footprint"])
        assert shape(item.geometry).equals_exact(fp, 1e-9)
        assert item.bbox == pytest.approx(list(fp.bounds))
        box = collection.extent.spatial.bboxes[0]
        assert box[0] <= item.bbox[0] and box[1] <= item.bbox[1] and box[2] >= item.bbox[2] and box[3] >= item.bbox[3]


def test_projection_fields_equal_the_cog(stac_run):
    _, _, path, _ = stac_run
    for item in pystac.Collection.from_file(str(path)).get_items():
        cog = item.assets["data"]
        assert cog.media_type == "image/tiff; application=geotiff; profile=cloud-optimized" and cog.roles == ["data"]
        assert item.ext.has("proj")
        with rasterio.open(cog.get_absolute_href()) as ds:
            assert item.ext.proj.code == f"EPSG:{ds.crs.to_epsg()}"
            assert item.ext.proj.shape == [ds.height, ds.width]
            assert np.allclose(item.ext.proj.transform, list(ds.transform)[:6])
            assert np.allclose(item.ext.proj.bbox, list(ds.bounds))


def test_every_asset_path_is_relative_and_exists(stac_run):
    _, out, path, exported = stac_run
    for file in (out / "stac").rglob("*.json"):
        doc = json.loads(file.read_text())
        for link in doc["links"]:
            assert not os.path.isabs(link["href"]) and "://" not in link["href"]
            assert (file.parent / link["href"]).is_file()
        for asset in doc.get("assets", {}).values():
            assert not os.path.isabs(asset["href"]) and "://" not in asset["href"]
            assert (file.parent / asset["href"]).is_file(), asset["href"]
        if doc["type"] == "Feature":
            assert set(doc["assets"]) == {"data", "gcps", "qgis-points", "original"}
            original = (file.parent / doc["assets"]["original"]["href"]).resolve()
            with rasterio.open(file.parent / doc["assets"]["gcps"]["href"]) as vrt:  # the VRT's own photo
                assert Path(vrt.files[-1]).resolve() == original


def test_undated_photos_get_a_range_ending_at_the_file_time(stac_run):
    pipeline, _, path, _ = stac_run
    collection = pystac.Collection.from_file(str(path))
    for item in collection.get_items():
        assert item.datetime is None  # the generated photos carry no EXIF time and no date in their names
        start, end = item.common_metadata.start_datetime, item.common_metadata.end_datetime
        photo = Path(item.assets["original"].get_absolute_href())
        assert start == pipeline_spec(pipeline).earliest
        assert end == dt.datetime.fromtimestamp(photo.stat().st_mtime, dt.timezone.utc)
        lo, hi = collection.extent.temporal.intervals[0]
        assert lo <= start and end <= hi


def test_exif_time_with_and_without_offset(tmp_path):
    path = tmp_path / "photo.jpg"
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(path)
    piexif.insert(
        piexif.dump(
            {
                "Exif": {
                    piexif.ExifIFD.DateTimeOriginal: b"2023:05:14 10:15:02",
                    piexif.ExifIFD.OffsetTimeOriginal: b"+03:00",
                }
            }
        ),
        str(path),
    )
    assert exif_datetime(path) == dt.datetime(2023, 5, 14, 7, 15, 2, tzinfo=dt.timezone.utc)
    piexif.insert(piexif.dump({"0th": {piexif.ImageIFD.DateTime: b"2020:01:02 03:04:05"}}), str(path))
    assert exif_datetime(path) == dt.datetime(2020, 1, 2, 3, 4, 5, tzinfo=dt.timezone.utc)
    assert capture_time(path, EPOCH)["datetime"] == dt.datetime(2020, 1, 2, 3, 4, 5, tzinfo=dt.timezone.utc)
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "plain.png")
    assert exif_datetime(tmp_path / "plain.png") is None


def test_flight_log_time_comes_after_exif_and_before_the_file_name(tmp_path):
    utc = dt.timezone.utc
    plain = tmp_path / "IMG_20230514_101502.png"
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(plain)
    logged = "2021-10-20T10:11:09+00:00"
    assert capture_time(plain, EPOCH, logged)["datetime"] == dt.datetime(2021, 10, 20, 10, 11, 9, tzinfo=utc)
    assert capture_time(plain, EPOCH)["datetime"] == dt.datetime(2023, 5, 14, 10, 15, 2, tzinfo=utc)
    exif = tmp_path / "photo.jpg"
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(exif)
    piexif.insert(piexif.dump({"0th": {piexif.ImageIFD.DateTime: b"2020:01:02 03:04:05"}}), str(exif))
    assert capture_time(exif, EPOCH, logged)["datetime"] == dt.datetime(2020, 1, 2, 3, 4, 5, tzinfo=utc)


def test_dates_in_file_names():
    utc = dt.timezone.utc
    assert name_datetime("IMG_20230514_101502.jpg") == dt.datetime(2023, 5, 14, 10, 15, 2, tzinfo=utc)
    assert name_datetime("ISS064-E-2021-02-03.jpg") == dt.datetime(2021, 2, 3, tzinfo=utc)
    assert name_datetime("DSC01001.jpg") is None
    assert name_datetime("scene_20211399.jpg") is None  # month 13
    assert name_datetime("tile_120230514.jpg") is None  # digits run on: not a date


def test_a_run_without_exports_writes_no_catalogue(tmp_path):
    (tmp_path / "stac").mkdir()
    assert write_run_stac(tmp_path, [{"key": "a", "status": "not_localized", "export": None}], "uav") is None
    assert not (tmp_path / "stac").exists()
