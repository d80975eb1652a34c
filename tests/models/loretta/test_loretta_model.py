"""Forward shapes, training stages and gradient flow."""

import pytest
import torch

from geoloc.errors import InputError
from geoloc.models.loretta import LorettaModel, preset


def test_forward_shapes_and_dtypes_loretta_s_512():
    torch.manual_seed(0)
    model = LorettaModel(preset("loretta-s")).eval()
    with torch.inference_mode():
        out = model(torch.rand(1, 3, 512, 512), torch.rand(1, 3, 512, 512))
    n = 32 * 32
    assert out["logits"].shape == out["P"].shape == (1, n, n + 1)
    assert torch.allclose(out["P"].sum(-1), torch.ones(1, n)) and (out["P"] >= 0).all()
    assert out["warp_coarse"].shape == (1, 32, 32, 2) and out["match_coarse"].shape == (1, 32, 32)
    assert out["affine"].shape == (1, 2, 3) and out["affine_status"].dtype == torch.long
    for s in (16, 8, 4, 2, 1):
        level = out["scales"][s]
        assert level["warp"].shape == (1, 512 // s, 512 // s, 2) and level["warp"].dtype == torch.float32
        assert level["match"].shape == (1, 512 // s, 512 // s)
    assert out["warp"].shape == (1, 512, 512, 2) and out["matchability"].shape == (1, 512, 512)
    assert ((out["matchability"] >= 0) & (out["matchability"] <= 1)).all()
    assert torch.isfinite(out["warp"]).all()


def _targets(b, h, w):
    from geoloc.models.loretta.warp import apply_affine, pixel_centers

    A = torch.tensor([[[0.95, 0.05, 0.02], [-0.03, 1.0, -0.04]]]).expand(b, 2, 3)
    warp = apply_affine(A, pixel_centers(h, w).expand(b, h, w, 2))
    match = torch.ones(b, h, w)
    match[:, : h // 4] = 0
    return {"warp": warp, "matchability": match, "affine": A}


def _grads(module):
    return [p.grad for p in module.parameters()]


def test_frozen_backbone_gets_no_gradient_the_rest_does():
    torch.manual_seed(0)
    model = LorettaModel(preset("loretta-s-scratch", backbone="dinov3-tiny")).train()
    assert model.config.backbone_frozen
    for refiner in model.refiners:  # zero-initialised output layers block the gradient until the first update
        torch.nn.init.normal_(refiner.out.weight, std=0.01)
    ref, sen = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    out = model(ref, sen)
    targets = _targets(2, 64, 64)
    total, parts = model.loss(out, targets)
    # an untrained warp head maps every token to about the same point (a degenerate affine, identity fallback),
    # so its gradient comes from the coarse terms of the localization loss
    (total + model.loss(out, targets, "localization")[0]).backward()
    assert all(g is None for g in _grads(model.backbone))
    assert not model.backbone.training  # frozen parts stay in eval mode
    for name in ("transformer", "correlation", "warp_head", "match_head", "vgg", "refiners"):
        grads = _grads(getattr(model, name))
        assert all(g is not None for g in grads), name
        assert any(g.abs().sum() > 0 for g in grads), name
    assert set(parts) >= {"total", "cls", "aff", "reg_c", "mat_c"} | {f"reg_{s}" for s in (16, 8, 4, 2, 1)}


def test_stages_freeze_the_other_branch():
    torch.manual_seed(0)
    model = LorettaModel(preset("loretta-s-scratch"))
    assert not model.config.backbone_frozen  # the compact backbone trains
    model.set_stage("localization").train()
    loc_ids = {id(p) for m in model.localization_modules() for p in m.parameters()}
    assert {id(p) for p in model.trainable_parameters()} == loc_ids and id(next(model.backbone.parameters())) in loc_ids
    assert not model.vgg.training
    out = model(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64), localization_only=True)
    assert "scales" not in out
    total, _ = model.loss(out, _targets(1, 64, 64))
    total.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.backbone.parameters())

    model.zero_grad(set_to_none=True)
    model.set_stage("registration").train()
    assert not model.transformer.training and model.refiners.training
    out = model(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64))
    total, _ = model.loss(out, _targets(1, 64, 64))
    total.backward()
    assert all(p.grad is None for m in model.localization_modules() for p in m.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.refiners.parameters())
    with pytest.raises(InputError):
        model.set_stage("finetune")


