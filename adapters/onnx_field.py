"""Adapter `onnx`: a semantic field exported to ONNX, run by onnxruntime.

The way in for fields from elsewhere: any framework that can write an ONNX graph
`points [N,3], viewdirs [N,3] (unit) -> sigma [N] (activated density), rgb [N,3] in [0,1], logits [N,C]`
can be scored by every strategy, exported and viewed, without a torch port. The sampling
(stratified near..far plus importance samples, or depth-guided bands when the export carries an
occupancy grid) and the compositing are the core's (semal_plugin.field.VolumetricRenderer), so
an exported semal-plugin field renders as it did in torch (tests/adapters/test_onnx_field.py).

Metadata read from the model (`semal_plugin.*` keys, written by `semal-plugin export --onnx`):
`num_classes`, `near`, `far`, `config` (JSON of the sampling options; absent keys take the
VolumetricConfig defaults), optional `grid` (JSON of the occupancy grid) and `bounds`. A separate
coarse network may lie beside the file as `<name>.coarse.onnx`; without it the one network renders
both passes.

It renders; it does not train: it subclasses the renderer alone, `fit` and `create` explain that,
and `run` (which retrains every round) therefore needs a trainable adapter.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from semal_plugin.atomic import atomic_write_bytes
from semal_plugin.errors import InputError
from semal_plugin.field import TrainStats, VolumetricConfig, VolumetricRenderer
from semal_plugin.field.checkpoint import coarse_onnx_path, config_from_dict
from semal_plugin.field.occupancy import OccupancyGrid
from semal_plugin.scene import Scene


def _providers(device: torch.device) -> list[str]:
    import onnxruntime as ort

    have = ort.get_available_providers()
    if device.type == "cuda" and "CUDAExecutionProvider" in have:
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    return ["CPUExecutionProvider"]


class OnnxPointNetwork(nn.Module):
    """An onnxruntime session behind the point-network contract of VolumetricField."""

    def __init__(self, path: Path, device: torch.device):
        super().__init__()
        import onnxruntime as ort

        try:
            self.session = ort.InferenceSession(str(path), providers=_providers(device))
        except Exception as e:  # noqa: BLE001 - onnxruntime raises its own exception types
            raise InputError(f"{path}: onnxruntime cannot load this model ({e})") from None
        names = {i.name for i in self.session.get_inputs()}
        outs = [o.name for o in self.session.get_outputs()]
        if names != {"points", "viewdirs"} or outs[:3] != ["sigma", "rgb", "logits"]:
            raise InputError(f"{path}: expected inputs points, viewdirs and outputs sigma, rgb, logits")

    def forward(self, points: torch.Tensor, viewdirs: torch.Tensor):
        r, s, _ = points.shape
        pts = points.reshape(-1, 3).float().cpu().numpy()
        dirs = viewdirs[:, None, :].expand(r, s, 3).reshape(-1, 3).float().cpu().numpy()
        sigma, rgb, logits = self.session.run(["sigma", "rgb", "logits"], {"points": pts, "viewdirs": dirs})
        dev = points.device
        return (
            torch.from_numpy(sigma).to(dev).reshape(r, s),
            torch.from_numpy(rgb).to(dev).reshape(r, s, 3),
            torch.from_numpy(logits).to(dev).reshape(r, s, -1),
        )


class OnnxField(VolumetricRenderer):
    name = "onnx"
    trainable = False

    @classmethod
    def create(cls, scene: Scene, config, device: torch.device, seed: int):
        raise InputError("the onnx model renders a field trained elsewhere: open it with OnnxField.load(PATH.onnx)")

    def fit(self, scene: Scene, labels: np.ndarray, progress: bool = True) -> TrainStats:
        raise InputError("an ONNX field cannot be trained here: train it where it came from, or use a trainable --model")

    @classmethod
    def load(cls, path: Path, device: torch.device) -> "OnnxField":
        import onnx

        path = Path(path)
        try:
            model = onnx.load(str(path), load_external_data=False)
        except Exception as e:  # noqa: BLE001
            raise InputError(f"{path}: not a readable ONNX model ({e})") from None
        meta = {p.key.removeprefix("semal_plugin."): p.value for p in model.metadata_props if p.key.startswith("semal_plugin.")}
        for key in ("num_classes", "near", "far"):
            if key not in meta:
                raise InputError(f"{path}: metadata 'semal_plugin.{key}' is missing (see adapters/onnx_field.py)")
        try:
            cfg, grid, bounds, scalars = _parse_metadata(meta)
        except (ValueError, TypeError, KeyError) as e:
            raise InputError(f"{path}: malformed semal_plugin metadata ({type(e).__name__}: {e})") from None
        device = torch.device(device)
        sibling = coarse_onnx_path(path)
        # With a coarse sibling, `path` is the fine network; alone, it renders both passes.
        coarse = OnnxPointNetwork(sibling if sibling.exists() else path, device)
        fine = OnnxPointNetwork(path, device) if cfg.n_fine > 0 else None
        field = cls(cfg, *scalars, bounds, grid, device, coarse, fine)
        field._onnx_paths = {"fine": path} | ({"coarse": sibling} if sibling.exists() else {})
        return field

    def save(self, path: Path) -> None:
        """A checkpoint of an ONNX field is the model file itself (and its coarse sibling)."""
        path = Path(path)
        for role, src in self._onnx_paths.items():
            dst = path if role == "fine" else coarse_onnx_path(path)
            if Path(src).resolve() != dst.resolve():
                atomic_write_bytes(dst, Path(src).read_bytes())


def _parse_metadata(meta: dict[str, str]):
    """(config, grid or None, bounds [2,3], (num_classes, near, far)) from the `semal_plugin.*` keys."""
    cfg = config_from_dict(VolumetricConfig, json.loads(meta.get("config", "{}")))
    # The exported sigma is already activated: relu keeps it as it is. No training options apply.
    cfg = dataclasses.replace(cfg, density_activation="relu", sigma_noise_std=0.0, mixed_precision="off")
    grid = OccupancyGrid.from_json(meta["grid"], "cpu") if "grid" in meta else None
    bounds = np.array(json.loads(meta["bounds"]), np.float32).reshape(2, 3) if "bounds" in meta else np.zeros((2, 3), np.float32)
    return cfg, grid, bounds, (int(meta["num_classes"]), float(meta["near"]), float(meta["far"]))
