"""The ``loretta`` aligner: availability, contract shapes, coordinate mapping back to each image's frame."""

import numpy as np
import pytest
import torch

from geoloc.aligners.loretta import LorettaAligner, affine_to_pixels
from geoloc.aligners.registry import available
from geoloc.errors import AlignerUnavailableError, ConfigError


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    from geoloc.models.loretta import LorettaModel, preset
    from geoloc.models.loretta.checkpoint import save_checkpoint

    torch.manual_seed(0)
    model = LorettaModel(preset("loretta-s", d_model=64, n_heads=2, d_corr=64))
    for refiner in model.refiners:  # a non-zero residual so the composed warp is not purely affine
        torch.nn.init.normal_(refiner.out.weight, std=0.05)
    path = tmp_path_factory.mktemp("w") / "loretta-test.pt"
    save_checkpoint(model, path)
    return str(path)


def _images():
    rng = np.random.default_rng(0)
    q = (rng.random((90, 120, 3)) * 255).astype(np.uint8)
    r = (rng.random((70, 50)) * 255).astype(np.uint8)
    return q, r


def test_unavailable_without_weights(tmp_path):
    status = available("loretta", {"weights": str(tmp_path / "none.pt")})
    assert not status and f"weights not found at {tmp_path / 'none.pt'}" in status.reason
    assert "geoloc train" in status.reason
    with pytest.raises(AlignerUnavailableError):
        LorettaAligner({"weights": str(tmp_path / "none.pt")})
    for bad in (
        {"input_size": 500},
        {"threads": 0},
        {"sampling": "kde"},
        {"num_samples": 0},
        {"backbone": "compact"},
        {"backbone": "resnet"},  # compact: no shipped checkpoint
        {"registration": "tps"},
        {"search_factor": 0},
        {"search_factor": 1.5},
        {"search_turns": 0},
        {"search_turns": 5},
        {"search_more_below": 0},
        {"search_more_below": 1.5},
        {"precision": "float16"},
    ):
        with pytest.raises(ConfigError):
            LorettaAligner.Config.from_dict(bad)


def test_weights_name_a_shipped_model_or_a_path(weights):
    from geoloc.aligners.loretta import DEFAULT_WEIGHTS, SHIPPED

    cfg = LorettaAligner.Config
    assert cfg().weights_path == DEFAULT_WEIGHTS["xfeat"] == SHIPPED["loretta-xs"]
    assert cfg(weights="loretta-s").weights_path == SHIPPED["loretta-s"] and SHIPPED["loretta-s"].is_file()
    assert str(cfg(weights=weights).weights_path) == weights
    assert LorettaAligner({"weights": "loretta-s"}).model.config.n_global_layers == 2
    assert LorettaAligner().model.config.n_global_layers == 0


def test_precision_is_float32_unless_bfloat16_is_asked(weights):
    assert LorettaAligner.Config().precision == "float32"
    assert not LorettaAligner({"weights": weights}).bfloat16
    assert LorettaAligner({"weights": weights, "precision": "bfloat16"}).bfloat16
    with pytest.raises(ConfigError, match="precision"):
        LorettaAligner.Config.from_dict({"precision": "auto"})


def test_the_consensus_draws_the_configured_hypotheses_with_the_aligners_seed(weights, monkeypatch):
    from geoloc.models.loretta import affine
    from geoloc.models.loretta.checkpoint import read_checkpoint

    assert read_checkpoint(weights)["config"]["consensus_hypotheses"] != LorettaAligner.Config().consensus_hypotheses
    drawn = []
    real = affine.consensus_weights
    monkeypatch.setattr(affine, "consensus_weights", lambda *a, **k: drawn.append((a[4], k["seed"])) or real(*a, **k))
    al = LorettaAligner({"weights": weights, "consensus_hypotheses": 300, "num_samples": 50, "seed": 7})
    assert al.model.config.consensus_hypotheses == 300
    img = (np.random.default_rng(0).random((64, 64)) * 255).astype(np.uint8)
    al.align(img, img)
    assert drawn and set(drawn) == {(300, 7)}  # the aligner's seed seeds the draws too
    with pytest.raises(ConfigError, match="consensus_hypotheses"):
        LorettaAligner.Config.from_dict({"consensus_hypotheses": 0})


