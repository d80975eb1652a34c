"""The synthetic pair generator: homography semantics, warping with valid masks, real crops, ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from geoloc.errors import InputError
from geoloc.geometry import project_points
from geoloc.synthetic import (
    HARD_CASES,
    MODERATE_CASES,
    REAL_CROPS,
    PairCase,
    corner_error,
    homography_about_center,
    load_real_crop,
    make_pair,
    warp_pair,
)


def test_identity_and_fixed_centre():
    np.testing.assert_allclose(homography_about_center((100, 60)), np.eye(3), atol=1e-12)
    H = homography_about_center((101, 61), rotation_deg=37, scale=1.7, shear=0.3)
    np.testing.assert_allclose(project_points(H, [[50.0, 30.0]]), [[50.0, 30.0]], atol=1e-9)


def test_rotation_is_counter_clockwise_like_rot90():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (40, 40), dtype=np.uint8)
    H = homography_about_center((40, 40), rotation_deg=90)
    warped, valid = warp_pair(img, H, (40, 40))
    assert valid.all()
    np.testing.assert_array_equal(warped, np.rot90(img))
    # (x, y) -> (y, W - 1 - x): the right-hand side moves to the top.
    np.testing.assert_allclose(project_points(H, [[39.0, 0.0]]), [[0.0, 0.0]], atol=1e-9)


def test_scale_translation_and_perspective_semantics():
    size = (200, 100)
    H = homography_about_center(size, scale=2.0, translation=(5, -3))
    c = np.array([[99.5, 49.5]])
    np.testing.assert_allclose(project_points(H, c + [10, 0]), c + [25, -3], atol=1e-9)
    P = homography_about_center(size, perspective=(0.1, 0.0))
    w_right, w_centre = P[2] @ [199.5, 49.5, 1.0], P[2] @ [99.5, 49.5, 1.0]
    assert w_right / w_centre == pytest.approx(1.1)


def test_warp_pair_masks_what_leaves_the_source():
    img = np.full((64, 64), 200, np.uint8)
    H = homography_about_center((64, 64), scale=0.5)  # the image shrinks into the middle
    warped, valid = warp_pair(img, H, (64, 64), antialias=False)
    assert valid[32, 32] and not valid[0, 0] and not valid[63, 63]
    assert (warped[~valid] == 0).all() and (warped[valid] == 200).all()
    # The valid area is the source's quarter (±1 px at the edges).
    assert abs(valid.sum() - 32 * 32) < 4 * 33
    src_mask = np.ones((64, 64), bool)
    src_mask[:, :32] = False
    _, valid2 = warp_pair(img, np.eye(3), (64, 64), mask=src_mask)
    np.testing.assert_array_equal(valid2, src_mask)


def test_warp_pair_rejects_non_uint8():
    with pytest.raises(InputError):
        warp_pair(np.zeros((10, 10), np.float32), np.eye(3), (10, 10))


def test_real_crops_are_deterministic_co_registered_and_textured():
    a = load_real_crop("s2-b04", 256)
    b = load_real_crop("s2-b04", 256)
    assert a.dtype == np.uint8 and a.shape == (256, 256)
    np.testing.assert_array_equal(a, b)
    green = load_real_crop("s2-b03", 256)
    assert np.corrcoef(a.ravel(), green.ravel())[0, 1] > 0.8  # same ground, another band
    other = load_real_crop("s2-b04", 256, rank=1)
    assert not np.array_equal(a, other)
    wide = load_real_crop("s2-b04", 256, margin=64)
    assert wide.shape == (384, 384)
    assert np.corrcoef(wide[64:-64, 64:-64].ravel(), a.ravel())[0, 1] > 0.99  # same centre
    assert a.std() > 20  # the most textured window is not flat
    pan = load_real_crop("l8-b8", 256)
    red = load_real_crop("l8-b4", 256)
    assert pan.shape == red.shape == (256, 256)


@pytest.mark.parametrize(
    "kwargs", [dict(name="s2-b99"), dict(name="s2-b04", rank=10**6), dict(name="s2-b04", margin=10**4)]
)
def test_load_real_crop_rejects_bad_arguments(kwargs):
    with pytest.raises(InputError):
        load_real_crop(size=256, **kwargs)


def test_catalogue_ranges():
    names = [c.name for c in MODERATE_CASES + HARD_CASES]
    assert len(set(names)) == len(names)
    for c in MODERATE_CASES:
        assert abs(c.rotation_deg) <= 180 and 0.5 <= c.scale <= 2.0 and max(map(abs, c.perspective)) <= 0.2
        assert c.reference in REAL_CROPS and c.query in REAL_CROPS
    assert any(c.query != c.reference for c in MODERATE_CASES)  # radiometric change is covered


@pytest.mark.parametrize(
    "case",
    [PairCase("t", rotation_deg=30, perspective=(0.1, 0.05), scale=1.3), PairCase("t2", rotation_deg=-160, shear=0.15)],
)
def test_ground_truth_homography_resamples_the_reference_into_the_query(case):
    """reference(H q) must equal query(q) wherever the query's ground lies inside the reference."""
    import cv2

    p = make_pair(case, size=256)
    assert p.query.shape == p.reference.shape == (256, 256) and p.query_mask.dtype == bool
    ys, xs = np.mgrid[0:256, 0:256]
    r = project_points(p.H, np.stack([xs.ravel(), ys.ravel()], axis=1)).reshape(256, 256, 2).astype(np.float32)
    resampled = cv2.remap(p.reference, r[..., 0], r[..., 1], cv2.INTER_LINEAR)
    inside = p.query_mask & (r[..., 0] >= 1) & (r[..., 0] <= 254) & (r[..., 1] >= 1) & (r[..., 1] <= 254)
    assert inside.mean() > 0.3
    diff = np.abs(resampled.astype(float) - p.query.astype(float))[inside]
    assert diff.mean() < 2.0  # two bilinear resamplings of the same pixels
    # A slightly wrong homography is visibly worse: the check has teeth.
    shifted = cv2.remap(p.reference, r[..., 0] + 2, r[..., 1], cv2.INTER_LINEAR)
    assert np.abs(shifted.astype(float) - p.query.astype(float))[inside].mean() > 3 * diff.mean()


def test_make_pair_rejects_mixed_sensors():
    with pytest.raises(InputError):
        make_pair(PairCase("bad", reference="s2-b04", query="l8-b8"), size=256)


def test_corner_error():
    H = homography_about_center((100, 100), rotation_deg=10)
    np.testing.assert_allclose(corner_error(H, H, (100, 100)), 0, atol=1e-9)
    shifted = np.array([[1.0, 0, 3], [0, 1, 4], [0, 0, 1]]) @ H
    np.testing.assert_allclose(corner_error(shifted, H, (100, 100)), 5.0, atol=1e-9)
    assert np.isinf(corner_error(None, H, (100, 100))).all()
