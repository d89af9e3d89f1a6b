"""VolumetricConfig.compile (field/compiled.py): each training chunk (losses.chunk_loss) under
torch.compile computes the eager step's loss and gradients, to float32 rounding, from the same
pre-drawn random numbers; so does a whole step compiled as one graph (compiled.whole_step_graph),
and its FlatAdam update; where compilation fails, training warns once and goes on eager."""

from __future__ import annotations

import dataclasses
import shutil
import warnings

import pytest
import torch

from semal_plugin.adapters.hash_grid import HashGridField
from semal_plugin.adapters.semantic_nerf import SemanticNeRF
from semal_plugin.field import compiled, trainer
from semal_plugin.scene import load_scene

CPU = torch.device("cpu")

# The three training paths: the CPU preset (depth-guided bands, one network), the paper's
# (stratified near..far, sigma noise, a fine network over importance samples), and the hash grid
# (whose hash-table lookup stays eager inside the compiled chunk).
CASES = {
    "semantic_nerf-tiny": (SemanticNeRF, {}),
    "semantic_nerf-paper-sampling": (
        SemanticNeRF,
        dict(depth_guided=False, n_coarse=6, n_fine=4, sigma_noise_std=1.0, density_activation="relu", rays_per_step=64),
    ),
    "hash_grid-tiny": (HashGridField, dict(rays_per_step=128)),
}


def _one_step(cls, cfg, scene, batch_seed=5):
    """Loss and parameter gradients of one training step of a freshly seeded field."""
    field = cls.create(scene, cfg, CPU, seed=3)
    data = field.prepare_training(scene, scene.labels[scene.train_ids])
    for net in field.networks.values():
        net.train()
    batch = data.sample(cfg, torch.Generator().manual_seed(batch_seed))
    loss = trainer.train_step(field, batch)
    return field, loss, [p.grad.clone() for net in field.networks.values() for p in net.parameters()]


@pytest.mark.skipif(not (shutil.which("g++") or shutil.which("c++")), reason="torch.compile needs a C++ compiler on the CPU (scripts/setup.sh installs g++)")
@pytest.mark.parametrize("case", list(CASES))
def test_compiled_chunk_gives_the_eager_loss_and_gradients(tiny_scene_dir, case):
    cls, changes = CASES[case]
    scene = load_scene("replica", tiny_scene_dir)
    base = dataclasses.replace(cls.preset("tiny"), mixed_precision="off", **changes)
    _, eager_loss, eager_grads = _one_step(cls, dataclasses.replace(base, compile=False), scene)
    field, loss, grads = _one_step(cls, dataclasses.replace(base, compile=True), scene)
    assert compiled.compiles(field)
    assert torch.allclose(loss, eager_loss, rtol=1e-5)
    for a, b in zip(grads, eager_grads):
        assert torch.allclose(a, b, rtol=1e-3, atol=1e-6 * b.abs().max().item())


def test_a_failing_compile_warns_and_trains_eager(tiny_scene_dir, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no C++ compiler here\nsecond line of the compiler's output")

    monkeypatch.setattr(compiled, "_functions", {("chunk_loss", "cpu"): broken})
    monkeypatch.setattr(compiled, "_failed", False)  # restored after the test
    scene = load_scene("replica", tiny_scene_dir)
    cfg = dataclasses.replace(SemanticNeRF.preset("tiny"), mixed_precision="off")
    _, eager_loss, eager_grads = _one_step(SemanticNeRF, cfg, scene)
    with pytest.warns(UserWarning, match=r"^torch.compile failed \(RuntimeError: no C\+\+ compiler here\); training runs eager \("):
        field, loss, grads = _one_step(SemanticNeRF, dataclasses.replace(cfg, compile=True), scene)
    assert not compiled.compiles(field)
    assert torch.equal(loss, eager_loss)
    assert all(torch.equal(a, b) for a, b in zip(grads, eager_grads))
    # Not retried: the next field of this process trains eager without a second warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        _, again, _ = _one_step(SemanticNeRF, dataclasses.replace(cfg, compile=True), scene)
    assert torch.equal(again, eager_loss)


def _one_whole_step(cfg, scene):
    """Loss, flat gradient and flat parameters after one train_steps step of a freshly seeded field
    (the gradient read from Adam's first moment, which its first step sets to (1 - beta1) x it)."""
    field = SemanticNeRF.create(scene, cfg, CPU, seed=3)
    data = field.prepare_training(scene, scene.labels[scene.train_ids])
    stats = field.train_steps(data, 1)
    opt = field.optimizer()
    return field, stats.final_loss, opt.exp_avg / 0.1, opt.flat.detach().clone()


@pytest.mark.skipif(not (shutil.which("g++") or shutil.which("c++")), reason="torch.compile needs a C++ compiler on the CPU (scripts/setup.sh installs g++)")
@pytest.mark.parametrize("split_k", [False, True])
def test_a_whole_compiled_step_gives_the_eager_loss_gradient_and_update(tiny_scene_dir, split_k, two_threads):
    scene = load_scene("replica", tiny_scene_dir)
    base = dataclasses.replace(SemanticNeRF.preset("tiny"), mixed_precision="off")
    _, eager_loss, eager_grad, eager_params = _one_whole_step(base, scene)
    field, loss, grad, params = _one_whole_step(dataclasses.replace(base, compile=True, split_k=split_k), scene)
    assert field.networks["coarse"].gemm_blocks == (2 if split_k else 1)  # split_k: blocked GEMMs, compiled
    assert compiled.whole_steps(field, field.optimizer())
    assert not compiled.whole_steps(field, torch.optim.Adam(field.optimizer().params))  # not a FlatAdam
    # trainer.step_function, the one choice of a step's path, follows it.
    assert trainer.step_function(field, field.optimizer()).__name__ == "one_graph"
    assert trainer.step_function(field, torch.optim.Adam(field.optimizer().params)).__name__ == "chunked"
    assert loss == pytest.approx(eager_loss, rel=1e-5)
    assert torch.allclose(grad, eager_grad, rtol=1e-3, atol=1e-6 * eager_grad.abs().max().item())
    # Adam's first step moves a weight by about +-lr whatever its gradient's size, and a gradient of
    # ~1e-12 may round to either sign: compare the weights whose gradient is not tiny.
    big = eager_grad.abs() > 1e-3 * eager_grad.abs().max()
    assert torch.allclose(params[big], eager_params[big], atol=1e-6)
    # The networks read the updated weights: the flat tensor is their storage.
    first = next(field.networks["coarse"].parameters())
    assert torch.equal(first.detach().reshape(-1), params[: first.numel()])


def test_a_failing_whole_step_compile_warns_and_trains_eager(tiny_scene_dir, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no C++ compiler here")

    monkeypatch.setattr(compiled, "_functions", {("whole_step_graph", "cpu"): broken})
    monkeypatch.setattr(compiled, "_failed", False)
    scene = load_scene("replica", tiny_scene_dir)
    cfg = dataclasses.replace(SemanticNeRF.preset("tiny"), mixed_precision="off")
    _, eager_loss, eager_grad, _ = _one_whole_step(cfg, scene)
    with pytest.warns(UserWarning, match=r"^torch.compile failed \(RuntimeError: no C\+\+ compiler here\); training runs eager"):
        field, loss, grad, _ = _one_whole_step(dataclasses.replace(cfg, compile=True), scene)
    assert not compiled.compiles(field)
    assert loss == pytest.approx(eager_loss, rel=1e-6)
    assert torch.allclose(grad, eager_grad, rtol=1e-5, atol=1e-7 * eager_grad.abs().max().item())
