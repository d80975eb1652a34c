"""Error estimate in metres of a footprint, from the geometric fit that produced it.

The homography ``H`` (query px → reference px, pixel-centre convention) is treated as the
least-squares fit of its inlier correspondences. Its 8 parameters get the first-order covariance
``C = σ² (JᵀJ)⁻¹`` (J: Jacobian of the reprojected inliers, σ²: the inlier residual variance with
2N − 8 degrees of freedom), propagated to the photo's centre and outer corners, then to local
east/north metres through the reference's georeferencing.

Neighbouring matches are not independent (a dense matcher returns thousands that share one local
error), so the covariance is inflated by N / N_eff, N_eff the number of cells of a 32×32 grid over
the photo that hold an inlier. A point's 95 % radius is ``sqrt(χ²₂(0.95) · λ_max)`` of its 2×2
covariance in metres: the circle holds the whole 95 % ellipse, a conservative bound.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import shapely
from pyproj import Geod

from geoloc.errors import DegenerateGeometryError, GeolocError, InputError
from geoloc.geometry.verify import image_corners, project_points
from geoloc.georef.crs import to_wgs84
from geoloc.georef.transform import pixel_to_crs

GRID_CELLS = 4
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """95 % error radii in metres: ``centre_m`` (the photo centre), ``corners_m`` (TL, TR, BR, BL outer
    corners); ``ellipse`` the centre's 95 % ellipse (semi-major m, semi-minor m, azimuth of the major
    axis in degrees clockwise from north, in [0, 180)); ``sigma_px`` the per-axis inlier residual deviation in
    reference px; ``n_inliers`` / ``n_effective`` the observations used and their grid-cell count."""

    centre_m: float
    corners_m: tuple[float, float, float, float]
    ellipse: tuple[float, float, float]
    sigma_px: float
    n_inliers: int
    n_effective: int
    confidence: float = 0.95

    def properties(self) -> dict:
        """The fields records and GeoJSON properties carry (see data_specs/footprints.md)."""
        major, minor, azimuth = self.ellipse
        return {
            "uncertainty_m": self.centre_m,
            "uncertainty_corners_m": list(self.corners_m),
            "uncertainty_ellipse": {"semi_major_m": major, "semi_minor_m": minor, "azimuth_deg": azimuth},
        }


def _normalizer(pts: np.ndarray) -> np.ndarray:
    """Similarity moving ``pts`` to zero mean and unit RMS distance (Hartley), for a well-conditioned JᵀJ."""
    c = pts.mean(axis=0)
    s = math.sqrt(max(float(((pts - c) ** 2).sum(axis=1).mean()), 1e-12))
    return np.array([[1 / s, 0, -c[0] / s], [0, 1 / s, -c[1] / s], [0, 0, 1.0]])


def _jacobian(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N, 2, 8) derivative of the projected points by (h11, h12, h13, h21, h22, h23, h31, h32), h33 = 1."""
    x, y = pts[:, 0], pts[:, 1]
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    u = (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w
    v = (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w
    J = np.zeros((len(pts), 2, 8))
    one = np.ones_like(x)
    J[:, 0, 0:3] = np.stack([x, y, one], axis=1) / w[:, None]
    J[:, 1, 3:6] = np.stack([x, y, one], axis=1) / w[:, None]
    J[:, 0, 6:8] = -np.stack([u * x, u * y], axis=1) / w[:, None]
    J[:, 1, 6:8] = -np.stack([v * x, v * y], axis=1) / w[:, None]
    return J


def occupied_cells(pts: np.ndarray, size: tuple[int, int], cells: int = GRID_CELLS) -> int:
    """How many cells of a ``cells``×``cells`` grid over an image of ``size`` = (width, height) hold a point."""
    w, h = size
    cx = np.clip((np.asarray(pts[:, 0]) + 0.5) * cells / w, 0, cells - 1).astype(int)
    cy = np.clip((np.asarray(pts[:, 1]) + 0.5) * cells / h, 0, cells - 1).astype(int)
    return int(len(np.unique(cy * cells + cx)))


def _metres_per_pixel(transform, crs, u: float, v: float) -> np.ndarray:
    """2×2 Jacobian of reference px (u, v) → local (east, north) metres on the WGS84 ellipsoid."""
    x, y = pixel_to_crs(transform, [u, u + 1, u], [v, v, v + 1])
    lon, lat = to_wgs84(crs, x, y)
    if not (np.isfinite(lon).all() and np.isfinite(lat).all()):
        raise DegenerateGeometryError("footprint point falls outside the valid area of the CRS")
    phi = math.radians(float(lat[0]))
    k = 1 - _WGS84_E2 * math.sin(phi) ** 2
    north = _WGS84_A * (1 - _WGS84_E2) / k**1.5  # meridional radius of curvature
    east = _WGS84_A / math.sqrt(k) * math.cos(phi)  # parallel radius
    dlon = (lon[1:] - lon[0] + 180.0) % 360.0 - 180.0
    dlat = lat[1:] - lat[0]
    return np.array([np.radians(dlon) * east, np.radians(dlat) * north])  # columns: d/du, d/dv


def _radius(cov: np.ndarray, k: float) -> float:
    return math.sqrt(k * max(float(np.linalg.eigvalsh(cov)[-1]), 0.0))


def homography_uncertainty(
    H, kpts_query, kpts_ref, query_size: tuple[int, int], transform, crs, confidence: float = 0.95
) -> Uncertainty:
    """Uncertainty of the footprint of a ``query_size`` = (width, height) photo placed by ``H``.

    ``kpts_query`` / ``kpts_ref`` (N, 2): the inlier correspondences of the fit (pixel-centre
    coordinates); ``transform`` / ``crs`` georeference the reference pixels ``H`` maps into.
    DegenerateGeometryError with fewer than 5 inliers or a singular fit.
    """
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence must be in (0, 1), got {confidence}")
    H = np.asarray(H, dtype=np.float64)
    src = np.asarray(kpts_query, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(kpts_ref, dtype=np.float64).reshape(-1, 2)
    n = len(src)
    if len(dst) != n:
        raise InputError(f"point arrays differ in length: {n} vs {len(dst)}")
    if n < 5:
        raise DegenerateGeometryError(f"too few inliers for an uncertainty estimate ({n} < 5)")
    if H.shape != (3, 3) or not np.isfinite(H).all() or abs(H[2, 2]) < 1e-300:
        raise DegenerateGeometryError("homography is not a finite 3×3 matrix")
    residual = dst - project_points(H, src)
    if not np.isfinite(residual).all():
        raise DegenerateGeometryError("homography maps an inlier to infinity")
    sigma2 = float((residual**2).sum()) / (2 * n - 8)

    Ns, Nd = _normalizer(src), _normalizer(dst)
    Hn = Nd @ H @ np.linalg.inv(Ns)
    Hn = Hn / Hn[2, 2]
    src_n = project_points(Ns, src)
    J = _jacobian(Hn, src_n).reshape(-1, 8)
    scale = Nd[0, 0]  # normalized units per reference px
    n_eff = occupied_cells(src, query_size)
    try:
        C = np.linalg.inv(J.T @ J) * sigma2 * scale**2 * (n / n_eff)
    except np.linalg.LinAlgError as exc:
        raise DegenerateGeometryError("inliers do not constrain the homography (singular fit)") from exc
    if not np.isfinite(C).all():
        raise DegenerateGeometryError("inliers do not constrain the homography (singular fit)")

    w, h = query_size
    points = np.vstack([[[(w - 1) / 2.0, (h - 1) / 2.0]], image_corners(w, h)])
    G = _jacobian(Hn, project_points(Ns, points)) / scale  # reference px per parameter
    ref_px = project_points(H, points)
    k = -2.0 * math.log(1.0 - confidence)  # χ² quantile, 2 degrees of freedom
    covs = []
    for g, (u, v) in zip(G, ref_px):
        M = _metres_per_pixel(transform, crs, u, v)
        covs.append(M @ g @ C @ g.T @ M.T)
    lam, vec = np.linalg.eigh(covs[0])
    east, north = vec[:, 1]
    azimuth = math.degrees(math.atan2(east, north)) % 180.0
    ellipse = (math.sqrt(k * max(lam[1], 0.0)), math.sqrt(k * max(lam[0], 0.0)), azimuth)
    return Uncertainty(
        _radius(covs[0], k), tuple(_radius(c, k) for c in covs[1:]), ellipse, math.sqrt(sigma2), n, n_eff, confidence
    )


def uncertainty_fields(H, kpts_query, kpts_ref, query_size: tuple[int, int], transform, crs) -> dict:
    """The record / GeoJSON fields of :meth:`Uncertainty.properties`; when no estimate can be made, ``uncertainty_m``
    is None and ``uncertainty_reason`` says why."""
    try:
        return homography_uncertainty(H, kpts_query, kpts_ref, query_size, transform, crs).properties()
    except GeolocError as exc:
        return {"uncertainty_m": None, "uncertainty_reason": exc.message}


def ellipse_polygon(
    centre_lonlat: tuple[float, float], ellipse: tuple[float, float, float], vertices: int = 64
) -> shapely.Polygon:
    """The 95 % ellipse (semi-major m, semi-minor m, azimuth °) about a (lon, lat) centre, as a WGS84 polygon."""
    major, minor, azimuth = ellipse
    t = np.linspace(0.0, 2 * np.pi, vertices, endpoint=False)
    a = math.radians(azimuth)
    # Major axis along the azimuth (clockwise from north): offsets in (east, north) metres.
    along, across = major * np.cos(t), minor * np.sin(t)
    east = along * math.sin(a) + across * math.cos(a)
    north = along * math.cos(a) - across * math.sin(a)
    dist = np.hypot(east, north)
    az = np.degrees(np.arctan2(east, north))
    lon, lat, _ = Geod(ellps="WGS84").fwd(
        np.full(vertices, centre_lonlat[0]), np.full(vertices, centre_lonlat[1]), az, dist
    )
    return shapely.Polygon(np.column_stack([lon, lat]))
