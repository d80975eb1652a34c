"""Footprints: an image's outline on the ground, from a homography into a georeferenced raster.

query corners → H → raster pixels (edges densified) → raster CRS → WGS84 polygon, exterior ring
counter-clockwise, split at the antimeridian into a MultiPolygon when it crosses it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, box
from shapely.geometry.polygon import orient

from geoloc.errors import DegenerateGeometryError
from geoloc.geometry.verify import image_corners, project_points
from geoloc.georef.crs import EQUAL_AREA, WGS84, to_wgs84, transform_xy
from geoloc.georef.transform import pixel_to_crs


@dataclasses.dataclass(frozen=True)
class Footprint:
    """A ground footprint in WGS84: ``geometry`` (Polygon or MultiPolygon, lon/lat), ``center`` (lon, lat)."""

    geometry: Polygon | MultiPolygon
    center: tuple[float, float]

    @property
    def area_m2(self) -> float:
        """Ground area in m² (:func:`area_m2`)."""
        return area_m2(self.geometry)

    def scaled(self, factor: float) -> Polygon | MultiPolygon:
        """The footprint scaled linearly about its centroid (EarthMatch's 3× success test)."""
        return scale_about_centroid(self.geometry, factor)

    def contains(self, lon: float, lat: float, scale: float = 1.0) -> bool:
        geom = self.geometry if scale == 1.0 else self.scaled(scale)
        return bool(geom.covers(shapely.Point(lon, lat)))


def densify_ring(corners: np.ndarray, points_per_edge: int = 16) -> np.ndarray:
    """(4, 2) closed-ring corners → (4·k, 2) points along the edges (first point not repeated)."""
    corners = np.asarray(corners, dtype=np.float64)
    t = np.linspace(0.0, 1.0, points_per_edge, endpoint=False)[:, None]
    nxt = np.roll(corners, -1, axis=0)
    return np.concatenate([a + t * (b - a) for a, b in zip(corners, nxt)])


def _unwrap_lon(lon: np.ndarray) -> np.ndarray:
    """Make a ring's longitudes continuous (no ±360 jumps between neighbours)."""
    d = np.diff(lon)
    jumps = np.concatenate([[0.0], np.cumsum(-360.0 * np.round(d / 360.0))])
    return lon + jumps


def split_antimeridian(lon: np.ndarray, lat: np.ndarray) -> Polygon | MultiPolygon:
    """A WGS84 ring (open or closed) → Polygon, or MultiPolygon split at ±180° when it crosses it."""
    lon = _unwrap_lon(np.asarray(lon, dtype=np.float64))
    poly = Polygon(np.column_stack([lon, lat]))
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
        polys = [g for g in getattr(poly, "geoms", [poly]) if isinstance(g, Polygon) and g.area > 0]
        if not polys:
            raise DegenerateGeometryError("footprint polygon is degenerate")
        poly = max(polys, key=lambda g: g.area)
    parts = []
    minx, _, maxx, _ = poly.bounds
    for shift in range(int(np.floor((minx + 180) / 360)), int(np.floor((maxx + 180) / 360)) + 1):
        window = box(-180 + 360 * shift, -90, 180 + 360 * shift, 90)
        piece = poly.intersection(window)
        for g in getattr(piece, "geoms", [piece]):
            if isinstance(g, Polygon) and g.area > 0:
                parts.append(orient(shapely.affinity.translate(g, xoff=-360 * shift), 1.0))
    if not parts:
        raise DegenerateGeometryError("footprint polygon is empty")
    return parts[0] if len(parts) == 1 else MultiPolygon(parts)


def footprint_from_homography(
    H: np.ndarray, query_size: tuple[int, int], transform, crs, points_per_edge: int = 16
) -> Footprint:
    """Footprint of a query image (``query_size`` = (width, height)) mapped by ``H`` into a raster.

    ``H`` maps query keypoints to raster keypoints (pixel-centre convention); ``transform``/``crs``
    georeference the raster (for a crop: the crop's own transform).
    """
    w, h = query_size
    ring = densify_ring(image_corners(w, h), points_per_edge)
    px = project_points(H, ring)
    if not np.isfinite(px).all():
        raise DegenerateGeometryError("homography maps the image outline to infinity")
    # A sign change of the projective scale means the outline crosses the horizon: the "polygon" wraps
    # through infinity and its finite vertices describe nothing on the ground.
    w_scale = np.hstack([ring, np.ones((len(ring), 1))]) @ np.asarray(H, dtype=np.float64)[2]
    if not ((w_scale > 0).all() or (w_scale < 0).all()):
        raise DegenerateGeometryError("homography folds the image outline through the horizon")
    x, y = pixel_to_crs(transform, px[:, 0], px[:, 1])
    lon, lat = to_wgs84(crs, x, y)
    if not (np.isfinite(lon).all() and np.isfinite(lat).all()):
        raise DegenerateGeometryError("footprint falls outside the valid area of the CRS")
    centre_px = project_points(H, [[(w - 1) / 2.0, (h - 1) / 2.0]])[0]
    cx, cy = pixel_to_crs(transform, centre_px[0], centre_px[1])
    clon, clat = to_wgs84(crs, cx, cy)
    clon = float((clon + 180.0) % 360.0 - 180.0)
    return Footprint(split_antimeridian(lon, lat), (clon, float(clat)))


def footprint_from_bounds(transform, crs, width: int, height: int, points_per_edge: int = 16) -> Footprint:
    """The footprint of a whole raster (identity homography)."""
    return footprint_from_homography(np.eye(3), (width, height), transform, crs, points_per_edge)


def _to_equal_area(geom):
    def fn(coords):
        x, y = transform_xy(WGS84, EQUAL_AREA, coords[:, 0], coords[:, 1])
        return np.column_stack([x, y])

    return shapely.transform(geom, fn)


def area_m2(geom) -> float:
    """Area of a WGS84 (Multi)Polygon in m², on an equal-area projection."""
    return float(_to_equal_area(geom).area)


def iou(a, b) -> float:
    """Intersection over union of two WGS84 footprints (Footprint or geometry), on an equal-area projection."""
    ga = _to_equal_area(a.geometry if isinstance(a, Footprint) else a)
    gb = _to_equal_area(b.geometry if isinstance(b, Footprint) else b)
    union = ga.union(gb).area
    return float(ga.intersection(gb).area / union) if union > 0 else 0.0


def scale_about_centroid(geom, factor: float):
    """Scale a WGS84 geometry linearly about its centroid (in lon/lat, as EarthMatch does)."""
    c = geom.centroid
    return shapely.affinity.scale(geom, xfact=factor, yfact=factor, origin=c)


def distance_km(lon1, lat1, lon2, lat2) -> np.ndarray:
    """Great-circle (WGS84 ellipsoid geodesic) distance in km."""
    from pyproj import Geod

    _, _, d = Geod(ellps="WGS84").inv(
        np.asarray(lon1, float), np.asarray(lat1, float), np.asarray(lon2, float), np.asarray(lat2, float)
    )
    return np.asarray(d) / 1000.0
