"""`semal-plugin`: run, compare, suite, export {selection,labels} (`export --run DIR` exports the
selection), view, info, check-adapter, check-strategy, bench {train,render,select,score,run},
label {serve,export,import} (`label --run DIR` serves).

tyro builds every command from the dataclasses of cli/commands.py; the commands that train a model embed that
model's own config dataclass as `--model-config.*` flags, with the chosen preset's values as
defaults (`semal-plugin run --model hash_grid --preset fast --model-config.steps 3000`). Every field
has a docstring of its own: tyro shows it in --help (and would attach a comment to every field that
follows it). Bad input ends with one sentence naming the file and the problem on stderr, and exit
status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import field
from pathlib import Path
from typing import Annotated, Union

import tyro
from rich.console import Console

from semal_plugin.errors import InputError
from semal_plugin.experiments.compare import SweepConfig
from semal_plugin.experiments.ray_sweep import SweepFailed
from semal_plugin.experiments.suite import SuiteConfig
from semal_plugin.field import get_adapter
from semal_plugin.loop.config import RunConfig, check_seed
from semal_plugin.testing.cli import CheckAdapter, CheckStrategy, check_plugin
from semal_plugin.tools.bench_commands import BENCH, bench_command

from semal_plugin.cli.commands import (  # noqa: F401 (COMMANDS and LABEL are read by tests/testing/test_cli_help.py)
    COMMANDS,
    EXPORT,
    LABEL,
    Compare,
    ExportLabels,
    ExportSelection,
    Info,
    LabelExport,
    LabelImport,
    LabelServe,
    Run,
    Suite,
    View,
)


def _scan_model(argv: list[str]) -> tuple[str | None, str | None]:
    """The --model and --preset values on the command line, if any (read before tyro parses, since
    they decide which config dataclass the --model-config.* flags belong to)."""
    p = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    p.add_argument("--model")
    p.add_argument("--preset")
    p.add_argument("--resume")
    known, _ = p.parse_known_args(argv)
    if known.resume is not None and known.model is None:  # a resumed run's model types its --model-config.* flags
        stored = _stored_model(Path(known.resume))
        if stored is not None:
            return stored
    return known.model, known.preset


def _stored_model(run: Path) -> tuple[str, str] | None:
    """(model, preset) of the run directory `run`, or None where its config.json does not say
    (resume_config names that problem once tyro has parsed)."""
    try:
        stored = json.loads((run / "config.json").read_text())
        model, preset = stored["model"], stored.get("preset", RunConfig.preset)
        get_adapter(model)
    except Exception:  # noqa: BLE001 - any unreadable config is named later, by resume_config
        return None
    return (model, preset) if isinstance(model, str) and isinstance(preset, str) else None


def check_model_options(argv: list[str]) -> None:
    """With --resume: every --model-config.X given is an option of the run's model (one sentence,
    not tyro's usage text, for an option of another model's)."""
    if argv[:1] != ["run"] or "--resume" not in argv:
        return
    model, _ = _scan_model(argv)
    if model is None:
        return
    options = {f.name for f in dataclasses.fields(get_adapter(model).config_class)}
    for token in argv:
        if token.startswith("--model-config."):
            name = token.split("=")[0].removeprefix("--model-config.").replace("-", "_")
            if name not in options:
                raise InputError(f"--model-config.{name.replace('_', '-')} is not an option of model '{model}', which the resumed run trains")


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
    export = Annotated[union(EXPORT), sub("export", description="A round's selection, or the labelled scene.")]
    return Union[union(COMMANDS), export, bench, label]  # noqa: UP007


def _run_config(cmd) -> RunConfig:
    return RunConfig(**{f.name: getattr(cmd, f.name) for f in dataclasses.fields(RunConfig)})


def given_fields(argv: list[str]) -> set[str]:
    """Names of the config fields set on the command line (`--no-progress` -> progress,
    `--model-config.steps` -> model_config and model_config.steps)."""
    names = set()
    for token in argv:
        if token.startswith("--"):
            name = token[2:].split("=")[0].replace("-", "_").removeprefix("no_")
            names.add(name.split(".")[0])
            if name.startswith("model_config."):
                names.add(name)
    return names


def resume_config(cmd: Run, given: set[str]) -> tuple[RunConfig, object]:
    """The stored config of the run in cmd.resume, with what resuming may change (the
    controller's RESUMABLE); a flag that contradicts the stored run is refused by name. Second: the
    model config of the next round's field where the flags name a trained field to load (the
    adapter's `field_source_option`, nerfstudio's --model-config.nerfstudio-config), else None:
    the stored model config with every --model-config.X given, for that round only."""
    from semal_plugin.loop.controller import RESUMABLE, resumed
    from semal_plugin.loop.rundir import RunDir

    rd = RunDir(cmd.resume)
    rd.require()
    stored = rd.read_config()
    source = getattr(get_adapter(stored.model), "field_source_option", None)
    round_field = None
    if source is not None and f"model_config.{source}" in given:
        changed = {n.removeprefix("model_config."): getattr(cmd.model_config, n.removeprefix("model_config."))
                   for n in given if n.startswith("model_config.")}
        round_field = dataclasses.replace(stored.model_config, **changed)
        given = {n for n in given if not n.startswith("model_config")}
    options = {f.name for f in dataclasses.fields(RunConfig)} - {"model_config"}
    for name in sorted(given - {"resume", *RESUMABLE}):
        if name.startswith("model_config."):  # one option of the model's config: named alone, not the whole config
            option = name.removeprefix("model_config.")
            now, was = getattr(cmd.model_config, option, None), getattr(stored.model_config, option, None)
        elif name in options:
            now, was = getattr(cmd, name), getattr(stored, name)
        else:
            continue
        if now != was:
            raise InputError(
                f"--{name.replace('_', '-')} contradicts the run in {cmd.resume} (stored: {was}); with --resume only "
                "--rounds (more rounds), --device, --no-progress and --allow-partial may be given"
            )
    config = resumed(
        stored,
        output=cmd.resume,
        rounds=cmd.rounds if "rounds" in given else stored.rounds,
        device=cmd.device if "device" in given else "auto",  # the stored device must not trap a run on another machine
        progress=cmd.progress,
        allow_partial=cmd.allow_partial,
    )
    return config, round_field


def handle(cmd, argv: list[str]) -> int:
    console = Console()
    if isinstance(cmd, Run):
        from semal_plugin.loop.controller import run

        cfg, round_field = (_run_config(cmd), None) if cmd.resume is None else resume_config(cmd, given_fields(argv))
        out = run(cfg, resume=cmd.resume is not None, console=console, field_config=round_field)
        console.print(f"run directory: [bold]{out}[/]")
    elif isinstance(cmd, Compare):
        from semal_plugin.experiments.compare import compare

        compare(SweepConfig(**{f.name: getattr(cmd, f.name) for f in dataclasses.fields(SweepConfig)}), console)
    elif isinstance(cmd, Suite):
        from semal_plugin.experiments.suite import suite

        given = given_fields(argv)  # a resumed suite keeps its stored scenes and development list unless given
        fields = {f.name: getattr(cmd, f.name) for f in dataclasses.fields(SuiteConfig)}
        suite(SuiteConfig(**{**fields, **{k: fields[k] if k in given else None for k in ("scenes", "development")}}), console)
    elif isinstance(cmd, ExportSelection):
        from semal_plugin.tools.export import export_run, resolve_round

        if cmd.nerfstudio:
            from semal_plugin.integrations.nerfstudio.export import check_exportable, write_output

            check_exportable(cmd.run)  # before the export writes anything
        out = export_run(cmd.run, cmd.round, cmd.output, device=cmd.device, onnx=cmd.onnx)
        console.print(f"exported to [bold]{out}[/]")
        if cmd.nerfstudio:
            config = write_output(cmd.run, resolve_round(cmd.run, cmd.round), out / "nerfstudio", device=cmd.device)
            console.print(f"ns-train output: {config} (ns-render dataset --load-config {config})", markup=False, highlight=False)
    elif isinstance(cmd, ExportLabels):
        from semal_plugin.tools.export_labels import export_labels, summary

        out, legend = export_labels(cmd.run, cmd.round, cmd.format, cmd.frames, cmd.output, cmd.confidence,
                                    cmd.map, cmd.voxel, cmd.device)
        console.print(summary(legend))
        console.print(f"labelled scene written to [bold]{out}[/]")
    elif isinstance(cmd, View):
        from semal_plugin.tools.viewer import view_labels, view_run

        if (cmd.run is None) == (cmd.labels is None):
            raise InputError("view takes one of --run DIR (a round's selection) or --labels DIR (an `export labels` folder)")
        if cmd.labels is not None and cmd.round is not None:
            raise InputError("--round goes with --run; an `export labels` folder holds one round")
        print(view_run(cmd.run, cmd.round) if cmd.run is not None else view_labels(cmd.labels))
    elif isinstance(cmd, Info):
        from semal_plugin.scene import load_scene
        from semal_plugin.tools.info import info_table, scene_info

        check_seed(cmd.scene_seed, "--scene-seed")
        info = scene_info(load_scene(cmd.data, cmd.data_path, seed=cmd.scene_seed))
        if cmd.json:
            print(json.dumps(info))
        else:
            console.print(info_table(info))
    elif isinstance(cmd, (CheckAdapter, CheckStrategy)):
        return check_plugin(cmd, console)
    elif isinstance(cmd, tuple(BENCH.values())):
        bench_command(cmd, console)
    elif isinstance(cmd, (LabelServe, LabelExport, LabelImport)):
        from semal_plugin.labelling.cli import label_command

        label_command(cmd, console)
    return 0


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["label"] and len(argv) > 1 and argv[1].startswith("--") and argv[1] not in ("--help", "-h"):
        argv = ["label", "serve", *argv[1:]]  # `semal-plugin label --run DIR` serves the page
    if argv[:1] == ["export"] and len(argv) > 1 and argv[1].startswith("--") and argv[1] not in ("--help", "-h"):
        argv = ["export", "selection", *argv[1:]]  # `semal-plugin export --run DIR` exports the selection
    try:
        check_model_options(argv)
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
