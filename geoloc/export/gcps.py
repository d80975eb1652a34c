"""Ground control points from inlier correspondences: a GDAL VRT over the original photo and a QGIS
georeferencer ``.points`` file, both in lon/lat (EPSG:4326).

A GCP pairs a photo position with the ground position of its *matched* reference point (not the homography's
prediction), so ``gdalwarp -tps`` or ``-order 2`` on the VRT can follow what a plane-to-plane homography
cannot (relief, lens distortion). At most ``max_points`` are kept, spread over the photo: a square grid of
about ``max_points`` cells, each cell's matches ranked by reprojection error, taken round-robin (every cell's
best first, then every cell's second best...), so a textured corner cannot take the whole budget.

Pixel conventions: GDAL GCP ``pixel``/``line`` and QGIS ``sourceX``/``sourceY`` count from the photo's outer
top-left corner (keypoint (u, v) is at (u + 0.5, v + 0.5)); QGIS stores the row negated (QGIS 3 layout).
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from geoloc.errors import InputError
from geoloc.geometry.verify import project_points
from geoloc.georef.crs import WGS84, to_wgs84
from geoloc.georef.transform import pixel_to_crs
from geoloc.imagefile import quiet_not_georeferenced
from geoloc.run.atomicio import atomic_path, atomic_write_text

MAX_GCPS = 300


@dataclasses.dataclass(frozen=True)
class GCPs:
    """(N, 2) photo keypoints (pixel centres), their (N, 2) lon/lat and (N,) reprojection errors in reference px."""

    photo_px: np.ndarray
    lonlat: np.ndarray
    errors: np.ndarray

    def __len__(self) -> int:
        return len(self.photo_px)


def balanced_subset(points, size: tuple[int, int], max_points: int = MAX_GCPS, rank=None) -> np.ndarray:
    """Indices of at most ``max_points`` of (N, 2) ``points`` spread over a ``size`` = (width, height) image.

    ``rank`` (N,): lower is better within a cell (default: input order). The result is sorted.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(pts)
    if n <= max_points:
        return np.arange(n)
    w, h = size
    g = max(1, math.ceil(math.sqrt(max_points)))
    cx = np.clip(((pts[:, 0] + 0.5) * g / w).astype(int), 0, g - 1)
    cy = np.clip(((pts[:, 1] + 0.5) * g / h).astype(int), 0, g - 1)
    cell = cy * g + cx
    rank = np.arange(n) if rank is None else np.asarray(rank, dtype=np.float64)
    order = np.lexsort((rank, cell))  # by cell, then rank within the cell
    sorted_cells = cell[order]
    first = np.searchsorted(sorted_cells, sorted_cells, side="left")
    within = np.arange(n) - first  # position of each match inside its cell
    picked = order[np.lexsort((sorted_cells, within))][:max_points]
    return np.sort(picked)


def gcps_from_inliers(
    H, kpts_query, kpts_ref, photo_size: tuple[int, int], ref_transform, ref_crs, max_points: int = MAX_GCPS
) -> GCPs:
    """The grid-balanced GCP subset of inlier correspondences, ground positions in lon/lat."""
    q = np.asarray(kpts_query, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(kpts_ref, dtype=np.float64).reshape(-1, 2)
    if len(q) != len(r):
        raise InputError(f"point arrays differ in length: {len(q)} vs {len(r)}")
    errors = np.linalg.norm(project_points(H, q) - r, axis=1)
    keep = balanced_subset(q, photo_size, max_points, rank=errors)
    x, y = pixel_to_crs(ref_transform, r[keep, 0], r[keep, 1])
    lon, lat = to_wgs84(ref_crs, x, y)
    return GCPs(q[keep], np.column_stack([lon, lat]), errors[keep])


def write_vrt(photo_path: str | os.PathLike, gcps: GCPs, path: str | os.PathLike) -> Path:
    """A VRT at ``path`` exposing the photo's bands unchanged, with ``gcps`` in EPSG:4326 (written by GDAL)."""
    import rasterio
    import rasterio.shutil
    from rasterio.control import GroundControlPoint
    from rasterio.crs import CRS

    if len(gcps) < 3:
        raise InputError(f"a VRT needs at least 3 GCPs, got {len(gcps)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    points = [
        GroundControlPoint(row=float(v) + 0.5, col=float(u) + 0.5, x=float(lon), y=float(lat), id=str(i))
        for i, ((u, v), (lon, lat)) in enumerate(zip(gcps.photo_px, gcps.lonlat))
    ]
    quiet_not_georeferenced()
    with atomic_path(path) as tmp:
        rasterio.shutil.copy(os.path.abspath(photo_path), tmp, driver="VRT")
        with rasterio.open(tmp, "r+") as ds:
            ds.gcps = (points, CRS.from_epsg(4326))
    return path


def write_qgis_points(gcps: GCPs, path: str | os.PathLike) -> Path:
    """A QGIS georeferencer ``.points`` file (``#CRS:`` line, then
    ``mapX,mapY,sourceX,sourceY,enable,dX,dY,residual``)."""
    lines = [f"#CRS: {WGS84.to_wkt()}", "mapX,mapY,sourceX,sourceY,enable,dX,dY,residual"]
    for (u, v), (lon, lat) in zip(gcps.photo_px, gcps.lonlat):
        lines.append(f"{lon:.9f},{lat:.9f},{u + 0.5:.4f},{-(v + 0.5):.4f},1,0,0,0")
    return atomic_write_text(path, "\n".join(lines) + "\n")
