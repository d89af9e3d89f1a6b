"""nerfstudio's side of the `nerfstudio` adapter (semal_plugin.integrations.nerfstudio.field):
building its semantic model without LPIPS, and reading ns-train outputs (config.yml and
checkpoints) as nerfstudio's eval_setup does, with every problem one InputError. nerfstudio is
imported inside the functions, so that importing this module needs only the core.

LPIPS: every model built here has it left out (.lpips, `without_lpips`, re-exported here): its
weights would be downloaded, and it is an image metric of nerfstudio's evaluation, which the adapter
never runs.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ...errors import InputError
from ...scene import Scene
from .frame import UNLABELLED, class_colours
from .lpips import without_lpips  # noqa: F401 - re-exported: tests and tools build models with it


def require_nerfstudio() -> None:
    """nerfstudio imported (its modules that the adapter uses loaded once, without the torch
    deprecation warnings they print while importing, which would come before our one sentence), or
    an InputError saying how to install it."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            import nerfstudio.engine.trainer  # noqa: F401
            import nerfstudio.models.semantic_nerfw  # noqa: F401
    except ImportError:
        raise InputError(
            "model 'nerfstudio' needs nerfstudio, which is not installed: bash scripts/setup.sh --with-nerfstudio "
            "(or pip install 'semal-plugin[nerfstudio]')"
        ) from None


def checkpoint_globals() -> list:
    """What torch.load(weights_only=True) must be allowed beyond tensors to read nerfstudio's
    checkpoints: a learning-rate scheduler's state holds numpy float64 scalars, nothing else does."""
    from numpy.dtypes import Float64DType

    core = np._core if hasattr(np, "_core") else np.core  # numpy 2 renamed the package
    return [core.multiarray.scalar, np.dtype, Float64DType]


def ns_model_config(cfg):
    """nerfstudio's model config for our NerfstudioConfig `cfg`."""
    from .model import SizedSemanticNerfWModelConfig

    proposal = dict(num_levels=cfg.proposal_num_levels, log2_hashmap_size=cfg.proposal_log2_hashmap_size,
                    hidden_dim=cfg.proposal_hidden_dim)
    return SizedSemanticNerfWModelConfig(
        proposal_net_args_list=[proposal | {"max_res": r} for r in cfg.proposal_max_res],
        num_proposal_iterations=len(cfg.num_proposal_samples_per_ray),
        semantic_loss_weight=cfg.semantic_loss_weight,
        num_levels=cfg.num_levels,
        max_res=cfg.max_res,
        log2_hashmap_size=cfg.log2_hashmap_size,
        num_proposal_samples_per_ray=tuple(cfg.num_proposal_samples_per_ray),
        num_nerf_samples_per_ray=cfg.num_nerf_samples_per_ray,
        eval_num_rays_per_chunk=cfg.render_chunk_rays,
    )


def model_sizes(model_config) -> dict:
    """The NerfstudioConfig sizes of a semantic-nerfw model config (the inverse of `ns_model_config`):
    our model class builds its proposal networks from `proposal_net_args_list`, semantic-nerfw
    itself at HashMLPDensityField's defaults (.model)."""
    import inspect

    from nerfstudio.fields.density_fields import HashMLPDensityField

    from .model import SizedSemanticNerfWModelConfig

    n = len(model_config.num_proposal_samples_per_ray)
    if isinstance(model_config, SizedSemanticNerfWModelConfig):
        args = [model_config.proposal_net_args_list[min(i, len(model_config.proposal_net_args_list) - 1)] for i in range(n)]
    else:
        default = {k: p.default for k, p in inspect.signature(HashMLPDensityField.__init__).parameters.items()}
        args = [default] * n
    return dict(
        num_levels=model_config.num_levels, max_res=model_config.max_res, log2_hashmap_size=model_config.log2_hashmap_size,
        proposal_num_levels=args[0]["num_levels"], proposal_max_res=tuple(a["max_res"] for a in args),
        proposal_log2_hashmap_size=args[0]["log2_hashmap_size"], proposal_hidden_dim=args[0]["hidden_dim"],
        num_proposal_samples_per_ray=tuple(model_config.num_proposal_samples_per_ray),
        num_nerf_samples_per_ray=model_config.num_nerf_samples_per_ray, semantic_loss_weight=model_config.semantic_loss_weight,
    )


