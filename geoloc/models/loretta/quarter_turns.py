"""Quarter-turn handling of the sensed image.

CNN descriptors such as XFeat's are not rotation invariant, while LEVIR-GM pairs (and astronaut photos) come in
any orientation. A model with ``quarter_turns`` is trained on sensed images turned by the multiple of 90° that
cancels most of the true rotation (residual within ±45°), and at inference it runs the localization branch on
the four quarter turns of the sensed image, keeps the most confident one and maps its outputs back.

Conventions: ``torch.rot90(img, k, dims=(-2, -1))`` (k counter-clockwise quarter turns on screen) sends a point
with normalized sensed coordinates (x, y) (align_corners=False, as every LoRetta coordinate) to Q^k (x, y) with
Q = [[0, 1], [−1, 0]], for any image shape.
"""

from __future__ import annotations

import math

import torch

Q = ((0.0, 1.0), (-1.0, 0.0))


def quarter_matrix(k: int, like: torch.Tensor | None = None) -> torch.Tensor:
    """Q^k (2, 2): normalized sensed coordinates before → after ``torch.rot90(·, k)``."""
    m = torch.eye(2, dtype=torch.float64)
    q = torch.tensor(Q, dtype=torch.float64)
    for _ in range(k % 4):
        m = q @ m
    return m if like is None else m.to(like)


def rotation_matrix(deg: float, hw: tuple[int, int]) -> torch.Tensor:
    """(2, 2) float64: normalized coordinates of an (H, W) image before → after turning it counter-clockwise on
    screen by ``deg`` about its centre on a canvas of the same shape (the corners that leave it are cut off;
    :func:`rotate_image`). For a square image and a multiple of 90° it is :func:`quarter_matrix`."""
    h, w = hw
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return torch.tensor([[c, s * h / w], [-s * w / h, c]], dtype=torch.float64)


def rotate_image(img: torch.Tensor, deg: float) -> torch.Tensor:
    """(B, C, H, W) image turned counter-clockwise by ``deg`` about its centre, same shape, bilinear, zero outside."""
    from geoloc.models.loretta.warp import affine_backward_warp

    M = rotation_matrix(deg, img.shape[-2:])
    A = torch.cat([M, torch.zeros(2, 1, dtype=M.dtype)], dim=1).to(img)
    return affine_backward_warp(img, A.expand(img.shape[0], 2, 3), img.shape[-2:])


def turn_image(img: torch.Tensor, k: int) -> torch.Tensor:
    """(…, H, W) image turned by k quarter turns (counter-clockwise on screen)."""
    return torch.rot90(img, k % 4, dims=(-2, -1)) if k % 4 else img


def turn_points(xy: torch.Tensor, k: int) -> torch.Tensor:
    """(…, 2) normalized sensed points → their position in the image turned by k quarter turns."""
    return xy @ quarter_matrix(k, xy).T if k % 4 else xy


def turn_affine(A: torch.Tensor, k: int) -> torch.Tensor:
    """(…, 2, 3) reference → sensed affine → reference → turned-sensed affine."""
    return quarter_matrix(k, A) @ A if k % 4 else A


def cancelling_turns(A: torch.Tensor) -> int:
    """Quarter turns k that bring the rotation of A (2, 3) closest to 0 (residual within ±45°).

    The rotation angle of the linear part L is read from its rotation-like part (L₀₀ + L₁₁, L₁₀ − L₀₁), which is
    insensitive to scale and to shear. Q is a −90° rotation, so k = round(θ / 90°) mod 4.
    """
    L = A[..., :2, :2].double()
    theta = math.degrees(math.atan2(float(L[1, 0] - L[0, 1]), float(L[0, 0] + L[1, 1])))
    return round(theta / 90.0) % 4


def cancel_turns(sample: dict) -> dict:
    """A training sample (``sensed`` (3, H, W), ``warp`` (H, W, 2), ``affine`` (2, 3)) with its sensed image turned
    by :func:`cancelling_turns` and the targets re-expressed in the turned frame (matchability lives on the
    reference grid and is unchanged)."""
    k = cancelling_turns(sample["affine"])
    if k == 0:
        return sample
    return dict(
        sample,
        sensed=turn_image(sample["sensed"], k).contiguous(),
        warp=turn_points(sample["warp"].double(), k).to(sample["warp"].dtype),
        affine=turn_affine(sample["affine"].double(), k).to(sample["affine"].dtype),
    )


def confidence(out: dict) -> torch.Tensor:
    """(B,) how sure the localization branch is: the affine consensus score where the model has one (robust
    affine locator), else the mean over reference tokens of the predicted coarse matchability."""
    if "consensus" in out:
        return out["consensus"]
    return out["match_coarse"].sigmoid().flatten(1).mean(1)
