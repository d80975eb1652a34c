"""Quarter turns: coordinate maps against torch.rot90, training-sample cancellation, and the inference search."""

import math

import numpy as np
import pytest
import torch

from geoloc.errors import InputError
from geoloc.models.loretta.quarter_turns import cancel_turns, cancelling_turns, turn_affine, turn_image, turn_points
from geoloc.models.loretta.warp import pixel_centers, sample


@pytest.mark.parametrize("k", [0, 1, 2, 3, -1, 5])
def test_turn_points_follows_rot90_on_a_non_square_image(k):
    img = torch.zeros(1, 1, 6, 10)
    img[0, 0, 2, 7] = 1.0
    turned = turn_image(img, k)
    ((row, col),) = torch.nonzero(turned[0, 0]).tolist()
    h, w = turned.shape[-2:]
    expected = [(2 * col + 1) / w - 1, (2 * row + 1) / h - 1]
    got = turn_points(torch.tensor([(2 * 7 + 1) / 10 - 1, (2 * 2 + 1) / 6 - 1], dtype=torch.float64), k)
    assert torch.allclose(got, torch.tensor(expected, dtype=torch.float64))


@pytest.mark.parametrize("deg, k", [(10, 0), (-30, 0), (80, 1), (100, 1), (179, 2), (-179, 2), (-95, 3)])
def test_cancelling_turns_leaves_at_most_45_degrees(deg, k):
    th = math.radians(deg)
    shear = torch.tensor([[1.0, math.tan(0.3)], [0.0, 1.0]], dtype=torch.float64)
    R = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=torch.float64)
    A = torch.cat([0.7 * R @ shear, torch.tensor([[0.1], [-0.2]], dtype=torch.float64)], dim=1)
    assert cancelling_turns(A) == k
    L = turn_affine(A, k)[:, :2]
    residual = math.degrees(math.atan2(float(L[1, 0] - L[0, 1]), float(L[0, 0] + L[1, 1])))
    assert abs(residual) <= 45 + 1e-9


def test_cancel_turns_keeps_the_targets_consistent():
    """Sampling the turned sensed image at the turned warp gives what the original gave (and the affine too)."""
    g = torch.Generator().manual_seed(0)
    sen = torch.rand(1, 3, 40, 56, generator=g)
    th = math.radians(120)
    A = torch.tensor([[0.8 * math.cos(th), -0.8 * math.sin(th), 0.05], [0.8 * math.sin(th), 0.8 * math.cos(th), -0.1]])
    grid = pixel_centers(24, 24).reshape(1, -1, 2)
    warp = (grid @ A[:, :2].T + A[:, 2]).reshape(24, 24, 2)
    s = {"sensed": sen[0], "warp": warp, "affine": A, "matchability": torch.ones(24, 24)}
    c = cancel_turns(s)
    k = cancelling_turns(A)
    assert k == 1 and c["sensed"].shape == (3, 56, 40)
    before = sample(sen, warp[None])
    after = sample(c["sensed"][None], c["warp"][None])
    assert torch.allclose(before, after, atol=1e-5)
    assert torch.allclose((grid @ c["affine"][:, :2].T + c["affine"][:, 2]).reshape(24, 24, 2), c["warp"], atol=1e-6)
    assert c["matchability"] is s["matchability"]


@pytest.mark.parametrize("k", [1, 2, 3])
def test_predict_finds_the_turn_and_maps_the_warp_back(s2_path, k):
    """An untrained loretta-s (XFeat features, descriptor prior, robust affine) on a real S2 crop and its turned
    copy: the search keeps the turn that undoes k and the returned warp is in the unturned sensed frame."""
    pytest.importorskip("kornia")
    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image
    from geoloc.models.loretta import LorettaModel, preset

    img = prepare_image(GeoRaster.open(s2_path).crop(700, 600, 256, 256)).image
    ref = torch.from_numpy(np.repeat(img[None], 3, 0)).float()[None] / 255
    sensed = turn_image(ref, k)
    torch.manual_seed(0)
    model = LorettaModel(preset("loretta-s")).eval()
    out = model.predict(ref, sensed)
    assert int(out["quarter_turns"][0]) == (-k) % 4
    assert out["turn_confidence"].shape == (1, 8)  # 2 search scales × 4 turns
    assert out["turn_confidence"][0].argmax() == (-k) % 4 and float(out["search_scale"][0]) == 1.0
    truth = turn_points(pixel_centers(256, 256, dtype=torch.float64), k)  # ref pixel → sensed (normalized)
    err_px = (out["warp"][0].double() - truth).norm(dim=-1) * 128
    assert err_px.median() < 2.0
    A_px_err = (turn_affine(out["affine"][0].double(), (-k) % 4) - torch.eye(2, 3, dtype=torch.float64)).abs().max()
    assert A_px_err < 0.02


