"""`semal-plugin`: run, compare, export, view, info, bench {train,render,select,score,run}.

tyro builds every command from the dataclasses below; the commands that train a model embed that
model's own config dataclass as `--model-config.*` flags, with the chosen preset's values as
defaults (`semal-plugin run --model hash_grid --preset fast --model-config.steps 3000`). Bad input
ends with one sentence naming the file and the problem on stderr, and exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Union

import tyro
from rich.console import Console

from semal_plugin.errors import InputError
from semal_plugin.experiments.compare import SweepConfig
from semal_plugin.field import FieldConfig, get_adapter
from semal_plugin.loop.config import DataKind, Granularity, RunConfig


@dataclass
class Run(RunConfig):
    """Run the active-learning loop (paper Alg. 1) and write a run directory."""

    resume: Path | None = None
    """continue the run in this directory (its stored config is used)"""


@dataclass
class Compare(SweepConfig):
    """Run strategies x seeds (x granularities) and write the paper's figures and tables."""

    # Set per run by the sweep (--strategies, --seeds, --granularities).
    strategy: tyro.conf.Suppress[str] = "maxmin"
    seed: tyro.conf.Suppress[int] = 0
    granularity: tyro.conf.Suppress[Granularity] = "superpixel"


@dataclass
class Export:
    """Write the selection of a round as PNG overlays, masks, entropy maps and PLY files."""

    run: Path
    round: int | None = None
    """default: the latest round that made a selection"""
    output: Path | None = None
    device: str = "auto"
    onnx: bool = False
    """also write the round's field as field.onnx (the `onnx` adapter renders it)"""


@dataclass
class View:
    """Open an exported selection in the Open3D viewer (or say how to)."""

    run: Path
    round: int | None = None


@dataclass
class Info:
    """Describe a scene: frames, image size, intrinsics, classes with pixel shares, depth range."""

    data: DataKind = "synthetic"
    data_path: Path | None = None
    scene_seed: int = 0
    json: bool = False


@dataclass
class BenchTrain:
    """Training rays/s (forward, backward, optimiser step), samples per ray, FLOP rate, peak memory."""

    model: str = "hash_grid"
    preset: str = "fast"
    model_config: FieldConfig = field(default_factory=FieldConfig)
    steps: int = 30
    """timed optimisation steps (after a warm-up of a tenth as many)"""
    device: str = "auto"
    json: bool = False


@dataclass
class BenchRender:
    """Rendering rays/s and peak memory."""

    model: str = "hash_grid"
    preset: str = "fast"
    model_config: FieldConfig = field(default_factory=FieldConfig)
    rays: int = 65536
    device: str = "auto"
    json: bool = False


@dataclass
class BenchSelect:
    """Seconds for one selection on a synthetic pool; with --scaling at three pool sizes."""

    strategy: str = "maxmin"
    regions: int = 54000
    k: int = 2700
    feature_dim: int = 25
    scaling: bool = False
    json: bool = False


@dataclass
class BenchScore:
    """Seconds to score every region of a scene's training frames (PoolStats for a strategy)."""

    model: str = "hash_grid"
    preset: str = "fast"
    model_config: FieldConfig = field(default_factory=FieldConfig)
    strategy: str = "maxmin"
    frames: int = 180
    width: int = 320
    height: int = 240
    train_steps: int = 200
    device: str = "auto"
    json: bool = False


@dataclass
class BenchRun(RunConfig):
    """Wall time and peak memory of a whole run (default: the README's main job)."""

    json: bool = False


COMMANDS = {"run": Run, "compare": Compare, "export": Export, "view": View, "info": Info}
BENCH = {"train": BenchTrain, "render": BenchRender, "select": BenchSelect, "score": BenchScore, "run": BenchRun}


def _scan_model(argv: list[str]) -> tuple[str | None, str | None]:
    """The --model and --preset values on the command line, if any (read before tyro parses, since
    they decide which config dataclass the --model-config.* flags belong to)."""
    p = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    p.add_argument("--model")
    p.add_argument("--preset")
    known, _ = p.parse_known_args(argv)
    return known.model, known.preset


