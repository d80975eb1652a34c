"""Robust homography / affine estimation and the degeneracy checks, on generated point sets with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geoloc.errors import InputError
from geoloc.geometry import (
    check_homography,
    estimate_affine,
    estimate_homography,
    image_corners,
    local_turn_and_scale,
    project_points,
)
from geoloc.geometry.polygon import is_convex
from geoloc.synthetic import homography_about_center

SIZE = (640, 480)
H_TRUE = homography_about_center(
    SIZE, rotation_deg=35, scale=0.8, shear=0.1, perspective=(0.1, -0.05), translation=(12, -7)
)


def _points(n, rng):
    return rng.uniform([0, 0], [SIZE[0] - 1, SIZE[1] - 1], size=(n, 2))


def _corner_error(H):
    c = image_corners(*SIZE)
    return np.linalg.norm(project_points(H, c) - project_points(H_TRUE, c), axis=1).max()


def test_project_points_matches_manual_homogeneous_division():
    pts = np.array([[0.0, 0.0], [100.0, 50.0]])
    h = np.hstack([pts, np.ones((2, 1))]) @ H_TRUE.T
    np.testing.assert_allclose(project_points(H_TRUE, pts), h[:, :2] / h[:, 2:], rtol=1e-12)


def test_project_points_sends_the_horizon_to_inf():
    H = np.array([[1.0, 0, 0], [0, 1, 0], [0.01, 0, 1]])  # w = 0 on the line x = -100
    out = project_points(H, [[-100.0, 5.0], [3.0, 4.0]])
    assert np.isinf(out[0]).all() and np.isfinite(out[1]).all()


def test_image_corners_are_outer_pixel_edges():
    np.testing.assert_array_equal(image_corners(4, 3), [[-0.5, -0.5], [3.5, -0.5], [3.5, 2.5], [-0.5, 2.5]])


@pytest.mark.parametrize("method", ["magsac", "ransac"])
def test_exact_correspondences_recover_the_homography(method):
    rng = np.random.default_rng(0)
    src = _points(60, rng)
    m = estimate_homography(src, project_points(H_TRUE, src), method=method)
    assert m.ok and m.kind == "homography" and m.n_inliers == 60
    assert _corner_error(m.matrix) < 0.01
    assert m.errors.max() < 0.01 and m.matrix[2, 2] == pytest.approx(1.0)


@pytest.mark.parametrize("method", ["magsac", "ransac"])
def test_outlier_contaminated_correspondences(method):
    rng = np.random.default_rng(1)
    src = _points(400, rng)
    dst = project_points(H_TRUE, src) + rng.normal(0, 0.5, size=(400, 2))
    outliers = rng.random(400) < 0.4
    dst[outliers] = _points(int(outliers.sum()), rng)
    m = estimate_homography(src, dst, method=method, threshold=3.0)
    assert m.ok
    assert _corner_error(m.matrix) < 2.0
    # Nearly every inlier is found, and what is called an inlier is within the threshold.
    assert (m.inliers & ~outliers).sum() >= 0.95 * (~outliers).sum()
    assert (m.inliers & outliers).sum() <= 0.02 * outliers.sum()
    assert np.all(m.errors[m.inliers] <= 3.0 + 1e-6)
    assert m.inlier_ratio == pytest.approx(m.n_inliers / 400)


def test_affine_recovered_with_outliers():
    rng = np.random.default_rng(2)
    A = np.array([[0.9, -0.3, 20.0], [0.25, 1.1, -15.0], [0.0, 0.0, 1.0]])
    src = _points(200, rng)
    dst = project_points(A, src)
    bad = rng.random(200) < 0.3
    dst[bad] += rng.uniform(30, 80, size=(int(bad.sum()), 2))
    for method in ("magsac", "ransac"):
        m = estimate_affine(src, dst, method=method)
        assert m.ok and m.kind == "affine"
        np.testing.assert_allclose(m.matrix, A, atol=1e-4)
        np.testing.assert_array_equal(m.matrix[2], [0, 0, 1])
        assert not (m.inliers & bad).any() and m.n_inliers == int((~bad).sum())


@pytest.mark.parametrize("n", [0, 1, 4])
def test_too_few_matches_give_a_failed_model_with_reason(n):
    rng = np.random.default_rng(3)
    src = _points(n, rng)
    m = estimate_homography(src, src)
    assert not m.ok and m.matrix is None
    assert "too few matches" in m.reason
    assert m.inliers.shape == (n,) and not m.inliers.any() and np.isinf(m.errors).all()
    assert m.inlier_ratio == 0.0
    a = estimate_affine(src[:2], src[:2])
    assert not a.ok and "too few matches" in a.reason


def test_degenerate_collinear_points_fail_cleanly():
    x = np.linspace(0, 500, 30)
    src = np.stack([x, 2 * x + 3], axis=1)
    m = estimate_homography(src, src + 5)
    assert not m.ok and m.reason


def test_mismatched_lengths_and_unknown_method_raise():
    with pytest.raises(InputError):
        estimate_homography(np.zeros((5, 2)), np.zeros((6, 2)))
    with pytest.raises(InputError):
        estimate_homography(np.zeros((5, 2)), np.zeros((5, 2)), method="nope")


def test_check_homography_accepts_a_reasonable_warp():
    assert check_homography(H_TRUE, *SIZE) is None
    assert check_homography(np.eye(3), *SIZE) is None


def test_a_dart_shaped_quad_is_caught_as_a_horizon_fold():
    # Move the projected bottom-right corner inside the quad: fit H to those four corners. A homography keeps a
    # convex quad convex unless its horizon crosses it, so the dart is a fold through the horizon.
    import cv2

    corners = image_corners(*SIZE).astype(np.float32)
    dst = corners.copy()
    dst[2] = [150.0, 120.0]  # bottom-right pulled deep inside → a dart-shaped quad
    H = cv2.getPerspectiveTransform(corners, dst)
    assert not is_convex(project_points(H, corners))
    assert check_homography(H, *SIZE) == "projected quadrilateral folds through the horizon"


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-2.0, 2.0), min_size=8, max_size=8))
def test_every_homography_that_passes_maps_the_image_to_a_convex_quad(entries):
    H = np.append(np.array(entries) * [1, 1, 100, 1, 1, 100, 0.003, 0.003], 1.0).reshape(3, 3)
    if check_homography(H, *SIZE, min_area_ratio=0.0, max_area_ratio=np.inf, allow_reflection=True) is None:
        assert is_convex(project_points(H, image_corners(*SIZE)))


def test_check_homography_catches_area_blow_up_and_collapse():
    big = np.diag([4.0, 4.0, 1.0])  # 16× the area
    assert "exceeds" in check_homography(big, *SIZE)
    assert check_homography(big, *SIZE, max_area_ratio=20) is None
    assert check_homography(big, *SIZE, reference_area=4 * SIZE[0] * SIZE[1]) is None
    tiny = np.diag([0.005, 0.005, 1.0])
    assert "below" in check_homography(tiny, *SIZE)


def test_check_homography_catches_near_singular():
    H = np.array([[1.0, 2.0, 0.0], [1.0, 2.0 + 1e-12, 0.0], [0.0, 0.0, 1.0]])
    assert "singular" in check_homography(H, *SIZE)
    assert check_homography(None, *SIZE) == "no homography"
    assert "finite" in check_homography(np.full((3, 3), np.nan), *SIZE)


def test_check_homography_catches_horizon_fold():
    # w = 1 - x/300 changes sign inside a 640-px-wide image: the quad wraps through infinity.
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0 / 300, 0.0, 1.0]])
    assert "horizon" in check_homography(H, *SIZE)


def test_check_homography_rejects_mirror_images_unless_allowed():
    mirror = np.array([[-1.0, 0, 511], [0, 1, 0], [0, 0, 1]])
    assert check_homography(mirror, 512, 512) == "homography mirrors the image"
    assert check_homography(mirror, 512, 512, allow_reflection=True) is None
    assert check_homography(np.eye(3), 512, 512) is None


@pytest.mark.parametrize("rotation_deg", [0.0, 37.0, 90.0, 200.0, -100.0])
@pytest.mark.parametrize("scale", [0.6, 1.0, 1.6])
def test_local_turn_and_scale_reads_a_similarity(rotation_deg, scale):
    """B = A turned counter-clockwise by θ and scaled by s: A shows B's content turned by −θ, at s B px per A px."""
    G = homography_about_center((300, 200), rotation_deg=rotation_deg, scale=scale, translation=(12.0, -7.0))
    turn, s = local_turn_and_scale(G, 40.0, 150.0)
    assert turn == pytest.approx(-rotation_deg % 360.0, abs=1e-9) and 0 <= turn < 360
    assert s == pytest.approx(scale, rel=1e-12)


def test_local_turn_and_scale_of_a_homography_is_its_local_linear_map():
    G = homography_about_center((300, 300), rotation_deg=25.0, scale=1.3, perspective=(0.2, -0.1))
    x, y, e = 60.0, 220.0, 1e-4
    J = np.stack(
        [
            (project_points(G, [[x + e, y]]) - project_points(G, [[x - e, y]]))[0] / (2 * e),
            (project_points(G, [[x, y + e]]) - project_points(G, [[x, y - e]]))[0] / (2 * e),
        ],
        axis=1,
    )
    turn, s = local_turn_and_scale(G, x, y)
    assert s == pytest.approx(np.sqrt(abs(np.linalg.det(J))), rel=1e-6)
    assert turn == pytest.approx(np.degrees(np.arctan2(J[1, 0] - J[0, 1], J[0, 0] + J[1, 1])) % 360, abs=1e-5)
    # unequal scales along the axes keep the turn
    stretch = np.diag([2.0, 0.5, 1.0])
    assert local_turn_and_scale(stretch, 3.0, 4.0) == pytest.approx((0.0, 1.0))
