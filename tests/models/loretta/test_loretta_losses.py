"""Each loss against a value computed by hand on a tiny tensor, and the stage totals."""

import math

import pytest
import torch

from geoloc.errors import InputError
from geoloc.models.loretta import losses
from geoloc.models.loretta.losses import affine_loss, balanced_bce, cauchy_regression, classification_loss


def test_cauchy_regression_hand_value():
    # 1 × 1 × 2 grid (w = 2, h = 1): one pixel of the scale is 1 normalized unit in x, 2 in y
    pred = torch.tensor([[[[0.1, 0.0], [0.5, 0.5]]]])
    target = torch.tensor([[[[0.0, 0.0], [0.0, 0.0]]]])
    omega = torch.tensor([[[True, False]]])
    # error in pixels of the scale: (0.1·w/2, 0) = (0.1, 0) → r = 0.1, ρ = log(1 + ½(0.1/0.1)²) = log 1.5
    assert cauchy_regression(pred, target, omega).item() == pytest.approx(math.log(1.5), rel=1e-6)
    omega2 = torch.tensor([[[True, True]]])
    # second: (0.5·1, 0.5·0.5) px → r² = 0.3125, ρ = log(1 + 0.5·31.25)
    expected = (math.log(1.5) + math.log(1 + 0.5 * 0.3125 / 0.01)) / 2
    assert cauchy_regression(pred, target, omega2).item() == pytest.approx(expected, rel=1e-6)
    assert cauchy_regression(pred, target, torch.zeros_like(omega)).item() == 0.0


def test_balanced_bce_hand_value():
    logits = torch.tensor([[[0.0, 2.0, -1.0, 1.0]]])
    soft = torch.tensor([[[1.0, 0.0, 0.5, 1.0]]])
    # k = 1: mean(t) = 0.625 → w+ = 0.8, mean(1 − t) = 0.375 → w− = 4/3
    sp = lambda z: math.log1p(math.exp(z))  # noqa: E731  softplus
    terms = [0.8 * sp(-0.0), (4 / 3) * sp(2.0), 0.8 * 0.5 * sp(1.0) + (4 / 3) * 0.5 * sp(-1.0), 0.8 * sp(-1.0)]
    assert balanced_bce(logits, soft, 1).item() == pytest.approx(sum(terms) / 4, rel=1e-6)
    # k = 3 along a row of 4: max-pooled logits (2, 2, 2, 1)
    z = [2.0, 2.0, 2.0, 1.0]
    terms3 = [0.8 * sp(-z[0]), (4 / 3) * sp(z[1]), 0.4 * sp(-z[2]) + (2 / 3) * sp(z[2]), 0.8 * sp(-z[3])]
    assert balanced_bce(logits, soft, 3).item() == pytest.approx(sum(terms3) / 4, rel=1e-6)


def test_classification_loss_hand_value():
    logits = torch.tensor([[[0.0, math.log(3.0), 0.0], [1.0, 1.0, 1.0]]])  # N_r = 2, N_s = 2 (+ no-match)
    target = torch.tensor([[[0.25, 0.75, 0.0], [0.0, 0.0, 1.0]]])
    # row 0: softmax = (1/5, 3/5, 1/5); CE = −(0.25 log 0.2 + 0.75 log 0.6). Row 1 is not valid.
    expected = -(0.25 * math.log(0.2) + 0.75 * math.log(0.6))
    got = classification_loss(logits, target, torch.tensor([[True, False]]))
    assert got.item() == pytest.approx(expected, rel=1e-6)
    both = classification_loss(logits, target, torch.tensor([[True, True]]))  # summed over the tokens
    assert both.item() == pytest.approx(expected + math.log(3.0), rel=1e-6)
    batch = classification_loss(logits.repeat(2, 1, 1), target.repeat(2, 1, 1), torch.tensor([[True, False]] * 2))
    assert batch.item() == pytest.approx(expected, rel=1e-6)  # averaged over the batch


def test_affine_loss_hand_value():
    A = torch.tensor([[[1.0, 0.0, 0.1], [0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    gt = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.3]], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    assert affine_loss(A, gt).item() == pytest.approx(((0.01 + 0.09) / 6 + 0) / 2, rel=1e-6)


def _fake_outputs(h=32, w=32, value=0.0, registration=True):
    out = {
        "warp_coarse": torch.zeros(1, h // 16, w // 16, 2),
        "match_coarse": torch.zeros(1, h // 16, w // 16),
        "logits": torch.zeros(1, (h // 16) * (w // 16), (h // 16) * (w // 16) + 1),
        "affine": torch.eye(2, 3)[None],
        "sensed_tokens_hw": (h // 16, w // 16),
    }
    if registration:
        out["scales"] = {
            s: {"warp": torch.full((1, h // s, w // s, 2), value), "match": torch.zeros(1, h // s, w // s)}
            for s in losses.SCALES
        }
    return out


def test_stage_totals_combine_the_parts():
    targets = {
        "warp": torch.zeros(1, 32, 32, 2),
        "matchability": torch.ones(1, 32, 32),
        "affine": torch.tensor([[[1.0, 0.0, 0.3], [0.0, 1.0, 0.0]]]),
    }
    out = _fake_outputs(value=0.05)
    total, parts = losses.loretta_loss(out, targets, "joint")
    expected = (
        sum(losses.ALPHA[s] * (parts[f"reg_{s}"] + losses.LAMBDA_MAT * parts[f"mat_{s}"]) for s in losses.SCALES)
        + losses.LAMBDA_CLS * parts["cls"]
        + losses.LAMBDA_AFF * parts["aff"]
    )
    assert total.item() == pytest.approx(expected, rel=1e-6)
    assert parts["aff"] == pytest.approx(0.09 / 6, rel=1e-5)
    total_l, parts_l = losses.loretta_loss(_fake_outputs(registration=False), targets, "localization")
    expected_l = (
        losses.ALPHA[16] * (parts_l["reg_c"] + losses.LAMBDA_MAT * parts_l["mat_c"])
        + losses.LAMBDA_CLS * parts_l["cls"]
        + losses.LAMBDA_AFF * parts_l["aff"]
    )
    assert total_l.item() == pytest.approx(expected_l, rel=1e-6)
    raised, _ = losses.loretta_loss(_fake_outputs(registration=False), targets, "localization", lambda_cls=3e-3)
    assert raised.item() == pytest.approx(expected_l + (3e-3 - losses.LAMBDA_CLS) * parts_l["cls"], rel=1e-6)
    with pytest.raises(InputError):
        losses.loretta_loss(_fake_outputs(registration=False), targets, "registration")
    with pytest.raises(InputError):
        losses.loretta_loss(out, targets, "stage3")
