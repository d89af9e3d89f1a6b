"""Files of a `VolumetricField`: its checkpoint and its ONNX export.

A checkpoint is one torch.save file: format tag, adapter name, config, num_classes, near/far,
bounds, the packed occupancy grid, the networks' state_dicts, the step and the seed, and the
optimiser's state and the random generator's, so that a loaded field trains on exactly. Scene-dependent
state (grid, bounds) is built in `create` from the scene's training frames and travels with it.

An ONNX export maps points [N,3], viewdirs [N,3] (unit) -> sigma [N] (activated, no noise),
rgb [N,3], logits [N,C] with a dynamic N, one graph per network; `semal_plugin.*` metadata carries
the config, near/far, bounds and grid so the `onnx` adapter rebuilds the sampling exactly.
"""

from __future__ import annotations

import functools
import io
import json
import warnings
from dataclasses import asdict, fields
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import nn

from ..atomic import atomic_write_bytes
from ..errors import InputError
from .renderer import activate_density

if TYPE_CHECKING:
    from .renderer import VolumetricRenderer
    from .volumetric import VolumetricField

CHECKPOINT_FORMAT = "semal_plugin.volumetric/1"  # the format tag of every checkpoint so far: old ones load


def save_checkpoint(field: "VolumetricField", path: Path) -> None:
    state = {
        "format": CHECKPOINT_FORMAT,
        "adapter": field.name,
        "config": asdict(field.config),
        "num_classes": field.num_classes,
        "near": field.near,
        "far": field.far,
        "bounds": field.bounds,
        "grid": field.grid.state() if field.grid is not None else None,
        "networks": {k: v.state_dict() for k, v in field.networks.items()},
        "step": field.step,
        "seed": field.seed,
        # what a warm resume needs to train on exactly as an uninterrupted run (absent in older files)
        "optimizer": field.optimizer_state(),
        "generator": field._gen.get_state(),
        "generator_device": field.device.type,
    }
    buf = io.BytesIO()  # in memory: the bytes do not depend on the file's name
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def read_checkpoint(path: Path, adapter: str) -> dict:
    """The state dict of a checkpoint written by `save_checkpoint` for `adapter`."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError) as e:
        raise InputError(f"{path}: not a readable field checkpoint ({e})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT or state.get("adapter") != adapter:
        raise InputError(f"{path}: not a '{adapter}' checkpoint")
    return state


def config_from_dict(config_class: type, values: dict):
    """A config from stored values; keys this version does not know are dropped, missing ones take
    what the class says their absence meant (its STORED_DEFAULTS: the behaviour of the version that
    wrote them), else the class defaults; sequences come back as the tuples the frozen dataclasses hold."""
    known = {f.name for f in fields(config_class)}
    values = getattr(config_class, "STORED_DEFAULTS", {}) | dict(values)
    return config_class(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in known})


def coarse_onnx_path(path: Path) -> Path:
    """Where export_onnx puts the coarse network of a field that also has a fine one."""
    path = Path(path)
    return path.with_name(path.stem + ".coarse.onnx")


def export_onnx(field: "VolumetricRenderer", path: Path) -> None:
    """The network that renders (fine if present) to `path`, with a fine network the coarse one
    beside it as `<stem>.coarse.onnx` (see the module docstring)."""
    path = Path(path)
    meta = {
        "adapter": field.name,
        "config": json.dumps(asdict(field.config)),
        "num_classes": str(field.num_classes),
        "near": repr(field.near),
        "far": repr(field.far),
        "bounds": json.dumps(field.bounds.tolist()),
    }
    if field.grid is not None:
        meta["grid"] = field.grid.to_json()
    targets = {"fine": path, "coarse": coarse_onnx_path(path)} if field.fine is not None else {"coarse": path}
    for role, dst in targets.items():
        _export_network(field.networks[role], field.config.density_activation, field.device, dst, meta | {"network": role})


def _export_network(net: nn.Module, activation: str, device: torch.device, path: Path, meta: dict[str, str]) -> None:
    import onnx

    _register_bitwise_xor()
    wrapper = _PointExport(net, activation).eval()
    pts = torch.zeros(16, 3, device=device)
    dirs = torch.nn.functional.normalize(torch.ones(16, 3, device=device), dim=-1)
    buf = io.BytesIO()
    # The TorchScript exporter on purpose: the dynamo one needs onnxscript and re-traces the
    # hash encoding's custom autograd gather; its deprecation notice is not the user's concern.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            wrapper,
            (pts, dirs),
            buf,
            input_names=["points", "viewdirs"],
            output_names=["sigma", "rgb", "logits"],
            dynamic_axes={k: {0: "N"} for k in ("points", "viewdirs", "sigma", "rgb", "logits")},
            opset_version=18,  # BitwiseAnd/BitwiseXor (the hash encoding) need opset 18
            dynamo=False,
        )
    model = onnx.load_from_string(buf.getvalue())
    for k, v in meta.items():
        model.metadata_props.add(key=f"semal_plugin.{k}", value=v)
    atomic_write_bytes(path, model.SerializeToString())


@functools.cache
def _register_bitwise_xor() -> None:
    """The TorchScript exporter maps integer `&` to ONNX BitwiseAnd at opset 18 but has no mapping
    for `^`; the hash encoding's spatial hash needs it."""
    from torch.onnx import register_custom_op_symbolic

    def xor(g, a, b):
        return g.op("BitwiseXor", a, b)

    for op in ("aten::__xor_", "aten::bitwise_xor"):
        register_custom_op_symbolic(op, xor, 18)


class _PointExport(nn.Module):
    """Per-point view of a ray-structured point network, for ONNX export."""

    def __init__(self, net: nn.Module, activation: str):
        super().__init__()
        self.net, self.activation = net, activation

    def forward(self, points: torch.Tensor, viewdirs: torch.Tensor):
        raw, rgb, logits = self.net(points[:, None, :], viewdirs)
        return activate_density(raw[:, 0], self.activation), rgb[:, 0], logits[:, 0]
