"""What semal-plugin adds to nerfstudio: the `semal-data` dataparser, the conventions it shares with
the `nerfstudio` adapter (adapters/nerfstudio_field.py), and the adapter's model class. Needs the
[nerfstudio] extra; nerfstudio imports this module through the entry point
`nerfstudio.dataparser_configs` (README, "Using semal-plugin with nerfstudio").

`ns-train semantic-nerfw --data PATH semal-data [--kind replica|scannet|nerfstudio|synthetic]`
trains on any scene that `semal-plugin --data KIND --data-path PATH` reads; `semal-data --pool-from
RUN_DIR [--pool-round K]` trains on a run's scene with labels only where the run's pool is labelled.

Conventions: our scenes are OpenCV camera-to-world in the scene's world frame; nerfstudio's cameras
are OpenGL (x right, y up, looking down -z) in a frame where the scene fits its box [-1, 1]^3.
`nerfstudio_frame` gives that frame as nerfstudio's dataparser transform and scale,
p_ns = s (T[:, :3] p + T[:, 3]), recorded in the outputs so that a trained model maps back.

The adapter's model, `SizedSemanticNerfWModel`, is nerfstudio's semantic-nerfw whose proposal
networks follow the `proposal_net_args_list` it inherits from nerfacto's config: semantic-nerfw
itself builds them at HashMLPDensityField's defaults (8 levels of 2^18 entries each, ~8.4M
parameters, whose gradient zeroing and Adam updates took ~75% of a CPU training step of the tiny
preset, measured with torch.profiler). With those defaults as the list it is semantic-nerfw.

Labels: nerfstudio reads label images as class indices and drops the pixels of `mask_classes` from
every loss. Void and (with --pool-from) unlabelled pixels get one extra class, `unlabelled`, listed
in mask_classes; the adapter leaves that class out when it scores such a model.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Type

import cv2
import numpy as np
import torch
from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.dataparsers.base_dataparser import DataParser, DataParserConfig, DataparserOutputs, Semantics
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.field_components.spatial_distortions import SceneContraction
from nerfstudio.fields.density_fields import HashMLPDensityField
from nerfstudio.models.semantic_nerfw import SemanticNerfWModel, SemanticNerfWModelConfig
from nerfstudio.plugins.registry_dataparser import DataParserSpecification
from torch import nn

from .errors import InputError
from .field.renderer import scene_bounds, scene_points
from .scene import Scene, cache_root, load_scene

CV_TO_GL = np.diag([1.0, -1.0, -1.0])  # flips camera y and z: OpenCV <-> OpenGL camera axes
UNLABELLED = "unlabelled"  # the extra class for void and unlabelled pixels (module docstring)


def nerfstudio_frame(scene: Scene) -> tuple[np.ndarray, float]:
    """(T [3, 4], s): the dataparser transform and scale that centre the scene's box (sensor-depth
    points of the training frames, else their view frusta) at the origin with its longest
    half-extent 1."""
    lo, hi = scene_bounds(scene, scene.train_ids, scene_points(scene, scene.train_ids, max_points=200_000))
    centre = (lo.astype(np.float64) + hi) / 2
    half = max(float((hi - lo).max()) / 2, 1e-6)
    return np.hstack([np.eye(3), -centre[:, None]]), 1.0 / half


def nerfstudio_cameras(scene: Scene, frames: np.ndarray, transform: np.ndarray, scale: float) -> Cameras:
    """nerfstudio cameras (OpenGL camera-to-world in the transformed frame) of `frames`; our K has
    pixel centres at +0.5 like nerfstudio's ray generation, so fx, fy, cx, cy carry over."""
    c2w = scene.poses[frames]
    rot = transform[:, :3] @ c2w[:, :3, :3] @ CV_TO_GL
    pos = scale * (c2w[:, :3, 3] @ transform[:, :3].T + transform[:, 3])
    K = scene.intrinsics[frames]
    w, h = scene.image_size
    return Cameras(
        camera_to_worlds=torch.from_numpy(np.concatenate([rot, pos[:, :, None]], 2)).float(),
        fx=torch.from_numpy(K[:, 0, 0:1]).float(),
        fy=torch.from_numpy(K[:, 1, 1:2]).float(),
        cx=torch.from_numpy(K[:, 0, 2:3]).float(),
        cy=torch.from_numpy(K[:, 1, 2:3]).float(),
        width=w,
        height=h,
        camera_type=CameraType.PERSPECTIVE,
    )


@dataclass
class SizedSemanticNerfWModelConfig(SemanticNerfWModelConfig):
    """semantic-nerfw with proposal networks of `proposal_net_args_list` (module docstring)."""

    _target: Type = field(default_factory=lambda: SizedSemanticNerfWModel)


class SizedSemanticNerfWModel(SemanticNerfWModel):
    config: SizedSemanticNerfWModelConfig

    def populate_modules(self):
        super().populate_modules()
        contraction = SceneContraction(order=float("inf"))
        n = self.config.num_proposal_iterations
        args = self.config.proposal_net_args_list
        nets = [HashMLPDensityField(self.scene_box.aabb, spatial_distortion=contraction, **args[min(i, len(args) - 1)])
                for i in range(1 if self.config.use_same_proposal_network else n)]
        self.proposal_networks = nn.ModuleList(nets)
        self.density_fns = [nets[min(i, len(nets) - 1)].density_fn for i in range(n)]