def test_bad_inputs_raise():
    model = LorettaModel(preset("loretta-s"))
    with pytest.raises(InputError):
        model(torch.rand(1, 3, 60, 64), torch.rand(1, 3, 64, 64))
    with pytest.raises(InputError):
        model(torch.rand(1, 1, 64, 64), torch.rand(1, 1, 64, 64))


def test_without_attention_layers_tokens_carry_no_position():
    """loretta-xs has no attention layers: its tokens are the projected descriptors alone, so moving descriptors
    on the grid moves their tokens with them (with attention, positions are added and the same move changes
    them)."""
    from geoloc.models.loretta.transformer import MultiViewTransformer

    torch.manual_seed(0)
    f_r, f_s = torch.randn(1, 64, 4, 5), torch.randn(1, 64, 3, 3)
    flipped = (f_r.flip(-1), f_s.flip(-2))
    order_r = torch.arange(20).view(4, 5).flip(-1).flatten()
    order_s = torch.arange(9).view(3, 3).flip(-2).flatten()
    bare = MultiViewTransformer(64, 32, 2, 0, 0, 2.0, 4)
    (t_r, t_s), (u_r, u_s) = bare(f_r, f_s), bare(*flipped)
    assert bare.pos is None and torch.allclose(u_r, t_r[:, order_r], atol=1e-6)
    assert torch.allclose(u_s, t_s[:, order_s], atol=1e-6)
    placed = MultiViewTransformer(64, 32, 2, 0, 1, 2.0, 4)
    assert not torch.allclose(placed(*flipped)[0], placed(f_r, f_s)[0][:, order_r], atol=1e-3)
    cfg = preset("loretta-xs")
    assert (cfg.n_context_layers, cfg.n_global_layers) == (0, 0)


@pytest.mark.parametrize("name", ["loretta-xs", "loretta-s"])
def test_the_shipped_weights_hold_the_model_and_nothing_else(name):
    from pathlib import Path

    import geoloc
    from geoloc.models.loretta.checkpoint import load_checkpoint, read_checkpoint

    path = Path(geoloc.__file__).parent / "data" / f"{name}.pt"
    held = read_checkpoint(path)
    assert held["meta"]["train_config"]["model_preset"] == name  # written by the trainer, from that preset
    tensors = held["state_dict"]
    tensor_bytes = sum(v.numel() * v.element_size() for v in tensors.values())
    size = path.stat().st_size
    assert tensor_bytes <= size < 1.05 * tensor_bytes + 64 * 1024  # no optimizer state, no second copy
    assert size < 2e6  # the wheel ships it: a trained model of the small preset stays under 2 MB
    state = load_checkpoint(path).state_dict()  # the backbone's own weights come from its package, not this file
    assert all(state[k].shape == v.shape for k, v in tensors.items())


def test_the_default_weights_come_from_their_presets():
    """loretta-xs.pt holds exactly what ``geoloc train --preset loretta-xs-cpu`` writes: the loretta-xs model
    configuration and that training configuration, at the best validation step of stage 1."""
    from geoloc.aligners.loretta import SHIPPED
    from geoloc.models.loretta.checkpoint import read_checkpoint
    from geoloc.training.config import train_preset

    held = read_checkpoint(SHIPPED["loretta-xs"])
    assert held["config"] == preset("loretta-xs").to_dict()
    assert held["meta"]["train_config"] == train_preset("loretta-xs-cpu").to_dict()
    assert held["meta"]["stage"] == 1 and 0 < held["meta"]["step"] <= train_preset("loretta-xs-cpu").steps_1


