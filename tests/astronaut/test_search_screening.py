"""The screening's rotation-aware correlation on real Sentinel-2 pixels with known positions and angles."""

import cv2
import numpy as np
import pytest
import rasterio

from geoloc.astronaut.screening import block_peaks, cloud_mask, ncc_map, photo_templates
from geoloc.sampledata import sentinel2_band

T = 32


@pytest.fixture(scope="module")
def scene():
    """A 600×600 crop of the real scene: RGB uint8 and its gray."""
    bands = []
    for b in ("B04", "B03", "B02"):
        with rasterio.open(sentinel2_band(b)) as ds:
            a = ds.read(1, window=((700, 1300), (600, 1200))).astype(np.float32)
        lo, hi = np.percentile(a, (1, 99))
        bands.append(np.clip((a - lo) / (hi - lo), 0, 1) * 255)
    rgb = np.stack(bands, axis=-1).round().astype(np.uint8)
    return rgb, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)


def _photo(rgb, cx, cy, side, angle_deg, size=256):
    """A 'photo' of the ground square of ``side`` px centred on (cx, cy) whose x axis points ``angle_deg``
    counter-clockwise from the map's east: the map turned clockwise by that angle."""
    M = cv2.getRotationMatrix2D((cx, cy), -angle_deg, 1.0)
    M[:, 2] += np.array([side / 2 - cx, side / 2 - cy])
    crop = cv2.warpAffine(rgb, M, (side, side), flags=cv2.INTER_LINEAR)
    return cv2.resize(crop, (size, size), interpolation=cv2.INTER_LINEAR)


def _coarse(gray, side):
    """The scene at one pixel per side / T (the screening's resolution)."""
    f = side / T
    h, w = gray.shape
    return cv2.resize(gray, (int(w / f), int(h / f)), interpolation=cv2.INTER_AREA), f


@pytest.mark.parametrize("angle", [0.0, 37.0, 130.0, 265.0])
def test_the_photo_scores_best_where_and_as_turned_as_it_was_taken(scene, angle):
    rgb, gray = scene
    cx, cy, side = 330.0, 270.0, 160
    photo = _photo(rgb, cx, cy, side, angle)
    tm = photo_templates(photo, np.ones(photo.shape[:2], bool), T, 10.0)
    image, f = _coarse(gray, side)
    score, arg = ncc_map(image, np.ones(image.shape, bool), tm, 0.5)
    r, c = np.unravel_index(np.argmax(score), score.shape)
    assert abs((c + T / 2) * f - cx) <= 1.5 * f and abs((r + T / 2) * f - cy) <= 1.5 * f
    assert score[r, c] > 0.8
    turn = tm.angles_deg[arg[r, c]]
    assert abs((turn - angle + 180) % 360 - 180) <= 10.0
    # Elsewhere the photo does not correlate so well.
    far = np.ones(score.shape, bool)
    far[max(0, r - 8) : r + 9, max(0, c - 8) : c + 9] = False
    assert score[far].max() < score[r, c] - 0.2


def test_clouds_are_left_out_of_the_template(scene):
    rgb, gray = scene
    cx, cy, side = 300.0, 300.0, 160
    photo = _photo(rgb, cx, cy, side, 75.0)
    cloudy = photo.copy()
    yy, xx = np.mgrid[0:256, 0:256]
    blob = ((xx - 90) ** 2 / 70**2 + (yy - 150) ** 2 / 50**2) <= 1  # about a sixth of the frame
    cloudy[blob] = (245, 245, 248)
    mask = cloud_mask(cloudy)
    assert mask[blob].all() and mask.mean() < 2 * blob.mean()
    image, f = _coarse(gray, side)
    valid = np.ones(image.shape, bool)
    with_mask = photo_templates(cloudy, np.ones(blob.shape, bool), T, 10.0)
    disk = np.pi * ((T - 1) / 2) ** 2
    assert (with_mask.masks.sum(axis=(1, 2)) < 0.9 * disk).all()  # every turn leaves the cloud out
    score, _ = ncc_map(image, valid, with_mask, 0.5)
    r, c = np.unravel_index(np.argmax(score), score.shape)
    assert abs((c + T / 2) * f - cx) <= 1.5 * f and abs((r + T / 2) * f - cy) <= 1.5 * f
    assert score[r, c] > 0.7


def test_nodata_positions_score_nothing(scene):
    rgb, gray = scene
    photo = _photo(rgb, 300.0, 300.0, 160, 0.0)
    tm = photo_templates(photo, np.ones(photo.shape[:2], bool), T, 30.0)
    image, _ = _coarse(gray, 160)
    valid = np.ones(image.shape, bool)
    valid[:, : image.shape[1] // 2] = False
    score, _ = ncc_map(image, valid, tm, 0.5)
    assert np.isneginf(score[:, : image.shape[1] // 2 - T // 2 - 1]).all()
    assert np.isfinite(score[:, image.shape[1] // 2 + 1 :]).all()


def test_oblique_templates_are_stretched_along_the_look_direction(scene):
    rgb, _ = scene
    photo = _photo(rgb, 300.0, 300.0, 160, 0.0)
    n = 64
    flat = photo_templates(photo, np.ones(photo.shape[:2], bool), n, 90.0)
    oblique = photo_templates(photo, np.ones(photo.shape[:2], bool), n, 90.0, tilt_deg=60.0, look_deg=0.0)
    # At 60° the ground is twice as long along the look (east) as across, at the same area: x × √2, y ÷ √2.
    c = (n - 1) / 2
    S = np.array([[2**0.5, 0, c - 2**0.5 * c], [0, 2**-0.5, c - 2**-0.5 * c]])
    expected = cv2.warpAffine(flat.stack[0], S, (n, n), flags=cv2.INTER_LINEAR)
    yy, xx = np.mgrid[0:n, 0:n]
    centre = (xx - c) ** 2 + (yy - c) ** 2 < 20**2
    a, b = oblique.stack[0][centre], expected[centre]
    a, b = a - a.mean(), b - b.mean()
    assert float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum())) > 0.9
    across = np.array([[2**-0.5, 0, c - 2**-0.5 * c], [0, 2**0.5, c - 2**0.5 * c]])  # the other way
    wrong = cv2.warpAffine(flat.stack[0], across, (n, n), flags=cv2.INTER_LINEAR)[centre]
    wrong = wrong - wrong.mean()
    assert float((a * wrong).sum() / np.sqrt((a * a).sum() * (wrong * wrong).sum())) < 0.7


def test_block_peaks_keep_one_best_position_per_block():
    score = np.full((5, 7), -np.inf, np.float32)
    score[0, 1], score[1, 0], score[4, 6], score[3, 2] = 0.5, 0.9, 0.7, 0.2
    rows, cols, values = block_peaks(score, 2)
    assert len(values) == 3 * 4
    found = {(int(r), int(c)): float(v) for r, c, v in zip(rows, cols, values) if np.isfinite(v)}
    assert found == {(1, 0): pytest.approx(0.9), (4, 6): pytest.approx(0.7), (3, 2): pytest.approx(0.2)}
