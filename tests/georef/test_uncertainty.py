"""Footprint uncertainty from the homography fit: units, scaling with noise, and coverage on generated pairs."""

from __future__ import annotations

import numpy as np
import pytest
from affine import Affine

from geoloc.errors import DegenerateGeometryError
from geoloc.geometry.verify import project_points
from geoloc.georef.uncertainty import ellipse_polygon, homography_uncertainty
from geoloc.synthetic.pairs import homography_about_center

SIZE = (400, 300)
UTM = Affine(10.0, 0.0, 500000.0, 0.0, -10.0, 4500000.0)
H = homography_about_center(SIZE, rotation_deg=20, scale=0.9, perspective=(0.05, 0.03), translation=(50, 30))


def _matches(sigma, n=400, seed=0, H=H):
    rng = np.random.default_rng(seed)
    q = rng.uniform([0, 0], [SIZE[0] - 1, SIZE[1] - 1], (n, 2))
    return q, project_points(H, q) + rng.normal(0, sigma, (n, 2))


def test_radius_grows_with_the_residual_noise_and_vanishes_without_it():
    radii = [homography_uncertainty(H, *_matches(s), SIZE, UTM, "EPSG:32618").centre_m for s in (0.0, 0.5, 1.0)]
    assert radii[0] < 1e-6
    assert radii[2] / radii[1] == pytest.approx(2.0, rel=0.15)


def test_corners_are_less_certain_than_the_centre_and_units_are_metres():
    q, r = _matches(0.5)
    u10 = homography_uncertainty(H, q, r, SIZE, UTM, "EPSG:32618")
    u1 = homography_uncertainty(H, q, r, SIZE, Affine(1.0, 0, 500000.0, 0, -1.0, 4500000.0), "EPSG:32618")
    assert min(u10.corners_m) > u10.centre_m
    assert u10.centre_m == pytest.approx(10 * u1.centre_m, rel=1e-3)  # UTM scale factor ≈ 1 at the false easting
    assert u10.sigma_px == pytest.approx(0.5, rel=0.1)  # per axis
    props = u10.properties()
    assert props["uncertainty_m"] == u10.centre_m and len(props["uncertainty_corners_m"]) == 4
    major, minor, azimuth = u10.ellipse
    assert major == pytest.approx(u10.centre_m) and 0 < minor <= major and 0 <= azimuth < 180


def test_geographic_reference_gives_the_same_metres():
    """The same ground in EPSG:4326 (degree pixels) and in UTM gives the same radius."""
    from geoloc.georef.crs import to_wgs84

    lon, lat = to_wgs84("EPSG:32618", [500000.0, 500010.0], [4500000.0, 4500010.0])
    geo = Affine(lon[1] - lon[0], 0, lon[0], 0, -(lat[1] - lat[0]), lat[0])
    q, r = _matches(0.5)
    a = homography_uncertainty(H, q, r, SIZE, UTM, "EPSG:32618").centre_m
    b = homography_uncertainty(H, q, r, SIZE, geo, "EPSG:4326").centre_m
    assert b == pytest.approx(a, rel=0.02)


def test_clustered_matches_are_less_certain_than_spread_ones():
    q, r = _matches(0.5, n=2000)
    corner = (q[:, 0] < 99) & (q[:, 1] < 74)  # one cell of the 4×4 grid
    spread = homography_uncertainty(H, q, r, SIZE, UTM, "EPSG:32618")
    clustered = homography_uncertainty(H, q[corner], r[corner], SIZE, UTM, "EPSG:32618")
    assert clustered.n_effective == 1 < spread.n_effective
    assert clustered.centre_m > 5 * spread.centre_m


def test_too_few_inliers_is_degenerate():
    q, r = _matches(0.5, n=4)
    with pytest.raises(DegenerateGeometryError, match="too few"):
        homography_uncertainty(H, q, r, SIZE, UTM, "EPSG:32618")


def test_ellipse_polygon_has_the_radii_in_metres():
    from geoloc.georef.footprint import distance_km

    poly = ellipse_polygon((10.0, 45.0), (30.0, 10.0, 90.0))
    lon, lat = np.asarray(poly.exterior.coords).T
    d = distance_km(np.full(len(lon), 10.0), np.full(len(lon), 45.0), lon, lat) * 1000
    assert d.max() == pytest.approx(30.0, rel=1e-3) and d.min() == pytest.approx(10.0, rel=1e-2)
    assert abs(lat[np.argmax(d)] - 45.0) < 1e-6  # azimuth 90°: the major axis runs east-west


def test_true_centre_within_the_95_percent_radius_on_generated_pairs():
    """Real Sentinel-2 crops warped by known homographies (other bands included), matched by SIFT: the true
    centre lies inside the reported radius for ≥ 90 % of the pairs, and the radius stays informative."""
    from geoloc.aligners.classical import SiftAligner
    from geoloc.geometry.verify import estimate_homography
    from geoloc.synthetic.pairs import MODERATE_CASES, make_pair

    aligner = SiftAligner()
    inside, radii = [], []
    for case in MODERATE_CASES:
        pair = make_pair(case, size=320)
        c = aligner.align(pair.query, pair.reference, query_mask=pair.query_mask)
        fit = estimate_homography(c.kpts_query, c.kpts_ref)
        assert fit.ok and fit.n_inliers >= 50, case.name
        u = homography_uncertainty(
            fit.matrix, c.kpts_query[fit.inliers], c.kpts_ref[fit.inliers], pair.query_size, UTM, "EPSG:32618"
        )
        centre = [[(pair.query_size[0] - 1) / 2, (pair.query_size[1] - 1) / 2]]
        error_m = 10.0 * np.linalg.norm(project_points(fit.matrix, centre) - project_points(pair.H, centre))
        inside.append(error_m <= u.centre_m)
        radii.append(u.centre_m)
    assert np.mean(inside) >= 0.9
    assert max(radii) < 10.0  # one reference pixel: the estimate is not vacuous
