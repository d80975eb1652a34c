"""CRS helpers: input forms, axis order, caching."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio.crs
from pyproj import CRS, Transformer

from geoloc.georef import crs as gc


@pytest.mark.parametrize(
    "value",
    [32618, "EPSG:32618", CRS.from_epsg(32618), rasterio.crs.CRS.from_epsg(32618), CRS.from_epsg(32618).to_wkt()],
)
def test_as_crs_accepts_every_form(value):
    assert gc.as_crs(value).equals(CRS.from_epsg(32618))


def test_lon_lat_order_and_round_trip():
    lon, lat = np.array([-75.7, -75.5]), np.array([37.7, 37.8])
    x, y = gc.from_wgs84(32618, lon, lat)
    ex, ey = Transformer.from_crs(4326, 32618, always_xy=True).transform(lon, lat)
    np.testing.assert_allclose(x, ex, atol=1e-6)
    np.testing.assert_allclose(y, ey, atol=1e-6)
    lon2, lat2 = gc.to_wgs84("EPSG:32618", x, y)
    np.testing.assert_allclose(lon2, lon, atol=1e-9)
    np.testing.assert_allclose(lat2, lat, atol=1e-9)


def test_transformers_are_cached():
    assert gc.get_transformer(4326, 3857) is gc.get_transformer("EPSG:4326", CRS.from_epsg(3857))
