"""GCP subset, the VRT over the original photo (re-warped by GDAL's thin-plate spline) and the QGIS .points file."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from rasterio.warp import Resampling, reproject

from geoloc.export.gcps import balanced_subset, gcps_from_inliers, write_qgis_points, write_vrt
from geoloc.export.geotiff import write_geotiff
from geoloc.export.placement import Placement
from geoloc.geometry.verify import project_points
from geoloc.georef.crs import to_wgs84
from geoloc.georef.transform import pixel_to_crs
from tests.export.conftest import PHOTO_SIZE, REF_CRS, REF_TRANSFORM


def _inliers(H, n=3000, seed=0, clustered=0.0):
    rng = np.random.default_rng(seed)
    w, h = PHOTO_SIZE
    q = rng.uniform([0, 0], [w - 1, h - 1], (n, 2))
    k = int(n * clustered)
    q[:k] = rng.uniform([0, 0], [w / 8, h / 8], (k, 2))  # a dense corner
    r = project_points(H, q) + rng.normal(0, 0.3, (n, 2))
    return q, r


def test_balanced_subset_caps_and_spreads_the_points(dots):
    _, _, H = dots
    q, r = _inliers(H, clustered=0.9)
    keep = balanced_subset(q, PHOTO_SIZE, 300)
    assert len(keep) == 300 and len(np.unique(keep)) == 300
    in_corner = (q[keep, 0] < PHOTO_SIZE[0] / 8) & (q[keep, 1] < PHOTO_SIZE[1] / 8)
    assert in_corner.mean() < 0.1  # 90 % of the matches sit there, not 90 % of the GCPs
    cells = {(int(u * 4 / PHOTO_SIZE[0]), int(v * 4 / PHOTO_SIZE[1])) for u, v in q[keep]}
    assert len(cells) == 16
    assert len(balanced_subset(q[:50], PHOTO_SIZE, 300)) == 50


def test_balanced_subset_keeps_each_cells_best_first():
    pts = np.array([[1.0, 1.0], [2.0, 2.0], [90.0, 90.0], [91.0, 91.0]])
    assert list(balanced_subset(pts, (100, 100), 2, rank=[5.0, 1.0, 0.5, 0.1])) == [1, 3]


def test_gcp_ground_positions_are_the_matched_reference_points(dots):
    _, _, H = dots
    q, r = _inliers(H)
    g = gcps_from_inliers(H, q, r, PHOTO_SIZE, REF_TRANSFORM, REF_CRS, max_points=200)
    assert len(g) == 200
    idx = [int(np.flatnonzero((q == p).all(axis=1))[0]) for p in g.photo_px]
    lon, lat = to_wgs84(REF_CRS, *pixel_to_crs(REF_TRANSFORM, r[idx, 0], r[idx, 1]))
    assert np.allclose(g.lonlat, np.column_stack([lon, lat]), atol=1e-10)
    assert np.allclose(g.errors, np.linalg.norm(project_points(H, q[idx]) - r[idx], axis=1))


def test_vrt_carries_the_gcps_and_gdal_tps_rewarps_it_like_the_export(tmp_path, dots):
    import cv2

    photo, _, H = dots
    rng = np.random.default_rng(1)
    smooth = cv2.GaussianBlur(rng.integers(0, 255, photo.shape, np.uint8), (0, 0), 4)
    smooth = cv2.normalize(smooth, None, 0, 255, cv2.NORM_MINMAX)
    photo_path = tmp_path / "photo.png"
    cv2.imwrite(str(photo_path), smooth[..., ::-1])
    q, r = _inliers(H)
    r = project_points(H, q)  # exact matches: TPS then reproduces the homography
    g = gcps_from_inliers(H, q, r, PHOTO_SIZE, REF_TRANSFORM, REF_CRS)
    vrt = write_vrt(photo_path, g, tmp_path / "exports" / "photo.vrt")
    with rasterio.open(vrt) as ds:
        points, crs = ds.gcps
        assert crs.to_epsg() == 4326 and len(points) == len(g) == 300
        assert (points[0].col, points[0].row) == pytest.approx(tuple(g.photo_px[0] + 0.5), abs=1e-4)
        assert (points[0].x, points[0].y) == pytest.approx(tuple(g.lonlat[0]), abs=1e-9)
        assert np.array_equal(ds.read(), np.moveaxis(smooth, 2, 0))  # the photo's own pixels
        placement = Placement.create(H, PHOTO_SIZE, REF_TRANSFORM, REF_CRS, crs="EPSG:4326")
        tps = np.zeros((placement.height, placement.width), np.float32)
        reproject(
            rasterio.band(ds, 1),
            tps,
            dst_transform=placement.transform,
            dst_crs="EPSG:4326",
            resampling=Resampling.bilinear,
            SRC_METHOD="GCP_TPS",
        )
    with rasterio.open(write_geotiff(smooth, placement, tmp_path / "photo.tif")) as ds:
        ours, alpha = ds.read(1).astype(np.float32), ds.read(4)
    inner = cv2.erode((alpha == 255).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert np.abs(tps[inner] - ours[inner]).mean() < 1.0  # gray levels, of 0..255


def test_qgis_points_file(tmp_path, dots):
    _, _, H = dots
    q, r = _inliers(H, n=40)
    g = gcps_from_inliers(H, q, r, PHOTO_SIZE, REF_TRANSFORM, REF_CRS)
    lines = write_qgis_points(g, tmp_path / "photo.points").read_text().splitlines()
    assert lines[0].startswith("#CRS: GEOGCRS[") and 'ID["EPSG",4326]' in lines[0]
    assert lines[1] == "mapX,mapY,sourceX,sourceY,enable,dX,dY,residual"
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[2:]])
    assert len(rows) == 40
    assert np.allclose(rows[:, :2], g.lonlat, atol=1e-8)
    assert np.allclose(rows[:, 2], g.photo_px[:, 0] + 0.5, atol=1e-4)
    assert np.allclose(rows[:, 3], -(g.photo_px[:, 1] + 0.5), atol=1e-4)  # QGIS 3: rows negated
    assert (rows[:, 4] == 1).all()
