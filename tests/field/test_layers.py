"""performance.linear (split_k): F.linear's output and gradients, computed in CPU training as one GEMM per block
of rows (split-K weight gradient), and plain F.linear wherever that does not apply."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from semal_plugin.field.performance import linear


def _case(m: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(m, 24, generator=g, dtype=torch.float64)
    w = torch.randn(10, 24, generator=g, dtype=torch.float64)
    b = torch.randn(10, generator=g, dtype=torch.float64)
    up = torch.randn(m, 10, generator=g, dtype=torch.float64)  # the gradient from above
    return x, w, b, up


def _value_and_grads(fn, x, w, b, up):
    x, w = x.clone().requires_grad_(), w.clone().requires_grad_()
    b = b.clone().requires_grad_() if b is not None else None
    y = fn(x, w, b)
    y.backward(up)
    return y.detach(), x.grad, w.grad, b.grad if b is not None else None


@pytest.mark.parametrize("with_bias", [True, False])
def test_blocked_linear_has_f_linears_value_and_gradients(with_bias):
    x, w, b, up = _case(96)
    b = b if with_bias else None
    got = _value_and_grads(lambda x, w, b: linear(x, w, b, blocks=4), x, w, b, up)
    want = _value_and_grads(F.linear, x, w, b, up)
    for a, e in zip(got, want):
        if e is not None:
            torch.testing.assert_close(a, e, rtol=1e-12, atol=1e-12)


def test_a_column_slice_of_a_wider_tensor_goes_through():
    """As a head's split of the stacked GEMM's output does: rows at a stride wider than the slice."""
    x, w, b, _ = _case(96)
    wide = torch.cat([torch.zeros(96, 3, dtype=x.dtype), x, torch.zeros(96, 5, dtype=x.dtype)], 1)
    torch.testing.assert_close(linear(wide[:, 3:27], w, b, blocks=2), F.linear(x, w, b), rtol=1e-12, atol=1e-12)


def _gemm(y: torch.Tensor) -> str:
    """The autograd node of the GEMM that made y (under linear's final view, if any)."""
    node = y.grad_fn
    while "View" in type(node).__name__:
        node = node.next_functions[0][0]
    return type(node).__name__


def test_the_split_is_taken_only_where_it_applies():
    x, w, b, _ = _case(96)
    w.requires_grad_()
    assert _gemm(linear(x, w, b, blocks=2)) == "BaddbmmBackward0"  # CPU training: one GEMM a block
    assert _gemm(linear(x[:95], w, b, blocks=2)) == "AddmmBackward0"  # 95 rows: not a multiple of 2
    assert _gemm(linear(x, w, b)) == "AddmmBackward0"  # one block
    with torch.no_grad():  # rendering
        assert linear(x, w, b, blocks=2).grad_fn is None
        torch.testing.assert_close(linear(x, w, b, blocks=2), F.linear(x, w, b), rtol=0, atol=0)