def build_model(model_config, classes: list[str], num_train_data: int, seed: int):
    """A SemanticNerfWModel (or the model `model_config` names) on the CPU, weights from `seed`."""
    from nerfstudio.data.dataparsers.base_dataparser import Semantics
    from nerfstudio.data.scene_box import SceneBox

    semantics = Semantics(filenames=[], classes=list(classes), colors=class_colours(len(classes)))
    box = SceneBox(aabb=torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]))
    with without_lpips(), torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return model_config.setup(scene_box=box, num_train_data=num_train_data, metadata={"semantics": semantics})


class ConfigLoader:
    """nerfstudio writes configs as YAML with Python tags; the model config in our checkpoints comes
    back through a loader that constructs only nerfstudio's, semal_plugin's, pathlib's and
    torch.optim's names (a checkpoint is data, read with weights_only)."""

    ALLOWED = ("nerfstudio.", "semal_plugin.", "pathlib.", "torch.optim.")

    @classmethod
    def load(cls, text: str):
        import yaml

        class Loader(yaml.UnsafeLoader):
            def find_python_name(self, name, mark):
                if not name.startswith(cls.ALLOWED):
                    raise yaml.constructor.ConstructorError(None, None, f"{name} is not a nerfstudio config name", mark)
                return super().find_python_name(name, mark)

            def find_python_module(self, name, mark):
                if not name.startswith(cls.ALLOWED):
                    raise yaml.constructor.ConstructorError(None, None, f"{name} is not a nerfstudio module", mark)
                return super().find_python_module(name, mark)

        return yaml.load(text, Loader=Loader)


