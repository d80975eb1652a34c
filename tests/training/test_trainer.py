"""Training: crops keep the targets exact, one step lowers each stage's loss, checkpoints reload and resume."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from geoloc.errors import ConfigError, InputError
from geoloc.models.loretta.checkpoint import load_checkpoint
from geoloc.training.config import TrainConfig, train_preset
from geoloc.training.trainer import Trainer, TrainProgress, evaluate_dense, lr_factor, random_crop


def _texture(size: int, seed: int) -> torch.Tensor:
    """(3, size, size) smooth random texture in [0, 1]."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, 1, size // 8, size // 8, generator=g)
    x = F.interpolate(x, size=(size, size), mode="bicubic", align_corners=False)
    x = x + 0.3 * F.interpolate(
        torch.rand(1, 1, size // 2, size // 2, generator=g), size=(size, size), mode="bilinear", align_corners=False
    )
    x = (x - x.min()) / (x.max() - x.min())
    return x[0].repeat(3, 1, 1)


def _pair(size: int, seed: int, angle: float = 0.15, scale: float = 1.2, shift=(0.1, -0.05)) -> dict:
    """A sample whose sensed image is the reference under a known affine Ā (normalized ref → sensed)."""
    ref = _texture(size, seed)
    c, s = np.cos(angle), np.sin(angle)
    A = torch.tensor([[c / scale, -s / scale, shift[0]], [s / scale, c / scale, shift[1]]], dtype=torch.float32)
    A3 = torch.cat([A, torch.tensor([[0.0, 0, 1]])])
    inv = torch.linalg.inv(A3)[:2]
    grid = F.affine_grid(inv[None], (1, 3, size, size), align_corners=False)  # sensed pixel → ref location
    sensed = F.grid_sample(ref[None], grid, align_corners=False, padding_mode="reflection")[0]
    base = F.affine_grid(torch.eye(2, 3)[None], (1, 3, size, size), align_corners=False)[0]
    warp = base @ A[:, :2].T + A[:, 2]
    match = (warp.abs() <= 1).all(-1).float()
    return {"ref": ref, "sensed": sensed, "warp": warp, "matchability": match, "affine": A, "index": seed}


def _cfg(**kw) -> TrainConfig:
    base = dict(
        crop=None,
        steps_1=4,
        steps_2=2,
        batch_1=2,
        batch_2=1,
        lr_1=1e-3,
        lr_2=1e-3,
        warmup_steps=0,
        checkpoint_every=2,
        val_every=2,
        val_pairs=2,
        log_every=1,
        threads=None,
    )
    return TrainConfig.from_dict({**base, **kw})


def test_random_crop_re_expresses_warp_affine_and_images():
    sample = _pair(256, 1)
    crop = random_crop(sample, 128, np.random.default_rng(0))
    assert crop["ref"].shape == (3, 128, 128) and crop["sensed"].shape == (3, 128, 128)
    m = crop["matchability"] > 0.5
    assert m.float().mean() > 0.05
    # the warp is exactly affine, so the re-expressed Ā must reproduce it on the crop grid
    base = F.affine_grid(torch.eye(2, 3)[None], (1, 3, 128, 128), align_corners=False)[0]
    from_affine = base @ crop["affine"][:, :2].T + crop["affine"][:, 2]
    assert torch.allclose(from_affine[m], crop["warp"][m], atol=1e-4)
    # sampling the sensed crop at the warp gives back the reference crop
    back = F.grid_sample(crop["sensed"][None], crop["warp"][None], align_corners=False)[0]
    inner = m.clone()
    inner[:8], inner[-8:], inner[:, :8], inner[:, -8:] = False, False, False, False
    err = (back - crop["ref"]).abs()[0][inner]
    assert err.mean() < 0.02
    wrong = F.grid_sample(crop["sensed"][None], (crop["warp"] + 0.1)[None], align_corners=False)[0]
    assert (wrong - crop["ref"]).abs()[0][inner].mean() > 3 * err.mean()
    # matchability is 0 exactly where the warp leaves the sensed crop
    assert not m[(crop["warp"].abs() > 1).any(-1)].any()


def test_lr_schedule_and_config_validation():
    assert lr_factor(0, 100, 10, 0.1) == pytest.approx(0.1)
    assert lr_factor(10, 100, 10, 0.1) == pytest.approx(1.0)
    assert lr_factor(100, 100, 10, 0.1) == pytest.approx(0.1)
    assert lr_factor(55, 100, 10, 0.1) == pytest.approx(0.55)
    with pytest.raises(ConfigError):
        TrainConfig(crop=100)
    with pytest.raises(ConfigError):
        TrainConfig.from_dict({"nope": 1})
    cpu, gpu = train_preset("loretta-s-cpu"), train_preset("loretta-l-gpu")
    assert cpu.weight_decay == gpu.weight_decay == 0.1
    assert gpu.model_preset == "loretta-l" and gpu.crop is None


@pytest.mark.parametrize("stage", [1, 2])
def test_one_training_step_lowers_the_loss_on_a_fixed_batch(tmp_path, stage):
    torch.manual_seed(0)
    data = [_pair(128, i) for i in range(2)]
    tr = Trainer(_cfg(), data, data, tmp_path)
    tr.stage = stage
    from geoloc.training.trainer import collate

    batch = collate(data)
    tr.optimizer = tr._make_optimizer()
    with torch.no_grad():
        before, _ = tr.batch_loss(batch)
    parts = tr.train_step(batch)
    with torch.no_grad():
        after, _ = tr.batch_loss(batch)
    assert parts["total"] == pytest.approx(float(before), rel=1e-4)
    assert float(after) < float(before)


def test_checkpoint_reloads_and_predicts_the_same(tmp_path):
    data = [_pair(128, i) for i in range(3)]
    steps, events = [], []
    progress = TrainProgress(on_step=lambda *a: steps.append(a[:3]), on_event=events.append)
    summary = Trainer(_cfg(steps_1=2, steps_2=2), data, data[:2], tmp_path, progress=progress).run((1, 2))
    assert steps == [(1, 1, 2), (1, 2, 2), (2, 1, 2), (2, 2, 2)]
    assert {e["event"] for e in events} == {"val"} and {e["stage"] for e in events} == {1, 2}
    assert (tmp_path / "best.pt").is_file() and (tmp_path / "best_stage1.pt").is_file()
    model = load_checkpoint(tmp_path / "best.pt")
    again = load_checkpoint(tmp_path / "best.pt")
    with torch.no_grad():
        a = model(data[2]["ref"][None], data[2]["sensed"][None])
        b = again(data[2]["ref"][None], data[2]["sensed"][None])
    assert torch.equal(a["warp"], b["warp"]) and torch.equal(a["matchability"], b["matchability"])
    # the stored validation score is the one the reloaded model reaches
    meta = torch.load(tmp_path / "best.pt", weights_only=True)["meta"]
    assert evaluate_dense(model, data[:2])["auc"] == pytest.approx(meta["val"]["auc"], abs=1e-9)
    assert summary["best_val_auc"] == pytest.approx(meta["val"]["auc"])
    log = (tmp_path / "log.jsonl").read_text().splitlines()
    assert any('"reg_16"' in line for line in log) and any('"cls"' in line for line in log)


class Killed(Exception):
    pass


def _full_and_cut(tmp_path):
    """(data, an uninterrupted run in ``full``); the same run killed after step 2 leaves its state in ``cut``."""
    data = [_pair(128, i) for i in range(4)]
    full = Trainer(_cfg(), data, data[:1], tmp_path / "full")
    full.run((1,))

    def kill_at_2(stage, step, total, parts):
        if step == 2:
            raise Killed

    with pytest.raises(Killed):
        Trainer(_cfg(), data, data[:1], tmp_path / "cut", progress=TrainProgress(kill_at_2)).run((1,))
    return data, full


def test_resume_continues_from_the_saved_step_bit_for_bit(tmp_path):
    data, full = _full_and_cut(tmp_path)
    resumed = Trainer(_cfg(), data, data[:1], tmp_path / "cut")
    resumed.load_state()
    assert resumed.step == 2
    resumed = Trainer(_cfg(), data, data[:1], tmp_path / "cut")
    resumed.run((1,), resume=True)
    assert resumed.step == 4
    for (k, v), w in zip(full.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(v, w), k


def test_resume_from_a_state_elsewhere_continues_into_a_new_folder_with_its_best_model(tmp_path):
    data, full = _full_and_cut(tmp_path)
    state = tmp_path / "kept" / "last.pt"
    state.parent.mkdir()
    (tmp_path / "cut" / "last.pt").rename(state)
    (tmp_path / "cut" / "best_stage1.pt").rename(state.parent / "best_stage1.pt")
    resumed = Trainer(_cfg(), data, data[:1], tmp_path / "new")
    resumed.run((1,), resume=state)
    assert resumed.step == 4 and (tmp_path / "new" / "last.pt").is_file()
    for (k, v), w in zip(full.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(v, w), k
    # the best model so far came along and stayed the selection's reference
    assert (tmp_path / "new" / "best.pt").is_file()
    assert resumed.best_auc == pytest.approx(full.best_auc)
    with pytest.raises(InputError, match="no such training state"):
        Trainer(_cfg(), data, data[:1], tmp_path / "other").run((1,), resume=tmp_path / "missing.pt")


def test_a_state_saved_before_a_config_field_existed_resumes_but_another_model_does_not(tmp_path):
    data = [_pair(128, i) for i in range(2)]
    t = Trainer(_cfg(), data, data[:1], tmp_path)
    t.train_step(t.batch_for(1, 0))
    t.save_state()
    state = torch.load(tmp_path / "last.pt", weights_only=False)
    del state["model_config"]["non_mutual_weight"]  # as written before the field existed
    torch.save(state, tmp_path / "last.pt")
    again = Trainer(_cfg(), data, data[:1], tmp_path)
    again.load_state()
    assert again.step == 1
    state["model_config"]["d_model"] = 2 * state["model_config"]["d_model"]
    torch.save(state, tmp_path / "last.pt")
    with pytest.raises(InputError, match="another model configuration"):
        Trainer(_cfg(), data, data[:1], tmp_path).load_state()


def test_resume_without_state_is_a_clear_error(tmp_path):
    data = [_pair(128, 0)]
    with pytest.raises(InputError, match="nothing to resume"):
        Trainer(_cfg(), data, data, tmp_path).run((1,), resume=True)


def test_batches_cancel_quarter_turns_for_models_trained_that_way(tmp_path):
    """loretta-s learns the residual rotation only: its batches come with the sensed image turned so that
    |rotation| ≤ 45°, targets re-expressed; a scratch model sees the pairs as they are."""
    from geoloc.models.loretta.quarter_turns import cancelling_turns, turn_image

    data = [_pair(128, 0, angle=2.2), _pair(128, 1, angle=-1.7)]  # 126° and −97°
    turned = Trainer(_cfg(batch_1=2), data, data, tmp_path / "s").batch_for(1, 0)
    plain = Trainer(_cfg(batch_1=2, model_preset="loretta-s-scratch"), data, data, tmp_path / "c").batch_for(1, 0)
    for i in range(2):
        assert cancelling_turns(turned["affine"][i]) == 0
        k = cancelling_turns(plain["affine"][i])
        assert k in (1, 3)
        assert torch.equal(turned["sensed"][i], turn_image(plain["sensed"][i], k))
        back = F.grid_sample(turned["sensed"][i][None], turned["warp"][i][None], align_corners=False)[0]
        inner = turned["matchability"][i] > 0.5
        assert (back - turned["ref"][i]).abs()[:, inner].mean() < 0.02


def test_stage_2_supervises_only_within_the_capture_range(tmp_path):
    """With capture_px, pixels the frozen affine misses by more than the refiners can undo are not regressed and
    become unmatchable targets."""
    from geoloc.training.trainer import collate, within_capture

    data = [_pair(128, 0)]
    batch = collate(data)
    A_true = batch["affine"]
    shifted = A_true.clone()
    shifted[:, 0, 2] += 20 / 64  # 20 sensed pixels off (128 px image)
    assert within_capture(A_true, batch, 1.0)[batch["matchability"] > 0].all()
    assert not within_capture(shifted, batch, 15.0).any() and within_capture(shifted, batch, 25.0).all()
    tr = Trainer(_cfg(capture_px=0.5), data, data, tmp_path)
    tr.stage = 2
    tr.optimizer = tr._make_optimizer()
    seen = {}
    original = tr.model.loss
    tr.model.loss = lambda out, b, *a: seen.setdefault("m", b["matchability"]) is not None and original(out, b, *a)
    tr.batch_loss(batch)
    assert seen["m"].sum() < batch["matchability"].sum()  # an untrained affine is far off: fewer targets


def test_training_state_leaves_out_the_pretrained_backbone(tmp_path):
    data = [_pair(64, i) for i in range(2)]
    tr = Trainer(_cfg(steps_1=1, checkpoint_every=1), data, data[:1], tmp_path)
    tr.run((1,))
    state = torch.load(tmp_path / "last.pt", map_location="cpu", weights_only=False)
    assert state["model"] and not any(k.startswith("backbone.") for k in state["model"])
    again = Trainer(_cfg(steps_1=1, checkpoint_every=1), data, data[:1], tmp_path)
    again.load_state()
    for (name, p), q in zip(tr.model.state_dict().items(), again.model.state_dict().values()):
        assert torch.equal(p, q), name
