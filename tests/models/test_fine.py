"""The LoRetta fine stage (correlation refinement of a coarse warp) on real Sentinel-2 pairs with known warps."""

import numpy as np
import pytest

from geoloc.geometry import project_points
from geoloc.models.loretta.fine import _structure, refine_warp
from geoloc.synthetic import PairCase, load_real_crop, make_pair


def _true_warp(pair):
    h, w = pair.query.shape
    ys, xs = np.mgrid[0:h, 0:w]
    return project_points(pair.H, np.stack([xs.ravel(), ys.ravel()], axis=1)).reshape(h, w, 2)


def _off_by_several_pixels(warp):
    """The true warp, then 0.5° of rotation, 1 % of scale about the image centre and a (6, −4) px shift."""
    th = np.deg2rad(0.5)
    L = 1.01 * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    c = np.array([255.5, 255.5])
    return ((warp - c) @ L.T + c + np.array([6.0, -4.0])).astype(np.float32)


@pytest.mark.parametrize("query_band", ["s2-b04", "s2-b03"])  # same band; green query against the red reference
def test_fine_stage_takes_a_several_pixel_coarse_error_below_a_pixel(query_band):
    pair = make_pair(PairCase("fine", rotation_deg=25, scale=0.9, perspective=(0.08, -0.04), query=query_band))
    truth = _true_warp(pair)
    coarse = _off_by_several_pixels(truth)
    valid = pair.query_mask & (truth >= 0).all(-1) & (truth <= 511).all(-1)  # query pixels the reference shows
    before = np.linalg.norm(coarse - truth, axis=-1)[valid]
    assert np.median(before) > 5 and np.percentile(before, 5) > 3 and before.max() < 14
    res = refine_warp(pair.query, pair.reference, coarse, pair.query_mask)
    after = np.linalg.norm(res.warp - truth, axis=-1)[valid]
    assert res.ok and res.patches > 300
    assert np.percentile(after, 90) < 1.0 and np.median(after) < 0.3
    assert res.warp.shape == coarse.shape and res.warp.dtype == np.float32
    m = res.matchability
    assert m.shape == pair.query.shape and m.min() >= 0 and m.max() <= 1
    assert (m[valid] > 0.1).mean() > 0.6 and (m[~pair.query_mask] == 0).all()


def test_non_rigid_residuals_are_followed_where_matchability_is_high():
    """A smooth 3-px wave on top of a constant offset: no homography explains it; the residual field does where
    the patches support it, and matchability says where that is."""
    pair = make_pair(PairCase("wave", rotation_deg=20, scale=0.9, query="s2-b03"))
    truth = _true_warp(pair)
    ys, xs = np.mgrid[0:512, 0:512]
    wave = np.stack([3 * np.sin(2 * np.pi * ys / 256), 3 * np.cos(2 * np.pi * xs / 300)], axis=-1)
    coarse = (truth + wave + [2.0, 1.0]).astype(np.float32)
    res = refine_warp(pair.query, pair.reference, coarse, pair.query_mask)
    err = np.linalg.norm(res.warp - truth, axis=-1)
    confident = pair.query_mask & (res.matchability > 0.5)
    assert confident.mean() > 0.4
    assert np.percentile(err[confident], 90) < 1.0
    assert np.median(err[pair.query_mask]) < 0.6 * np.median(np.linalg.norm(coarse - truth, axis=-1)[pair.query_mask])


def test_an_unrelated_reference_finds_no_consistent_patches():
    pair = make_pair(PairCase("fine", rotation_deg=25, scale=0.9))
    coarse = _off_by_several_pixels(_true_warp(pair))
    elsewhere = load_real_crop("s2-b04", 512, rank=3)
    res = refine_warp(pair.query, elsewhere, coarse, pair.query_mask)
    assert not res.ok and res.matchability.max() == 0


def test_a_finer_reference_is_registered_at_its_own_resolution(monkeypatch):
    """The query covers twice the ground (2 reference pixels per query pixel): sub-pixel precision on the query
    grid is twice as coarse in reference pixels; the extra level on the upsampled query grid recovers it."""
    import geoloc.models.loretta.fine as fine

    pair = make_pair(PairCase("finer-ref", rotation_deg=20, scale=0.5, query="s2-b03"))
    truth = _true_warp(pair)
    coarse = (truth + [5.0, -3.0]).astype(np.float32)
    valid = pair.query_mask & (truth >= 0).all(-1) & (truth <= 511).all(-1)
    assert fine._scale(truth) > 1.9
    with_level = refine_warp(pair.query, pair.reference, coarse, pair.query_mask)
    monkeypatch.setattr(fine, "SENSED_LEVEL_MIN", np.inf)
    without = refine_warp(pair.query, pair.reference, coarse, pair.query_mask)
    err_with = np.linalg.norm(with_level.warp - truth, axis=-1)[valid]
    err_without = np.linalg.norm(without.warp - truth, axis=-1)[valid]
    assert with_level.ok and without.ok
    assert np.median(err_with) < 0.85 * np.median(err_without)
    assert np.percentile(err_with, 90) < 0.8 * np.percentile(err_without, 90) and np.percentile(err_with, 90) < 0.5


