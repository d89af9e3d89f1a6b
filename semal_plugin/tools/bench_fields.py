"""Speed of fields: training and rendering rays/s, samples per ray, peak memory, FLOP rate.

`semal-plugin bench train|render --model M --preset P --json` calls these (speed is measured
here, never by a timed unit test). The scene defaults to the built-in synthetic room at the model
config's working width (FieldConfig.image_width).

The FLOP rate counts the point networks' linear layers (2*in*out per layer and sample, forward;
training = 3x forward, since backward is ~2x forward) and compares it with a large fp32 matmul
timed in the same run, so the efficiency reads against what this machine can do; and with the
network's own layer shapes as plain GEMMs (`layer_gemm_gflops`), the most its MLP could reach.
Where the field computes in bf16, a bf16 matmul is timed too (`bf16_matmul_gflops`).

Every result carries what its figures depend on (tools.machine) and the precision the field
computed in. How to read and take these figures: docs/performance.md#how-to-measure.
"""

from __future__ import annotations

import dataclasses
import resource
import time

import numpy as np
import torch

from ..field import FieldConfig, VolumetricField, get_adapter, resolve_device
from ..field.base import TrainsInSteps
from ..field.renderer import VolumetricRenderer
from ..field.compiled import compiles
from ..geometry.rays import frame_rays
from ..scene import Scene
from .machine import machine_info


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _memory(device: torch.device) -> dict:
    out = {"peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}  # Linux: KiB
    if device.type == "cuda":
        out["cuda_peak_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
    return out


def default_scene(config: FieldConfig) -> Scene:
    """The built-in synthetic room at the config's working width, as `run` would use it."""
    from ..loop.config import RunConfig, working_scene

    return working_scene(RunConfig(model_config=config))


def matmul_gflops(device: torch.device, n: int = 4096, repeats: int = 5, dtype: torch.dtype = torch.float32) -> float:
    """Rate of an n x n @ n x n matmul on this device (the FLOP-efficiency yardstick; fp32 unless
    dtype says otherwise)."""
    g = torch.Generator(device=device).manual_seed(0)
    a = torch.randn(n, n, device=device, generator=g).to(dtype)
    b = torch.randn(n, n, device=device, generator=g).to(dtype)
    a @ b
    _sync(device)
    t = time.perf_counter()
    for _ in range(repeats):
        a @ b
    _sync(device)
    return 2.0 * n**3 * repeats / (time.perf_counter() - t) / 1e9


def layer_gemm_gflops(net: torch.nn.Module, rows: int, device: torch.device, repeats: int = 20) -> float:
    """fp32 rate of the network's own linear layers as plain GEMMs of `rows` samples (forward only):
    what its layer shapes allow on this device, a tighter yardstick than the large square matmul."""
    g = torch.Generator(device=device).manual_seed(0)
    layers = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    xs = [torch.randn(rows, m.in_features, device=device, generator=g) for m in layers]
    ws = [m.weight.detach().float() for m in layers]
    for x, w in zip(xs, ws):
        torch.nn.functional.linear(x, w)
    _sync(device)
    t = time.perf_counter()
    for _ in range(repeats):
        for x, w in zip(xs, ws):
            torch.nn.functional.linear(x, w)
    _sync(device)
    flops = 2.0 * rows * repeats * sum(w.shape[0] * w.shape[1] for w in ws)
    return flops / (time.perf_counter() - t) / 1e9


def _setup(model: str, config: FieldConfig, device: str, scene: Scene | None, threads: int | None):
    if threads:
        torch.set_num_threads(threads)
    dev = resolve_device(device)
    cls = get_adapter(model)
    scene = scene if scene is not None else default_scene(config)
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    return cls, dev, scene


def bench_train(
    model: str,
    config: FieldConfig,
    steps: int = 30,
    device: str = "auto",
    scene: Scene | None = None,
    threads: int | None = None,
    matmul: bool = True,
) -> dict:
    """Training speed over `steps` steps (forward, backward, optimiser step) after a short warm-up,
    with full labels. matmul: also time the yardstick matmul and report "flop_efficiency"
    (on by default, so that an efficiency ratio comes with every rate).

    A field that is not `TrainsInSteps` (docs/extending.md#optional-capabilities) is timed through
    one `fit` of `steps` steps (its config's `steps` replaced where it has them), its setup
    included and without a warm-up: "timed" says which of the two was measured."""
    cls, dev, scene = _setup(model, config, device, scene, threads)
    if not issubclass(cls, TrainsInSteps):
        return _bench_fit(model, cls, config, steps, dev, scene)
    field = cls.create(scene, config, dev, seed=0)
    t = time.perf_counter()
    data = field.prepare_training(scene, scene.labels[scene.train_ids])
    setup_s = time.perf_counter() - t
    field.train_steps(data, max(1, steps // 10))  # warm-up: allocator, caches, compilation
    volumetric = isinstance(field, VolumetricField)  # its networks, chunks and FLOPs are known
    use_matmul = volumetric and matmul
    # The yardstick is timed before and after the steps (and averaged), so that a machine whose
    # speed drifts (shared cores, clocks) is compared with itself.
    before = matmul_gflops(dev) if use_matmul else 0.0
    _sync(dev)
    stats = field.train_steps(data, steps)
    _sync(dev)
    out = {
        "model": model,
        "device": str(dev),
        **machine_info(dev),
        "timed": "train_steps",
        "precision": field.precision if volumetric else "fp32",
        # whether the steps ran torch.compile'd (VolumetricConfig.compile, and it compiled here)
        "compiled": volumetric and compiles(field),
        "image_size": list(scene.image_size),
        "steps": steps,
        "seconds": stats.seconds,
        "setup_seconds": setup_s,
        "rays_per_step": stats.rays_per_s * stats.seconds / max(steps, 1),
        "rays_per_s": stats.rays_per_s,
        "samples_per_ray": stats.samples_per_ray,
        "final_loss": stats.final_loss,
    }
    if volumetric:
        flops = 3.0 * field.forward_flops_per_ray() * stats.rays_per_s  # FLOP/s of training
        out["gflops"] = flops / 1e9
        if use_matmul:
            out["matmul_gflops"] = 0.5 * (before + matmul_gflops(dev))
            out["flop_efficiency"] = out["gflops"] / out["matmul_gflops"]
            rows = field.config.rays_per_step * int(field.samples_per_ray)  # a step's samples,
            rows = min(rows, field.train_chunk_samples or rows)  # in chunks of at most this many
            out["layer_gemm_gflops"] = layer_gemm_gflops(field.networks["coarse"], rows, dev)
            out["layer_gemm_efficiency"] = out["gflops"] / out["layer_gemm_gflops"]
            if out["precision"] == "bf16":  # the rate of the precision the network ran in
                out["bf16_matmul_gflops"] = matmul_gflops(dev, dtype=torch.bfloat16)
                out["bf16_flop_efficiency"] = out["gflops"] / out["bf16_matmul_gflops"]
    out.update(_memory(dev))
    return out


def _bench_fit(model: str, cls: type, config: FieldConfig, steps: int, dev: torch.device, scene: Scene) -> dict:
    """bench_train for a field without TrainsInSteps: one timed `fit`, setup included."""
    if "steps" in {f.name for f in dataclasses.fields(config)}:
        config = dataclasses.replace(config, steps=steps)
    field = cls.create(scene, config, dev, seed=0)
    _sync(dev)
    t = time.perf_counter()
    stats = field.fit(scene, scene.labels[scene.train_ids].astype(np.int64), progress=False)
    _sync(dev)
    seconds = time.perf_counter() - t
    rays = stats.rays_per_s * stats.seconds  # what the field says it trained on
    out = {
        "model": model,
        "device": str(dev),
        **machine_info(dev),
        "timed": "fit",  # not TrainsInSteps: setup and steps together, no warm-up
        "image_size": list(scene.image_size),
        "steps": stats.steps,
        "seconds": seconds,
        "rays_per_step": rays / max(stats.steps, 1),
        "rays_per_s": rays / seconds if seconds > 0 else float("nan"),
        "samples_per_ray": stats.samples_per_ray,
        "final_loss": stats.final_loss,
    }
    out.update(_memory(dev))
    return out


def bench_render(
    model: str,
    config: FieldConfig,
    rays: int = 65536,
    device: str = "auto",
    scene: Scene | None = None,
    threads: int | None = None,
) -> dict:
    """Rendering speed of `rays` rays of the test frames (logits, depth, rgb) by an untrained field;
    sampling cost does not depend on the weights (the occupancy grid comes from sensor depth)."""
    cls, dev, scene = _setup(model, config, device, scene, threads)
    field = cls.create(scene, config, dev, seed=0)
    w, h = scene.image_size
    os_, ds_, n = [], [], 0
    frames = scene.test_ids if len(scene.test_ids) else scene.train_ids
    while n < rays:
        f = frames[len(os_) % len(frames)]
        o, d = frame_rays(scene.intrinsics[f], scene.poses[f], w, h)
        os_.append(o)
        ds_.append(d)
        n += len(o)
    origins = torch.from_numpy(np.concatenate(os_)[:rays]).to(dev)
    dirs = torch.from_numpy(np.concatenate(ds_)[:rays]).to(dev)
    field.render_rays(origins[:1024], dirs[:1024])  # warm-up
    _sync(dev)
    t = time.perf_counter()
    field.render_rays(origins, dirs)
    _sync(dev)
    seconds = time.perf_counter() - t
    out = {
        "model": model,
        "device": str(dev),
        **machine_info(dev),
        "precision": field.precision if isinstance(field, VolumetricRenderer) else "fp32",
        "image_size": list(scene.image_size),
        "rays": rays,
        "seconds": seconds,
        "rays_per_s": rays / seconds,
        # a report, not a capability: the fields that know their samples per ray say so (NaN otherwise)
        "samples_per_ray": float(getattr(field, "samples_per_ray", float("nan"))),
    }
    out.update(_memory(dev))
    return out