def test_predict_searches_scale_for_a_magnified_sensed_image(s2_path):
    """The sensed image shows the central half of the reference magnified 2×: the half-resolution hypothesis wins
    and the affine is the magnification (normalized ref → sensed: x ↦ 2x)."""
    pytest.importorskip("kornia")
    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image
    from geoloc.models.loretta import LorettaModel, preset

    img = prepare_image(GeoRaster.open(s2_path).crop(700, 600, 512, 512)).image
    ref = torch.from_numpy(np.repeat(img[None], 3, 0)).float()[None] / 255
    sensed = torch.nn.functional.interpolate(
        ref[..., 128:384, 128:384], (512, 512), mode="bilinear", align_corners=False
    )
    torch.manual_seed(0)
    out = LorettaModel(preset("loretta-s")).eval().predict(ref, sensed, localization_only=True)
    assert float(out["search_scale"][0]) == 0.5 and int(out["quarter_turns"][0]) == 0
    truth = torch.tensor([[2.0, 0.0, 0.0], [0.0, 2.0, 0.0]], dtype=torch.float64)
    assert (out["affine"][0].double() - truth).abs().max() < 0.05


def _turned_s2_pair(s2_path):
    """A real 256² S2 crop (ref), the same ground rotated 110° counter-clockwise (sensed), both (1, 3, 256, 256)
    in [0, 1], and an untrained loretta-s on XFeat features (seeded)."""
    pytest.importorskip("kornia")
    import cv2

    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image
    from geoloc.models.loretta import LorettaModel, preset

    img = prepare_image(GeoRaster.open(s2_path).crop(600, 500, 384, 384)).image
    turned = cv2.warpAffine(img, cv2.getRotationMatrix2D((191.5, 191.5), 110, 1.0), (384, 384))[64:320, 64:320]
    ref = torch.from_numpy(np.repeat(img[None, 64:320, 64:320], 3, 0)).float()[None] / 255
    sensed = torch.from_numpy(np.repeat(turned[None], 3, 0)).float()[None] / 255
    torch.manual_seed(0)
    model = LorettaModel(preset("loretta-s")).eval()
    return ref, sensed, model


def test_search_order_pruning_and_stop_keep_the_exhaustive_answer(s2_path, monkeypatch):
    """A real S2 crop against a copy rotated 110° counter-clockwise (cancelled by 3 counter-clockwise quarter turns,
    leaving 20°): the raw XFeat descriptors of the right turn have the most mutual nearest neighbours with the
    reference's, at half resolution too, so it is the orientation guess and, confident, ends the search after
    two full-resolution backbone passes (reference and that turn) and one batch of the five half-resolution
    images; with the stop out of reach, ``search_turns=2`` runs two turns per scale where the exhaustive search
    runs four, and both keep the same hypothesis and affine."""
    from geoloc.models.loretta import model as model_module
    from geoloc.models.loretta.model import mutual_rate

    ref, sensed, model = _turned_s2_pair(s2_path)
    passes = []
    forward = model.backbone.forward
    with torch.inference_mode():
        f_r = model.backbone(ref)
        rates = [float(mutual_rate(f_r, model.backbone(turn_image(sensed, k)))[0]) for k in range(4)]
        monkeypatch.setattr(model.backbone, "forward", lambda x: passes.append(tuple(x.shape)) or forward(x))
        stopped = model.predict(ref, sensed, localization_only=True)
        stop = model_module.SEARCH_STOP_CONFIDENCE
        monkeypatch.undo()
        for level in ("SEARCH_STOP_CONFIDENCE", "SETTLE_CONFIDENCE", "MORE_BELOW"):
            monkeypatch.setattr(model_module, level, 2.0)  # no confidence reaches it
        full = model.predict(ref, sensed, localization_only=True)
        pruned = model.predict(ref, sensed, localization_only=True, search_turns=2)
    assert int(np.argmax(rates)) == 3
    conf = stopped["turn_confidence"][0]
    assert int(stopped["quarter_turns"][0]) == 3 and int((conf > 0).sum()) == 1 and float(conf[3]) >= stop
    # the turned images and the guess batch reach the backbone as their channel mean, which is all XFeat sees
    assert sorted(passes) == [(1, 1, 256, 256), (1, 3, 256, 256), (5, 1, 128, 128)]
    assert int((full["turn_confidence"][0] > 0).sum()) == 8 and int((pruned["turn_confidence"][0] > 0).sum()) == 4
    assert (stopped["localizations"], pruned["localizations"], full["localizations"]) == (1, 4, 8)
    assert int(full["quarter_turns"][0]) == int(pruned["quarter_turns"][0]) == 3
    assert torch.equal(pruned["affine"], full["affine"]) and torch.equal(stopped["affine"], full["affine"])
    with pytest.raises(InputError, match="search_turns"):
        model.predict(ref, sensed, search_turns=0)


