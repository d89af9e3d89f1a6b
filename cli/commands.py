"""The commands' options: tyro builds every `semal-plugin` command from these dataclasses (each
field's docstring is its --help line); cli/main.py parses and runs them."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tyro

from semal_plugin.experiments.compare import SweepConfig
from semal_plugin.experiments.suite import DEFAULT_SCENES, SuiteConfig
from semal_plugin.loop.config import DataKind, Granularity, Oracle, RunConfig
from semal_plugin.testing.cli import CheckAdapter, CheckStrategy


@dataclass
class Run(RunConfig):
    """Run the active-learning loop (paper Alg. 1) and write a run directory."""

    resume: Path | None = None
    """continue the run in this directory (its stored config is used)"""


@dataclass
class Compare(SweepConfig):
    """Run strategies x seeds (x granularities) and write the paper's figures and tables."""

    strategy: tyro.conf.Suppress[str] = "maxmin"
    """set per run by the sweep (--strategies)"""
    seed: tyro.conf.Suppress[int] = 0
    """set per run by the sweep (--seeds)"""
    granularity: tyro.conf.Suppress[Granularity] = "superpixel"
    """set per run by the sweep (--granularities)"""
    oracle: tyro.conf.Suppress[Oracle] = "ground_truth"
    """a sweep is labelled by the ground truth (a person labels one run: `run --oracle person`)"""
    allow_partial: tyro.conf.Suppress[bool] = False
    """only for --oracle person, which a sweep does not use"""


@dataclass
class Suite(SuiteConfig):
    """Run compare's sweep on every scene of a suite and write one report, held-out scenes apart
    from the development ones (docs/results.md#the-scene-suite)."""

    scenes: list[str] = field(default_factory=lambda: list(DEFAULT_SCENES))
    """the suite's scenes, each a compare sweep in OUT/<scene>/: room:N (built-in room of scene seed N), void:N or void (the void room), replica:PATH, scannet:PATH, nerfstudio:PATH; NAME=SPEC names the folder (else room0, void0, the path's folder name); a resumed suite keeps its stored scenes and may add some"""
    development: list[str] = field(default_factory=list)
    """the scenes (names or specs) on which settings were chosen: reported as development (in-sample), every other scene as held out; stored when the suite starts, a resumed suite refuses another list; none given: every scene is held out"""
    scene_frames: int | None = None
    """frames on the camera loop of the built-in rooms (room:N, void:N; default 150 = 30 training frames); scenes read from disk keep their own"""
    strategy: tyro.conf.Suppress[str] = "maxmin"
    """set per run by the sweep (--strategies)"""
    seed: tyro.conf.Suppress[int] = 0
    """set per run by the sweep (--seeds)"""
    granularity: tyro.conf.Suppress[Granularity] = "superpixel"
    """set per run by the sweep (--granularities)"""
    oracle: tyro.conf.Suppress[Oracle] = "ground_truth"
    """a sweep is labelled by the ground truth"""
    allow_partial: tyro.conf.Suppress[bool] = False
    """only for --oracle person, which a sweep does not use"""
    data: tyro.conf.Suppress[DataKind] = "synthetic"
    """set per scene (--scenes)"""
    data_path: tyro.conf.Suppress[Path | None] = None
    """set per scene (--scenes)"""
    scene_seed: tyro.conf.Suppress[int] = 0
    """set per scene (--scenes room:N)"""
    scene_void: tyro.conf.Suppress[bool] = False
    """set per scene (--scenes void:N)"""
    classes: tyro.conf.Suppress[Path | None] = None
    """a scene read from disk takes its class names from its own folder"""


@dataclass
class ExportSelection:
    """Write the selection of a round as PNG overlays, masks, entropy maps and PLY files."""

    run: Path
    """the run directory"""
    round: int | None = None
    """default: the latest round that made a selection"""
    output: Path | None = None
    """default: <run>/export/round<k>"""
    device: str = "auto"
    """where the round's field renders: auto (CUDA when present), cpu, cuda, cuda:N"""
    onnx: bool = False
    """also write the round's field as field.onnx (the `onnx` adapter renders it)"""
    nerfstudio: bool = False
    """also write the round's field as an ns-train output (config.yml and checkpoint, in nerfstudio/) that ns-viewer, ns-render and ns-eval open: runs of --model nerfstudio (docs/nerfstudio.md)"""


