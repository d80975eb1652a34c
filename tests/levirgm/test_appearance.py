"""The photo appearance gap and the oblique view keep the dense targets exact."""

import math

import cv2
import numpy as np
import pytest

from geoloc.levirgm import appearance as ap
from geoloc.levirgm.augment import AugmentConfig, _project, generate_pair, tilt_homography
from geoloc.levirgm.matchability import PseudoMatchability
from geoloc.levirgm.sources import AlignedSource
from tests.levirgm.conftest import textured

GEOMETRY_KEEPING = {
    "season": lambda x, r: ap.season(x, r),
    "sensor": lambda x, r: ap.sensor_response(x, r),
    "haze": lambda x, r: ap.haze(x, r),
    "blur": lambda x, r: ap.blur(x, r),
    "resolution": lambda x, r: ap.resolution_loss(x, r, (2.5, 3.0)),
}


def all_verified(shape, stride=32) -> PseudoMatchability:
    g = (shape[0] // stride, shape[1] // stride)
    return PseudoMatchability(
        np.ones(g, bool),
        np.ones(g, np.float32),
        np.ones(g, np.float32),
        np.zeros(g + (2,), np.float32),
        stride,
        0,
        (shape[1], shape[0]),
    )


@pytest.fixture(scope="module")
def smooth_source(s2_red):
    img = cv2.GaussianBlur(s2_red[:1400, :1400], (0, 0), 1.5)
    return AlignedSource("s2_self", "s2", img, img, np.ones(img.shape, bool), 10.0, (1, 1))


def _shift(a: np.ndarray, b: np.ndarray) -> float:
    ga = a if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    gb = b if b.ndim == 2 else cv2.cvtColor(b, cv2.COLOR_RGB2GRAY)
    (dx, dy), _ = cv2.phaseCorrelate(np.float64(ga), np.float64(gb))
    return math.hypot(dx, dy)


@pytest.mark.parametrize("name", sorted(GEOMETRY_KEEPING))
@pytest.mark.parametrize("color", [False, True])
def test_photometric_transforms_change_the_image_but_move_nothing(name, color):
    g = textured(256, 256, seed=5, sigma=2.0)
    img = np.dstack([g, textured(256, 256, seed=6, sigma=2.0), g // 2 + 60]) if color else g
    x = img.astype(np.float32) / 255
    for seed in range(3):
        y = np.clip(GEOMETRY_KEEPING[name](x, np.random.default_rng(seed)), 0, 1)
        assert y.shape == x.shape
        assert np.abs(y - x).mean() > 0.005, name  # it does something
        assert _shift(x, y) < 0.1, (name, seed)


def test_jpeg_keeps_geometry_and_the_photo_pipeline_returns_uint8():
    img = textured(256, 256, seed=7)
    out = ap.jpeg(img, np.random.default_rng(0), (30, 30))
    assert out.dtype == np.uint8 and out.shape == img.shape and _shift(img, out) < 0.1
    rgb = np.dstack([img] * 3)
    y, hidden, applied = ap.photo_appearance(rgb, np.random.default_rng(1), ap.AppearanceConfig(p_clouds=1.0))
    assert y.dtype == np.uint8 and y.shape == rgb.shape and hidden.shape == img.shape
    assert 0.02 < applied["clouds"] < 0.4 and applied["clouds"] == pytest.approx(hidden.mean())


def test_tilt_homography_fixes_the_centre_and_grows_the_far_side():
    G = tilt_homography(512, math.radians(60), 0.0, math.radians(15))
    c = 255.5
    assert np.allclose(_project(G, np.array([c, c])), [c, c])
    up = np.linalg.norm(_project(G, np.array([c, 0.0])) - [c, c])
    down = np.linalg.norm(_project(G, np.array([c, 511.0])) - [c, c])
    assert max(up, down) / min(up, down) > 1.5  # the far half of an oblique view covers more ground
    assert np.allclose(tilt_homography(512, 0.0, 0.4, math.radians(20)), np.eye(3))


def _sample(img, w):
    return cv2.remap(
        img.astype(np.float32), w[..., 0].astype(np.float32), w[..., 1].astype(np.float32), cv2.INTER_LINEAR
    )


def test_oblique_pairs_keep_the_warp_exact(smooth_source):
    src = smooth_source
    tilts = []
    for seed in range(5):
        pair = generate_pair(
            src, all_verified(src.shape), src.region_blocks()[0], np.random.default_rng(seed), AugmentConfig(p_tilt=1.0)
        )
        assert pair is not None
        tilts.append(pair.meta["tilt_deg"])
        w = 256 * (pair.warp + 1) - 0.5
        inner = pair.matchability.astype(bool) & (w > 1).all(-1) & (w < 510).all(-1)
        assert inner.mean() > 0.02
        err = np.abs(_sample(pair.sen, w) - pair.ref)[inner].mean()
        assert err < 1.5, (seed, err, pair.meta)
        assert np.abs(_sample(pair.sen, w + 3.0) - pair.ref)[inner].mean() > 3 * err
        # the affine target is the best affine of the projective warp: close where it is matchable
        n = 512
        xs = (np.arange(n) + 0.5) * 2 / n - 1
        gx, gy = np.meshgrid(xs, xs)
        lin = np.stack([gx, gy, np.ones_like(gx)], -1) @ pair.affine.T.astype(np.float64)
        assert np.median(np.abs(lin - pair.warp)[pair.matchability.astype(bool)]) < 0.1
    assert max(tilts) <= 60 and max(tilts) > 20


def test_matchability_is_zero_under_clouds_and_nothing_else_moves(smooth_source):
    src = smooth_source
    clouds_only = ap.AppearanceConfig(
        p_season=0, p_sensor=0, p_haze=0, p_clouds=1.0, p_blur=0, p_resolution=0, p_jpeg=0
    )
    lost_total = 0
    for seed in range(3):
        block = src.region_blocks()[0]
        clear = generate_pair(src, all_verified(src.shape), block, np.random.default_rng(seed))
        cloudy = generate_pair(
            src, all_verified(src.shape), block, np.random.default_rng(seed), AugmentConfig(), clouds_only
        )
        assert np.array_equal(clear.warp, cloudy.warp) and np.array_equal(clear.ref, cloudy.ref)
        assert not (cloudy.matchability > clear.matchability).any()
        lost = (clear.matchability == 1) & (cloudy.matchability == 0)
        lost_total += lost.sum()
        w = 256 * (cloudy.warp + 1) - 0.5
        seen_clear = _sample(clear.sen, w)
        seen_cloudy = _sample(cloudy.sen, w)
        # where matchability was removed the sensed image shows cloud (bright, not the ground)
        if lost.any():
            assert np.median(seen_cloudy[lost]) > 200
            assert np.median(np.abs(seen_cloudy - seen_clear)[lost]) > 40
        assert cloudy.meta["positive_ratio"] == pytest.approx(cloudy.matchability.mean())
    assert lost_total > 0
