"""`semal-plugin`: run, compare, export, view, info, bench.

Bad input ends with one sentence naming the file and the problem on stderr, and exit status 2.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tyro
from rich.console import Console

from semal_plugin.controller import RunConfig
from semal_plugin.errors import InputError

DataKind = Literal["synthetic", "replica", "scannet", "nerfstudio"]


@dataclass
class Run(RunConfig):
    """Run the active-learning loop (paper Alg. 1) and write a run directory."""

    resume: Path | None = None
    """continue the run in this directory (its stored config is used)"""


@dataclass
class Compare:
    """Run strategies x seeds (x granularities) and write the paper's figures and tables."""

    model: str = "semantic_nerf"
    preset: Literal["tiny", "fast", "paper"] = "fast"
    strategies: list[str] = field(default_factory=lambda: ["random", "entropy", "coreset", "viewal", "maxmin"])
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    granularities: list[Literal["superpixel", "image"]] = field(default_factory=lambda: ["superpixel"])
    data: DataKind = "synthetic"
    data_path: Path | None = None
    scene_seed: int = 0
    rounds: int = 4
    initial_fraction: float = 0.05
    round_fraction: float = 0.05
    retrain: Literal["scratch", "warm"] = "scratch"
    device: str = "auto"
    downscale: float | None = None
    output: Path = Path("runs/compare")
    workers: int = 1
    """runs in parallel (local processes); 1 runs in this process"""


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
    """Training rays/s (forward, backward, optimiser step), samples per ray, peak memory."""

    model: str = "hash_grid"
    preset: Literal["tiny", "fast", "paper"] = "fast"
    steps: int = 30
    device: str = "auto"
    json: bool = False


@dataclass
class BenchRender:
    """Rendering rays/s and peak memory."""

    model: str = "hash_grid"
    preset: Literal["tiny", "fast", "paper"] = "fast"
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
    preset: Literal["tiny", "fast", "paper"] = "fast"
    strategy: str = "maxmin"
    frames: int = 180
    width: int = 320
    height: int = 240
    train_steps: int = 200
    device: str = "auto"
    json: bool = False


@dataclass
class BenchRun:
    """Wall time and peak memory of a whole run (default: the README's main job)."""

    model: str = "semantic_nerf"
    strategy: str = "maxmin"
    preset: Literal["tiny", "fast", "paper"] = "fast"
    rounds: int = 4
    device: str = "auto"
    output: Path | None = None
    json: bool = False


COMMANDS = {"run": Run, "compare": Compare, "export": Export, "view": View, "info": Info}
BENCH = {"train": BenchTrain, "render": BenchRender, "select": BenchSelect, "score": BenchScore, "run": BenchRun}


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


def _usage() -> str:
    return (
        "usage: semal-plugin {run,compare,export,view,info,bench} [flags]  (semal-plugin COMMAND --help)\n"
        "       semal-plugin bench {train,render,select,score,run} [flags]"
    )


def dispatch(argv: list[str]) -> int:
    console = Console(stderr=True)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name == "bench":
        if not rest or rest[0] not in BENCH:
            print(_usage(), file=sys.stderr)
            return 2 if not rest or rest[0] not in ("-h", "--help") else 0
        cmd = tyro.cli(BENCH[rest[0]], args=rest[1:], prog=f"semal-plugin bench {rest[0]}")
    elif name in COMMANDS:
        cmd = tyro.cli(COMMANDS[name], args=rest, prog=f"semal-plugin {name}")
    else:
        print(f"semal-plugin: error: unknown command '{name}'\n{_usage()}", file=sys.stderr)
        return 2
    return handle(cmd, console)


def handle(cmd, console: Console) -> int:
    from semal_plugin import bench

    if isinstance(cmd, Run):
        from semal_plugin.controller import run

        cfg = RunConfig(**{f.name: getattr(cmd, f.name) for f in dataclasses.fields(RunConfig)})
        if cmd.resume is not None:
            cfg = dataclasses.replace(cfg, output=cmd.resume)
        out = run(cfg, resume=cmd.resume is not None, console=Console())
        Console().print(f"run directory: [bold]{out}[/]")
    elif isinstance(cmd, Compare):
        from semal_plugin.compare import compare

        compare(cmd, Console())
    elif isinstance(cmd, Export):
        from semal_plugin.export import export_run

        out = export_run(cmd.run, cmd.round, cmd.output, device=cmd.device, onnx=cmd.onnx)
        Console().print(f"exported to [bold]{out}[/]")
    elif isinstance(cmd, View):
        from semal_plugin.export import view_run

        print(view_run(cmd.run, cmd.round))
    elif isinstance(cmd, Info):
        from semal_plugin.info import scene_info, info_table

        from semal_plugin.datasets import load_scene

        info = scene_info(load_scene(cmd.data, cmd.data_path, seed=cmd.scene_seed))
        if cmd.json:
            print(json.dumps(info))
        else:
            Console().print(info_table(info))
    elif isinstance(cmd, BenchSelect):
        res = bench.select(cmd)
        _emit(Console(), res, cmd.json, "bench select")
    else:
        fn = {BenchTrain: bench.train, BenchRender: bench.render, BenchScore: bench.score, BenchRun: bench.run}[type(cmd)]
        _emit(Console(), fn(cmd), cmd.json, f"bench {type(cmd).__name__[5:].lower()}")
    return 0


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    try:
        code = dispatch(argv)
    except InputError as e:
        print(f"semal-plugin: error: {e}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        print("semal-plugin: interrupted; the run directory keeps every finished round (--resume DIR)", file=sys.stderr)
        code = 130
    sys.exit(code)


if __name__ == "__main__":
    main()
