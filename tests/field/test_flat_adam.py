"""FlatAdam, the default optimiser of the built-in fields: Adam over one flat tensor of which every
parameter is a view gives the update of torch's Adam over the separate tensors (to float32 rounding:
the same formula, its operations grouped differently)."""

from __future__ import annotations

import torch
from torch import nn

from semal_plugin.field.flat_adam import FlatAdam


def _net(seed: int) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(5, 7), nn.ReLU(), nn.Linear(7, 3))


def _train(net: nn.Module, opt, steps: int = 12) -> list[float]:
    g = torch.Generator().manual_seed(1)
    losses = []
    for i in range(steps):
        for group in opt.param_groups:
            group["lr"] = 0.05 * 0.9**i  # a schedule, as the trainer writes it
        opt.zero_grad(set_to_none=True)
        loss = net(torch.randn(16, 5, generator=g)).pow(2).mean()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses


def test_flat_adam_updates_as_torch_adam_over_the_separate_tensors():
    ref, flat = _net(0), _net(0)
    ref_losses = _train(ref, torch.optim.Adam(ref.parameters(), lr=0.05, fused=True))
    opt = FlatAdam(list(flat.parameters()), lr=0.05)
    losses = _train(flat, opt)
    torch.testing.assert_close(losses, ref_losses, rtol=1e-5, atol=0)
    for a, b in zip(flat.parameters(), ref.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    # A wrong bias correction or moment would not pass: plain SGD lands elsewhere.
    sgd = _net(0)
    _train(sgd, torch.optim.SGD(sgd.parameters(), lr=0.05))
    assert not torch.allclose(sgd[0].weight, ref[0].weight, atol=1e-3)
    # The module's parameters are views of the one tensor the optimiser updates.
    assert all(p.data_ptr() >= opt.flat.data_ptr() for p in flat.parameters())
    assert torch.equal(torch.cat([p.detach().reshape(-1) for p in flat.parameters()]), opt.flat.detach())


def test_a_parameter_without_a_gradient_gets_zeros_and_a_handed_over_gradient_is_used():
    net = _net(0)
    opt = FlatAdam(list(net.parameters()), lr=0.1)
    net[0](torch.randn(4, 5)).sum().backward()  # the last layer gets no gradient
    grad = opt.gradient()
    n_first = net[0].weight.numel() + net[0].bias.numel()
    assert torch.equal(grad[:n_first], torch.cat([net[0].weight.grad.reshape(-1), net[0].bias.grad]))
    assert not grad[n_first:].any()
    opt.zero_grad()
    assert opt.flat.grad is None and all(p.grad is None for p in net.parameters())
    handed = torch.zeros_like(opt.flat)
    handed[-1] = 1.0  # only the last bias entry
    opt.flat.grad = handed
    before = opt.flat.detach().clone()
    opt.step()
    changed = (opt.flat.detach() != before).nonzero().flatten().tolist()
    assert changed == [opt.flat.numel() - 1]


def test_mixed_dtypes_cannot_share_one_tensor():
    a = nn.Parameter(torch.zeros(3))
    b = nn.Parameter(torch.zeros(3, dtype=torch.float64))
    assert FlatAdam.supports([a]) and not FlatAdam.supports([a, b]) and not FlatAdam.supports([])


def test_flushing_sets_exactly_the_denormal_moments_to_zero():
    tiny = torch.finfo(torch.float32).tiny
    out = {}
    for flush in (False, True):
        net = _net(0)
        opt = FlatAdam(list(net.parameters()), lr=0.01, flush_denormals=flush)
        grad = torch.zeros_like(opt.flat)
        grad[:3] = torch.tensor([1.0, 1e-3, 0.0])
        for _ in range(3):
            opt.flat.grad = grad.clone()
            opt.step()
        opt.exp_avg[3:6] = torch.tensor([tiny / 4, -tiny / 2, tiny * 2])  # denormal, denormal, normal
        opt.exp_avg_sq[3:6] = torch.tensor([tiny / 8, tiny * 4, 0.0])
        opt.flat.grad = grad.clone()
        opt.step()
        out[flush] = (opt.exp_avg[:6].clone(), opt.exp_avg_sq[:6].clone())
    kept, flushed = out[False], out[True]
    assert kept[0][3] != 0 and kept[0][4] != 0 and kept[1][3] != 0  # they stayed denormal
    assert flushed[0][3:5].tolist() == [0.0, 0.0] and flushed[0][5] == kept[0][5]
    assert flushed[1][3] == 0.0 and flushed[1][4] == kept[1][4]
    assert torch.equal(flushed[0][:3], kept[0][:3]) and torch.equal(flushed[1][:3], kept[1][:3])
