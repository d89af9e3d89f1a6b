"""`semal-plugin`: run, compare, export, view, info, bench {train,render,select,score,run},
label {serve,export,import} (`label --run DIR` serves).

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
from typing import Annotated, Literal, Union

import tyro
from rich.console import Console

from semal_plugin.errors import InputError
from semal_plugin.experiments.compare import SweepConfig
from semal_plugin.experiments.ray_sweep import SweepFailed
from semal_plugin.field import FieldConfig, get_adapter
from semal_plugin.loop.config import DataKind, Granularity, Oracle, RunConfig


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
    # A sweep is labelled by the ground truth (a person labels one run: `run --oracle person`).
    oracle: tyro.conf.Suppress[Oracle] = "ground_truth"
    allow_partial: tyro.conf.Suppress[bool] = False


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
    data: DataKind = "synthetic"
    data_path: Path | None = None
    """the scene to train on, at the model's working width (default: the built-in room)"""
    scene_frames: int | None = None
    """frames of the built-in room (as `run --scene-frames`; 900 = the paper's 180 training frames)"""
    device: str = "auto"
    json: bool = False


@dataclass
class BenchRender:
    """Rendering rays/s and peak memory."""

    model: str = "hash_grid"
    preset: str = "fast"
    model_config: FieldConfig = field(default_factory=FieldConfig)
    rays: int = 65536
    data: DataKind = "synthetic"
    data_path: Path | None = None
    """the scene whose test frames are rendered, at the model's working width (default: the built-in room)"""
    scene_frames: int | None = None
    """frames of the built-in room (as `run --scene-frames`)"""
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


@dataclass
class LabelServe:
    """Serve the labelling page for a step of an --oracle person run (`semal-plugin label --run DIR`)."""

    run: Path
    round: int | None = None
    """labelling step: 0 = the random initial pool, k = what round k-1 selected; default: the latest not fully labelled"""
    port: int = 8765
    """0 = any free port"""
    host: str = "127.0.0.1"


@dataclass
class LabelExport:
    """Write a step's frames, masks of the regions to label and a manifest, for another labelling tool."""

    run: Path
    format: Literal["png"] = "png"
    round: int | None = None
    output: Path | None = None
    """default: <run>/label-export/<step>"""


@dataclass
class LabelImport:
    """Check and record label PNGs (one per frame, the export's encoding) for a step."""

    run: Path
    labels: Path
    round: int | None = None


LABEL = {"serve": LabelServe, "export": LabelExport, "import": LabelImport}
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
    label = Annotated[union(LABEL), sub("label", description="A person labels a step of an --oracle person run.")]
    return Union[union(COMMANDS), bench, label]  # noqa: UP007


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


def given_fields(argv: list[str]) -> set[str]:
    """Names of the config fields set on the command line (`--no-progress` -> progress,
    `--model-config.steps` -> model_config)."""
    names = set()
    for token in argv:
        if token.startswith("--"):
            name = token[2:].split("=")[0].split(".")[0].replace("-", "_")
            names.add(name.removeprefix("no_"))
    return names


def resume_config(cmd: Run, given: set[str]) -> RunConfig:
    """The stored config of the run in cmd.resume, with what resuming may change (the
    controller's RESUMABLE); a flag that contradicts the stored run is refused by name."""
    from semal_plugin.loop.controller import RESUMABLE, resumed
    from semal_plugin.loop.rundir import RunDir

    rd = RunDir(cmd.resume)
    rd.require()
    stored = rd.read_config()
    for name in sorted(given - {"resume", *RESUMABLE}):
        if name in {f.name for f in dataclasses.fields(RunConfig)} and getattr(cmd, name) != getattr(stored, name):
            flag = "--" + name.replace("_", "-") + (".*" if name == "model_config" else "")
            raise InputError(
                f"{flag} contradicts the run in {cmd.resume} (stored: {getattr(stored, name)}); with --resume only "
                "--rounds (more rounds), --device, --no-progress and --allow-partial may be given"
            )
    return resumed(
        stored,
        output=cmd.resume,
        rounds=cmd.rounds if "rounds" in given else stored.rounds,
        device=cmd.device if "device" in given else "auto",  # the stored device must not trap a run on another machine
        progress=cmd.progress,
        allow_partial=cmd.allow_partial,
    )


def _bench_scene(cmd):
    """The scene a bench command names, as `run` would load it for that model config."""
    from semal_plugin.loop.config import working_scene

    config = RunConfig(model=cmd.model, model_config=cmd.model_config, data=cmd.data, data_path=cmd.data_path, scene_frames=cmd.scene_frames)
    config.resolved().validate()
    return working_scene(config.resolved())


def handle(cmd, argv: list[str]) -> int:
    from semal_plugin.tools import bench

    console = Console()
    if isinstance(cmd, Run):
        from semal_plugin.loop.controller import run

        cfg = _run_config(cmd) if cmd.resume is None else resume_config(cmd, given_fields(argv))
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

        res = bench_train(cmd.model, cmd.model_config, steps=cmd.steps, device=cmd.device, scene=_bench_scene(cmd))
        _emit(console, res, cmd.json, "bench train")
    elif isinstance(cmd, BenchRender):
        from semal_plugin.tools.bench_fields import bench_render

        res = bench_render(cmd.model, cmd.model_config, rays=cmd.rays, device=cmd.device, scene=_bench_scene(cmd))
        _emit(console, res, cmd.json, "bench render")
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
    elif isinstance(cmd, (LabelServe, LabelExport, LabelImport)):
        from semal_plugin.labelling.cli import label_command

        label_command(cmd, console)
    elif isinstance(cmd, BenchRun):
        _emit(console, bench.run(_run_config(cmd)), cmd.json, "bench run")
    return 0


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["label"] and len(argv) > 1 and argv[1].startswith("--") and argv[1] not in ("--help", "-h"):
        argv = ["label", "serve", *argv[1:]]  # `semal-plugin label --run DIR` serves the page
    try:
        cmd = tyro.cli(command_type(argv), args=argv, prog="semal-plugin", config=(tyro.conf.OmitSubcommandPrefixes,))
        code = handle(cmd, argv)
    except InputError as e:
        print(f"semal-plugin: error: {e}", file=sys.stderr)
        code = 2
    except SweepFailed as e:
        for path, error in e.failures.items():
            print(f"semal-plugin: run {path} failed: {error}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        print("semal-plugin: interrupted; the run directory keeps every finished round (--resume DIR)", file=sys.stderr)
        code = 130
    sys.exit(code)


if __name__ == "__main__":
    main()