def with_model_config(cls: type, model: str | None, preset: str | None) -> type:
    """`cls` with its model_config field typed as the model's config class and defaulting to the
    preset's values, so that tyro offers every option of that model."""
    if not any(f.name == "model_config" for f in dataclasses.fields(cls)):
        return cls
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    model = model or defaults["model"]
    preset = preset or defaults["preset"]
    adapter = get_adapter(model)
    config = adapter.preset(preset) if adapter.presets else adapter.config_class()
    typed = dataclasses.make_dataclass(
        cls.__name__, [("model_config", adapter.config_class, field(default_factory=lambda: config))], bases=(cls,)
    )
    typed.__doc__ = cls.__doc__
    return typed


def command_type(argv: list[str]):
    """The tyro subcommand union of every command, models' configs resolved from argv."""
    model, preset = _scan_model(argv)
    sub = tyro.conf.subcommand

    def union(table: dict[str, type]):
        return Union[tuple(Annotated[with_model_config(c, model, preset), sub(name)] for name, c in table.items())]  # noqa: UP007

    bench = Annotated[union(BENCH), sub("bench", description="Speed and memory, measured.")]
    return Union[union(COMMANDS), bench]  # noqa: UP007


def _emit(console: Console, result: dict, as_json: bool, title: str) -> None:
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


def _run_config(cmd) -> RunConfig:
    return RunConfig(**{f.name: getattr(cmd, f.name) for f in dataclasses.fields(RunConfig)})


def handle(cmd) -> int:
    from semal_plugin.tools import bench

    console = Console()
    if isinstance(cmd, Run):
        from semal_plugin.loop.controller import run

        cfg = _run_config(cmd)
        if cmd.resume is not None:
            cfg = dataclasses.replace(cfg, output=cmd.resume)
        out = run(cfg, resume=cmd.resume is not None, console=console)
        console.print(f"run directory: [bold]{out}[/]")
    elif isinstance(cmd, Compare):
        from semal_plugin.experiments.compare import compare

        compare(SweepConfig(**{f.name: getattr(cmd, f.name) for f in dataclasses.fields(SweepConfig)}), console)
    elif isinstance(cmd, Export):
        from semal_plugin.tools.export import export_run

        out = export_run(cmd.run, cmd.round, cmd.output, device=cmd.device, onnx=cmd.onnx)
        console.print(f"exported to [bold]{out}[/]")
    elif isinstance(cmd, View):
        from semal_plugin.tools.viewer import view_run

        print(view_run(cmd.run, cmd.round))
    elif isinstance(cmd, Info):
        from semal_plugin.scene import load_scene
        from semal_plugin.tools.info import info_table, scene_info

        info = scene_info(load_scene(cmd.data, cmd.data_path, seed=cmd.scene_seed))
        if cmd.json:
            print(json.dumps(info))
        else:
            console.print(info_table(info))
    elif isinstance(cmd, BenchTrain):
        from semal_plugin.tools.bench_fields import bench_train

        _emit(console, bench_train(cmd.model, cmd.model_config, steps=cmd.steps, device=cmd.device), cmd.json, "bench train")
    elif isinstance(cmd, BenchRender):
        from semal_plugin.tools.bench_fields import bench_render

        _emit(console, bench_render(cmd.model, cmd.model_config, rays=cmd.rays, device=cmd.device), cmd.json, "bench render")
    elif isinstance(cmd, BenchSelect):
        from semal_plugin.tools.bench_select import bench_select, bench_select_scaling

        if cmd.scaling:
            rows = bench_select_scaling(cmd.strategy, k_fraction=cmd.k / cmd.regions)
            res = {f"seconds_at_{r['regions']}": r["seconds"] for r in rows} | {"strategy": cmd.strategy}
        else:
            res = bench_select(cmd.strategy, cmd.regions, cmd.k, feature_dim=cmd.feature_dim)
        _emit(console, res, cmd.json, "bench select")
    elif isinstance(cmd, BenchScore):
        res = bench.score(cmd.model, cmd.model_config, cmd.strategy, cmd.frames, cmd.width, cmd.height, cmd.train_steps, cmd.device)
        _emit(console, res, cmd.json, "bench score")
    elif isinstance(cmd, BenchRun):
        _emit(console, bench.run(_run_config(cmd)), cmd.json, "bench run")
    return 0


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    try:
        cmd = tyro.cli(command_type(argv), args=argv, prog="semal-plugin", config=(tyro.conf.OmitSubcommandPrefixes,))
        code = handle(cmd)
    except InputError as e:
        print(f"semal-plugin: error: {e}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        print("semal-plugin: interrupted; the run directory keeps every finished round (--resume DIR)", file=sys.stderr)
        code = 130
    sys.exit(code)


if __name__ == "__main__":
    main()