@pytest.mark.parametrize("radius, patch, stride", [(3, 24, 8), (8, 24, 8), (2, 36, 12)])
def test_patch_correlation_is_opencvs_normalized_cross_correlation(radius, patch, stride):
    """Per-cell numerators summed over each patch give OpenCV's TM_CCOEFF_NORMED: on gradient images of a real S2
    crop and a shifted, noisy copy, every usable patch's peak is matchTemplate's maximum over its window, at the
    same integer shift; patches touching invalid reference pixels or uncovered warped pixels are not used."""
    import cv2

    from geoloc.models.loretta.fine import _match_grid, _structure

    img = load_real_crop("s2-b04", 160).astype(np.float32)
    rng = np.random.default_rng(0)
    warped = np.roll(img, (1, -1), axis=(0, 1)) + rng.normal(0, 2, img.shape).astype(np.float32)
    ref_s, warped_s = (s - s.mean() for s in (_structure(img), _structure(warped)))  # centred, as it takes them
    valid = np.ones(img.shape, bool)
    valid[:30, :20] = False
    covered = np.ones(img.shape, bool)
    covered[-25:, -40:] = False
    centres, shift, peak = _match_grid(ref_s, warped_s, valid, covered, radius, patch, stride)
    half, side = patch // 2, patch + 2 * radius
    checked = 0
    for iy, ix in np.ndindex(peak.shape):
        x, y = (centres[iy, ix] + 0.5).astype(int)  # patch top-left = (x, y) - half
        t, o = (
            np.s_[y - half : y + half, x - half : x + half],
            np.s_[y - half - radius : y - half - radius + side, x - half - radius : x - half - radius + side],
        )
        ncc = cv2.matchTemplate(warped_s[o], ref_s[t], cv2.TM_CCOEFF_NORMED)
        by, bx = np.unravel_index(ncc.argmax(), ncc.shape)
        if not (valid[t].all() and covered[o].all()):
            assert np.isnan(peak[iy, ix])  # unusable patches give no match
            continue
        if not (0 < by < 2 * radius and 0 < bx < 2 * radius):  # peak on the window's rim: no sub-pixel fit
            continue
        assert abs(peak[iy, ix] - ncc.max()) < 1e-4
        assert np.abs(shift[iy, ix] - (bx - radius, by - radius)).max() <= 0.5
        checked += 1
    assert checked > 0.5 * peak.size
    assert np.isnan(peak[0, 0])  # its template overlaps the invalid corner


def test_patch_grid_needs_whole_cells():
    from geoloc.models.loretta.fine import _match_grid

    img = np.zeros((64, 64), np.float32)
    with pytest.raises(ValueError, match="multiple of stride"):
        _match_grid(img, img, np.ones_like(img, bool), np.ones_like(img, bool), 2, 20, 8)


def test_the_structure_image_does_not_depend_on_where_the_arrays_lie():
    """The same image at every float32 offset within a cache line, with derivative buffers at other offsets, gives
    the same gradient magnitudes to the bit (OpenCV's magnitude rounded its vector and scalar paths differently,
    so results changed between processes)."""
    img = load_real_crop("s2-b04", 200).astype(np.float32)

    def placed(a: np.ndarray, offset: int) -> np.ndarray:
        buf = np.empty(a.size + 16, np.float32)
        view = buf[offset : offset + a.size].reshape(a.shape)
        view[...] = a
        return view

    results = set()
    for offset in range(16):
        derivatives = placed(np.zeros((2, *img.shape), np.float32), (3 * offset) % 16)
        results.add(_structure(placed(img, offset), derivatives).tobytes())
    assert len(results) == 1
    expected = np.hypot(*np.gradient(img))  # a gradient magnitude: large where the image changes
    assert np.corrcoef(np.frombuffer(results.pop(), np.float32), expected.ravel())[0, 1] > 0.5
