"""Per-scale targets and the coarse classification targets."""

import torch

from geoloc.models.loretta.targets import classification_targets, scale_targets
from geoloc.models.loretta.warp import apply_affine, pixel_centers


def test_scale_targets_sample_the_warp_and_min_pool_the_mask():
    A = torch.tensor([[[0.9, 0.1, 0.05], [-0.05, 1.1, 0.02]]])
    warp = apply_affine(A, pixel_centers(32, 48)[None])  # an affine warp: exact under resampling
    match = torch.ones(1, 32, 48)
    match[0, 3, 5] = 0  # one bad pixel in the 1/16 block (0, 0)
    w16, soft16, omega16 = scale_targets(warp, match, 16)
    assert w16.shape == (1, 2, 3, 2)
    assert torch.allclose(w16, apply_affine(A, pixel_centers(2, 3)[None]), atol=1e-6)
    assert soft16[0, 0, 0].item() == 1 - 1 / 256 and not omega16[0, 0, 0] and omega16[0, 1, 2]
    w1, soft1, omega1 = scale_targets(warp, match, 1)
    assert torch.equal(w1, warp) and not omega1[0, 3, 5] and omega1.sum() == 32 * 48 - 1


def test_classification_targets_bilinear_and_no_match():
    # sensed token grid 4 × 4; ref tokens 1 × 3
    hs = ws = 4
    # token 0 at sensed token position (1.25, 2.5) (x, y); token 1 unmatchable; token 2 fractional
    u, v = 1.25, 2.5
    xy = torch.tensor([[(u + 0.5) * 2 / ws - 1, (v + 0.5) * 2 / hs - 1], [0.0, 0.0], [0.0, 0.0]])
    warp16 = xy.view(1, 1, 3, 2)
    soft = torch.tensor([[[1.0, 0.0, 0.5]]])
    T, valid = classification_targets(warp16, soft, (hs, ws))
    assert valid.tolist() == [[True, True, False]]
    expected = torch.zeros(17)
    expected[2 * ws + 1] = 0.75 * 0.5
    expected[2 * ws + 2] = 0.25 * 0.5
    expected[3 * ws + 1] = 0.75 * 0.5
    expected[3 * ws + 2] = 0.25 * 0.5
    assert torch.allclose(T[0, 0], expected, atol=1e-6)
    assert T[0, 1, -1] == 1 and T[0, 1, :-1].sum() == 0
    assert torch.allclose(T[0, 0].sum(), torch.tensor(1.0))