def class_colours(num_classes: int) -> torch.Tensor:
    """[C, 3] floats in [0, 1]: the export's palette, for nerfstudio's semantic colour maps."""
    from .tools.export import class_palette

    return torch.from_numpy(class_palette(num_classes).astype(np.float32) / 255.0)


def pool_scene(run_dir: Path, round_index: int | None) -> Scene:
    """The scene of a run with the training labels of its pool (-1 elsewhere): every region
    labelled by round `round_index` (default: every labelled region). Test frames keep theirs."""
    from .loop.oracle import GroundTruthOracle, PersonOracle
    from .loop.pool import LabelledPool
    from .loop.rundir import open_run

    run = open_run(run_dir)
    rounds = run.pool_round_of
    if round_index is not None:
        if not 0 <= round_index <= max(int(rounds.max()), 0):
            raise InputError(f"{run_dir}: --pool-round {round_index} is not a round of this run (0..{max(int(rounds.max()), 0)})")
        rounds = np.where(rounds <= round_index, rounds, -1)
    scene = run.scene
    if run.config.oracle == "person":
        from .labelling.store import LabelStore

        oracle = PersonOracle(LabelStore(run.run, run.regions).read_all(), run.regions)
    else:
        oracle = GroundTruthOracle(scene.labels[scene.train_ids], run.regions)
    labels = scene.labels.copy()
    labels[scene.train_ids] = oracle.label_maps(LabelledPool(len(rounds), rounds))
    return dataclasses.replace(scene, labels=labels)


@dataclass
class SemalDataParserConfig(DataParserConfig):
    """A scene that semal-plugin reads (see semal_plugin.nerfstudio_plugin)."""

    _target: Type = field(default_factory=lambda: SemalDataParser)
    data: Path = Path()
    """the scene folder (semal-plugin's --data-path)"""
    kind: Literal["replica", "scannet", "nerfstudio", "synthetic"] = "replica"
    """the scene's layout (semal-plugin's --data); synthetic: the built-in room, generated into --data first"""
    pool_from: Optional[Path] = None
    """a semal-plugin run directory: its scene at its working width, labelled only where its pool is"""
    pool_round: Optional[int] = None
    """with --pool-from: the pool as it was after this round's selection was labelled (default: all of it)"""


class SemalDataParser(DataParser):
    config: SemalDataParserConfig

    def _scene(self) -> Scene:
        if self.config.pool_from is not None:
            return pool_scene(self.config.pool_from, self.config.pool_round)
        return load_scene(self.config.kind, self.config.data)

    def _generate_dataparser_outputs(self, split: str = "train", **kwargs) -> DataparserOutputs:
        scene = self._scene()
        frames = scene.train_ids if split == "train" else scene.test_ids
        transform, scale = nerfstudio_frame(scene)
        folder = write_frames(scene, frames, split)
        names = [scene.frame_names[f] for f in frames]
        classes = [*scene.class_names, UNLABELLED]
        semantics = Semantics(
            filenames=[folder / f"{n}.label.png" for n in names],
            classes=classes,
            colors=class_colours(len(classes)),
            mask_classes=[UNLABELLED],
        )
        return DataparserOutputs(
            image_filenames=[folder / f"{n}.png" for n in names],
            cameras=nerfstudio_cameras(scene, frames, transform, scale),
            scene_box=SceneBox(aabb=torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])),
            metadata={"semantics": semantics},
            dataparser_transform=torch.from_numpy(transform).float(),
            dataparser_scale=float(scale),
        )


def write_frames(scene: Scene, frames: np.ndarray, split: str) -> Path:
    """The frames as nerfstudio reads them: `<name>.png` (RGB) and `<name>.label.png` (class index,
    C = unlabelled; 16-bit past 255 classes), in a cache folder named after the scene's content."""
    digest = hashlib.sha256()
    for a in (scene.images[frames], scene.labels[frames], scene.poses[frames]):
        digest.update(np.ascontiguousarray(a).tobytes())
    folder = cache_root() / "semal-data" / f"{scene.name}-{split}-{digest.hexdigest()[:16]}"
    folder.mkdir(parents=True, exist_ok=True)
    dtype = np.uint8 if scene.num_classes < 255 else np.uint16
    for f in frames:
        name = scene.frame_names[f]
        cv2.imwrite(str(folder / f"{name}.png"), cv2.cvtColor(scene.images[f], cv2.COLOR_RGB2BGR))
        lab = np.where(scene.labels[f] >= 0, scene.labels[f], scene.num_classes).astype(dtype)
        cv2.imwrite(str(folder / f"{name}.label.png"), lab)
    return folder


semal_data = DataParserSpecification(
    config=SemalDataParserConfig(),
    description="a scene semal-plugin reads (Replica layout, ScanNet, transforms.json, the built-in room), optionally a run's labelled pool",
)
