"""`FlatAdam`: the default optimiser of a `VolumetricField`, Adam over one flat tensor that holds
every parameter of its networks. Part of the field core's speed work (field/performance.py lists
it all): the update of torch's Adam to float32 rounding."""

from __future__ import annotations

import torch
from torch import nn

from .performance import flush_denormals as _flush


def adam_update(flat, grad, exp_avg, exp_avg_sq, step, lr, betas=(0.9, 0.999), eps=1e-8, flush_denormals=False):
    """One Adam step in place (torch.optim.Adam's formula: Kingma & Ba's, with its bias corrections),
    as tensor operations that torch.compile fuses into one kernel. `step` and `lr` are float64
    tensors of one element, so that a compiled graph takes new values without recompiling (of
    shape [1], not 0-d: torch 2.13's compiled CPU graph lost the in-place step += 1 of a 0-d one).
    flush_denormals: the first moment of a weight whose gradient stays 0 decays by beta1 a step into
    float32's denormal range, where the x86 kernel that reads it runs ~10x slower
    (VolumetricConfig.flush_denormal_grads); such moments, below 1.2e-38, are set to 0."""
    beta1, beta2 = betas
    with torch.no_grad():
        step.add_(1)
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        if flush_denormals:
            exp_avg.copy_(_flush(exp_avg))
            exp_avg_sq.copy_(_flush(exp_avg_sq))
        # the bias corrections in float64, then float32 like the tensors (as torch's Adam does)
        step_size = (lr / (1 - beta1**step)).to(flat.dtype)
        denom = (exp_avg_sq.sqrt() / (1 - beta2**step).sqrt().to(flat.dtype)).add_(eps)
        flat.sub_(step_size * exp_avg / denom)


class FlatAdam:
    """Adam (Semantic-NeRF's: betas 0.9 / 0.999, eps 1e-8, torch's defaults) over one flat tensor,
    `flat`, of which each parameter becomes a view. Adam is elementwise, so this is the update of
    Adam over the separate tensors (to float32 rounding), in a few operations over one tensor where
    the small fast-preset networks paid ~0.5 ms a step for torch's loop over 20
    (docs/performance.md#what-made-training-faster); a compiled training step takes it into its
    graph as one fused kernel (compiled.whole_step_graph). Eager training leaves its gradients in each parameter's .grad, and
    `step` gathers them.

    The optimiser interface the trainer uses: `param_groups` (the lr schedule writes "lr"),
    `zero_grad()`, `step()`."""

    def __init__(self, params: list[nn.Parameter], lr: float, flush_denormals: bool = False):
        self.params = list(params)
        self.shapes = [p.shape for p in self.params]
        self.sizes = [p.numel() for p in self.params]
        with torch.no_grad():
            self.flat = torch.cat([p.detach().reshape(-1) for p in self.params]).requires_grad_()
            for p, view in zip(self.params, self.flat.detach().split(self.sizes)):
                p.data = view.view(p.shape)
        self.exp_avg = torch.zeros_like(self.flat, requires_grad=False)
        self.exp_avg_sq = torch.zeros_like(self.exp_avg)
        # float64, as torch.optim.Adam computes its bias corrections: 1 - 0.999 in float32 is off by 1e-5;
        # see adam_update for the shape
        self.step_count = torch.zeros(1, dtype=torch.float64, device=self.flat.device)
        self.lr = torch.tensor([float(lr)], dtype=torch.float64, device=self.flat.device)
        self.flush_denormals = flush_denormals
        self.param_groups = [{"lr": float(lr)}]

    @staticmethod
    def supports(params: list[nn.Parameter]) -> bool:
        """Whether the parameters can share one tensor: all float32 on one device."""
        return len(params) > 0 and {(p.dtype, p.device) for p in params} == {(torch.float32, params[0].device)}

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.flat.grad = None
        for p in self.params:
            p.grad = None

    def gradient(self) -> torch.Tensor:
        """The flat gradient: the parameters' .grad gathered (zeros for a parameter without one)."""
        if self.flat.grad is None:
            self.flat.grad = torch.cat(
                [torch.zeros(p.numel(), device=p.device) if p.grad is None else p.grad.reshape(-1) for p in self.params]
            )
        return self.flat.grad

    def state(self) -> tuple[torch.Tensor, ...]:
        """(exp_avg, exp_avg_sq, step, lr): what adam_update changes or reads besides the weights and
        the gradient, lr set from param_groups."""
        self.lr.fill_(self.param_groups[0]["lr"])
        return self.exp_avg, self.exp_avg_sq, self.step_count, self.lr

    def state_dict(self) -> dict:
        """The moments and the step count, for a checkpoint (the weights travel with the networks)."""
        return {"exp_avg": self.exp_avg.detach().cpu().clone(), "exp_avg_sq": self.exp_avg_sq.detach().cpu().clone(),
                "step_count": self.step_count.detach().cpu().clone()}

    def load_state_dict(self, state: dict) -> None:
        for name in ("exp_avg", "exp_avg_sq", "step_count"):
            getattr(self, name).copy_(state[name])

    def step(self) -> None:
        adam_update(self.flat.detach(), self.gradient(), *self.state(), flush_denormals=self.flush_denormals)