@dataclass
class ExportLabels:
    """Write the labelled scene: every frame's class map at the scene's own size (given labels win
    over the field's), confidence maps, a review list and a semantic 3D map (docs/labelled-scene.md).
    It renders every pixel of every chosen frame: frames x width x height rays (a 180-frame 320x240
    scene is 13.8M rays: about 2.2 minutes with the `fast` field, 1.8 with `tiny`, on a 2-core AVX2
    CPU; `semal-plugin bench export` measures it, docs/performance.md#exporting-the-labelled-scene)."""

    run: Path
    """the run directory"""
    round: int | None = None
    """whose field labels the scene; default: the latest round with a trained field"""
    format: Literal["auto", "replica", "scannet", "nerfstudio", "png"] = "auto"
    """auto: the scene's own layout (the built-in room: replica); png: indexed PNGs (255 = void) with colour pictures"""
    frames: str = "all"
    """train, test, all, or a trajectory file (one flattened 4x4 camera-to-world per line, OpenCV axes, as traj_w_c.txt) of novel views"""
    output: Path | None = None
    """a new or empty folder; default: <run>/labels-export/round<k>-<format>"""
    confidence: Literal["entropy", "softmax"] = "entropy"
    """confidence map: 1 - entropy / log C, or the top softmax probability"""
    map: bool = True
    """fuse the labelled frames into map/mesh.ply with Open3D's TSDF (map/points.ply is always written)"""
    voxel: float | None = None
    """TSDF voxel size in scene units; default: the scene box's diagonal / 384"""
    device: str = "auto"
    """where the round's field renders: auto (CUDA when present), cpu, cuda, cuda:N"""


@dataclass
class View:
    """Open a round's selection (`--run DIR`) or a labelled scene's 3D map (`--labels DIR`, an
    `export labels` folder) in the Open3D viewer, or say how to."""

    run: Path | None = None
    """the run directory: its selection (exported first where it is not yet)"""
    round: int | None = None
    """with --run: default, the latest round that made a selection"""
    labels: Path | None = None
    """an `export labels` folder: its map/mesh.ply (or map/points.ply when it has no mesh), coloured by class"""


@dataclass
class Info:
    """Describe a scene: frames, image size, intrinsics, classes with pixel shares, depth range."""

    data: DataKind = "synthetic"
    """the scene's kind: the built-in room (synthetic), replica, scannet or nerfstudio"""
    data_path: Path | None = None
    """scene directory; for synthetic, default: the cached built-in room of --scene-seed"""
    scene_seed: int = 0
    """which built-in synthetic room (only for --data synthetic without --data-path)"""
    json: bool = False
    """print JSON instead of a table"""


@dataclass
class LabelServe:
    """Serve the labelling page for a step of an --oracle person run (`semal-plugin label --run DIR`)."""

    run: Path
    """the run directory of an --oracle person run"""
    round: int | None = None
    """labelling step: 0 = the random initial pool, k = what round k-1 selected; default: the latest not fully labelled"""
    port: int = 8765
    """0 = any free port"""
    host: str = "127.0.0.1"
    """the address the page listens on (127.0.0.1: this machine only)"""


@dataclass
class LabelExport:
    """Write a step's frames, masks of the regions to label and a manifest, for another labelling tool."""

    run: Path
    """the run directory of an --oracle person run"""
    format: Literal["png"] = "png"
    """png: the frames, masks of the regions to label, a region-index map, CVAT's labelmap.txt and manifest.json"""
    round: int | None = None
    """labelling step; default: the latest not fully labelled"""
    output: Path | None = None
    """default: <run>/label-export/<step>"""


@dataclass
class LabelImport:
    """Check and record label PNGs (one per frame, the export's encoding) for a step."""

    run: Path
    """the run directory of an --oracle person run"""
    labels: Path
    """folder of label PNGs, one per frame, encoded as `label export` writes them"""
    round: int | None = None
    """labelling step; default: the latest not fully labelled"""


LABEL = {"serve": LabelServe, "export": LabelExport, "import": LabelImport}
EXPORT = {"selection": ExportSelection, "labels": ExportLabels}
COMMANDS = {"run": Run, "compare": Compare, "suite": Suite, "view": View, "info": Info,
            "check-adapter": CheckAdapter, "check-strategy": CheckStrategy}
