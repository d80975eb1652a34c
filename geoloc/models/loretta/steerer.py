"""Quarter-turn steerers: the descriptors of a turned image, predicted from the unturned image's descriptors.

A frozen CNN backbone such as XFeat is not rotation invariant: turning the image by a quarter turn changes its
descriptors, not just their places. The change is close to linear (a *steerer*, in the sense of Bökman et al.,
"Steerers", CVPR 2024): the descriptor map of the image turned by k quarter turns is, nearly, the map itself
turned by k on its grid with every descriptor multiplied by one C×C matrix M_k. On LEVIR-GM training images the
mean cosine between XFeat's real and predicted 1/16 descriptors of a turned image is about 0.93 (0.95 for a half
turn), against 0.66 (0.50) for the unturned descriptors merely moved to their turned places.

LoRetta's quarter-turn search ranks the turns of a sensed image by their descriptors' mutual nearest neighbours
with the reference's; with a steerer it ranks them from one backbone pass instead of four, and runs the backbone
again only on the turns it localizes. :func:`fit_steerer` fits M_k by ridge least squares on descriptor maps of
images and their turns (``geoloc fit-steerer``: geoloc.training.steerer).
"""

from __future__ import annotations

import os

import torch
import torch.nn.functional as F
from torch import nn

from geoloc.errors import AlignerUnavailableError, InputError

RIDGE = 1e-3  # ridge weight, relative to the mean diagonal of the normal equations


class QuarterTurnSteerer(nn.Module):
    """``forward(f, k)``: unit descriptors (B, C, h, w) of an image → the predicted unit descriptors (B, C, w, h)
    or (B, C, h, w) of that image turned by k quarter turns (counter-clockwise on screen, as ``torch.rot90``);
    ``matrices`` (3, C, C): M_1, M_2, M_3 acting on row vectors."""

    def __init__(self, channels: int):
        super().__init__()
        self.register_buffer("matrices", torch.eye(channels).repeat(3, 1, 1))

    @property
    def channels(self) -> int:
        return self.matrices.shape[-1]

    def forward(self, f: torch.Tensor, k: int) -> torch.Tensor:
        k %= 4
        if k == 0:
            return f
        g = torch.rot90(f, k, dims=(-2, -1))
        b, c, h, w = g.shape
        steered = (g.flatten(2).transpose(1, 2) @ self.matrices[k - 1].to(g)).transpose(1, 2)
        return F.normalize(steered.reshape(b, c, h, w), dim=1)


def fit_steerer(backbone: nn.Module, images, ridge: float = RIDGE) -> QuarterTurnSteerer:
    """The steerer of ``backbone`` (a module: images (1, 3, H, W) in [0, 1], H and W multiples of 32 → unit
    descriptors (1, C, H/16, W/16)) fitted on ``images`` (an iterable of such tensors): per turn k, the ridge
    least-squares M_k from the turned descriptors of each image to the descriptors of the turned image."""
    gram, cross = None, None
    with torch.inference_mode():
        for img in images:
            f0 = backbone(img).double()
            c = f0.shape[1]
            if gram is None:
                gram = torch.zeros(3, c, c, dtype=torch.float64)
                cross = torch.zeros(3, c, c, dtype=torch.float64)
            for k in (1, 2, 3):
                x = torch.rot90(f0, k, dims=(-2, -1))[0].flatten(1).T
                y = backbone(torch.rot90(img, k, dims=(-2, -1))).double()[0].flatten(1).T
                gram[k - 1] += x.T @ x
                cross[k - 1] += x.T @ y
    if gram is None:
        raise ValueError("fit_steerer needs at least one image")
    steerer = QuarterTurnSteerer(gram.shape[-1])
    eye = torch.eye(gram.shape[-1], dtype=torch.float64)
    for i in range(3):
        lam = ridge * torch.diagonal(gram[i]).mean()
        steerer.matrices[i] = torch.linalg.solve(gram[i] + lam * eye, cross[i]).float()
    return steerer


def steering_cosines(backbone: nn.Module, steerer: QuarterTurnSteerer, images) -> dict:
    """Per quarter turn (1, 2, 3): the mean cosine between the descriptors of each turned image and (``moved``)
    the image's own descriptors turned on the grid, or (``steered``) the steerer's prediction."""
    sums = {k: [0.0, 0.0, 0] for k in (1, 2, 3)}
    with torch.inference_mode():
        for img in images:
            f0 = backbone(img)
            for k in (1, 2, 3):
                y = backbone(torch.rot90(img, k, dims=(-2, -1)))
                s = sums[k]
                s[0] += float((torch.rot90(f0, k, dims=(-2, -1)) * y).sum(1).mean())
                s[1] += float((steerer(f0, k) * y).sum(1).mean())
                s[2] += 1
    return {k: {"moved": round(a / n, 4), "steered": round(b / n, 4)} for k, (a, b, n) in sums.items() if n}


def load_steerer(path: str | os.PathLike) -> QuarterTurnSteerer:
    """A steerer saved by :func:`geoloc.training.steerer.save_steerer`: AlignerUnavailableError when the file is
    missing, InputError when it is not a steerer."""
    if not os.path.isfile(path):
        raise AlignerUnavailableError(
            f"steerer not found at {path}",
            path=path,
            hint="fit one with `geoloc fit-steerer` or set steer_turns = false",
        )
    try:
        matrices = torch.load(path, map_location="cpu", weights_only=True)["matrices"]
    except Exception as exc:  # torch raises many kinds for a file that is not its own
        raise InputError(f"not a steerer file ({type(exc).__name__}: {str(exc)[:200]})", path=path) from exc
    if (
        not torch.is_tensor(matrices)
        or matrices.ndim != 3
        or matrices.shape[0] != 3
        or matrices.shape[1] != matrices.shape[2]
    ):
        raise InputError("steerer matrices are not (3, C, C)", path=path)
    steerer = QuarterTurnSteerer(matrices.shape[-1])
    steerer.matrices.copy_(matrices)
    return steerer
