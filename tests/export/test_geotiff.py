"""The COG export: exact placement of photo pixels, grid, layout, target CRS, bad input, atomic files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import rasterio
import shapely

from geoloc.errors import DegenerateGeometryError
from geoloc.export import geotiff
from geoloc.export.geotiff import overview_factors, write_geotiff
from geoloc.export.placement import Placement
from geoloc.geometry.verify import image_corners
from geoloc.georef.transform import crs_to_pixel
from tests.export.conftest import PHOTO_SIZE, REF_CRS, REF_TRANSFORM


def _dot_centroid(band: np.ndarray, col: float, row: float, r: int = 6) -> tuple[float, float]:
    c0, r0 = int(round(col)) - r, int(round(row)) - r
    win = band[r0 : r0 + 2 * r + 1, c0 : c0 + 2 * r + 1].astype(float)
    rr, cc = np.mgrid[r0 : r0 + 2 * r + 1, c0 : c0 + 2 * r + 1]
    return float((win * cc).sum() / win.sum()), float((win * rr).sum() / win.sum())


@pytest.mark.parametrize("crs", [None, "EPSG:3857", "EPSG:4326"])
def test_photo_pixels_land_where_h_and_the_affine_say(tmp_path, dots, crs):
    """A dot at photo keypoint (u, v) appears, in the re-opened GeoTIFF, centred on the output position of
    T_ref @ (H(u, v) + 0.5) (carried to the target CRS): the pixel-centre convention end to end."""
    photo, pts, H = dots
    base = Placement.create(H, PHOTO_SIZE, REF_TRANSFORM, REF_CRS, crs=crs)
    # Output pixels a quarter of the photo's, so each dot's bilinear tent covers several of them.
    placement = Placement.create(H, PHOTO_SIZE, REF_TRANSFORM, REF_CRS, crs=crs, resolution=abs(base.transform.a) / 4)
    path = write_geotiff(photo, placement, tmp_path / "dots.tif")
    with rasterio.open(path) as ds:
        band, transform = ds.read(1), ds.transform
    x, y = placement.photo_to_crs(pts[:, 0], pts[:, 1])
    cols, rows = crs_to_pixel(transform, x, y)  # keypoint (pixel-centre) coordinates in the output
    errors = [math.dist(_dot_centroid(band, c, r), (c, r)) for c, r in zip(cols, rows)]
    # A half-pixel slip anywhere in the chain would move every dot by ≥ 2 output px (0.5 photo px).
    assert max(errors) < 0.15


def test_grid_bounds_and_corner_pixels_match_the_footprint(tmp_path, dots):
    photo, _, H = dots
    placement = Placement.create(H, PHOTO_SIZE, REF_TRANSFORM, REF_CRS)
    path = write_geotiff(np.full_like(photo, 90), placement, tmp_path / "full.tif")
    x, y = placement.outline()
    with rasterio.open(path) as ds:
        alpha, T = ds.read(4), ds.transform
        res = abs(T.a)
        left, bottom, right, top = ds.bounds
        assert ds.crs.to_epsg() == 32618
    assert abs(left - x.min()) < 1e-6 and abs(top - y.max()) < 1e-6
    assert 0 <= right - x.max() < res and 0 <= y.min() - bottom < res
    cx, cy = placement.photo_to_crs(*image_corners(*PHOTO_SIZE).T)
    corner_cols, corner_rows = crs_to_pixel(T, cx, cy, offset="corner")
    centre = np.array([corner_cols.mean(), corner_rows.mean()])
    for corner in np.column_stack([corner_cols, corner_rows]):  # opaque just inside each corner, clear outside
        step = 2.0 * (centre - corner) / np.linalg.norm(centre - corner)
        (ci, ri), (co, ro) = np.floor(corner + step).astype(int), np.floor(corner - step).astype(int)
        assert alpha[ri, ci] == 255
        if 0 <= ro < alpha.shape[0] and 0 <= co < alpha.shape[1]:
            assert alpha[ro, co] == 0
    quad = shapely.Polygon(np.column_stack([corner_cols, corner_rows]))
    assert abs((alpha == 255).sum() - quad.area) < quad.length  # alpha outlines the footprint to a pixel


def test_cog_layout_alpha_compression_overviews(tmp_path, dots):
    photo, _, H = dots
    placement = Placement.create(H, PHOTO_SIZE, REF_TRANSFORM, REF_CRS, resolution=2.0)
    assert max(placement.width, placement.height) > 1024  # needs two overview levels
    path = write_geotiff(photo, placement, tmp_path / "cog.tif", tags={"item": "q1"})
    with rasterio.open(path) as ds:
        structure = ds.tags(ns="IMAGE_STRUCTURE")
        assert structure["LAYOUT"] == "COG" and structure["COMPRESSION"] == "ZSTD"
        assert ds.count == 4 and ds.colorinterp[3] == rasterio.enums.ColorInterp.alpha
        assert ds.overviews(1) == overview_factors(ds.width, ds.height) and len(ds.overviews(1)) >= 2
        assert ds.block_shapes[0] == (512, 512)
        assert ds.tags()["item"] == "q1"
        assert np.allclose(np.array(json.loads(ds.tags()["GEOLOC_H"])), H / H[2, 2])
        assert ds.read(4)[0, 0] == 0  # outside the photo: transparent
        full = ds.read().astype(float)
    with rasterio.open(path, overview_level=0) as ov:  # the first overview: the alpha-weighted 2×2 mean
        level = ov.read().astype(float)
    h, w = (full.shape[1] // 2) * 2, (full.shape[2] // 2) * 2
    blocks = full[:, :h, :w].reshape(4, h // 2, 2, w // 2, 2)
    alpha = blocks[3].sum(axis=(1, 3))
    colour = (blocks[:3] * blocks[3][None]).sum(axis=(2, 4)) / np.maximum(alpha, 1)
    opaque = level[3, : h // 2, : w // 2] == 255
    assert opaque.mean() > 0.1
    assert np.abs(level[:3, : h // 2, : w // 2][:, opaque] - colour[:, opaque]).max() <= 1.0
    assert np.abs(level[3, : h // 2, : w // 2] - alpha / 4).max() <= 1.0


def test_resolution_is_the_photos_own_ground_sampling():
    # Photo px → reference px at scale 0.5 with 10 m reference px: every photo pixel covers 5 m.
    H = np.diag([0.5, 0.5, 1.0])
    placement = Placement.create(H, (200, 100), REF_TRANSFORM, REF_CRS)
    assert placement.transform.a == pytest.approx(5.0) and placement.transform.e == pytest.approx(-5.0)
    assert (placement.width, placement.height) == (200, 100)


def test_gray_photo_gives_gray_plus_alpha(tmp_path, dots):
    photo, _, H = dots
    path = write_geotiff(photo[..., 0], Placement.create(H, PHOTO_SIZE, REF_TRANSFORM, REF_CRS), tmp_path / "g.tif")
    with rasterio.open(path) as ds:
        assert ds.count == 2 and ds.colorinterp[1] == rasterio.enums.ColorInterp.alpha


def test_photo_nodata_is_transparent(tmp_path):
    photo = np.full((100, 100), 120, np.float32)
    photo[:, :50] = np.nan  # left half invalid
    placement = Placement.create(np.eye(3), (100, 100), REF_TRANSFORM, REF_CRS)
    with rasterio.open(write_geotiff(photo, placement, tmp_path / "nan.tif")) as ds:
        alpha = ds.read(2)
    assert (alpha[:, :50] == 0).all() and (alpha[:, 50:] == 255).all()


@pytest.mark.parametrize(
    "H, reason",
    [
        (np.array([[1.0, 2.0, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 1.0]]), "singular"),
        (np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.006, 0.0, 1.0]]), "horizon"),
        (np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.0039, 0.0, 1.0]]), "horizon"),
        (np.diag([-1.0, 1.0, 1.0]), "mirror"),
    ],
)
def test_degenerate_homographies_give_no_raster(H, reason):
    with pytest.raises(DegenerateGeometryError, match=reason):
        Placement.create(H, (240, 160), REF_TRANSFORM, REF_CRS)


def test_footprint_across_the_antimeridian_gives_no_raster():
    from affine import Affine

    T = Affine(0.001, 0.0, 179.9, 0.0, -0.001, 10.0)  # EPSG:4326, 0.2° wide photo starting at 179.9° E
    with pytest.raises(DegenerateGeometryError, match="antimeridian"):
        Placement.create(np.eye(3), (200, 100), T, "EPSG:4326")


def test_failed_write_leaves_neither_target_nor_temporaries(tmp_path, dots, monkeypatch):
    photo, _, H = dots
    placement = Placement.create(H, PHOTO_SIZE, REF_TRANSFORM, REF_CRS)

    def boom(*args):
        raise OSError("disk full")

    monkeypatch.setattr(geotiff, "_warp_block", boom)
    with pytest.raises(OSError, match="disk full"):
        write_geotiff(photo, placement, tmp_path / "x.tif")
    assert list(tmp_path.iterdir()) == []
