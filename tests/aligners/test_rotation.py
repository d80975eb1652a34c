"""Quarter-turn helpers and the best-rotation search."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from geoloc.aligners import Correspondences, create_aligner
from geoloc.aligners.base import Aligner
from geoloc.aligners.rotation import (
    RotatedQuery,
    align_best_rotation,
    extract_rotations,
    parse_rotations,
    rotate_points,
    unrotate_points,
)
from geoloc.config import FrozenConfig
from geoloc.errors import InputError
from geoloc.geometry.rotation import rot90_matrix, rotate90
from geoloc.synthetic import PairCase, corner_error, make_pair


@pytest.mark.parametrize("k", [0, 1, 2, 3, 5, -1])
@pytest.mark.parametrize("shape", [(5, 7), (6, 6), (5, 7, 3)])
def test_rotate90_matches_np_rot90_and_points_follow_pixels(k, shape):
    img = np.arange(np.prod(shape), dtype=np.int64).reshape(shape)
    rot = rotate90(img, k)
    np.testing.assert_array_equal(rot, np.rot90(img, k))
    assert rot.flags.c_contiguous
    h, w = shape[:2]
    ys, xs = np.mgrid[0:h, 0:w]
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
    moved = rotate_points(pts, k, (w, h))
    # Every pixel centre lands exactly on the pixel that holds its value after rotation.
    mx, my = moved[:, 0].astype(int), moved[:, 1].astype(int)
    np.testing.assert_array_equal(moved, np.stack([mx, my], axis=1))
    np.testing.assert_array_equal(rot[my, mx], img[ys.ravel(), xs.ravel()])
    np.testing.assert_array_equal(unrotate_points(moved, k, (w, h)), pts)


def test_unrotate_points_is_exact_for_sub_pixel_points_and_outer_corners():
    w, h = 640, 480
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, [w - 0.5, h - 0.5], size=(100, 2))
    for k in range(4):
        np.testing.assert_allclose(unrotate_points(rotate_points(pts, k, (w, h)), k, (w, h)), pts, atol=1e-4)
    # One quarter-turn: (x, y) -> (y, W - 1 - x); the outer corner (-0.5, -0.5) goes to (-0.5, W - 0.5).
    np.testing.assert_allclose(rotate_points([[-0.5, -0.5], [10.0, 20.0]], 1, (w, h)), [[-0.5, w - 0.5], [20, w - 11]])
    np.testing.assert_allclose(rot90_matrix(1, (w, h)) @ rot90_matrix(3, (h, w)), np.eye(3))


def test_parse_rotations():
    assert parse_rotations(None) == (0,)
    assert parse_rotations("none") == (0,)
    assert parse_rotations("all") == (0, 1, 2, 3)
    assert parse_rotations("0, 180") == (0, 2)
    assert parse_rotations([270, -90, 90]) == (3, 1)
    for bad in ("45", "north", [30]):
        with pytest.raises(InputError):
            parse_rotations(bad)


@functools.lru_cache(maxsize=None)
def _pair():
    # A small rotation on top of the quarter-turns: the search must tolerate it.
    return make_pair(PairCase("r", rotation_deg=4, scale=0.9, query="s2-b03"), size=320)


@functools.lru_cache(maxsize=None)
def _upright():
    # Upright SIFT is not rotation invariant, so only the right quarter-turn matches.
    return create_aligner("sift", {"upright": True, "max_keypoints": 1500})


@pytest.mark.parametrize("k", [1, 2, 3])
def test_align_best_rotation_undoes_a_quarter_turn(k):
    pair = _pair()
    query, mask = rotate90(pair.query, k), rotate90(pair.query_mask, k)
    res = align_best_rotation(_upright(), query, pair.reference, query_mask=mask)
    assert res.k == (4 - k) % 4
    assert res.inliers_by_k[res.k] == res.model.n_inliers == max(res.inliers_by_k.values())
    assert res.model.n_inliers > 10 * max(v for kk, v in res.inliers_by_k.items() if kk != res.k)
    # Correspondences and model speak of the rotated query as given (its own frame).
    h_true = pair.H @ np.linalg.inv(rot90_matrix(k, pair.query_size))
    size = (query.shape[1], query.shape[0])
    assert res.correspondences.query_size == size
    assert corner_error(res.model.matrix, h_true, size).max() < 2.0
    qx, qy = np.round(res.correspondences.kpts_query).astype(int).T
    assert mask[qy, qx].all()


def test_precomputed_rotated_query_gives_the_same_answer():
    pair = _pair()
    query = rotate90(pair.query, 3)
    rq = extract_rotations(_upright(), query, rotations=(0, 1), query_mask=rotate90(pair.query_mask, 3))
    assert isinstance(rq, RotatedQuery) and set(rq.features) == {0, 1}
    res = align_best_rotation(_upright(), rq, pair.reference)
    assert res.k == 1 and set(res.inliers_by_k) == {0, 1}


class _NorthUpOnly(Aligner):
    """A toy non-detector aligner: matches only when the query is already upright (identity on a grid)."""

    name = "north-up-test"
    Config = FrozenConfig

    def _align(self, query, reference, query_mask, reference_mask):
        if query.shape != reference.shape or not np.array_equal(query, reference):
            return Correspondences.empty()
        ys, xs = np.mgrid[4:query.shape[0]:16, 4:query.shape[1]:16]
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float32)
        return Correspondences(pts, pts, np.ones(len(pts), np.float32))


def test_search_works_for_plain_aligners_and_reports_unrotated_points():
    ref = np.random.default_rng(1).integers(0, 256, (64, 96), dtype=np.uint8)
    query = rotate90(ref, 1)  # 96 × 64
    res = align_best_rotation(_NorthUpOnly(), query, ref, rotations=(0, 1, 2, 3))
    assert res.k == 3 and res.inliers_by_k[0] == 0
    c = res.correspondences
    assert c.query_size == (64, 96) and c.ref_size == (96, 64)
    # Points come back in the query's frame: the quarter-turn relation holds exactly.
    np.testing.assert_allclose(rotate_points(c.kpts_ref, 1, (96, 64)), c.kpts_query, atol=1e-4)
    assert "total" in c.timing


def test_no_rotation_is_an_error_and_no_match_is_an_empty_result():
    ref = np.random.default_rng(2).integers(0, 256, (32, 32), dtype=np.uint8)
    with pytest.raises(InputError):
        align_best_rotation(_NorthUpOnly(), ref, ref, rotations=())
    res = align_best_rotation(_NorthUpOnly(), np.zeros((32, 32), np.uint8), ref)
    assert res.correspondences.is_empty and not res.model.ok and res.model.reason