@pytest.mark.parametrize("stage", ["localization", "registration"])
def test_a_few_steps_reduce_the_loss_on_one_batch(stage):
    torch.manual_seed(0)
    model = LorettaModel(preset("loretta-s")).set_stage(stage).train()
    ref = torch.rand(2, 3, 64, 64)
    targets = _targets(2, 64, 64)
    from geoloc.models.loretta.warp import affine_backward_warp

    sen = affine_backward_warp(ref, targets["affine"], (64, 64))
    opt = torch.optim.Adam(model.trainable_parameters(), lr=2e-3)
    losses = []
    for _ in range(15 if stage == "localization" else 8):
        out = model(ref, sen, localization_only=stage == "localization")
        total, _ = model.loss(out, targets)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < 0.9 * losses[0]


def test_a_search_shares_the_reference_side_with_the_same_localizations():
    """Without attention layers the reference's tokens and its operand of the correlation depend on it alone: one
    computed once gives every localization against it the outputs of a localization that computes its own; with
    layers there is none to share."""
    from geoloc.models.loretta.model import mutual_rate, unit_descriptors

    torch.manual_seed(5)
    model = LorettaModel(preset("loretta-xs")).eval()
    c = model.backbone.out_channels
    f_r = torch.nn.functional.normalize(torch.randn(1, c, 8, 8), dim=1)
    with torch.no_grad():
        reference = model._reference_side(f_r)
        assert reference.shape == (1, 64, model.config.d_corr + c)
        for hw in ((8, 8), (5, 7)):
            f_s = torch.nn.functional.normalize(torch.randn(1, c, *hw), dim=1)
            own = model._localize(f_r, f_s, keep_logits=False)
            shared = model._localize(f_r, f_s, keep_logits=False, reference=reference)
            for key in ("P", "warp_coarse", "match_coarse", "affine", "consensus"):
                assert torch.equal(shared[key], own[key]), key
            assert torch.equal(mutual_rate(f_r, f_s, unit_descriptors(f_r)), mutual_rate(f_r, f_s))
        bare = model.transformer
        t_r, t_s = bare(f_r, f_s)
        joint = bare.norm(torch.cat([bare._tokens(f_r) + bare.view[0], bare._tokens(f_s) + bare.view[1]], dim=1))
        assert torch.equal(torch.cat([t_r, t_s], dim=1), joint)  # per view: what one norm over both views gives
    attending = LorettaModel(preset("loretta-s")).eval()
    assert not attending.transformer.views_independent and attending._reference_side(f_r) is None
    with pytest.raises(ValueError, match="depend on the other view"):
        attending.transformer.view_tokens(f_r, 0)


def test_reference_and_sensed_may_differ_in_size():
    model = LorettaModel(preset("loretta-s")).eval()
    with torch.no_grad():
        out = model(torch.rand(1, 3, 64, 96), torch.rand(1, 3, 48, 80))
    assert out["logits"].shape == (1, 4 * 6, 3 * 5 + 1)
    assert out["warp"].shape == (1, 64, 96, 2) and out["scales"][4]["delta"].shape == (1, 12, 20, 2)


def test_the_search_localization_gives_p_in_the_logits_place_with_the_same_outputs():
    torch.manual_seed(4)
    model = LorettaModel(preset("loretta-s")).eval()
    with torch.no_grad():
        f_r, f_s = torch.randn(1, model.backbone.out_channels, 8, 8), torch.randn(1, model.backbone.out_channels, 6, 7)
        kept = model._localize(f_r, f_s)
        search = model._localize(f_r, f_s, keep_logits=False)
    assert "logits" in kept and "logits" not in search
    assert torch.equal(search["P"], kept["logits"].softmax(dim=-1))
    for key in ("P", "warp_coarse", "match_coarse", "affine", "consensus"):
        assert torch.equal(search[key], kept[key]), key
    with torch.enable_grad():  # an autograd graph keeps the logits whatever the caller asks
        assert "logits" in model._localize(f_r, f_s, keep_logits=False)
