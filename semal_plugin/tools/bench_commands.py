"""The `semal-plugin bench` commands: their options (tyro builds the flags from these dataclasses,
each field's docstring its --help) and what each runs (`bench_command`). The measurements live in
bench_fields (train, render), bench_select (select) and bench (score, export, run); how to read them is
docs/performance.md#how-to-measure.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console

from ..errors import InputError
from ..field import FieldConfig
from ..loop.config import DataKind, RunConfig


@dataclass
class BenchTrain:
    """Training rays/s (forward, backward, optimiser step), samples per ray, FLOP rate, peak memory; a
    field that does not train in steps (docs/extending.md#optional-capabilities) is timed through fit."""

    model: str = "hash_grid"
    """field adapter, from the semal_plugin.adapters entry points"""
    preset: str = "fast"
    """named config of the model (the built-ins have tiny, fast, paper)"""
    model_config: FieldConfig = field(default_factory=FieldConfig)
    """the model's options; default: the preset's"""
    steps: int = 30
    """timed optimisation steps (after a warm-up of a tenth as many; one fit of that many without TrainsInSteps)"""
    data: DataKind = "synthetic"
    """the scene's kind: the built-in room (synthetic), replica, scannet or nerfstudio"""
    data_path: Path | None = None
    """the scene to train on, at the model's working width (default: the built-in room)"""
    scene_frames: int | None = None
    """frames of the built-in room (as `run --scene-frames`; 900 = the paper's 180 training frames)"""
    depth: bool = True
    """--no-depth: the scene without its sensor depth, as an RGB-only capture (as `run --no-depth`)"""
    device: str = "auto"
    """auto (CUDA when present), cpu, cuda, cuda:N"""
    json: bool = False
    """print JSON instead of a table"""


@dataclass
class BenchRender:
    """Rendering rays/s and peak memory."""

    model: str = "hash_grid"
    """field adapter, from the semal_plugin.adapters entry points"""
    preset: str = "fast"
    """named config of the model (the built-ins have tiny, fast, paper)"""
    model_config: FieldConfig = field(default_factory=FieldConfig)
    """the model's options; default: the preset's"""
    rays: int = 65536
    """rays rendered in one timed call (after a warm-up of 1024)"""
    data: DataKind = "synthetic"
    """the scene's kind: the built-in room (synthetic), replica, scannet or nerfstudio"""
    data_path: Path | None = None
    """the scene whose test frames are rendered, at the model's working width (default: the built-in room)"""
    scene_frames: int | None = None
    """frames of the built-in room (as `run --scene-frames`)"""
    depth: bool = True
    """--no-depth: the scene without its sensor depth, as an RGB-only capture (as `run --no-depth`)"""
    device: str = "auto"
    """auto (CUDA when present), cpu, cuda, cuda:N"""
    json: bool = False
    """print JSON instead of a table"""


@dataclass
class BenchSelect:
    """Seconds for one selection on a synthetic pool; with --scaling at three pool sizes."""

    strategy: str = "maxmin"
    """selection strategy, from the semal_plugin.strategies entry points"""
    regions: int = 54000
    """regions in the synthetic pool (54,000 = the paper's 180 frames x 300 superpixels)"""
    k: int = 2700
    """regions to select (2,700 = one round's 5% of 54,000)"""
    feature_dim: int = 25
    """width of the pool's features (the built-in room's 25 classes of logits)"""
    scaling: bool = False
    """time three pool sizes at the same k / regions instead of one"""
    json: bool = False
    """print JSON instead of a table"""


@dataclass
class BenchScore:
    """Seconds to score every region of a scene's training frames (PoolStats for a strategy)."""

    model: str = "hash_grid"
    """field adapter, from the semal_plugin.adapters entry points"""
    preset: str = "fast"
    """named config of the model (the built-ins have tiny, fast, paper)"""
    model_config: FieldConfig = field(default_factory=FieldConfig)
    """the model's options; default: the preset's"""
    strategy: str = "maxmin"
    """the strategy whose needs are scored (its PoolStats fields)"""
    frames: int = 180
    """frames of the built-in room, every one a pool frame (180 x 300 superpixels = the paper's pool)"""
    width: int = 320
    """image width of the room in pixels"""
    height: int = 240
    """image height of the room in pixels"""
    train_steps: int = 200
    """steps of the brief fit before scoring (scoring costs the same whatever the weights)"""
    device: str = "auto"
    """auto (CUDA when present), cpu, cuda, cuda:N"""
    json: bool = False
    """print JSON instead of a table"""


@dataclass
class BenchExport:
    """Seconds of `export labels` on a run (rendering every pixel of every frame, fusing the map,
    writing the files), into a temporary folder that is removed afterwards."""

    run: Path
    """the run directory whose round is exported"""
    round: int | None = None
    """default: the latest round with a trained field"""
    frames: str = "all"
    """train, test, all, or a trajectory file (as `export labels --frames`)"""
    map: bool = True
    """include the TSDF fusion of map/mesh.ply"""
    device: str = "auto"
    """auto (CUDA when present), cpu, cuda, cuda:N"""
    json: bool = False
    """print JSON instead of a table"""


@dataclass
class BenchRun(RunConfig):
    """Wall time and peak memory of a whole run (default: the default `semal-plugin run`)."""

    json: bool = False
    """print JSON instead of a table"""


BENCH = {"train": BenchTrain, "render": BenchRender, "select": BenchSelect, "score": BenchScore, "export": BenchExport, "run": BenchRun}


def emit(console: Console, result: dict, as_json: bool, title: str) -> None:
    if as_json:
        print(json.dumps(result))
        return
    from rich.table import Table

    t = Table(title=title)
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k, v in result.items():
        t.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    console.print(t)


def _bench_scene(cmd):
    """The scene a bench command names, as `run` would load it for that model config."""
    from ..loop.config import working_scene

    config = RunConfig(model=cmd.model, model_config=cmd.model_config, data=cmd.data, data_path=cmd.data_path, scene_frames=cmd.scene_frames,
                       depth=cmd.depth)
    config.resolved().validate()
    return working_scene(config.resolved())


# The least value of each count flag of the bench commands (bench run's options are RunConfig's, checked there).
LEAST = {"steps": 1, "rays": 1, "regions": 2, "k": 1, "feature_dim": 1, "frames": 1, "width": 1, "height": 1, "train_steps": 0}


def check_counts(cmd) -> None:
    """One InputError for a count flag below its least, before any scene is made or loaded."""
    for f in dataclasses.fields(cmd):
        value = getattr(cmd, f.name)
        if f.name in LEAST and isinstance(value, int) and value < LEAST[f.name]:  # bench export's --frames is a name
            raise InputError(f"--{f.name.replace('_', '-')} must be at least {LEAST[f.name]}, got {value}")
    if isinstance(cmd, BenchSelect) and cmd.k > cmd.regions:
        raise InputError(f"--k must be at most --regions ({cmd.regions}), got {cmd.k}")


def bench_command(cmd, console: Console) -> None:
    """Run one bench command and print its result (a table, or JSON with --json)."""
    from . import bench

    check_counts(cmd)

    if isinstance(cmd, BenchTrain):
        from .bench_fields import bench_train

        res = bench_train(cmd.model, cmd.model_config, steps=cmd.steps, device=cmd.device, scene=_bench_scene(cmd))
        if res["timed"] == "fit" and not cmd.json:
            console.print(f"{cmd.model} does not train in steps (TrainsInSteps): timed one fit of {res['steps']} steps, "
                          "its setup included and without a warm-up", soft_wrap=True, markup=False)
        emit(console, res, cmd.json, "bench train")
    elif isinstance(cmd, BenchRender):
        from .bench_fields import bench_render

        res = bench_render(cmd.model, cmd.model_config, rays=cmd.rays, device=cmd.device, scene=_bench_scene(cmd))
        emit(console, res, cmd.json, "bench render")
    elif isinstance(cmd, BenchSelect):
        from .bench_select import bench_select, bench_select_scaling

        if cmd.scaling:
            rows = bench_select_scaling(cmd.strategy, k_fraction=cmd.k / cmd.regions)
            res = {f"seconds_at_{r['regions']}": r["seconds"] for r in rows} | {"strategy": cmd.strategy}
        else:
            res = bench_select(cmd.strategy, cmd.regions, cmd.k, feature_dim=cmd.feature_dim)
        emit(console, res, cmd.json, "bench select")
    elif isinstance(cmd, BenchScore):
        res = bench.score(cmd.model, cmd.model_config, cmd.strategy, cmd.frames, cmd.width, cmd.height, cmd.train_steps, cmd.device)
        emit(console, res, cmd.json, "bench score")
    elif isinstance(cmd, BenchExport):
        emit(console, bench.export(cmd.run, cmd.round, cmd.frames, cmd.map, cmd.device), cmd.json, "bench export")
    elif isinstance(cmd, BenchRun):
        config = RunConfig(**{f.name: getattr(cmd, f.name) for f in dataclasses.fields(RunConfig)})
        emit(console, bench.run(config), cmd.json, "bench run")
