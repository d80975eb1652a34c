"""The frozen-backbone feature cache gives what the backbone computes on the fly, in features and in training."""

from __future__ import annotations

import pytest
import torch

from geoloc.models.loretta.checkpoint import load_checkpoint, save_checkpoint
from geoloc.models.loretta.quarter_turns import cancel_turns, cancelling_turns
from geoloc.training.feature_cache import CachedFeatures
from geoloc.training.trainer import Trainer, TrainProgress, collate
from tests.training.test_trainer import _cfg, _pair


@pytest.fixture(scope="module")
def data():
    # the second pair is rotated by ~115°: its sensed image is turned before the backbone sees it
    return [_pair(128, 0), _pair(128, 1, angle=2.0), _pair(128, 2, angle=-0.3, scale=0.9)]


def test_cached_features_equal_the_backbone_on_the_fly(tmp_path, data):
    assert cancelling_turns(data[1]["affine"]) != 0
    tr = Trainer(_cfg(), data, data[:1], tmp_path / "run", feature_cache=tmp_path / "cache")
    assert isinstance(tr.train_set, CachedFeatures)
    files = list((tmp_path / "cache").glob("*/*.npy"))
    assert len(files) == len(data)
    for i, s in enumerate(data):
        t = cancel_turns(s)
        with torch.no_grad():
            f_r, f_s = tr.model.descriptors(t["ref"][None], t["sensed"][None])
        c = tr.train_set[i]
        torch.testing.assert_close(c["f_ref"], f_r[0], rtol=0, atol=1e-6)
        torch.testing.assert_close(c["f_sen"], f_s[0], rtol=0, atol=1e-6)
    # the loss of a batch from the cache is the loss computed through the backbone
    cached = tr.batch_for(1, 0)
    plain = {k: v for k, v in cached.items() if k not in ("f_ref", "f_sen")}
    with torch.no_grad():
        a, _ = tr.batch_loss(cached)
        b, _ = tr.batch_loss(plain)
    assert float(a) == pytest.approx(float(b), rel=1e-5)
    # a second trainer computes nothing; a changed pair gets its own entry
    built = []
    Trainer(
        _cfg(),
        data,
        data[:1],
        tmp_path / "run2",
        progress=TrainProgress(on_cache=lambda done, n: built.append(done)),
        feature_cache=tmp_path / "cache",
    )
    assert built == []

    class Indexed(list):
        records = [{"id": f"p{i}", "v": 1} for i in range(3)]

    Trainer(_cfg(), Indexed(data), data[:1], tmp_path / "run3", feature_cache=tmp_path / "cache")
    Indexed.records = [{"id": "p0", "v": 2}] + Indexed.records[1:]
    Trainer(
        _cfg(),
        Indexed(data),
        data[:1],
        tmp_path / "run4",
        progress=TrainProgress(on_cache=lambda done, n: built.append(n)),
        feature_cache=tmp_path / "cache",
    )
    assert built == [1] and len(list((tmp_path / "cache").glob("*/*.npy"))) == 7


@pytest.mark.parametrize("stage", [1, 2])
def test_one_step_from_the_cache_lowers_the_loss_on_a_fixed_batch(tmp_path, data, stage):
    torch.manual_seed(0)
    tr = Trainer(_cfg(), data, data[:1], tmp_path, feature_cache=tmp_path / "cache")
    tr.stage = stage
    batch = collate([cancel_turns(tr.train_set[i]) for i in (0, 2)])
    assert "f_ref" in batch
    tr.optimizer = tr._make_optimizer()
    with torch.no_grad():
        before, _ = tr.batch_loss(batch)
    tr.train_step(batch)
    with torch.no_grad():
        after, _ = tr.batch_loss(batch)
    assert float(after) < float(before)


def test_training_from_the_cache_follows_the_same_path_and_round_trips(tmp_path, data):
    plain = Trainer(_cfg(steps_1=3), data, data[:1], tmp_path / "plain")
    plain.run((1,))
    cached = Trainer(_cfg(steps_1=3), data, data[:1], tmp_path / "cached", feature_cache=tmp_path / "cache")
    cached.run((1,))
    for (name, p), q in zip(plain.model.named_parameters(), cached.model.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6, msg=name)
    save_checkpoint(cached.model, tmp_path / "m.pt")
    again = load_checkpoint(tmp_path / "m.pt")
    cached.model.eval()
    with torch.no_grad():
        a = cached.model.predict(data[2]["ref"][None], data[2]["sensed"][None])
        b = again.predict(data[2]["ref"][None], data[2]["sensed"][None])
    assert torch.equal(a["warp"], b["warp"]) and torch.equal(a["matchability"], b["matchability"])


def test_the_cache_refuses_crops(tmp_path, data):
    from geoloc.errors import InputError

    with pytest.raises(InputError, match="whole pairs"):
        Trainer(_cfg(crop=64), data, data[:1], tmp_path, feature_cache=tmp_path / "cache")
