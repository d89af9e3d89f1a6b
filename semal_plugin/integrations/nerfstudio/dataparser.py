"""The `semal-data` dataparser: every scene semal-plugin reads, in `ns-train`
(docs/nerfstudio.md#our-scenes-in-ns-train). nerfstudio imports this module through the entry point
`nerfstudio.dataparser_configs`; importing it imports nerfstudio (the [nerfstudio] extra).

`ns-train semantic-nerfw --data PATH semal-data [--kind replica|scannet|nerfstudio|synthetic]`
trains on any scene that `semal-plugin --data KIND --data-path PATH` reads; `semal-data --pool-from
RUN_DIR [--pool-round K]` (or `--data RUN_DIR`) trains on a run's scene with labels only where the
run's pool is labelled. `--downscale-factor F` divides the image size (ns-render sets it), and
`--scene-seed`, `--scene-frames` choose the built-in room of --kind synthetic.
Cameras, the scene's frame in nerfstudio's box and the `unlabelled` class are the adapter's
conventions (.frame).
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Type

import cv2
import numpy as np
import torch
from nerfstudio.data.dataparsers.base_dataparser import DataParser, DataParserConfig, DataparserOutputs, Semantics
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.plugins.registry_dataparser import DataParserSpecification

from ...errors import InputError
from ...scene import DataKind, Scene, cache_root, load_scene
from .frame import UNLABELLED, class_colours, nerfstudio_cameras, nerfstudio_frame


def pool_scene(run_dir: Path, round_index: int | None) -> Scene:
    """The scene of a run with the training labels of its pool (-1 elsewhere): every region
    labelled by round `round_index` (default: every labelled region). Test frames keep theirs."""
    from ...loop.oracle import GroundTruthOracle, PersonOracle
    from ...loop.pool import LabelledPool
    from ...loop.rundir import open_run

    run = open_run(run_dir)
    rounds = run.pool_round_of
    if round_index is not None:
        if not 0 <= round_index <= max(int(rounds.max()), 0):
            raise InputError(f"{run_dir}: --pool-round {round_index} is not a round of this run (0..{max(int(rounds.max()), 0)})")
        rounds = np.where(rounds <= round_index, rounds, -1)
    scene = run.scene
    if run.config.oracle == "person":
        from ...labelling.store import LabelStore

        oracle = PersonOracle(LabelStore(run.run, run.regions).read_all(), run.regions)
    else:
        oracle = GroundTruthOracle(scene.labels[scene.train_ids], run.regions)
    labels = scene.labels.copy()
    labels[scene.train_ids] = oracle.label_maps(LabelledPool(len(rounds), rounds))
    return dataclasses.replace(scene, labels=labels)


def is_run_dir(path: Path | None) -> bool:
    """A semal-plugin run directory (its config.json and regions.npz), which semal-data reads as --pool-from."""
    return path is not None and path != Path() and (Path(path) / "config.json").is_file() and (Path(path) / "regions.npz").is_file()


@dataclass
class SemalDataParserConfig(DataParserConfig):
    """A scene that semal-plugin reads (module docstring)."""

    _target: Type = field(default_factory=lambda: SemalDataParser)
    data: Path = Path()
    """the scene folder (semal-plugin's --data-path); a run directory is read as --pool-from (and names the experiment)"""
    kind: DataKind = "replica"
    """the scene's layout (semal-plugin's --data); synthetic: the built-in room, generated into --data first"""
    pool_from: Optional[Path] = None
    """a semal-plugin run directory: its scene at its working width, labelled only where its pool is"""
    pool_round: Optional[int] = None
    """with --pool-from: the pool as it was after this round's selection was labelled (default: all of it)"""
    downscale_factor: Optional[float] = None
    """divide the images' width and height by this (ns-render --downscale-factor sets it; default: the scene's size)"""
    scene_seed: int = 0
    """with --kind synthetic: which built-in room (semal-plugin's --scene-seed)"""
    scene_frames: Optional[int] = None
    """with --kind synthetic: frames on the room's camera loop, every 5th a training frame (semal-plugin's --scene-frames; default 150)"""


class SemalDataParser(DataParser):
    config: SemalDataParserConfig

    def _scene(self) -> Scene:
        c = self.config
        if c.pool_from is not None:
            scene = pool_scene(c.pool_from, c.pool_round)
        elif is_run_dir(c.data):  # `--data RUN`: ns-train names the experiment after the run
            scene = pool_scene(c.data, c.pool_round)
        elif c.kind == "synthetic":
            options = {} if c.scene_frames is None else {"num_frames": c.scene_frames}
            scene = load_scene("synthetic", None if c.data == Path() else c.data, seed=c.scene_seed, **options)
        else:
            scene = load_scene(c.kind, c.data)
        if c.downscale_factor is not None and c.downscale_factor != 1:
            if not c.downscale_factor > 0:
                raise InputError(f"semal-data: --downscale-factor must be positive, got {c.downscale_factor}")
            w, h = scene.image_size
            scene = scene.resized(max(1, round(w / c.downscale_factor)), max(1, round(h / c.downscale_factor)))
        return scene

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
