"""A round's `nerfstudio` field written as an ns-train output folder (`export selection --run RUN
--nerfstudio`; docs/nerfstudio.md#a-rounds-field-in-ns-viewer-ns-render-and-ns-eval), which
ns-viewer, ns-render and ns-eval open:

    <export>/nerfstudio/<run name>/<method>/round<k>/config.yml
    <export>/nerfstudio/<run name>/<method>/round<k>/nerfstudio_models/step-<S>.ckpt

config.yml is the ns-train method of the run's preset (.method; `semal-nerf` for a preset without
one) with the field's own model config and, as its data, `semal-data --pool-from RUN --pool-round k`:
the scene at the run's working size with the pool that round k trained on, in the frame the field
was made in. The checkpoint holds the field's weights under nerfstudio's pipeline names (`_model.`)
at step S (the field's steps - 1, the last iteration, as ns-train numbers it); no optimiser state.
semal-data's extra class `unlabelled` gets a logit that never wins (weights 0, bias -30), so the
semantic head has the C + 1 outputs that nerfstudio builds for its data.
Only `nerfstudio` fields have this shape: the built-in fields (semantic_nerf, hash_grid) are not
nerfstudio models (their depth-guided sampler needs the scene's sensor depth), and are refused.
Importing this module needs only the core; nerfstudio is imported by `write_output`.
"""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import numpy as np
import torch

from ...atomic import atomic_write, atomic_write_bytes
from ...errors import InputError
from ...loop.rundir import RunDir


def check_exportable(run_dir: Path) -> None:
    """The run's fields are nerfstudio models (checked before the export writes anything)."""
    config = RunDir(run_dir).read_config()
    if config.model != "nerfstudio":
        raise InputError(f"{run_dir}: --nerfstudio writes nerfstudio fields as ns-train outputs, and this run's "
                         f"'{config.model}' field is no nerfstudio model (train one with --model nerfstudio)")


def write_output(run_dir: Path, k: int, out_dir: Path, device: str = "cpu") -> Path:
    """Round k's field of the run as an ns-train output under out_dir (module docstring); returns its config.yml."""
    import yaml

    from ...loop.rundir import open_run
    from .dataparser import SemalDataParserConfig
    from .frame import UNLABELLED, nerfstudio_frame
    from .method import METHODS, trainer_config
    from .model import SizedSemanticNerfWModelConfig

    check_exportable(run_dir)
    run = open_run(run_dir, device=device)
    field = run.field(k)
    transform, scale = nerfstudio_frame(run.scene)
    if not (np.allclose(field.transform.cpu().numpy(), transform, atol=1e-5) and abs(field.scale - scale) <= 1e-5 * scale):
        raise InputError(f"{run.run.checkpoint(k)}: the field lies in another frame than semal-data gives the run's scene "
                         f"(scale {field.scale:.6g}, not {scale:.6g}), so ns-render would draw it from the wrong cameras")
    model = field.model.config
    if not isinstance(model, SizedSemanticNerfWModelConfig):  # an ns-train semantic-nerfw field: the same model, no LPIPS (.model)
        from nerfstudio.fields.density_fields import HashMLPDensityField
        import inspect

        defaults = {n: p.default for n, p in inspect.signature(HashMLPDensityField.__init__).parameters.items()
                    if n in ("num_levels", "max_res", "log2_hashmap_size", "hidden_dim")}
        values = {f.name: getattr(model, f.name) for f in dataclasses.fields(model) if f.init and f.name != "_target"}
        model = SizedSemanticNerfWModelConfig(**(values | {"proposal_net_args_list": [defaults] * model.num_proposal_iterations}))
    preset = run.config.preset if run.config.preset in METHODS else "paper"
    trainer = trainer_config(preset)
    trainer.pipeline.model = model
    trainer.pipeline.datamanager.dataparser = SemalDataParserConfig(pool_from=run.run.path.resolve(), pool_round=k)
    trainer.output_dir = Path(out_dir).resolve()
    trainer.experiment_name = run.run.path.resolve().name
    trainer.timestamp = f"round{k}"
    trainer.max_num_iterations = field.step
    base = trainer.get_base_dir()
    step = max(field.step - 1, 0)
    weights = {n: v.cpu() for n, v in field.model.state_dict().items()}
    if field.classes[-1:] != [UNLABELLED]:  # semal-data adds `unlabelled`: a logit that never wins (-30)
        head = "field.field_head_semantics.net"
        weights[f"{head}.weight"] = torch.cat([weights[f"{head}.weight"], torch.zeros_like(weights[f"{head}.weight"][:1])])
        weights[f"{head}.bias"] = torch.cat([weights[f"{head}.bias"], torch.full_like(weights[f"{head}.bias"][:1], -30.0)])
    state = {"step": step, "pipeline": {f"_model.{n}": v for n, v in weights.items()}, "optimizers": {}, "schedulers": {}, "scalers": {}}
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(base / trainer.relative_model_dir / f"step-{step:09d}.ckpt", buf.getvalue())
    config = base / "config.yml"
    atomic_write(config, lambda p: Path(p).write_text(yaml.dump(trainer)))
    return config