def test_align_contract_and_frames(weights):
    # the model's own dense warp (its refiners, full-resolution search): the fine stage is tested below
    al = LorettaAligner(
        {"weights": weights, "input_size": 64, "num_samples": 300, "registration": "learned", "search_factor": 1.0},
        device="cpu",
    )
    assert al.kind == "dense" and available("loretta", {"weights": weights})
    q, r = _images()
    res = al.align(q, r)
    assert res.query_size == (120, 90) and res.ref_size == (50, 70)
    assert res.warp.shape == (90, 120, 2) and res.matchability.shape == (90, 120)
    assert res.affine_prior.shape == (2, 3) and "total" in res.timing
    assert 0 < len(res) <= 300
    # query points are model-grid pixel centres mapped to the query frame
    assert (res.kpts_query >= -0.5).all() and (res.kpts_query[:, 0] <= 119.5).all()
    assert (res.kpts_ref[:, 0] >= -0.5).all() and (res.kpts_ref[:, 0] <= 49.5).all()
    assert (res.kpts_ref[:, 1] >= -0.5).all() and (res.kpts_ref[:, 1] <= 69.5).all()
    assert ((res.confidence >= 0.1) & (res.confidence <= 1)).all()
    # the model's own warp, sampled at the same query points, gives the reference points
    from geoloc.aligners.loretta import _to_tensor

    with torch.inference_mode():
        out = al.model.predict(
            _to_tensor(q, (64, 64)), _to_tensor(r, (64, 64)), search_turns=al.config.search_turns, bfloat16=al.bfloat16
        )
    wn = out["warp"][0].numpy()
    gx = np.rint((res.kpts_query[:, 0] + 0.5) * 64 / 120 - 0.5).astype(int)
    gy = np.rint((res.kpts_query[:, 1] + 0.5) * 64 / 90 - 0.5).astype(int)
    expect = np.stack([(wn[gy, gx, 0] + 1) * 25 - 0.5, (wn[gy, gx, 1] + 1) * 35 - 0.5], axis=-1)
    assert np.allclose(res.kpts_ref, expect, atol=1e-3)
    # the affine prior in pixels agrees with the normalized one
    A = out["affine"][0].double().numpy()
    pts = np.array([[0.0, 0.0], [119.0, 89.0], [30.0, 60.0]])
    nq = np.stack([(pts[:, 0] + 0.5) * 2 / 120 - 1, (pts[:, 1] + 0.5) * 2 / 90 - 1, np.ones(3)], axis=-1)
    nr = nq @ A.T
    expect_px = np.stack([(nr[:, 0] + 1) * 25 - 0.5, (nr[:, 1] + 1) * 35 - 0.5], axis=-1)
    got_px = np.c_[pts, np.ones(3)] @ res.affine_prior.T
    assert np.allclose(got_px, expect_px, atol=1e-9)


def test_masks_and_uniform_sampling(weights):
    q, r = _images()
    qmask = np.ones(q.shape[:2], bool)
    qmask[:, :60] = False
    al = LorettaAligner(
        {"weights": weights, "input_size": (64, 48), "num_samples": 200, "sampling": "uniform", "threads": 1}
    )
    before = torch.get_num_threads()
    res = al.align(q, r, query_mask=qmask)
    assert 0 < len(res) <= 200 and (np.rint(res.kpts_query[:, 0]) >= 60).all()
    assert np.isnan(res.warp[:, :60]).all() and (res.matchability[:, :60] == 0).all()
    again = al.align(q, r, query_mask=qmask)
    assert np.array_equal(res.kpts_query, again.kpts_query)  # seeded sampling
    assert torch.get_num_threads() == before  # the thread setting is restored


def test_affine_to_pixels_identity_between_equal_frames():
    A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert np.allclose(affine_to_pixels(A, (40, 30), (40, 30)), A)
    half = affine_to_pixels(A, (40, 30), (20, 15))  # same footprint, half the pixels
    assert np.allclose(np.array([39.5, 29.5, 1.0]) @ half.T, [19.5, 14.5])  # outer corner to outer corner