def test_bfloat16_search_keeps_the_float32_answer(s2_path):
    """Backbone and Transformer under bfloat16 autocast: the same turn and scale on the real rotated S2 pair, the
    affine within 0.002 normalized units (a quarter pixel of this 256² crop), the confidence within 0.01, every
    output float32."""
    ref, sensed, model = _turned_s2_pair(s2_path)
    with torch.inference_mode():
        full = model.predict(ref, sensed, localization_only=True)
        low = model.predict(ref, sensed, localization_only=True, bfloat16=True)
    assert int(low["quarter_turns"][0]) == int(full["quarter_turns"][0]) == 3
    assert float(low["search_scale"][0]) == float(full["search_scale"][0])
    assert (low["affine"] - full["affine"]).abs().max() < 0.002
    assert abs(float(low["consensus"][0]) - float(full["consensus"][0])) < 0.01
    assert all(v.dtype == torch.float32 for v in low.values() if torch.is_tensor(v) and v.is_floating_point())


def test_batched_features_equal_single_passes_in_order():
    """Images of two shapes, interleaved: each comes back with its own descriptors, as from its own pass."""
    pytest.importorskip("kornia")
    from geoloc.models.loretta import LorettaModel, preset

    g = torch.Generator().manual_seed(0)
    images = [torch.rand(1, 3, h, w, generator=g) for h, w in ((64, 96), (96, 64), (64, 96), (64, 96))]
    model = LorettaModel(preset("loretta-s")).eval()
    with torch.inference_mode():
        batched = model._features_batched(images)
        single = [model._features(img) for img in images]
    assert [tuple(f.shape) for f in batched] == [(1, 64, 4, 6), (1, 64, 6, 4), (1, 64, 4, 6), (1, 64, 4, 6)]
    assert all((a - b).abs().max() < 1e-5 for a, b in zip(batched, single))


@pytest.mark.parametrize("k", [1, 2, 3])
def test_rotation_matrix_and_rotate_image_are_the_quarter_turns_at_multiples_of_90(k):
    from geoloc.models.loretta.quarter_turns import quarter_matrix, rotate_image, rotation_matrix

    assert torch.allclose(rotation_matrix(90 * k, (8, 8)), quarter_matrix(k), atol=1e-12)
    img = torch.rand(2, 3, 8, 8, generator=torch.Generator().manual_seed(k))
    assert torch.allclose(rotate_image(img, 90 * k), turn_image(img, k), atol=1e-5)


def test_rotate_image_moves_a_point_where_rotation_matrix_says_on_a_non_square_image():
    """A blob at a known normalized position of a 48×80 image, turned 30° counter-clockwise: its centroid lands at
    rotation_matrix's image of that position (within a tenth of a pixel)."""
    from geoloc.models.loretta.quarter_turns import rotate_image, rotation_matrix

    h, w = 48, 80
    p = torch.tensor([0.35, -0.3], dtype=torch.float64)  # normalized (x, y)
    u, v = (p[0] + 1) * w / 2 - 0.5, (p[1] + 1) * h / 2 - 0.5
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    blob = torch.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 2.0**2))[None, None].float()
    out = rotate_image(blob, 30.0)[0, 0].double()
    centroid = torch.stack([(out * xx).sum(), (out * yy).sum()]) / out.sum()
    q = rotation_matrix(30.0, (h, w)) @ p
    expected = torch.stack([(q[0] + 1) * w / 2 - 0.5, (q[1] + 1) * h / 2 - 0.5])
    assert (centroid - expected).norm() < 0.1


