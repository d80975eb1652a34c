"""Where a photo lands: photo keypoint px → reference px (``H``) → reference CRS (affine) → target CRS.

``Placement`` checks the placement once (near-degenerate homography, outline through the horizon, footprint
across the antimeridian: :class:`~geoloc.errors.DegenerateGeometryError` with the reason) and chooses the
output grid: north-up in the target CRS, covering the photo's outline, square pixels whose size is the
photo's own mean ground sampling (its footprint area over its pixel count) unless one is asked for.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import shapely
from affine import Affine
from pyproj import CRS

from geoloc.errors import DegenerateGeometryError, InputError
from geoloc.geometry.verify import check_homography, image_corners, project_points
from geoloc.georef.crs import as_crs, transform_xy
from geoloc.georef.footprint import Footprint, densify_ring, footprint_from_homography
from geoloc.georef.transform import crs_to_pixel, pixel_to_crs

#: Largest ratio of the projective depth between two photo corners: beyond it the horizon is so close that
#: one end of the photo spans hundreds of times the ground of the other, and no raster is meaningful.
MAX_DEPTH_RATIO = 10.0
#: Largest output raster at the photo's own resolution, in multiples of its pixel count (a larger one means a
#: footprint so skewed that its bounding box is mostly empty), and at any resolution asked for.
MAX_PIXEL_RATIO = 16.0
MAX_PIXELS = 2e9


#: Degrees a footprint may reach beyond its target CRS's area of use (a UTM zone's neighbour strips are usable).
AREA_OF_USE_MARGIN_DEG = 3.0


def _outside_area_of_use(footprint_lonlat, crs) -> str | None:
    """Why a WGS84 footprint lies outside ``crs``'s area of use (with :data:`AREA_OF_USE_MARGIN_DEG`); None inside
    it or when the CRS declares none."""
    area = crs.area_of_use
    if area is None:
        return None
    m = AREA_OF_USE_MARGIN_DEG
    west, south, east, north = footprint_lonlat.bounds
    if west >= area.west - m and east <= area.east + m and south >= area.south - m and north <= area.north + m:
        return None
    return (
        f"(lon {west:.2f}…{east:.2f}, lat {south:.2f}…{north:.2f}) leaves the valid area of {crs.name} "
        f"(lon {area.west:g}…{area.east:g}, lat {area.south:g}…{area.north:g})"
    )


@dataclasses.dataclass(frozen=True)
class Placement:
    """A checked placement of a ``photo_size`` = (width, height) photo; build it with :meth:`create`.

    ``transform`` / ``width`` / ``height``: the output grid in ``crs`` (an Affine on pixel corners).
    """

    H: np.ndarray
    photo_size: tuple[int, int]
    ref_transform: Affine
    ref_crs: CRS
    crs: CRS
    transform: Affine
    width: int
    height: int
    footprint: Footprint

    @classmethod
    def create(
        cls, H, photo_size: tuple[int, int], ref_transform: Affine, ref_crs, crs=None, resolution: float | None = None
    ) -> "Placement":
        """``crs``: target CRS (default the reference's); ``resolution``: output pixel size in its units."""
        H = np.asarray(H, dtype=np.float64)
        w, h = int(photo_size[0]), int(photo_size[1])
        if w < 1 or h < 1:
            raise InputError(f"photo size must be positive, got {photo_size}")
        reason = check_homography(H, w, h, max_area_ratio=math.inf, min_area_ratio=0.0)
        if reason:
            raise DegenerateGeometryError(f"no raster: {reason}")
        depth = np.hstack([image_corners(w, h), np.ones((4, 1))]) @ H[2]
        if np.abs(depth).max() > MAX_DEPTH_RATIO * np.abs(depth).min():
            raise DegenerateGeometryError(
                f"no raster: the photo reaches near the horizon (projective depth "
                f"varies {np.abs(depth).max() / np.abs(depth).min():.0f}× over it)"
            )
        ref_crs = as_crs(ref_crs)
        fp = footprint_from_homography(H, (w, h), ref_transform, ref_crs)
        if isinstance(fp.geometry, shapely.MultiPolygon):
            raise DegenerateGeometryError("no raster: the footprint crosses the antimeridian")
        crs = ref_crs if crs is None else as_crs(crs)
        if (why := _outside_area_of_use(fp.geometry, crs)) is not None:
            raise DegenerateGeometryError(f"no raster: the footprint {why}")
        x, y = _outline(H, (w, h), ref_transform, ref_crs, crs)
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise DegenerateGeometryError(f"no raster: the footprint falls outside the valid area of {crs.name}")
        auto = resolution is None
        if auto:
            area = shapely.Polygon(np.column_stack([x, y])).area
            resolution = math.sqrt(area / (w * h))
        if not (math.isfinite(resolution) and resolution > 0):
            raise DegenerateGeometryError(f"no raster: output resolution {resolution!r} is not positive")
        left, top = float(x.min()), float(y.max())
        width = max(1, math.ceil((float(x.max()) - left) / resolution))
        height = max(1, math.ceil((top - float(y.min())) / resolution))
        if width * height > (MAX_PIXEL_RATIO * w * h if auto else MAX_PIXELS):
            limit = f"{MAX_PIXEL_RATIO:g}× the photo's pixels" if auto else f"{MAX_PIXELS:.0e} px"
            raise DegenerateGeometryError(f"no raster: the output would be {width}×{height} px, over {limit}")
        T = Affine(resolution, 0.0, left, 0.0, -resolution, top)
        return cls(H / H[2, 2], (w, h), ref_transform, ref_crs, crs, T, width, height, fp)

    @property
    def same_crs(self) -> bool:
        return self.crs.equals(self.ref_crs)

    def outline(self, points_per_edge: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """The photo's outer outline (edges densified) in target CRS coordinates."""
        return _outline(self.H, self.photo_size, self.ref_transform, self.ref_crs, self.crs, points_per_edge)

    def photo_to_crs(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """Photo keypoints (pixel centres) → target CRS coordinates."""
        px = project_points(self.H, np.column_stack([np.ravel(u), np.ravel(v)]))
        x, y = pixel_to_crs(self.ref_transform, px[:, 0], px[:, 1])
        return (x, y) if self.same_crs else transform_xy(self.ref_crs, self.crs, x, y)

    def crs_to_ref_px(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Target CRS coordinates → reference keypoint px."""
        if not self.same_crs:
            x, y = transform_xy(self.crs, self.ref_crs, x, y)
        return crs_to_pixel(self.ref_transform, x, y)

    def output_to_photo_matrix(self) -> np.ndarray:
        """3×3 map from output pixel centres to photo pixel centres; exact only when ``same_crs``."""
        # output centre (i, j) → CRS: transform @ (i + .5, j + .5); CRS → reference centre: ~ref @ (x, y) − .5
        half = Affine.translation(0.5, 0.5)
        A = ~half @ ~self.ref_transform @ self.transform @ half
        return np.linalg.inv(self.H) @ np.array([[A.a, A.b, A.c], [A.d, A.e, A.f], [0.0, 0.0, 1.0]])


def _outline(H, size, ref_transform, ref_crs, crs, points_per_edge: int = 64) -> tuple[np.ndarray, np.ndarray]:
    ring = project_points(H, densify_ring(image_corners(*size), points_per_edge))
    x, y = pixel_to_crs(ref_transform, ring[:, 0], ring[:, 1])
    return (x, y) if as_crs(crs).equals(ref_crs) else transform_xy(ref_crs, crs, x, y)
