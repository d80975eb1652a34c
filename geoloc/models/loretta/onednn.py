"""Float32 matrix products on the CPU through oneDNN.

torch sends a CPU float32 ``linear`` or ``@`` to its BLAS (MKL in the PyPI wheels), whose kernels on CPUs other
than Intel's take a generic path: on an AMD Zen 5 core it runs the localization's products at about half the
speed of oneDNN's inner product, which torch also ships (for its convolutions) and which picks its kernels by
instruction set. At inference (no autograd graph needed, no autocast) :func:`linear` and :func:`matmul_nt` run
oneDNN's; otherwise, and where the build lacks oneDNN, torch's own. Either gives a float32 product: the two differ
by rounding only.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn


@functools.cache
def _onednn_linear():
    """torch's oneDNN inner product (the operator its compiler emits for CPU linears), or None where this build
    does not have one that runs."""
    if not torch.backends.mkldnn.is_available():
        return None
    try:
        op = torch.ops.mkldnn._linear_pointwise
        op(torch.ones(2, 3), torch.ones(4, 3), None, "none", [], "")
    except (AttributeError, RuntimeError):
        return None
    return op


def _onednn_applies(x: torch.Tensor, *operands: torch.Tensor | None) -> bool:
    """oneDNN takes the product of ``x`` and ``operands``: float32 CPU tensors, a non-empty inner dimension, no
    autocast, and no gradient to record."""
    tensors = [x, *(t for t in operands if t is not None)]
    return (
        all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)
        and x.shape[-1] > 0
        and not torch.is_autocast_enabled("cpu")
        and not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors))
        and _onednn_linear() is not None
    )


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``F.linear``: x (..., K), weight (N, K), bias (N,) or None → (..., N) = x·weightᵀ + bias."""
    if _onednn_applies(x, weight, bias):
        return _onednn_linear()(x, weight, bias, "none", [], "")
    return F.linear(x, weight, bias)


def matmul_nt(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a (B, M, K), b (B, N, K) → a·bᵀ (B, M, N), one batch item at a time through oneDNN where it applies."""
    if a.shape[0] != b.shape[0] or not _onednn_applies(a, b):
        return a @ b.transpose(-1, -2)
    op = _onednn_linear()
    if a.shape[0] == 1:
        return op(a[0], b[0], None, "none", [], "")[None]
    return torch.stack([op(x, y, None, "none", [], "") for x, y in zip(a, b)])


class Linear(nn.Linear):
    """``nn.Linear`` (the same parameters and state dict) whose inference runs :func:`linear`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)
