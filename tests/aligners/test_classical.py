"""Classical aligners on real Sentinel-2 / Landsat-8 crops warped by known homographies.

Pass bar: the four query corners projected by the estimated homography (MAGSAC++, 3 px) land
within 2 reference pixels of the truth.

Known results with the defaults:

- SIFT (RootSIFT, mutual NN, ratio 0.8) passes every MODERATE case, and the hard cases
  scale3.5 and strong-perspective; scale0.3 is recovered to 2.3–3 px depending on the OpenCV
  build (asserted < 5 px).
- Known failures (strict xfail): near-infrared vs red (nir-*: vegetation contrast inverts, only
  a handful of inliers) and l8-pan-vs-red-rot60 (the content itself is shifted ≈ 3 px by cloud
  parallax between OLI bands, so no aligner can meet 2 px there).
- ORB passes the moderate cases tested below; it has no sub-pixel refinement, so at scale 0.5 it
  lands at 2.5–5 px (not asserted).
- AKAZE (OpenCV < 5 only; 5.x moved it to contrib and its tests skip with the reason) passes the
  moderate cases tested below; blue-rot-70-scale0.6 lands near 3.4 px (not asserted).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from geoloc.aligners import available
from geoloc.aligners.classical import SiftAligner, SiftNNAligner
from geoloc.aligners.registry import get_aligner_class
from geoloc.geometry import estimate_homography
from geoloc.geometry.rotation import rotate90
from geoloc.synthetic import HARD_CASES, MODERATE_CASES, corner_error, load_real_crop, make_pair

CASES = {c.name: c for c in MODERATE_CASES + HARD_CASES}
MAX_CORNER_ERROR = 2.0


@functools.lru_cache(maxsize=None)
def _pair(name):
    return make_pair(CASES[name])


@functools.lru_cache(maxsize=None)
def _aligner(name):
    return get_aligner_class(name)()


@functools.lru_cache(maxsize=None)
def _reference_features(aligner_name, reference_crop):
    """Reference features are shared by every case of one reference crop (extracted once)."""
    pair = next(_pair(n) for n, c in CASES.items() if c.reference == reference_crop)
    return _aligner(aligner_name).extract(pair.reference)


@functools.lru_cache(maxsize=None)
def _solve(aligner_name, case_name):
    """(correspondences, homography model, (4,) corner errors, number of query keypoints)."""
    pair = _pair(case_name)
    al = _aligner(aligner_name)
    fq = al.extract(pair.query, pair.query_mask)
    corr = al.match(fq, _reference_features(aligner_name, pair.case.reference))
    model = estimate_homography(corr.kpts_query, corr.kpts_ref, method="magsac", threshold=3.0)
    return corr, model, corner_error(model.matrix, pair.H, pair.query_size), len(fq)


def _require(name):
    status = available(name)
    if not status:
        pytest.skip(f"{name} unavailable: {status.reason}")


@pytest.mark.parametrize("case", [c.name for c in MODERATE_CASES])
def test_sift_recovers_moderate_cases(case):
    corr, model, err, _ = _solve("sift", case)
    assert model.ok, model.reason
    assert model.n_inliers >= 100 and model.inlier_ratio > 0.5
    assert err.max() < MAX_CORNER_ERROR, f"corner errors {np.round(err, 2)}"


@pytest.mark.parametrize("case", ["scale3.5", "strong-perspective"])
def test_sift_also_recovers_these_hard_cases(case):
    _, model, err, _ = _solve("sift", case)
    assert model.ok and err.max() < MAX_CORNER_ERROR


def test_sift_extreme_zoom_out_is_close_but_not_exact():
    _, model, err, _ = _solve("sift", "scale0.3")
    assert model.ok and err.max() < 5.0


@pytest.mark.xfail(strict=True, reason="NIR vs red inverts vegetation contrast; SIFT finds ~5 inliers")
@pytest.mark.parametrize("case", ["nir-rot45-scale0.8", "nir-rot170-scale0.5"])
def test_sift_near_infrared_vs_red_fails(case):
    _, model, err, _ = _solve("sift", case)
    assert err.max() < MAX_CORNER_ERROR


@pytest.mark.xfail(strict=True, reason="cloud parallax between Landsat-8 red and pan shifts the content ~3 px")
def test_sift_landsat_pan_vs_red_fails_the_2px_bar():
    _, model, err, _ = _solve("sift", "l8-pan-vs-red-rot60")
    assert err.max() < MAX_CORNER_ERROR


def test_sift_landsat_pan_vs_red_still_registers_coarsely():
    _, model, err, _ = _solve("sift", "l8-pan-vs-red-rot60")
    assert model.n_inliers >= 100 and err.max() < 6.0


@pytest.mark.parametrize("case", ["rot30", "perspective", "scale2", "green-rot45-scale0.8"])
def test_orb_recovers(case):
    _, model, err, _ = _solve("orb", case)
    assert model.ok and err.max() < MAX_CORNER_ERROR


@pytest.mark.parametrize("case", ["rot90", "rededge-rot180-persp"])
def test_sift_nn_recovers(case):
    _, model, err, _ = _solve("sift-nn", case)
    assert model.ok and err.max() < MAX_CORNER_ERROR


@pytest.mark.parametrize("case", ["rot30", "scale2", "green-rot45-scale0.8"])
def test_akaze_recovers(case):
    _require("akaze")
    _, model, err, _ = _solve("akaze", case)
    assert model.ok and err.max() < MAX_CORNER_ERROR


def test_akaze_reports_why_it_is_unavailable():
    import cv2

    status = available("akaze")
    assert bool(status) == hasattr(cv2, "AKAZE_create")
    if not status:
        assert "AKAZE" in status.reason


def test_sift_nn_is_ratio_075_without_mutual_check_and_sift_is_mutual_080():
    c_nn, _, _, n_query = _solve("sift-nn", "rot90")
    pair = _pair("rot90")
    plain = SiftNNAligner({"ratio": 1.0})  # no ratio test: one match per query keypoint
    c_all = plain.match(plain.extract(pair.query, pair.query_mask), plain.extract(pair.reference))
    assert len(c_all) == n_query and len(c_nn) < n_query
    assert (c_nn.confidence > 1 - 0.75 - 1e-6).all()  # confidence = 1 - d1/d2 with d1/d2 < 0.75
    c_sift, _, _, _ = _solve("sift", "rot90")
    assert (c_sift.confidence > 1 - 0.8 - 1e-6).all()


@pytest.mark.parametrize("name", ["sift", "orb", "akaze"])
@pytest.mark.parametrize("shape", [(256, 256), (201, 307)])
def test_keypoints_are_pixel_centre(name, shape):
    """Against its exact 180° turn a point x must match W − 1 − x.

    Any coordinate bias b shows as (x + x' − (W − 1)) / 2 = b.
    """
    _require(name)
    img = load_real_crop("s2-b04", 320)[: shape[0], : shape[1]]
    h, w = img.shape
    assert (w, h) == shape[::-1]
    corr = _aligner(name).align(img, rotate90(img, 2))
    bias = (corr.kpts_query + corr.kpts_ref - [w - 1, h - 1]) / 2
    good = np.abs(bias).max(axis=1) < 1.0
    assert good.sum() > 150
    assert np.abs(np.median(bias[good], axis=0)).max() < 0.02
    assert np.abs(bias[good].mean(axis=0)).max() < 0.05


@pytest.mark.parametrize("name", ["sift", "sift-nn", "orb", "akaze"])
def test_masks_are_respected(name):
    _require(name)
    img = load_real_crop("s2-b04", 256)
    mask = np.ones(img.shape, bool)
    mask[:, :100] = False
    mask[160:210, 130:200] = False
    al = _aligner(name)
    feats = al.extract(img, mask)
    assert len(feats) > 100
    x, y = np.round(feats.keypoints).astype(int).T
    assert mask[y, x].all()
    corr = al.align(img, img, query_mask=mask, reference_mask=~mask)
    if len(corr):  # the reference keeps only what the query lost
        qx, qy = np.round(corr.kpts_query).astype(int).T
        rx, ry = np.round(corr.kpts_ref).astype(int).T
        assert mask[qy, qx].all() and (~mask[ry, rx]).all()


@pytest.mark.parametrize("name", ["sift", "sift-nn", "orb", "akaze"])
@pytest.mark.parametrize("kind", ["zeros", "constant", "tiny", "masked"])
def test_featureless_inputs_give_empty_typed_results(name, kind):
    _require(name)
    textured = load_real_crop("s2-b04", 256)
    query, mask = {
        "zeros": (np.zeros((256, 256), np.uint8), None),
        "constant": (np.full((200, 300), 128, np.uint8), None),
        "tiny": (textured[:8, :8], None),
        "masked": (textured, np.zeros((256, 256), bool)),
    }[kind]
    al = _aligner(name)
    corr = al.align(query, textured, query_mask=mask)
    assert corr.is_empty and corr.kpts_query.shape == (0, 2) and corr.kpts_query.dtype == np.float32
    assert corr.confidence.shape == (0,)
    assert corr.query_size == (query.shape[1], query.shape[0]) and corr.ref_size == (256, 256)
    feats = al.extract(query, mask)
    assert len(feats) == 0 and feats.descriptors.shape[0] == 0 and feats.descriptors.ndim == 2
    assert estimate_homography(corr.kpts_query, corr.kpts_ref).reason.startswith("too few matches")


def test_low_texture_needs_a_lower_contrast_threshold():
    flat = (load_real_crop("s2-b04", 256).astype(np.float32) * 0.08 + 100).astype(np.uint8)
    default = SiftAligner().extract(flat)
    sensitive = SiftAligner({"contrast_threshold": 0.005}).extract(flat)
    assert len(sensitive) > 3 * max(len(default), 1)


@pytest.mark.parametrize("name", ["sift", "orb"])
def test_keypoint_budget(name):
    img = load_real_crop("s2-b04", 512)
    feats = get_aligner_class(name)({"max_keypoints": 300}).extract(img)
    assert 0 < len(feats) <= 300
    if name == "sift":  # SIFT keeps the strongest responses (ORB spreads its budget over pyramid levels)
        full = get_aligner_class(name)().extract(img)
        assert feats.scores.min() >= np.quantile(full.scores, 0.5)


def test_upright_sift_is_not_rotation_invariant():
    img = load_real_crop("s2-b04", 256)
    upright = SiftAligner({"upright": True})
    fr = upright.extract(img)
    same = upright.match(upright.extract(img), fr)
    turned = upright.match(upright.extract(rotate90(img, 1)), fr)
    n_same = estimate_homography(same.kpts_query, same.kpts_ref).n_inliers
    n_turned = estimate_homography(turned.kpts_query, turned.kpts_ref).n_inliers
    assert n_same > 300 and n_turned < 30
