"""Pure georeferencing functions on rasterio ``Affine`` transforms, and :class:`Georeference`, an image's affine
and CRS together.

Convention (as rasterio/GDAL): an Affine maps pixel *corners*. Pixel (col=u, row=v) covers
[u, u+1) × [v, v+1); a keypoint at the centre of pixel (u, v) — the convention of every aligner
here, whose keypoint (0, 0) is the centre of the first pixel — maps to ``T @ (u + 0.5, v + 0.5)``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from affine import Affine

from geoloc.errors import GeoreferenceError, InputError
from geoloc.georef.crs import WEB_MERCATOR, as_crs, from_wgs84

#: Half the Web-Mercator world width in metres (EPSG:3857 spans ±this in x and y).
MERCATOR_HALF_WORLD = 20037508.342789244


@dataclasses.dataclass(frozen=True)
class Georeference:
    """Where an image's pixels lie: ``transform`` (an :class:`~affine.Affine` on pixel corners) maps them to
    ``crs`` (anything :func:`~geoloc.georef.crs.as_crs` takes)."""

    transform: Affine
    crs: object

    def __post_init__(self):
        if self.transform is None or self.crs is None:
            raise InputError("a georeference needs both a transform and a CRS")


def _apply(T: Affine, x, y) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    return T.a * x + T.b * y + T.c, T.d * x + T.e * y + T.f


def pixel_to_crs(T: Affine, u, v, offset: str = "center") -> tuple[np.ndarray, np.ndarray]:
    """Keypoint pixel coordinates (u=column, v=row) → CRS coordinates.

    ``offset="center"`` treats (u, v) as pixel-centre coordinates (adds 0.5), ``"corner"`` as
    corner coordinates (rasterio's ``ul``).
    """
    shift = {"center": 0.5, "corner": 0.0}.get(offset)
    if shift is None:
        raise InputError(f"offset must be 'center' or 'corner', not {offset!r}")
    return _apply(T, np.asarray(u, float) + shift, np.asarray(v, float) + shift)


def crs_to_pixel(T: Affine, x, y, offset: str = "center") -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`pixel_to_crs`: CRS coordinates → fractional keypoint (u, v)."""
    shift = {"center": 0.5, "corner": 0.0}.get(offset)
    if shift is None:
        raise InputError(f"offset must be 'center' or 'corner', not {offset!r}")
    if abs(T.determinant) < 1e-300:
        raise GeoreferenceError("affine transform is singular")
    u, v = _apply(~T, x, y)
    return u - shift, v - shift


def rowcol(T: Affine, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Integer (row, col) of the pixel that contains CRS point (x, y), as ``rasterio.transform.rowcol``."""
    u, v = _apply(~T, x, y)
    return np.floor(v).astype(np.int64), np.floor(u).astype(np.int64)


def affine_from_bounds(left: float, bottom: float, right: float, top: float, width: int, height: int) -> Affine:
    """North-up affine for a raster whose outer pixel edges are the given bounds."""
    if width <= 0 or height <= 0:
        raise InputError(f"raster size must be positive, got {width}×{height}")
    if not (right > left and top > bottom):
        raise GeoreferenceError(f"degenerate bounds left={left} bottom={bottom} right={right} top={top}")
    return Affine((right - left) / width, 0.0, left, 0.0, -(top - bottom) / height, top)


def _check_latlon(lat: float, lon: float) -> None:
    if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
        raise InputError(f"latitude/longitude out of range: lat={lat}, lon={lon}")


def affine_from_corner_latlon(
    tl_lat: float, tl_lon: float, br_lat: float, br_lon: float, width: int, height: int, mode: str = "mercator"
) -> tuple[Affine, object]:
    """Affine + CRS for a plain image whose outer top-left / bottom-right corners are given in lat/lon.

    ``mode="mercator"``: the image is Web-Mercator-native (tiles exported from web maps), so the
    corners are converted to EPSG:3857 and the affine built there (exact for such tiles).
    ``mode="linear"``: the image is linear in lat/lon (EPSG:4326 plate carrée).
    """
    for lat, lon in ((tl_lat, tl_lon), (br_lat, br_lon)):
        _check_latlon(lat, lon)
    if mode == "linear":
        return affine_from_bounds(tl_lon, br_lat, br_lon, tl_lat, width, height), "EPSG:4326"
    if mode == "mercator":
        (x0, x1), (y0, y1) = from_wgs84(WEB_MERCATOR, [tl_lon, br_lon], [tl_lat, br_lat])
        return affine_from_bounds(x0, y1, x1, y0, width, height), "EPSG:3857"
    raise InputError(f"mode must be 'mercator' or 'linear', not {mode!r}")


def xyz_tile_bounds(z: int, row: int, col: int, n_rows: int = 1, n_cols: int = 1) -> tuple[float, float, float, float]:
    """EPSG:3857 bounds (left, bottom, right, top) of a block of XYZ tiles; row counts from the north."""
    if z < 0 or z > 30:
        raise InputError(f"zoom out of range: {z}")
    n = 2**z
    if n_rows <= 0 or n_cols <= 0:
        raise InputError(f"tile block size must be positive, got {n_rows}×{n_cols}")
    size = 2 * MERCATOR_HALF_WORLD / n
    left = -MERCATOR_HALF_WORLD + col * size
    top = MERCATOR_HALF_WORLD - row * size
    return left, top - n_rows * size, left + n_cols * size, top


def xyz_tile_affine(z: int, row: int, col: int, n_rows: int, n_cols: int, width: int, height: int) -> Affine:
    """Exact EPSG:3857 affine for an image of ``width×height`` pixels covering an XYZ tile block."""
    return affine_from_bounds(*xyz_tile_bounds(z, row, col, n_rows, n_cols), width, height)


def tile_corner_latlon(z: int, row: int, col: int) -> tuple[float, float]:
    """(lat, lon) of the north-west corner of tile (z, row, col)."""
    n = 2**z
    lon = col / n * 360.0 - 180.0
    lat = math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * row / n))))
    return lat, lon


def ground_resolution_m(T: Affine, crs, lat: float | None = None) -> float:
    """Approximate ground size of one pixel in metres (geometric mean of the two axes).

    For EPSG:3857 the Mercator scale factor at ``lat`` is removed; for geographic CRSs degrees
    are converted at ``lat``.
    """
    crs = as_crs(crs)
    px = math.sqrt(abs(T.determinant))
    if crs.is_geographic:
        lat = 0.0 if lat is None else lat
        return px * 111_320.0 * math.sqrt(max(math.cos(math.radians(lat)), 1e-12))
    if crs.equals(WEB_MERCATOR) and lat is not None:
        return px * math.cos(math.radians(lat))
    return px
