"""Per-item exports: names, files, resume skipping, bad placements as one reason."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import rasterio

from geoloc.errors import ConfigError
from geoloc.export.item import Exporter, ExportSettings, parse_formats
from geoloc.geometry.verify import project_points
from geoloc.run.atomicio import remove_stale_tmp
from tests.export.conftest import PHOTO_SIZE, REF_CRS, REF_TRANSFORM


def _inliers(H, n=200):
    rng = np.random.default_rng(0)
    q = rng.uniform([0, 0], [PHOTO_SIZE[0] - 1, PHOTO_SIZE[1] - 1], (n, 2))
    return q, project_points(H, q)


def test_settings_and_names():
    assert parse_formats("GeoTIFF, geotiff") == ("geotiff",) and parse_formats("none") == ()
    with pytest.raises(ConfigError, match="unknown export format"):
        ExportSettings(formats=("png",))
    with pytest.raises(ConfigError, match="not a CRS"):
        ExportSettings(formats=("geotiff",), crs="EPSG:999999")
    assert Exporter.for_run("out", ExportSettings()) is None


def test_export_writes_the_three_files_and_resume_keeps_them(tmp_path, dots):
    photo, _, H = dots
    photo_path = tmp_path / "photo.png"
    cv2.imwrite(str(photo_path), photo[..., ::-1])
    settings = ExportSettings(formats=("geotiff",), crs="EPSG:3857")
    exporter = Exporter.for_run(tmp_path / "run", settings)
    exporter.prepare()
    rec = exporter.export("q/1", photo_path, H, REF_TRANSFORM, REF_CRS, *_inliers(H))
    assert set(rec) == {"geotiff", "vrt", "points"}
    for rel in rec.values():
        assert (tmp_path / "run" / rel).is_file()
    with rasterio.open(tmp_path / "run" / rec["geotiff"]) as ds:
        assert ds.crs.to_epsg() == 3857 and ds.tags()["item"] == "q/1"
    tif = tmp_path / "run" / rec["geotiff"]
    mtime = tif.stat().st_mtime_ns
    (exporter.folder / f".{tif.name}.abc.tmp").write_bytes(b"half")  # what a killed writer leaves
    resumed = Exporter.for_run(tmp_path / "run", settings, resume=True)
    resumed.prepare()
    assert remove_stale_tmp(tmp_path / "run", recursive=True) == [exporter.folder / f".{tif.name}.abc.tmp"]  # resume
    assert resumed.export("q/1", photo_path, H, REF_TRANSFORM, REF_CRS, *_inliers(H))["skipped"] is True
    assert tif.stat().st_mtime_ns == mtime and not list(exporter.folder.glob(".*.tmp"))
    again = exporter.export("q/1", photo_path, H, REF_TRANSFORM, REF_CRS, *_inliers(H))  # no resume: rewritten
    assert "skipped" not in again and tif.stat().st_mtime_ns != mtime


def test_array_photo_gives_only_the_geotiff(tmp_path, dots):
    photo, _, H = dots
    exporter = Exporter.for_run(tmp_path, ExportSettings(formats=("geotiff",)))
    assert set(exporter.export("f1", photo, H, REF_TRANSFORM, REF_CRS, *_inliers(H))) == {"geotiff"}


def test_bad_placement_is_one_reason_and_no_file(tmp_path, dots):
    photo, _, _ = dots
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.006, 0.0, 1.0]])  # the horizon crosses the photo
    exporter = Exporter.for_run(tmp_path, ExportSettings(formats=("geotiff",)))
    rec = exporter.export("bad", photo, H, REF_TRANSFORM, REF_CRS, *_inliers(np.eye(3)))
    assert set(rec) == {"error"} and "horizon" in rec["error"]
    assert not (tmp_path / "exports").exists() or not list((tmp_path / "exports").iterdir())


def test_preset_export_section(tmp_path):
    from geoloc.uav.protocol import load_uav_protocol

    preset = tmp_path / "mine.toml"
    preset.write_text('name = "mine"\n[export]\nformats = ["geotiff"]\ncrs = "EPSG:3857"\n')
    assert load_uav_protocol(preset).export == ExportSettings(formats=("geotiff",), crs="EPSG:3857")
    preset.write_text('[export]\nformat = "geotiff"\n')
    with pytest.raises(ConfigError, match="format"):
        load_uav_protocol(preset)


def test_a_write_that_fails_marks_the_item_unfinished_and_a_placement_that_cannot_does_not(tmp_path, dots, monkeypatch):
    from rasterio.errors import RasterioIOError

    from geoloc.export import item

    photo, _, H = dots
    exporter = Exporter.for_run(tmp_path / "run", ExportSettings(formats=("geotiff",)))
    exporter.prepare()

    def full_disk(*args, **kwargs):
        raise RasterioIOError("Write failed: No space left on device")

    monkeypatch.setattr(item, "write_geotiff", full_disk)
    rec = exporter.export("q", photo, H, REF_TRANSFORM, REF_CRS, *_inliers(H))
    assert rec == {"error": "RasterioIOError: Write failed: No space left on device", "failed": True}
    assert item.export_failed({"export": rec})
    singular = np.zeros((3, 3))
    rec = exporter.export("q", photo, singular, REF_TRANSFORM, REF_CRS, *_inliers(np.eye(3)))
    assert "error" in rec and "failed" not in rec and not item.export_failed({"export": rec})
