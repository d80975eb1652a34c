import json

import cv2
import numpy as np
import pytest

from geoloc.levirgm.augment import AugmentConfig, displacement_field, generate_pair, perturb_levels, scale_range
from geoloc.levirgm.matchability import PseudoMatchability
from geoloc.levirgm.sources import AlignedSource
from tests.levirgm.conftest import textured


def all_verified(shape, stride=32) -> PseudoMatchability:
    h, w = shape
    g = (h // stride, w // stride)
    return PseudoMatchability(
        np.ones(g, bool),
        np.ones(g, np.float32),
        np.ones(g, np.float32),
        np.zeros(g + (2,), np.float32),
        stride,
        0,
        (w, h),
    )


@pytest.fixture(scope="module")
def smooth_source(s2_red):
    """Noise-free same-image pair: real S2 texture, lightly smoothed so bilinear resampling is near-exact."""
    img = cv2.GaussianBlur(s2_red[:1400, :1400], (0, 0), 1.5)
    return AlignedSource("s2_self", "s2", img, img, np.ones(img.shape, bool), 10.0, (1, 1))


def sample(img, warp_px):
    return cv2.remap(
        img.astype(np.float32), warp_px[..., 0].astype(np.float32), warp_px[..., 1].astype(np.float32), cv2.INTER_LINEAR
    )


def to_px(warp, n=512):
    return n / 2 * (warp + 1) - 0.5


def test_warp_target_maps_reference_pixels_onto_the_sensed_image(smooth_source):
    src = smooth_source
    pm = all_verified(src.shape)
    block = src.region_blocks()[0]
    for seed in range(4):
        pair = generate_pair(src, pm, block, np.random.default_rng(seed))
        assert pair is not None
        w = to_px(pair.warp)
        m = pair.matchability.astype(bool)
        inner = m & (w[..., 0] > 1) & (w[..., 0] < 510) & (w[..., 1] > 1) & (w[..., 1] < 510)
        assert inner.mean() > 0.02
        err = np.abs(sample(pair.sen, w) - pair.ref)[inner].mean()
        off = np.abs(sample(pair.sen, w + 3.0) - pair.ref)[inner].mean()  # a 3-px wrong warp
        assert err < 1.5, (seed, err, pair.meta)
        assert off > 3 * err


def test_affine_target_equals_the_warp_without_perturbation(smooth_source):
    src = smooth_source
    pair = generate_pair(
        src, all_verified(src.shape), src.region_blocks()[0], np.random.default_rng(7), AugmentConfig(perturb=False)
    )
    n = 512
    xs = (np.arange(n) + 0.5) * 2 / n - 1
    gx, gy = np.meshgrid(xs, xs)
    lin = np.stack([gx, gy, np.ones_like(gx)], -1) @ pair.affine.T.astype(np.float64)
    assert np.abs(lin - pair.warp).max() < 1e-5
    assert pair.meta["perturb_max_px"] == 0


def test_matchability_is_zero_where_the_warp_leaves_the_sensed_crop(smooth_source):
    src = smooth_source
    for seed in range(3):
        pair = generate_pair(src, all_verified(src.shape), src.region_blocks()[0], np.random.default_rng(10 + seed))
        outside = (np.abs(pair.warp) >= 1).any(-1)
        assert outside.any()  # scale ≥ ~1 and rotation leave part of R outside S
        assert not pair.matchability[outside].any()
        assert pair.matchability[~outside].all()
        assert pair.meta["positive_ratio"] == pytest.approx(pair.matchability.mean())
        assert set(np.unique(pair.matchability)) <= {0, 1}


def test_no_artificial_black_border_even_next_to_nodata():
    tex = (100 + textured(1300, 1300, seed=3, sigma=2.0).astype(np.float32) * (155 / 255)).astype(np.uint8)
    valid = np.ones(tex.shape, bool)
    valid[:, :200] = False  # a nodata strip and a nodata corner, zero-filled as in real rasters
    valid[1150:, 1150:] = False
    tex[~valid] = 0
    src = AlignedSource("holes", "holes", tex, tex, valid, 1.0, (1, 1))
    pm = all_verified(src.shape)
    made = 0
    for seed in range(8):
        pair = generate_pair(src, pm, src.region_blocks()[0], np.random.default_rng(seed), AugmentConfig(max_tries=100))
        if pair is None:
            continue
        made += 1
        assert pair.ref.min() >= 100 and pair.sen.min() >= 100, pair.meta
    assert made >= 3


def test_profiles_follow_the_source_resolution():
    cfg = AugmentConfig()
    assert scale_range(0.5, cfg) == pytest.approx((1.0, 4.0))
    assert scale_range(256, cfg) == pytest.approx((0.8, 1.5))
    lo, hi = scale_range(10, cfg)
    assert 0.8 < lo < 1.0 and 1.5 < hi < 4.0
    assert [len(perturb_levels(g)) for g in (0.3, 2, 10, 500)] == [4, 3, 2, 1]
    assert perturb_levels(500) == ((32, 8.0),)


def test_displacement_field_is_bounded_and_fold_free():
    d = displacement_field(512, perturb_levels(0.3), np.random.default_rng(0))
    assert d.shape == (512, 512, 2)
    assert np.linalg.norm(d, axis=-1).max() <= (32 + 24 + 16 + 8) / 2 + 1e-3
    jx = np.gradient(d[..., 0])
    jy = np.gradient(d[..., 1])
    det = (1 + jx[1]) * (1 + jy[0]) - jx[0] * jy[1]
    assert det.min() > 0.3


def test_dataset_is_spatially_split_reproducible_and_readable(tmp_path):
    from geoloc.levirgm.dataset import LevirGMDataset, torch_dataset
    from geoloc.levirgm.make import SplitPlan, make_dataset, split_candidates

    a = textured(1000, 1000, seed=11, sigma=2.5)
    b = (255 * (a / 255.0) ** 2.2).astype(np.uint8)  # a second "band": another tone curve, same place
    c = textured(1000, 1000, seed=12, sigma=2.5)  # an unrelated image: nothing verifies, source skipped
    srcs = [
        AlignedSource("t_same", "t", a, a, np.ones(a.shape, bool), 10.0, (2, 2)),
        AlignedSource("t_gamma", "t", a, b, np.ones(a.shape, bool), 10.0, (2, 2)),
        AlignedSource("t_unrelated", "t", a, c, np.ones(a.shape, bool), 10.0, (2, 2)),
    ]
    s1 = make_dataset(tmp_path / "d1", SplitPlan(4, 2, 2, seed=3), sources=srcs, cache_dir=tmp_path / "c")
    make_dataset(tmp_path / "d2", SplitPlan(4, 2, 2, seed=3), sources=srcs, cache_dir=tmp_path / "c")
    assert s1["splits"] == {"train": 4, "val": 2, "test": 2}
    assert "t_unrelated" in s1["skipped_sources"]

    cands = split_candidates(srcs, 3)
    owner = {}
    for split, lst in cands.items():
        for _, blk in lst:
            assert owner.setdefault(blk.index, split) == split  # both sources agree on every block
    assert set(owner.values()) == {"train", "val", "test"}

    blocks = {b.index: b for b in srcs[0].region_blocks()}
    for split in ("train", "val", "test"):
        d1, d2 = LevirGMDataset(tmp_path / "d1", split), LevirGMDataset(tmp_path / "d2", split)
        for p, q in zip(d1, d2):
            assert owner[p.meta["block"]] == split and p.meta["source"] != "t_unrelated"
            blk, half = blocks[p.meta["block"]], p.meta["crop"] / 2
            cx, cy = p.meta["ref_center_src"]
            assert blk.x0 <= cx - half and cx + half <= blk.x1 and blk.y0 <= cy - half and cy + half <= blk.y1
            assert np.array_equal(p.ref, q.ref) and np.array_equal(p.warp, q.warp)
            assert p.ref.shape == (512, 512) and p.ref.dtype == np.uint8
            assert p.warp.shape == (512, 512, 2) and p.warp.dtype == np.float32
            assert p.matchability.dtype == np.uint8 and p.affine.shape == (2, 3)

    lines = (tmp_path / "d1" / "train" / "pairs.jsonl").read_text().splitlines()
    schema = json.loads(
        (__import__("pathlib").Path(__file__).parents[2] / "data_specs" / "levirgm_pair.schema.json").read_text()
    )
    import jsonschema

    for line in lines:
        jsonschema.validate(json.loads(line), schema)

    tds = torch_dataset(tmp_path / "d1", "train")
    item = tds[0]
    assert tuple(item["ref"].shape) == (3, 512, 512) and float(item["ref"].max()) <= 1.0
    assert tuple(item["warp"].shape) == (512, 512, 2) and tuple(item["affine"].shape) == (2, 3)
