"""Parity between a field rendered in PyTorch and the same field exported to ONNX and run by
onnxruntime, and the `onnx` adapter's file handling (its refusal to create or fit is part of
tests/adapters/test_contract.py)."""

import dataclasses

import numpy as np
import pytest
import torch

from semal_plugin.scene import load_scene
from semal_plugin.errors import InputError
from semal_plugin.field import get_adapter
from semal_plugin.geometry.rays import frame_rays, to_tensors


@pytest.mark.parametrize(
    "model, options",
    [("semantic_nerf", {}), ("hash_grid", {}), ("semantic_nerf", {"depth_guided": False, "n_coarse": 8, "n_fine": 8})],
    ids=["semantic_nerf", "hash_grid", "semantic_nerf-coarse-fine"],
)
def test_onnx_render_matches_torch(tiny_scene_dir, tmp_path, model, options):
    scene = load_scene("replica", tiny_scene_dir)
    cls = get_adapter(model)
    # fp32 on both sides: bf16 autocast (mixed_precision="auto") would differ by its rounding, not by the export
    cfg = dataclasses.replace(cls.preset("tiny"), steps=20, mixed_precision="off", **options)
    field = cls.create(scene, cfg, torch.device("cpu"), 0)
    field.fit(scene, scene.labels[scene.train_ids].astype(np.int64), progress=False)
    path = tmp_path / "field.onnx"
    field.export_onnx(path)
    # A field with a fine network exports its coarse one beside it; the importance samples need it.
    assert (tmp_path / "field.coarse.onnx").exists() == (field.fine is not None)

    onnx_field = get_adapter("onnx").load(path, torch.device("cpu"))
    w, h = scene.image_size
    f = int(scene.test_ids[0])
    o, d = to_tensors(*frame_rays(scene.intrinsics[f], scene.poses[f], w, h), torch.device("cpu"))
    a, b = field.render_rays(o, d), onnx_field.render_rays(o, d)
    assert torch.allclose(a.depth, b.depth, atol=1e-3)
    assert torch.allclose(a.logits, b.logits, atol=1e-3)
    assert torch.allclose(a.rgb, b.rgb, atol=1e-4)
    assert onnx_field.num_classes == scene.num_classes


def test_onnx_field_rejects_an_unreadable_file(tmp_path):
    bad = tmp_path / "broken.onnx"
    bad.write_bytes(b"\x00garbage")
    with pytest.raises(InputError, match="broken.onnx"):
        get_adapter("onnx").load(bad, torch.device("cpu"))


def test_onnx_field_saves_and_rejects_malformed_metadata(tiny_scene_dir, tmp_path):
    import onnx

    scene = load_scene("replica", tiny_scene_dir)
    cls = get_adapter("semantic_nerf")
    field = cls.create(scene, dataclasses.replace(cls.preset("tiny"), steps=2), torch.device("cpu"), 0)
    field.export_onnx(tmp_path / "field.onnx")
    onnx_cls = get_adapter("onnx")
    loaded = onnx_cls.load(tmp_path / "field.onnx", torch.device("cpu"))
    loaded.save(tmp_path / "copy.onnx")  # a checkpoint of an ONNX field is the model file
    assert (tmp_path / "copy.onnx").read_bytes() == (tmp_path / "field.onnx").read_bytes()
    # A corrupted grid entry is named in one sentence, not a traceback.
    model = onnx.load(str(tmp_path / "field.onnx"))
    for p in model.metadata_props:
        if p.key == "semal_plugin.grid":
            p.value = "{not json"
    onnx.save(model, str(tmp_path / "bad.onnx"))
    with pytest.raises(InputError, match="bad.onnx: malformed semal_plugin metadata"):
        onnx_cls.load(tmp_path / "bad.onnx", torch.device("cpu"))
