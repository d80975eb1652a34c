"""Pure transform functions against rasterio / pyproj computed independently."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rasterio.transform
from affine import Affine
from pyproj import Transformer

from geoloc.errors import GeoreferenceError, InputError
from geoloc.georef import transform as tf

# A rotated, sheared affine so that the tests are not only about north-up rasters.
ROTATED = Affine(9.8, 1.3, 435730.0, 0.7, -10.2, 4179460.0)
NORTH_UP = Affine(10.0, 0.0, 435730.0, 0.0, -10.0, 4179460.0)


@pytest.mark.parametrize("T", [NORTH_UP, ROTATED])
def test_pixel_centre_convention_matches_rasterio_xy(T):
    rows, cols = np.meshgrid(np.arange(0, 50, 7), np.arange(0, 80, 11), indexing="ij")
    xs, ys = rasterio.transform.xy(T, rows.ravel(), cols.ravel())  # offset="center" by default
    x, y = tf.pixel_to_crs(T, cols.ravel(), rows.ravel())
    np.testing.assert_allclose(x, xs, rtol=0, atol=1e-9)
    np.testing.assert_allclose(y, ys, rtol=0, atol=1e-9)


@pytest.mark.parametrize("T", [NORTH_UP, ROTATED])
def test_corner_offset_matches_rasterio_ul(T):
    rows, cols = np.array([0, 3, 17]), np.array([0, 5, 2])
    xs, ys = rasterio.transform.xy(T, rows, cols, offset="ul")
    x, y = tf.pixel_to_crs(T, cols, rows, offset="corner")
    np.testing.assert_allclose(x, xs, atol=1e-9)
    np.testing.assert_allclose(y, ys, atol=1e-9)


def test_centre_is_half_pixel_inside_the_corner():
    # Keypoint (0, 0) is the centre of the first pixel: half a pixel right of and below the outer corner.
    x, y = tf.pixel_to_crs(NORTH_UP, 0, 0)
    assert (float(x), float(y)) == pytest.approx((435735.0, 4179455.0), abs=1e-9)
    x, y = tf.pixel_to_crs(NORTH_UP, -0.5, -0.5)
    assert (float(x), float(y)) == pytest.approx((NORTH_UP.c, NORTH_UP.f), abs=1e-9)


@pytest.mark.parametrize("offset", ["center", "corner"])
def test_crs_to_pixel_inverts_pixel_to_crs(offset):
    rng = np.random.default_rng(1)
    u, v = rng.uniform(-5, 500, 200), rng.uniform(-5, 500, 200)
    x, y = tf.pixel_to_crs(ROTATED, u, v, offset=offset)
    u2, v2 = tf.crs_to_pixel(ROTATED, x, y, offset=offset)
    np.testing.assert_allclose(u2, u, atol=1e-7)
    np.testing.assert_allclose(v2, v, atol=1e-7)


def test_bad_offset_and_singular_transform():
    with pytest.raises(InputError):
        tf.pixel_to_crs(NORTH_UP, 0, 0, offset="middle")
    with pytest.raises(GeoreferenceError):
        tf.crs_to_pixel(Affine(0, 0, 0, 0, 0, 0), 1.0, 1.0)


def test_rowcol_matches_rasterio():
    rng = np.random.default_rng(2)
    # Points strictly inside pixels (away from edges) so that floor conventions cannot differ.
    u = rng.integers(0, 300, 100) + rng.uniform(0.05, 0.95, 100)
    v = rng.integers(0, 300, 100) + rng.uniform(0.05, 0.95, 100)
    x, y = tf.pixel_to_crs(ROTATED, u, v, offset="corner")
    r_exp, c_exp = rasterio.transform.rowcol(ROTATED, x, y)
    r, c = tf.rowcol(ROTATED, x, y)
    np.testing.assert_array_equal(r, r_exp)
    np.testing.assert_array_equal(c, c_exp)


def test_affine_from_bounds_matches_rasterio():
    T = tf.affine_from_bounds(100.0, -50.0, 400.0, 250.0, 600, 300)
    assert T.almost_equals(rasterio.transform.from_bounds(100.0, -50.0, 400.0, 250.0, 600, 300), precision=1e-12)
    with pytest.raises(InputError):
        tf.affine_from_bounds(0, 0, 1, 1, 0, 5)
    with pytest.raises(GeoreferenceError):
        tf.affine_from_bounds(1, 0, 1, 1, 5, 5)


def test_corner_latlon_mercator_is_exact_in_web_mercator():
    tl, br = (36.1511827146, 113.8018793280), (36.0424177655, 113.9392149304)
    w, h = 12800, 12544
    T, crs = tf.affine_from_corner_latlon(*tl, *br, w, h, mode="mercator")
    assert crs == "EPSG:3857"
    to_ll = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True)
    to_m = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
    lon, lat = to_ll.transform(*(T @ (0, 0)))
    assert (lon, lat) == pytest.approx((tl[1], tl[0]), abs=1e-9)
    lon, lat = to_ll.transform(*(T @ (w, h)))
    assert (lon, lat) == pytest.approx((br[1], br[0]), abs=1e-9)
    # The middle row is the Mercator middle, not the mean latitude.
    _, y_tl = to_m.transform(tl[1], tl[0])
    _, y_br = to_m.transform(br[1], br[0])
    _, lat_mid = to_ll.transform(*(T @ (w / 2, h / 2)))
    _, lat_expected = to_ll.transform(0.0, (y_tl + y_br) / 2)
    assert lat_mid == pytest.approx(lat_expected, abs=1e-9)
    assert abs(lat_mid - (tl[0] + br[0]) / 2) > 1e-5


def test_corner_latlon_linear_is_linear_in_degrees():
    T, crs = tf.affine_from_corner_latlon(36.2, 113.8, 36.0, 114.0, 400, 200, mode="linear")
    assert crs == "EPSG:4326"
    assert T @ (0, 0) == pytest.approx((113.8, 36.2), abs=1e-12)
    assert T @ (400, 200) == pytest.approx((114.0, 36.0), abs=1e-12)
    assert T @ (200, 100) == pytest.approx((113.9, 36.1), abs=1e-12)


@pytest.mark.parametrize("bad", [(91, 0, 0, 1), (10, 181, 0, 1), (math.nan, 0, 0, 1)])
def test_corner_latlon_rejects_out_of_range(bad):
    with pytest.raises(InputError):
        tf.affine_from_corner_latlon(*bad, 10, 10)


def test_corner_latlon_rejects_unknown_mode():
    with pytest.raises(InputError):
        tf.affine_from_corner_latlon(1, 0, 0, 1, 10, 10, mode="utm")


def _tile_latlon(z, row, col):
    """Independent XYZ tile corner formula (row from the north)."""
    n = 2**z
    return math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * row / n)))), col / n * 360.0 - 180.0


@pytest.mark.parametrize("z,row,col", [(0, 0, 0), (8, 90, 200), (12, 1400, 3300), (14, 6000, 13000)])
def test_tile_corner_latlon_formula(z, row, col):
    assert tf.tile_corner_latlon(z, row, col) == pytest.approx(_tile_latlon(z, row, col), abs=1e-12)


@pytest.mark.parametrize("z,row,col,nr,nc", [(8, 90, 200, 4, 4), (12, 1400, 3300, 3, 5), (0, 0, 0, 1, 1)])
def test_xyz_tile_affine_corners_match_tile_math(z, row, col, nr, nc):
    w, h = 256 * nc, 256 * nr
    T = tf.xyz_tile_affine(z, row, col, nr, nc, w, h)
    to_ll = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True)
    for (px, py), (r, c) in [((0, 0), (row, col)), ((w, h), (row + nr, col + nc)), ((w, 0), (row, col + nc))]:
        lon, lat = to_ll.transform(*(T @ (px, py)))
        lat_e, lon_e = _tile_latlon(z, r, c)
        assert lon == pytest.approx(lon_e, abs=1e-9)
        assert lat == pytest.approx(lat_e, abs=1e-9)


def test_xyz_tile_bounds_rejects_bad_input():
    with pytest.raises(InputError):
        tf.xyz_tile_bounds(31, 0, 0)
    with pytest.raises(InputError):
        tf.xyz_tile_bounds(3, 0, 0, n_rows=0)


def test_ground_resolution():
    assert tf.ground_resolution_m(NORTH_UP, "EPSG:32618") == pytest.approx(10.0)
    # Web Mercator pixel at zoom 17, 36° N: 156543.034 m / 2^17 · cos(lat).
    T = tf.xyz_tile_affine(17, 0, 0, 1, 1, 256, 256)
    expected = 2 * tf.MERCATOR_HALF_WORLD / 2**17 / 256 * math.cos(math.radians(36.0))
    assert tf.ground_resolution_m(T, "EPSG:3857", lat=36.0) == pytest.approx(expected, rel=1e-12)
    T = Affine(1e-4, 0, 10, 0, -1e-4, 50)
    assert tf.ground_resolution_m(T, "EPSG:4326", lat=0.0) == pytest.approx(11.132, rel=1e-3)


def test_a_georeference_holds_a_transform_and_a_crs_and_a_georeferenced_raster_has_one():
    from geoloc.georef.raster import GeoRaster

    with pytest.raises(InputError, match="both a transform and a CRS"):
        tf.Georeference(NORTH_UP, None)
    pixels = np.zeros((1, 4, 4), np.uint8)
    georef = GeoRaster.from_array(pixels, NORTH_UP, "EPSG:32633").georeference
    assert georef.transform == NORTH_UP and georef.crs.to_epsg() == 32633
    assert GeoRaster.from_array(pixels).georeference is None  # a plain image
