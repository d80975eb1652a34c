"""Polygon measures, rotation homographies and the image warps that apply them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geoloc.geometry.polygon import is_convex, polygon_area, signed_area
from geoloc.geometry.rotation import (
    quarter_turns,
    rot90_matrix,
    rot_x,
    rot_y,
    rot_z,
    rotate90,
    rotation_homography,
    scale_homography,
)
from geoloc.geometry.verify import image_corners, project_points
from geoloc.imaging.warp import resize_image, rotate_image


def test_polygon_area_sign_and_convexity():
    square = np.array([[0, 0], [2, 0], [2, 3], [0, 3]], float)  # counter-clockwise in y-up axes
    assert signed_area(square) == pytest.approx(6.0)
    assert signed_area(square[::-1]) == pytest.approx(-6.0)
    assert polygon_area(square[::-1]) == pytest.approx(6.0)
    assert is_convex(square) and is_convex(square[::-1])
    dart = np.array([[0, 0], [2, 0], [0.5, 0.5], [0, 2]], float)
    assert not is_convex(dart)
    bowtie = square[[0, 2, 1, 3]]  # self-intersecting: the turns alternate
    assert not is_convex(bowtie)
    assert polygon_area(np.array([[0, 0], [1, 1], [2, 2]], float)) == 0.0


@pytest.mark.parametrize("angle", [0, 90, 180, 270, -90, 450])
def test_rotation_homography_at_quarter_turns_is_rot90(angle):
    R, size = rotation_homography((7, 5), angle)
    k = quarter_turns(angle)
    np.testing.assert_array_equal(R, rot90_matrix(k, (7, 5)))
    assert size == ((7, 5) if k % 2 == 0 else (5, 7))


@pytest.mark.parametrize("angle", [30.0, 135.0, -45.0, 200.0])
def test_rotation_homography_is_a_rotation_that_keeps_the_image_on_the_canvas(angle):
    w, h = 64, 40
    R, (ow, oh) = rotation_homography((w, h), angle)
    corners = project_points(R, image_corners(w, h))
    assert corners.min() >= -0.5 - 1e-9 and (corners.max(0) <= [ow - 0.5 + 1e-9, oh - 0.5 + 1e-9]).all()
    # Counter-clockwise on screen (y down): the direction (1, 0) goes to (cos a, −sin a).
    d = R[:2, :2] @ [1.0, 0.0]
    np.testing.assert_allclose(d, [math.cos(math.radians(angle)), -math.sin(math.radians(angle))], atol=1e-12)
    # The image centre lands on the canvas centre.
    np.testing.assert_allclose(project_points(R, [[(w - 1) / 2, (h - 1) / 2]])[0], [(ow - 1) / 2, (oh - 1) / 2])


def test_rotate_image_moves_pixels_where_the_matrix_says():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 10, (60, 80), dtype=np.uint8)
    img[20:24, 50:54] = 255  # a bright block centred on (51.5, 21.5)
    out, mask, R = rotate_image(img, 135.0)
    u, v = project_points(R, [[51.5, 21.5]])[0]
    ys, xs = np.nonzero(out > 128)
    assert abs(xs.mean() - u) < 0.6 and abs(ys.mean() - v) < 0.6
    assert mask[int(round(v)), int(round(u))] and not mask[0, 0]  # the canvas corner is border
    out90, mask90, R90 = rotate_image(img, 90.0)
    np.testing.assert_array_equal(out90, rotate90(img, 1))
    assert mask90.all()


def test_resize_image_matrix_is_cv2_resize_pixel_map():
    img = np.zeros((30, 40), np.uint8)
    img[9:12, 18:21] = 255  # centre (19, 10)
    out, mask, S = resize_image(img, (120, 90))
    np.testing.assert_allclose(S, scale_homography(3.0))
    u, v = project_points(S, [[19.0, 10.0]])[0]
    ys, xs = np.nonzero(out > 128)
    assert abs(xs.mean() - u) < 0.5 and abs(ys.mean() - v) < 0.5
    np.testing.assert_allclose(project_points(S, image_corners(40, 30)), image_corners(120, 90))


def test_camera_rotations_are_right_handed():
    a = math.radians(90)
    np.testing.assert_allclose(rot_z(a) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(rot_x(a) @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(rot_y(a) @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    for r in (rot_x(0.3), rot_y(-1.1), rot_z(2.0)):
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