def read_trainer_config(path: Path):
    """The TrainerConfig of an ns-train output, checked to be a semantic model with a checkpoint."""
    from nerfstudio.engine.trainer import TrainerConfig
    from nerfstudio.models.semantic_nerfw import SemanticNerfWModelConfig

    if not path.is_file():
        raise InputError(f"{path}: file not found (--model-config.nerfstudio-config names an ns-train output's config.yml)")
    import yaml

    try:
        # As nerfstudio's eval_setup reads it: the output's dataparser may come from any plugin.
        config = yaml.load(path.read_text(), Loader=yaml.Loader)
    except Exception as e:  # noqa: BLE001 - yaml's and the tags' own errors
        raise InputError(f"{path}: not a nerfstudio output's config.yml ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    if not isinstance(config, TrainerConfig):
        raise InputError(f"{path}: not a nerfstudio output's config.yml (it holds no TrainerConfig)")
    model = config.pipeline.model
    if not isinstance(model, SemanticNerfWModelConfig):
        raise InputError(f"{path}: model '{config.method_name}' ({type(model).__name__}) has no semantic head: train one with ns-train semantic-nerfw")
    if not checkpoints(path, config):
        raise InputError(f"{path}: no checkpoint in {path.parent / config.relative_model_dir} (step-*.ckpt)")
    return config


def check_trained_on_run(path: Path, run_dir: Path, round_index: int) -> None:
    """The ns-train output `path` was trained on the labelled pool of round `round_index` of the run
    in `run_dir` (`semal-data --pool-from RUN`, or `--data RUN`, with no --pool-round or one of
    round_index or later: the pool as it is now), else one InputError naming its config.yml."""
    from .dataparser import SemalDataParserConfig, is_run_dir

    trainer = read_trainer_config(path)
    manager = trainer.pipeline.datamanager
    parser = manager.dataparser
    how = f"train it with `ns-train semal-nerf-tiny semal-data --pool-from {run_dir}` (or another semal-nerf size)"
    if not isinstance(parser, SemalDataParserConfig):
        raise InputError(f"{path}: trained on {type(parser).__name__} data, not on the labelled pool of {run_dir}: {how}")
    source = parser.pool_from
    if source is None:
        source = next((Path(d) for d in (manager.data, parser.data) if d is not None and is_run_dir(Path(d))), None)
    if source is None:
        data = manager.data if manager.data is not None else parser.data
        raise InputError(f"{path}: trained on the scene in {data} (all of its labels), not on the labelled pool of {run_dir}: {how}")
    if not Path(source).is_dir() or not Path(source).samefile(run_dir):
        raise InputError(f"{path}: trained on the labelled pool of {source}, not of {run_dir}: {how}")
    if parser.pool_round is not None and parser.pool_round < round_index:
        raise InputError(f"{path}: trained on the pool of round {parser.pool_round} of {run_dir}, but it would choose "
                         f"after round {round_index}, whose pool holds more labels: {how} (no --pool-round)")


def checkpoints(path: Path, config) -> list[Path]:
    """An output's checkpoints, oldest first; they lie beside its config.yml wherever it was moved."""
    return sorted((path.parent / config.relative_model_dir).glob("step-*.ckpt"))


@dataclass
class LoadedOutput:
    """An ns-train output's semantic model and what a field of our scene needs to use it."""

    model: object
    classes: list[str]  # the model's classes; the first `keep` are the scene's
    keep: int
    transform: np.ndarray  # [3, 4] its dataparser transform
    scale: float
    step: int


def load_output(path: Path, scene: Scene) -> LoadedOutput:
    """The semantic model of an ns-train output, as nerfstudio's eval_setup loads it (its dataparser
    on its data builds the model; the latest checkpoint fills it), checked against `scene`."""
    import pickle

    from nerfstudio.configs.method_configs import all_methods

    trainer = read_trainer_config(path)
    if trainer.method_name in all_methods:
        trainer.pipeline.datamanager._target = all_methods[trainer.method_name].pipeline.datamanager._target
    try:
        with without_lpips():
            pipeline = trainer.pipeline.setup(device="cpu", test_mode="inference")
    except InputError as e:
        raise InputError(f"{path}: its data cannot be read ({e})") from None
    except (OSError, AssertionError, ValueError) as e:
        raise InputError(f"{path}: its data cannot be read ({type(e).__name__}: {e})") from None
    ckpt = checkpoints(path, trainer)[-1]
    try:
        with torch.serialization.safe_globals(checkpoint_globals()):
            loaded = torch.load(ckpt, map_location="cpu", weights_only=True)
        pipe_state = loaded["pipeline"]
        step = int(loaded["step"])
    except (OSError, RuntimeError, EOFError, KeyError, TypeError, pickle.UnpicklingError) as e:
        raise InputError(f"{ckpt}: not a readable nerfstudio checkpoint ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    model = pipeline.model
    state = {k.removeprefix("_model.").removeprefix("module."): v for k, v in pipe_state.items() if k.startswith("_model.")}
    model.update_to_step(step)
    try:
        result = model.load_state_dict(state, strict=False)
    except RuntimeError as e:
        raise InputError(f"{ckpt}: does not match the model of {path.name} ({str(e).splitlines()[-1].strip()})") from None
    if result.missing_keys:
        raise InputError(f"{ckpt}: does not match the model of {path.name} (it lacks {len(result.missing_keys)} of its tensors, e.g. {result.missing_keys[0]})")
    classes = list(model.semantics.classes)
    keep = scene_columns(classes, scene, path)
    outputs = pipeline.datamanager.train_dataparser_outputs
    check_same_scene(path, outputs, scene)
    return LoadedOutput(model, classes, keep, outputs.dataparser_transform.double().numpy(), float(outputs.dataparser_scale), step)


POSE_TOLERANCE = 1e-3
"""largest difference of a camera's position (in nerfstudio's box, [-1, 1]^3) or rotation entry that is still the same camera"""
IMAGE_TOLERANCE = 12.0
"""largest mean absolute difference (0..255) of a frame's colours, at the scene's size, that is still the same frame"""


def check_same_scene(path: Path, outputs, scene: Scene) -> None:
    """The output was trained on `scene` (a field of another scene renders it as noise: issue 29,
    item 5): every training camera of its dataparser is a camera of the scene, mapped with its
    dataparser transform and scale (frames and poses); up to three of those frames show the
    scene's images; the scene's centre lies in its scene box. Otherwise one InputError naming
    the config.yml. Its frames may be a subset or another split of the scene's (nerfstudio's own
    dataparser splits 90/10), and at another size (the loop works at the preset's width)."""
    import cv2

    from .frame import nerfstudio_cameras

    T, s = outputs.dataparser_transform.double().numpy(), float(outputs.dataparser_scale)
    theirs = outputs.cameras.camera_to_worlds.double().numpy()  # [N, 3, 4], OpenGL, in its frame
    frames = np.arange(len(scene.poses))
    ours = nerfstudio_cameras(scene, frames, T, s).camera_to_worlds.double().numpy()
    another = f"{path}: a field of another scene, not of the scene it is asked to score ({scene.name})"
    gap = np.abs(theirs[:, None] - ours[None]).reshape(len(theirs), len(ours), -1).max(-1)  # [N, F]
    match = gap.argmin(1)
    worst = int(gap.min(1).argmax()) if len(theirs) else 0
    if len(theirs) and gap[worst, match[worst]] > POSE_TOLERANCE:
        raise InputError(f"{another}: camera {worst} of its {len(theirs)} training frames is none of the scene's "
                         f"{len(ours)} cameras (nearest differs by {gap[worst, match[worst]]:.3g} in nerfstudio's box)")
    w, h = scene.image_size
    for i in np.linspace(0, len(theirs) - 1, min(3, len(theirs))).round().astype(int):
        name = Path(outputs.image_filenames[i])
        image = cv2.imread(str(name), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(f"{path}: cannot read {name}, a training image of its data")
        image = cv2.resize(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), (w, h), interpolation=cv2.INTER_AREA)
        diff = float(np.abs(image.astype(np.float64) - scene.images[match[i]]).mean())
        if diff > IMAGE_TOLERANCE:
            raise InputError(f"{another}: its training image {name.name} is not the scene's frame {scene.frame_names[match[i]]} "
                             f"at the same pose (mean colour difference {diff:.1f} of 255)")
    lo, hi = scene.bounds(scene.train_ids, scene.points(scene.train_ids, max_points=20_000))
    centre = s * (T[:, :3] @ ((lo.astype(np.float64) + hi) / 2) + T[:, 3])
    box = outputs.scene_box.aabb.double().numpy()
    if not ((centre >= box[0] - POSE_TOLERANCE) & (centre <= box[1] + POSE_TOLERANCE)).all():
        raise InputError(f"{another}: the scene's centre maps to {np.round(centre, 3).tolist()}, outside its scene box "
                         f"{np.round(box, 3).tolist()}")


def scene_columns(classes: list[str], scene: Scene, path: Path) -> int:
    """How many of the model's logits are the scene's classes: all, or all but semal-data's trailing
    `unlabelled`; other classes are one InputError."""
    keep = len(classes) - 1 if classes[-1:] == [UNLABELLED] and classes[:-1] == scene.class_names else len(classes)
    if classes[:keep] != scene.class_names:
        raise InputError(
            f"{path}: the model's {len(classes)} classes ({', '.join(classes[:3])}, ...) are not the scene's "
            f"{scene.num_classes} ({', '.join(scene.class_names[:3])}, ...)"
        )
    return keep