def test_a_known_turn_and_scale_run_one_localization(s2_path, monkeypatch):
    """On the real pair cancelled by 3 quarter turns, the turn (and scale) given: one localization on the two
    full-resolution backbone passes (no guess, no ranking), the hypothesis and affine of the exhaustive search;
    the turn alone runs it at each search scale; turns, scales and search factors the search does not have are
    refused."""
    from geoloc.models.loretta import model as model_module

    ref, sensed, model = _turned_s2_pair(s2_path)
    passes = []
    forward = model.backbone.forward
    for level in ("SEARCH_STOP_CONFIDENCE", "SETTLE_CONFIDENCE", "MORE_BELOW"):
        monkeypatch.setattr(model_module, level, 2.0)  # no confidence reaches it
    with torch.inference_mode():
        full = model.predict(ref, sensed, localization_only=True)
        monkeypatch.setattr(model.backbone, "forward", lambda x: passes.append(tuple(x.shape)) or forward(x))
        one = model.predict(ref, sensed, localization_only=True, turns=(3,), scales=(1.0,))
        monkeypatch.setattr(model.backbone, "forward", forward)
        turn = model.predict(ref, sensed, localization_only=True, turns=(3,))
    assert passes == [(1, 3, 256, 256), (1, 1, 256, 256)]  # the reference, then the turn's channel mean
    assert one["localizations"] == 1 and int(one["quarter_turns"][0]) == 3 and float(one["search_scale"][0]) == 1.0
    assert torch.nonzero(one["turn_confidence"][0]).flatten().tolist() == [3]
    assert torch.equal(one["affine"], full["affine"]) and int(full["quarter_turns"][0]) == 3
    assert turn["localizations"] == 2 and torch.nonzero(turn["turn_confidence"][0]).flatten().tolist() == [3, 7]
    for bad in ({"turns": (4,)}, {"turns": ()}, {"scales": (0.3,)}, {"turns": (1,), "search_factor": 0.5}):
        with pytest.raises(InputError):
            model.predict(ref, sensed, **bad)


def test_a_confident_turn_settles_the_orientation_and_the_scale_is_still_searched(s2_path, monkeypatch):
    """On the real pair cancelled by 3 quarter turns, with the stop out of reach and the orientation guess above
    the settling level: no other turn runs (nor their full-resolution backbone passes, for the ranking), and the
    half-resolution scale tries that turn only, on the guess's descriptors; the answer is the exhaustive
    search's."""
    from geoloc.models.loretta import model as model_module

    ref, sensed, model = _turned_s2_pair(s2_path)
    passes = []
    forward = model.backbone.forward
    for level in ("SEARCH_STOP_CONFIDENCE", "SETTLE_CONFIDENCE", "MORE_BELOW"):
        monkeypatch.setattr(model_module, level, 2.0)
    with torch.inference_mode():
        full = model.predict(ref, sensed, localization_only=True)
        monkeypatch.setattr(model_module, "SETTLE_CONFIDENCE", 0.5 * float(full["turn_confidence"][0, 3]))
        monkeypatch.setattr(model.backbone, "forward", lambda x: passes.append(tuple(x.shape)) or forward(x))
        settled = model.predict(ref, sensed, localization_only=True)
    # the turned images and the guess batch reach the backbone as their channel mean, which is all XFeat sees
    assert sorted(passes) == [(1, 1, 256, 256), (1, 3, 256, 256), (5, 1, 128, 128)]
    assert settled["localizations"] == 2 and torch.nonzero(settled["turn_confidence"][0]).flatten().tolist() == [3, 7]
    assert int(full["quarter_turns"][0]) == int(settled["quarter_turns"][0]) == 3
    assert torch.equal(settled["affine"], full["affine"])


def test_a_steerer_ranks_the_turns_without_a_backbone_pass_per_turn(s2_path, monkeypatch):
    """On the real pair cancelled by 3 quarter turns, with the stop and the settling out of reach and
    ``search_turns=2``: with the shipped XFeat steerer the full-resolution ranking runs the backbone on no turn
    that is not localized (the reference, the half-resolution guess batch, the guess and the two best of the
    other turns, which rank among themselves), where without it the backbone runs on all four turns and the
    guess is one of the two it localizes; both keep the exhaustive search's turn and affine."""
    from geoloc.aligners.loretta import STEERERS
    from geoloc.models.loretta import model as model_module
    from geoloc.models.loretta.steerer import load_steerer

    ref, sensed, model = _turned_s2_pair(s2_path)
    steerer = load_steerer(STEERERS["xfeat"])
    forward = model.backbone.forward
    for level in ("SEARCH_STOP_CONFIDENCE", "SETTLE_CONFIDENCE", "MORE_BELOW"):
        monkeypatch.setattr(model_module, level, 2.0)
    out, passes = {}, {}
    with torch.inference_mode():
        full = model.predict(ref, sensed, localization_only=True)
        for name, st in (("plain", None), ("steered", steerer)):
            seen = passes[name] = []
            monkeypatch.setattr(
                model.backbone, "forward", lambda x, seen=seen: seen.append(tuple(x.shape)) or forward(x)
            )
            out[name] = model.predict(ref, sensed, localization_only=True, search_turns=2, steerer=st)
            monkeypatch.setattr(model.backbone, "forward", forward)
    assert sorted(passes["plain"]) == [(1, 1, 256, 256)] * 4 + [(1, 3, 256, 256), (5, 1, 128, 128)]
    assert sorted(passes["steered"]) == [(1, 1, 256, 256)] * 3 + [(1, 3, 256, 256), (5, 1, 128, 128)]
    assert (out["plain"]["localizations"], out["steered"]["localizations"]) == (4, 5)
    for o in out.values():
        assert int(o["quarter_turns"][0]) == int(full["quarter_turns"][0]) == 3
        assert torch.equal(o["affine"], full["affine"])