def test_backbone_mismatch_is_rejected(weights):
    with pytest.raises(ConfigError, match="holds a xfeat"):
        LorettaAligner({"weights": weights, "backbone": "dinov3-vitl16"})


@pytest.mark.parametrize(
    "sampling, threshold, expected_left",
    [("matchability", 0.1, 0.9 / 1.05), ("matchability", 0.2, 1.0), ("uniform", 0.1, 0.5)],
)
def test_sampling_follows_matchability(weights, sampling, threshold, expected_left):
    al = LorettaAligner({"weights": weights, "num_samples": 2000, "sampling": sampling, "min_matchability": threshold})
    h, w = 128, 128
    match = np.full((h, w), 0.15, np.float32)
    match[:, : w // 2] = 0.9
    ys, xs = np.mgrid[0:h, 0:w]
    warp = np.stack([(2 * xs + 1) / w - 1, (2 * ys + 1) / h - 1], axis=-1).astype(np.float32)  # identity
    ones = np.ones((h, w), bool)
    kq, kr, conf = al._sample(warp, match, (w, h), (w, h), ones, ones)
    assert len(kq) == 2000 and len(np.unique(kq, axis=0)) == 2000  # without replacement
    assert np.allclose(kq, kr, atol=1e-4)  # identity warp, same frame sizes
    left = np.mean(kq[:, 0] < w / 2)
    assert abs(left - expected_left) < 0.04


def test_availability_needs_the_xfeat_weights_for_an_xfeat_checkpoint(weights, monkeypatch):
    import geoloc.aligners.loretta

    assert available("loretta", {"weights": weights})
    monkeypatch.setattr(geoloc.aligners.loretta, "weights_path", lambda key: None)
    status = available("loretta", {"weights": weights})
    assert not status and "XFeat" in status.reason and "geoloc[learned]" in status.reason


def test_shipped_checkpoint_recovers_a_real_pair(s2_pair, s2_path):
    """The shipped loretta-s (trained by `geoloc train`) on a real Sentinel-2 pair it never saw: the query is the
    700² reference crop turned 10° and scaled 0.8. The fine stage refines the localization affine (4.1 px off
    at the worst corner without it) and the 5,000 dense correspondences, spread over the whole query, give the
    homography within a pixel (0.12 px measured); an unrelated reference gets a much lower pair confidence, and
    the fine stage finds nothing consistent there."""
    import cv2

    from geoloc.aligners.loretta import DEFAULT_WEIGHTS
    from geoloc.geometry.verify import estimate_homography, image_corners, project_points
    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image
    from geoloc.models.loretta.checkpoint import read_checkpoint

    meta = read_checkpoint(DEFAULT_WEIGHTS["xfeat"])["meta"]
    assert meta["stage"] in (1, 2) and meta["step"] > 0 and "val" in meta  # written by the trainer
    al = LorettaAligner()
    assert al.model.config.backbone == "xfeat" and al.model.config.quarter_turns
    query = cv2.imread(str(s2_pair["query"]), cv2.IMREAD_GRAYSCALE)
    ref = prepare_image(GeoRaster.open(s2_pair["reference"])).image
    res = al.align(query, ref)
    assert res.timing["fine_ok"] and len(res) == 5000
    quadrants = np.bincount(2 * (res.kpts_query[:, 1] > 200) + (res.kpts_query[:, 0] > 200), minlength=4)
    assert quadrants.min() > 500  # spread over the query
    model = estimate_homography(res.kpts_query, res.kpts_ref, threshold=3.0)
    assert model.ok
    corners = image_corners(400, 400)
    err = np.linalg.norm(project_points(model.matrix, corners) - project_points(s2_pair["H"], corners), axis=1)
    assert err.max() < 1.0
    elsewhere = prepare_image(GeoRaster.open(s2_path).crop(1200, 1200, 700, 700)).image
    wrong = al.align(query, elsewhere)
    assert wrong.pair_confidence < 0.5 * res.pair_confidence and not wrong.timing["fine_ok"]


@pytest.mark.parametrize("rotation, turn", [(100, 1), (-170, 2)])
def test_low_resolution_search_keeps_the_full_resolution_outputs(rotation, turn):
    """The aligner's search at half resolution picks the hypothesis the full search picks on a real S2 pair; the
    kept hypothesis' outputs (affine, pair confidence) are then exactly the full-resolution ones, so the
    pipelines' pair-confidence gate keeps its calibration."""
    from geoloc.aligners.loretta import _to_tensor
    from geoloc.models.loretta.quarter_turns import confidence
    from geoloc.synthetic import PairCase, make_pair

    al = LorettaAligner()
    pair = make_pair(PairCase("turned", rotation_deg=rotation, scale=0.8))
    q, r = _to_tensor(pair.query, (512, 512)), _to_tensor(pair.reference, (512, 512))
    with torch.inference_mode():
        full = al.model.predict(q, r, localization_only=True)
        fast = al.model.predict(q, r, localization_only=True, search_factor=0.5)
    assert int(fast["quarter_turns"][0]) == int(full["quarter_turns"][0]) == turn
    assert float(fast["search_scale"][0]) == float(full["search_scale"][0])
    assert torch.equal(fast["affine"], full["affine"])
    assert float(confidence(fast)[0]) == float(full["turn_confidence"][0].max())
    assert fast["turn_confidence"].shape == full["turn_confidence"].shape == (1, 8)


def test_fine_stage_falls_back_to_the_unrefined_warp_where_it_finds_nothing(weights):
    """Random images: no patch agrees with any correction, so ``learned+fine`` returns exactly ``learned``'s
    correspondences and says the fine stage failed."""
    q, r = _images()
    base = {"weights": weights, "input_size": 64, "num_samples": 300, "search_factor": 1.0}
    learned = LorettaAligner({**base, "registration": "learned"}).align(q, r)
    both = LorettaAligner({**base, "registration": "learned+fine"}).align(q, r)
    assert both.timing["fine_ok"] is False and "fine_ok" not in learned.timing
    assert np.array_equal(both.kpts_query, learned.kpts_query) and np.array_equal(both.kpts_ref, learned.kpts_ref)
    assert np.array_equal(both.warp, learned.warp, equal_nan=True)


def test_a_known_pose_localizes_at_that_orientation_only():
    """The shipped model on a real S2 pair whose query is the reference turned 110° and scaled 0.8: told the
    rotation (and that the reference spans 0.8 of the query's ground), it turns the reference itself and runs one
    localization at one scale, within 0.15 px at the corners; told a rotation 90° off, its pair
    confidence drops below the UAV preset's floor (0.05), which is what sends a frame back to the search. The
    aligner it came from keeps its search."""
    from geoloc.geometry.verify import estimate_homography
    from geoloc.synthetic import PairCase, corner_error, make_pair

    al = LorettaAligner()
    pair = make_pair(PairCase("turned", rotation_deg=110, scale=0.8))
    known = al.at_known_pose(110, reference_over_query=0.8)
    assert known.model is al.model and known.rotation_period_deg == 0.0 and al.rotation_period_deg == 90.0
    res = known.align(pair.query, pair.reference, query_mask=pair.query_mask)
    assert known.known == (110.0, (1.0,)) and res.timing["localizations"] == 1
    fit = estimate_homography(res.kpts_query, res.kpts_ref, threshold=3.0)
    assert corner_error(fit.matrix, pair.H, pair.query_size).max() < 0.15
    wrong = al.at_known_pose(200, reference_over_query=0.8).align(pair.query, pair.reference)
    assert wrong.pair_confidence < 0.05 < res.pair_confidence
    assert al.known is None and al.align(pair.query, pair.reference).timing["quarter_turns"] == 1


def test_the_search_ranks_turns_with_the_shipped_steerer_unless_told_not_to(monkeypatch, tmp_path):
    """The default aligner loads the XFeat steerer; ``steer_turns = false`` does not; a missing steerer file makes
    the aligner unavailable, with the way out in the reason."""
    from geoloc.aligners import loretta as module

    assert LorettaAligner().steerer.channels == 64
    assert LorettaAligner({"steer_turns": False}).steerer is None
    monkeypatch.setitem(module.STEERERS, "xfeat", tmp_path / "missing.pt")
    availability = LorettaAligner.availability()
    assert not availability and "steerer not found" in availability.reason and "steer_turns" in availability.reason
    assert LorettaAligner.availability(module.LorettaAlignerConfig(steer_turns=False))


def test_a_query_that_comes_again_reuses_its_descriptors():
    """One query against two references (a photo against its candidates): the second call runs the backbone on
    the reference's images only (the query's full- and half-resolution passes are kept) and returns exactly what
    an aligner that never saw the query returns; the copy for a known pose shares what was kept, and a changed
    query is not mistaken for the kept one."""
    from geoloc.synthetic import PairCase, make_pair

    pair = make_pair(PairCase("turned", rotation_deg=100, scale=0.8))
    other = make_pair(PairCase("turned", rotation_deg=-30, scale=1.0))

    def run(aligner, query, reference):
        seen = []
        hook = aligner.model.backbone.register_forward_hook(lambda m, i, o: seen.append(tuple(i[0].shape)))
        try:
            return aligner.align(query, reference), seen
        finally:
            hook.remove()

    expected, fresh_passes = run(LorettaAligner(), pair.query, pair.reference)
    al = LorettaAligner()
    al.align(pair.query, other.reference)
    res, passes = run(al, pair.query, pair.reference)
    assert np.array_equal(res.kpts_query, expected.kpts_query) and np.array_equal(res.kpts_ref, expected.kpts_ref)
    assert np.array_equal(res.warp, expected.warp, equal_nan=True)
    assert res.pair_confidence == expected.pair_confidence
    assert fresh_passes[:2] == [(1, 3, 512, 512), (5, 1, 256, 256)]  # the query, then the guess batch (gray)
    assert passes[0] == (4, 1, 256, 256) and len(passes) == len(fresh_passes) - 1  # the reference's turns only
    known = al.at_known_pose(100, reference_over_query=0.8)
    assert known.kept is al.kept
    assert run(known, pair.query, pair.reference)[1] == [(1, 1, 512, 512)]  # the turned reference alone
    changed = pair.query.copy()
    changed[0, 0] ^= 1
    assert run(known, changed, pair.reference)[1] == [(1, 3, 512, 512), (1, 1, 512, 512)]
    none_kept = LorettaAligner({"kept_queries": 0}).at_known_pose(100, reference_over_query=0.8)
    none_kept.align(pair.query, pair.reference)
    assert run(none_kept, pair.query, pair.reference)[1] == [(1, 3, 512, 512), (1, 1, 512, 512)]
    with pytest.raises(ConfigError, match="kept_queries"):
        LorettaAligner({"kept_queries": -1})


def test_coarse_matchability_is_zero_where_the_warp_leaves_the_reference():
    """The localization's matchability on the model grid keeps its value where both warped coordinates lie in
    [−1, 1] (the border included) and is 0 elsewhere, NaN included."""
    from geoloc.aligners.loretta import _coarse_matchability

    out = {"match_coarse": torch.zeros(1, 2, 2)}  # sigmoid 0.5 everywhere
    warp = np.zeros((4, 4, 2), np.float32)
    warp[0, 0] = (1.0, -1.0)
    warp[0, 1] = (1.0001, 0.0)
    warp[1, 0] = (0.0, -1.5)
    warp[1, 1] = (np.nan, 0.0)
    match = _coarse_matchability(out, warp)
    assert match.dtype == np.float32 and match.shape == (4, 4)
    assert match[0, 0] == 0.5 and match[0, 1] == match[1, 0] == match[1, 1] == 0
    assert (match[2:] == 0.5).all()


def test_the_search_hands_on_its_next_most_confident_hypotheses():
    """``predict(alternatives=N)`` on a real S2 pair (near-infrared against red, turned 100°, scale 0.6: the search
    localizes three hypotheses): the kept hypothesis' outputs stay as they were,
    and the alternatives are other hypotheses that ran, in falling confidence, each with its own turn and scale
    and the confidence the search recorded for it."""
    from geoloc.aligners.loretta import _to_tensor
    from geoloc.models.loretta.quarter_turns import confidence
    from geoloc.synthetic import PairCase, make_pair

    al = LorettaAligner()
    pair = make_pair(PairCase("nir", rotation_deg=100, scale=0.6, query="s2-b08"))
    q, r = _to_tensor(pair.query, (512, 512)), _to_tensor(pair.reference, (512, 512))
    with torch.inference_mode():
        plain = al.model.predict(q, r, localization_only=True, steerer=al.steerer)
        out = al.model.predict(q, r, localization_only=True, steerer=al.steerer, alternatives=8)
    assert "alternatives" not in plain and torch.equal(out["affine"], plain["affine"])
    conf = out["turn_confidence"][0]
    seen = [(int(out["search_scale"][0] == 0.5), int(out["quarter_turns"][0]))]
    assert len(out["alternatives"]) == out["localizations"] - 1 == 2
    for alt in out["alternatives"]:
        level, turn = int(alt["search_scale"][0] == 0.5), int(alt["quarter_turns"][0])
        assert (level, turn) not in seen and float(confidence(alt)[0]) == float(conf[4 * level + turn])
        seen.append((level, turn))
    ranked = [float(conf[4 * lv + k]) for lv, k in seen]
    assert ranked == sorted(ranked, reverse=True)


@pytest.mark.parametrize("candidates", [1, 2])
def test_where_the_fine_stage_finds_nothing_the_next_hypothesis_is_refined(candidates, monkeypatch):
    """With ``fine_candidates = 2``, a kept hypothesis that the fine stage cannot refine (made to fail here) gives
    way to the search's next most confident one, which is refined and, where that works (made to here), kept with
    its own turn and confidence; with 1 the unrefined warp of the kept one stays, and so it does where the next
    one does not refine either (this pair's runner-up is a wrong turn, and the real fine stage refuses it). A
    hypothesis the fine stage refines ends it (the pair of the test above)."""
    from geoloc.aligners import loretta as module
    from geoloc.models.loretta.quarter_turns import confidence
    from geoloc.synthetic import PairCase, make_pair

    pair = make_pair(PairCase("nir", rotation_deg=100, scale=0.6, query="s2-b08"))
    al = LorettaAligner({"fine_candidates": candidates, "kept_queries": 0})
    q, r = module._to_tensor(pair.query, (512, 512)), module._to_tensor(pair.reference, (512, 512))
    with torch.inference_mode():
        out = al.model.predict(q, r, localization_only=True, steerer=al.steerer, alternatives=1)
    alt, fine_stage, calls = out["alternatives"][0], module._fine_stage, []

    def first_fails(then_ok: bool):
        def stage(*args):
            refine = fine_stage(*args)

            def stub(warp_n, match):
                calls.append(warp_n)
                if len(calls) == 1:
                    return warp_n, match, False
                return (warp_n, match, True) if then_ok else refine(warp_n, match)

            return stub

        return stage

    for then_ok in (True, False):
        calls.clear()
        monkeypatch.setattr(module, "_fine_stage", first_fails(then_ok))
        res = al.align(pair.query, pair.reference)
        assert len(calls) == candidates
        if candidates == 2:
            assert not np.array_equal(calls[0], calls[1])  # the other hypothesis' warp
        kept = alt if candidates == 2 and then_ok else out
        assert res.timing["fine_ok"] is (candidates == 2 and then_ok)
        assert res.timing["fine_candidate"] == int(candidates == 2 and then_ok)
        assert res.timing["quarter_turns"] == int(kept["quarter_turns"][0])
        assert res.pair_confidence == float(confidence(kept)[0])
    assert float(confidence(alt)[0]) < float(confidence(out)[0])
    calls.clear()

    def counted(*args):
        refine = fine_stage(*args)
        return lambda warp_n, match: calls.append(warp_n) or refine(warp_n, match)

    monkeypatch.setattr(module, "_fine_stage", counted)
    ok = al.align(pair.query, pair.reference)
    assert ok.timing["fine_ok"] is True and len(calls) == 1  # refined at once: nothing else is tried
    with pytest.raises(ConfigError, match="fine_candidates"):
        LorettaAligner.Config.from_dict({"fine_candidates": 0})
