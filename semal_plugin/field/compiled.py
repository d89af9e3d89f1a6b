"""Training under torch.compile (VolumetricConfig.compile): each chunk's loss and backward compiled,
or a whole step (loss, gradient and FlatAdam's update) as one graph, and the process-wide compile
state. The same loss, gradient and update as the eager step to float32 rounding
(tests/field/test_compiled_step.py); where compiling fails, training warns once and goes on eager
for the rest of the process. Which step runs when: trainer.step_function.

Part of the field core's speed work (field/performance.py lists it all; the figures:
docs/performance.md#what-made-training-faster).
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import torch
from torch import nn

from .flat_adam import FlatAdam, adam_update
from .losses import batch_counts, chunk_loss

if TYPE_CHECKING:
    from .trainer import Batch
    from .volumetric import VolumetricField

# The process-wide compile state.
_functions: dict = {}  # (function name, device type) -> its torch.compile'd version, made on first use
# On the CPU the compiled graph's kernels are called from C++ rather than a Python wrapper: ~0.5
# ms of a ~9 ms fp32 fast-preset step (docs/performance.md#what-made-training-faster), no slower
# to compile.
_OPTIONS = {"cpu": {"cpp_wrapper": True}}
_failed = False  # compiling failed once in this process: every later step runs eager


def compiles(field: "VolumetricField") -> bool:
    """Whether the field's training steps run compiled: its config asks, and compiling has not
    failed in this process (a failure is not retried, round after round)."""
    return bool(field.config.compile) and not _failed


def _compiled(fn, device: torch.device):
    """fn compiled with static shapes for this kind of device (once per process)."""
    key = (fn.__name__, device.type)
    if key not in _functions:
        _functions[key] = torch.compile(fn, dynamic=False, options=_OPTIONS.get(device.type))
    return _functions[key]


def _failed_once(e: Exception) -> None:
    """Warn that compiling failed and train eager from now on (in this process)."""
    global _failed
    first = (str(e).strip().splitlines() or [""])[0]
    warnings.warn(
        f"torch.compile failed ({type(e).__name__}: {first}); training runs eager (on the CPU it needs a "
        "C++ compiler such as g++; --model-config.no-compile skips it)",
        stacklevel=4,
    )
    _failed = True


# ----- per chunk: the compiled-chunk path (and the eager one) ----------------------------------
def chunk_backward(field: "VolumetricField", args: tuple) -> torch.Tensor:
    """losses.chunk_loss(field, *args) and its backward (gradients accumulate in the parameters'
    .grad): compiled where `compiles(field)`, eager where not or where compiling fails. Returns
    the (attached) chunk loss."""
    if compiles(field):
        try:
            loss = _compiled(chunk_loss, field.device)(field, *args)
            loss.backward()  # inside: the compiled backward is built at its first call
            return loss
        except Exception as e:  # noqa: BLE001 - no working compiler here: the same chunk, eager
            _failed_once(e)
    loss = chunk_loss(field, *args)
    loss.backward()
    return loss


# ----- one graph: the whole-step path ----------------------------------------------------------
class FieldLoss(nn.Module):
    """chunk_loss as a module over the field's networks, so that torch.func.functional_call runs it
    with the weights given as views of FlatAdam's flat tensor (whole_step_graph)."""

    def __init__(self, field: "VolumetricField", opt: FlatAdam):
        super().__init__()
        self.field = field
        self.networks = nn.ModuleDict(field.networks)
        name_of = {id(p): name for name, p in self.named_parameters()}
        self.names = [name_of[id(p)] for p in opt.params]
        self.shapes, self.sizes = opt.shapes, opt.sizes

    def forward(self, *args) -> torch.Tensor:
        return chunk_loss(self.field, *args)


def whole_step_graph(module: FieldLoss, flat, adam_state: tuple, flush: bool, origins, dirs, band, draws: dict, rgb, labels, depth):
    """One optimisation step of a whole batch in one chunk, for torch.compile as one graph: the
    loss with the networks' weights read from FlatAdam's flat tensor, its gradient, and Adam's
    update (flat_adam.adam_update) of `flat` and `adam_state` (FlatAdam.state()). Returns the loss."""
    weights = {n: w.view(s) for n, w, s in zip(module.names, flat.split(module.sizes), module.shapes)}
    args = (origins, dirs, band, draws, rgb, labels, depth, batch_counts(labels, depth))
    loss = torch.func.functional_call(module, weights, args)
    (grad,) = torch.autograd.grad(loss, flat)
    adam_update(flat, grad, *adam_state, flush_denormals=flush)
    return loss.detach()


def whole_steps(field: "VolumetricField", opt) -> bool:
    """Whether a step runs as one compiled graph (whole_step_graph) rather than a compiled forward
    and a compiled backward per chunk and an eager optimiser step: the field compiles, its
    optimiser is a FlatAdam, a step's rays fit one chunk, and this torch traces
    torch.autograd.grad. One graph leaves out the autograd engine and the Python between the parts
    (docs/performance.md#what-made-training-faster); the same loss, gradient and update to float32
    rounding."""
    per_chunk = field.train_chunk_samples
    one_chunk = not per_chunk or field.config.rays_per_step * field.samples_per_ray <= per_chunk
    return (
        compiles(field)
        and isinstance(opt, FlatAdam)
        and one_chunk
        and hasattr(torch._dynamo.config, "trace_autograd_ops")
    )


def whole_step(field: "VolumetricField", module: FieldLoss, opt: FlatAdam, batch: "Batch") -> torch.Tensor:
    """One optimisation step of `batch` (whole_step_graph), compiled; eager where compiling fails
    (now or earlier in this process). Returns the (detached) loss."""
    args = (batch.origins, batch.dirs, batch.band, field.train_draws(len(batch.rgb)), batch.rgb, batch.labels, batch.depth)
    state = opt.state()
    if compiles(field):
        try:
            with torch._dynamo.config.patch(trace_autograd_ops=True):
                return _compiled(whole_step_graph, field.device)(module, opt.flat, state, opt.flush_denormals, *args)
        except Exception as e:  # noqa: BLE001 - no working compiler here: the same step, eager
            _failed_once(e)
    return whole_step_graph(module, opt.flat, state, opt.flush_denormals, *args)