def test_a_found_hypothesis_spares_the_lower_ranked_turns(s2_path, monkeypatch):
    """On the real pair cancelled by 3 quarter turns, with the stop and the settling out of reach, ``search_turns=2``
    and the shipped steerer: with ``more_below`` under the orientation guess's confidence each scale localizes only
    the first of its ranked turns not localized yet (three localizations and one full-resolution backbone pass
    fewer than the five of the unrestricted search), and both keep the exhaustive search's turn and affine; above
    every confidence (or at 1) every ranked turn runs."""
    from geoloc.aligners.loretta import STEERERS
    from geoloc.models.loretta import model as model_module
    from geoloc.models.loretta.steerer import load_steerer

    ref, sensed, model = _turned_s2_pair(s2_path)
    steerer = load_steerer(STEERERS["xfeat"])
    forward = model.backbone.forward
    for level in ("SEARCH_STOP_CONFIDENCE", "SETTLE_CONFIDENCE"):
        monkeypatch.setattr(model_module, level, 2.0)
    with torch.inference_mode():
        full = model.predict(ref, sensed, localization_only=True, more_below=1.0)
        guess = float(full["turn_confidence"][0, 3])
        out, passes = {}, {}
        for name, level in (("spared", 0.5 * guess), ("every", 1.0)):
            seen = passes[name] = []
            monkeypatch.setattr(
                model.backbone, "forward", lambda x, seen=seen: seen.append(tuple(x.shape)) or forward(x)
            )
            out[name] = model.predict(
                ref, sensed, localization_only=True, search_turns=2, steerer=steerer, more_below=level
            )
            monkeypatch.setattr(model.backbone, "forward", forward)
    assert (out["spared"]["localizations"], out["every"]["localizations"]) == (3, 5)
    assert sorted(passes["spared"]) == [(1, 1, 256, 256)] * 2 + [(1, 3, 256, 256), (5, 1, 128, 128)]
    assert sorted(passes["every"]) == [(1, 1, 256, 256)] * 3 + [(1, 3, 256, 256), (5, 1, 128, 128)]
    for o in out.values():
        assert int(o["quarter_turns"][0]) == int(full["quarter_turns"][0]) == 3
        assert torch.equal(o["affine"], full["affine"])


def test_a_batch_spares_turns_per_pair_as_each_pair_alone(s2_path, monkeypatch):
    """Two real pairs in one batch (the ground turned 110° and by one quarter turn), the stop and the settling out
    of reach, ``more_below`` between their best confidences: each pair runs the hypotheses it runs alone (three for
    the more confident, all eight for the other) and keeps the same turn and affine."""
    from geoloc.aligners.loretta import STEERERS
    from geoloc.models.loretta import model as model_module
    from geoloc.models.loretta.steerer import load_steerer

    ref, sensed, model = _turned_s2_pair(s2_path)
    steerer = load_steerer(STEERERS["xfeat"])
    for level in ("SEARCH_STOP_CONFIDENCE", "SETTLE_CONFIDENCE"):
        monkeypatch.setattr(model_module, level, 2.0)
    pairs = (sensed, turn_image(ref, 1))
    with torch.inference_mode():
        best = [
            float(model.predict(ref, s, localization_only=True, more_below=1.0)["turn_confidence"].max()) for s in pairs
        ]
        level = sum(best) / 2
        alone = [model.predict(ref, s, localization_only=True, steerer=steerer, more_below=level) for s in pairs]
        both = model.predict(
            torch.cat([ref, ref]), torch.cat(pairs), localization_only=True, steerer=steerer, more_below=level
        )
    assert sorted(o["localizations"] for o in alone) == [3, 8]
    for i, o in enumerate(alone):
        assert int(both["quarter_turns"][i]) == int(o["quarter_turns"][0]) == 3
        assert torch.equal(both["turn_confidence"][i] > 0, o["turn_confidence"][0] > 0)
        assert torch.allclose(both["affine"][i], o["affine"][0], atol=1e-5)
