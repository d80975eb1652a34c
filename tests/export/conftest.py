"""A generated placement with a known answer: a photo of isolated bright dots, its homography into a
10 m UTM reference grid (EPSG:32618), and the dots' photo positions."""

from __future__ import annotations

import numpy as np
import pytest
from affine import Affine

from geoloc.synthetic.pairs import homography_about_center

PHOTO_SIZE = (240, 160)
REF_TRANSFORM = Affine(10.0, 0.0, 500000.0, 0.0, -10.0, 4500000.0)
REF_CRS = "EPSG:32618"


@pytest.fixture
def dots():
    """(photo (160, 240, 3) uint8 with 255 dots on black, (N, 2) dot keypoints (u, v), H photo → reference px)."""
    w, h = PHOTO_SIZE
    us, vs = np.meshgrid(np.arange(20, w - 10, 40), np.arange(17, h - 10, 31))
    pts = np.column_stack([us.ravel(), vs.ravel()])
    photo = np.zeros((h, w, 3), np.uint8)
    photo[pts[:, 1], pts[:, 0]] = (255, 200, 150)
    H = homography_about_center(
        PHOTO_SIZE, rotation_deg=30, scale=0.8, perspective=(0.08, -0.05), translation=(300, 200)
    )
    return photo, pts.astype(float), H
