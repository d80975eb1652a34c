"""Cached pyproj transformers, always in (x, y) = (lon, lat) / (easting, northing) order."""

from __future__ import annotations

import functools
import math

import numpy as np
from pyproj import CRS, Transformer

WGS84 = CRS.from_epsg(4326)
WEB_MERCATOR = CRS.from_epsg(3857)
# Equal-area projection used for areas and IoU (NSIDC EASE-Grid 2.0 global, metres).
EQUAL_AREA = CRS.from_epsg(6933)


def as_crs(crs) -> CRS:
    """Accept a pyproj CRS, rasterio CRS, EPSG int, or any string pyproj understands."""
    if isinstance(crs, CRS):
        return crs
    if hasattr(crs, "to_wkt"):  # rasterio.crs.CRS
        return CRS.from_wkt(crs.to_wkt())
    return CRS.from_user_input(crs)


def position_problem(lon, lat) -> str | None:
    """Why (``lon``, ``lat``) is not a WGS84 position (not a finite number, or outside [-180, 180] × [-90, 90]);
    None when it is one."""
    for name, v, bound in (("longitude", lon, 180.0), ("latitude", lat, 90.0)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > bound:
            return f"{name} {v!r} is not in [-{bound:g}, {bound:g}]"
    return None


@functools.lru_cache(maxsize=64)
def _transformer(src_wkt: str, dst_wkt: str) -> Transformer:
    return Transformer.from_crs(CRS.from_wkt(src_wkt), CRS.from_wkt(dst_wkt), always_xy=True)


def get_transformer(src, dst) -> Transformer:
    """A cached ``Transformer.from_crs(src, dst, always_xy=True)``."""
    return _transformer(as_crs(src).to_wkt(), as_crs(dst).to_wkt())


def transform_xy(src, dst, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Transform coordinate arrays from ``src`` to ``dst`` CRS (x first)."""
    xs, ys = get_transformer(src, dst).transform(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    return np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)


def to_wgs84(crs, x, y) -> tuple[np.ndarray, np.ndarray]:
    """CRS coordinates → (lon, lat) degrees."""
    return transform_xy(crs, WGS84, x, y)


def from_wgs84(crs, lon, lat) -> tuple[np.ndarray, np.ndarray]:
    """(lon, lat) degrees → CRS coordinates."""
    return transform_xy(WGS84, crs, lon, lat)
