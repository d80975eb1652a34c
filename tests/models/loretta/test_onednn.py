"""The CPU products through oneDNN: the values of torch's own products, on the paths the model takes, and torch's own
wherever oneDNN does not apply."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from geoloc.models.loretta import onednn
from geoloc.models.loretta.heads import MatchEmbedding, grid_max
from geoloc.models.loretta.positional import fourier_features
from geoloc.models.loretta.warp import pixel_centers

needs_onednn = pytest.mark.skipif(onednn._onednn_linear() is None, reason="this torch build has no oneDNN linear")


def _calls(monkeypatch) -> list:
    """Record the oneDNN calls that :func:`onednn.linear` makes."""
    calls, op = [], onednn._onednn_linear()

    def counted(*args):
        calls.append(args[0].shape)
        return op(*args)

    monkeypatch.setattr(onednn, "_onednn_linear", lambda: counted)
    return calls


@needs_onednn
@pytest.mark.parametrize(
    "x_shape, w_shape, transposed",
    [((1024, 160), (1025, 160), False), ((2, 300, 64), (96, 64), False), ((64, 300), (64, 96), True)],
)
def test_linear_gives_torchs_values_and_runs_on_onednn(monkeypatch, x_shape, w_shape, transposed):
    g = torch.Generator().manual_seed(0)
    x, w = torch.randn(x_shape, generator=g), torch.randn(w_shape, generator=g)
    if transposed:  # strided operands, as the mutual rate and the match embedding pass them
        x, w = x.T, w.T
    b = torch.randn(w.shape[0], generator=g)
    calls = _calls(monkeypatch)
    with torch.no_grad():
        out = onednn.linear(x, w, b)
    assert calls, "the inference product did not run on oneDNN"
    expected = F.linear(x, w, b)
    assert out.shape == expected.shape
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-4)


@needs_onednn
def test_matmul_nt_gives_the_batched_product():
    g = torch.Generator().manual_seed(1)
    for batch in (1, 3):
        a, b = torch.randn(batch, 200, 48, generator=g), torch.randn(batch, 70, 48, generator=g)
        with torch.no_grad():
            torch.testing.assert_close(onednn.matmul_nt(a, b), a @ b.transpose(1, 2), rtol=1e-5, atol=1e-4)


def test_linear_leaves_training_autocast_and_other_dtypes_to_torch(monkeypatch):
    calls = _calls(monkeypatch) if onednn._onednn_linear() is not None else []
    lin = onednn.Linear(8, 4)
    x = torch.randn(5, 8)
    y = lin(x)  # an autograd graph is recorded: torch's own linear, which gradients flow through
    y.sum().backward()
    assert lin.weight.grad is not None and lin.weight.grad.abs().sum() > 0
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        assert lin(x).dtype == torch.bfloat16  # autocast still casts the product
    with torch.no_grad():
        assert lin.double()(x.double()).dtype == torch.float64
        assert onednn.linear(torch.randn(3, 0), torch.randn(2, 0)).eq(0).all()  # empty inner dimension
    assert calls == []


def test_linear_falls_back_where_the_build_has_no_onednn(monkeypatch):
    monkeypatch.setattr(onednn, "_onednn_linear", lambda: None)
    x, w = torch.randn(6, 5), torch.randn(3, 5)
    with torch.no_grad():
        torch.testing.assert_close(onednn.linear(x, w), F.linear(x, w))
        torch.testing.assert_close(onednn.matmul_nt(x[None], w[None]), (x @ w.T)[None])


def test_linear_module_keeps_nn_linears_state_dict():
    plain, fast = torch.nn.Linear(7, 3), onednn.Linear(7, 3)
    fast.load_state_dict(plain.state_dict())
    x = torch.randn(4, 7)
    with torch.no_grad():
        torch.testing.assert_close(fast(x), plain(x), rtol=1e-5, atol=1e-5)


def test_grid_max_is_torch_max_on_the_grid_with_first_index_ties():
    g = torch.Generator().manual_seed(2)
    x = torch.randn(2, 50, 30 * 40 + 1, generator=g)[..., :-1]  # a strided view, as the correlation's is
    x[0, 3, 100] = x[0, 3, 700] = 99.0  # a tie across grid rows
    x[1, 7] = 0.5  # a flat row: every column ties
    x[1, 9, 41] = x[1, 9, 45] = 99.0  # a tie within one grid row
    values, indices = grid_max(x, (30, 40))
    expected = x.max(dim=-1)
    assert torch.equal(values, expected.values) and torch.equal(indices, expected.indices)
    assert indices[0, 3] == 100 and indices[1, 7] == 0 and indices[1, 9] == 41


def _embedding_and_probabilities(seed: int, batch: int) -> tuple[MatchEmbedding, torch.Tensor]:
    """A 16-wide match embedding and P (batch, 20, 4·5 + 1) over a 4 × 5 sensed grid."""
    torch.manual_seed(seed)
    return MatchEmbedding(16, 4), torch.softmax(torch.randn(batch, 20, 4 * 5 + 1), dim=-1)


def test_match_embedding_is_the_sum_over_sensed_tokens_plus_the_no_match_term():
    emb, P = _embedding_and_probabilities(3, 2)
    with torch.no_grad():
        out = emb(P, (4, 5))
        centres = pixel_centers(4, 5, torch.device("cpu"), torch.float32).reshape(-1, 2)
        pi = emb.pos(fourier_features(centres, emb.pos_frequencies))
        expected = P[..., :-1] @ pi + P[..., -1:] * emb.no_match
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-6)


def test_match_embedding_keeps_its_embeddings_only_while_the_grid_and_parameters_stay():
    emb, P = _embedding_and_probabilities(4, 1)
    with torch.no_grad():
        first = emb(P, (4, 5))
        assert emb.embeddings((4, 5), P.device, P.dtype) is emb.embeddings((4, 5), P.device, P.dtype)
        assert emb.embeddings((5, 4), P.device, P.dtype).shape == (16, 21)
        emb.no_match.add_(1.0)  # an optimizer step in place: the kept embeddings are stale
        moved = emb(P, (4, 5))
    torch.testing.assert_close(moved - first, P[..., -1:].expand(-1, -1, 16), rtol=1e-5, atol=1e-6)
    out = emb(P, (4, 5))  # with autograd: computed afresh, and the gradient reaches the parameters
    out.sum().backward()
    assert emb.pos.weight.grad is not None and emb.no_match.grad is not None
