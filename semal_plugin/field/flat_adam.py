"""`FlatAdam`: the default optimiser of a `VolumetricField`, Adam over one flat tensor that holds
every parameter of its networks."""

from __future__ import annotations

import torch
from torch import nn


class FlatAdam:
    """torch.optim.Adam (Semantic-NeRF's: betas 0.9 / 0.999, eps 1e-8, torch's defaults) over one
    flat tensor, `flat`, of which each parameter becomes a view. Adam is elementwise, so this is the
    update of Adam over the separate tensors (to float32 rounding); but one fused kernel does it, where the
    small fast-preset networks paid ~0.5 ms a step for one per tensor (README, "Measured on a
    2-core CPU"), and a compiled training step can hand over its gradient as one tensor
    (trainer.whole_step_loss). Eager training leaves its gradients in each parameter's .grad, and
    `step` gathers them.

    The optimiser interface the trainer uses: `param_groups` (the lr schedule writes "lr"),
    `zero_grad()`, `step()`."""

    def __init__(self, params: list[nn.Parameter], lr: float):
        self.params = list(params)
        self.shapes = [p.shape for p in self.params]
        self.sizes = [p.numel() for p in self.params]
        with torch.no_grad():
            self.flat = torch.cat([p.detach().reshape(-1) for p in self.params]).requires_grad_()
            for p, view in zip(self.params, self.flat.detach().split(self.sizes)):
                p.data = view.view(p.shape)
        try:  # the fused kernel where this torch has it for the device
            self.adam = torch.optim.Adam([self.flat], lr=lr, fused=True)
        except (RuntimeError, TypeError, ValueError):
            self.adam = torch.optim.Adam([self.flat], lr=lr)
        self.param_groups = self.adam.param_groups

    @staticmethod
    def supports(params: list[nn.Parameter]) -> bool:
        """Whether the parameters can share one tensor: all of one dtype on one device."""
        return len(params) > 0 and len({(p.dtype, p.device) for p in params}) == 1

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.flat.grad = None
        for p in self.params:
            p.grad = None

    def gradient(self) -> torch.Tensor:
        """The flat gradient: the one a compiled step handed over, else the parameters' .grad
        gathered (zeros for a parameter without one)."""
        if self.flat.grad is None:
            self.flat.grad = torch.cat(
                [torch.zeros(p.numel(), device=p.device) if p.grad is None else p.grad.reshape(-1) for p in self.params]
            )
        return self.flat.grad

    def step(self) -> None:
        self.gradient()
        self.adam.step()
