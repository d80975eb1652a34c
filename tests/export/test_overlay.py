"""The photo overlay of the --plot overviews: where it lands and how much of the canvas it covers."""

from __future__ import annotations

import numpy as np
import pytest

from geoloc.export.overlay import draw_photo
from geoloc.geometry.verify import project_points
from geoloc.synthetic.pairs import homography_about_center


@pytest.mark.parametrize("scale", [0.8, 0.1])  # drawn directly, and averaged down first
def test_photo_lands_where_h_puts_it(scale):
    photo = np.zeros((600, 800), np.uint8)
    photo[280:320, 380:420] = 255  # a 40 px block around keypoint (399.5, 299.5)
    H = homography_about_center(
        (800, 600), rotation_deg=30, scale=scale, translation=(100, 150)
    )  # centre → canvas centre
    canvas = np.full((900, 1000, 3), 50, np.uint8)
    draw_photo(canvas, photo, H, opacity=1.0)
    bright = np.argwhere(canvas[..., 0] > 150)
    centre = bright.mean(axis=0)[::-1]  # (x, y)
    expected = project_points(H, [[399.5, 299.5]])[0]
    assert np.linalg.norm(centre - expected) < max(1.0, 40 * scale * 0.05)
    covered = (canvas[..., 0] != 50).sum()
    assert covered == pytest.approx(800 * 600 * scale**2, rel=0.05)  # the photo's area, nothing more


def test_opacity_blends_with_the_map():
    canvas = np.full((20, 20, 3), 100, np.uint8)
    draw_photo(canvas, np.full((10, 10, 3), 200, np.uint8), np.eye(3), opacity=0.5)
    assert (canvas[:10, :10] == 150).all() and (canvas[10:, 10:] == 100).all()
