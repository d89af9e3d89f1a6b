"""`semal-plugin suite`: the compare sweep on every scene of a suite, and one report over them.

A suite is a list of scenes (`--scenes`: the built-in rooms `room:N`, the void room `void:N`, and
Replica, ScanNet or nerfstudio scenes by path) and the names of the development scenes on which
settings were chosen (`--development`); every other scene is held out. Each scene's sweep is an
ordinary `compare` in OUT/<scene>/ (the same specs, reuse and resume of finished runs, its own
reduction.md and curves.png), so a suite stops and resumes, and each folder is a compare output.
OUT/suite-config.json fixes the scenes and the development list when the suite starts: a resumed
suite may add scenes but neither drop one nor change one, and its --development is the stored one.
OUT/suite.md and suite.json report labels to match Random and the area under the curve with
bootstrap intervals over seeds, and a summary over the held-out scenes
(suite_report.suite_report; docs/results.md#the-scene-suite).
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..atomic import atomic_write_json
from ..errors import InputError
from .compare import SweepConfig, check_runs, check_sweep_output, compare, sweep_specs

DEFAULT_SCENES = ("room:0", "room:1", "room:2", "void:0")
CONFIG = "suite-config.json"
PATH_KINDS = ("replica", "scannet", "nerfstudio")
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
SCENES_HELP = ("room:N (built-in room of scene seed N), void:N or void (the void room, --scene-void), "
               "replica:PATH, scannet:PATH, nerfstudio:PATH; NAME=SPEC names the scene's folder")


@dataclass(frozen=True)
class SuiteScene:
    """One scene of the suite: its folder name, its spec as written, and the RunConfig fields it sets."""

    name: str
    spec: str
    data: str  # RunConfig.data
    data_path: str | None  # absolute
    scene_seed: int = 0
    scene_void: bool = False

    def key(self) -> tuple:
        return (self.data, self.data_path, self.scene_seed, self.scene_void)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def parse_scene(text: str) -> SuiteScene:
    """A --scenes value as a SuiteScene; one InputError naming the value otherwise."""
    name, sep, spec = text.partition("=")
    if not sep or ":" in name or "/" in name:  # no NAME= prefix (a path may hold '=')
        name, spec = "", text
    kind, colon, arg = spec.partition(":")
    if kind in ("room", "void") and (colon or kind == "void"):
        arg = arg if colon else "0"
        if not arg.isdigit():
            raise InputError(f"--scenes {text}: {kind}:N takes a scene seed N (a whole number), got '{arg}'")
        seed = int(arg)
        from ..loop.config import check_seed

        check_seed(seed, f"--scenes {text}: the scene seed")
        return SuiteScene(name or f"{kind}{seed}", text, "synthetic", None, seed, kind == "void")
    if kind in PATH_KINDS and colon and arg:
        path = Path(arg).expanduser()
        if not path.exists():
            raise InputError(f"--scenes {text}: {path} does not exist")
        if kind != "nerfstudio" and not path.is_dir():
            raise InputError(f"--scenes {text}: {path} is not a directory")
        path = path.resolve()
        default = path.parent.name if path.is_file() else path.name
        return SuiteScene(name or default, text, kind, str(path))
    raise InputError(f"--scenes: unknown scene '{text}'; a scene is {SCENES_HELP}")


def parse_scenes(values: list[str]) -> list[SuiteScene]:
    if not values:
        raise InputError("--scenes needs at least one scene")
    scenes = [parse_scene(v) for v in values]
    seen: dict[str, SuiteScene] = {}
    for s in scenes:
        if not NAME.fullmatch(s.name) or s.name == "runs":
            raise InputError(f"--scenes {s.spec}: '{s.name}' cannot name a scene's folder (letters, digits, '.', '_', "
                             "'-', not 'runs'); give it a name: NAME=SPEC")
        if s.name in seen:
            raise InputError(f"--scenes names the scene '{s.name}' twice ({seen[s.name].spec} and {s.spec}); "
                             "give one another name: NAME=SPEC")
        if any(t.key() == s.key() for t in seen.values()):
            raise InputError(f"--scenes lists one scene twice: {s.spec}")
        seen[s.name] = s
    return scenes


def development_names(values: list[str], scenes: list[SuiteScene]) -> list[str]:
    """--development values (scene names, or specs as given to --scenes) as scene names."""
    names = []
    for v in values:
        match = [s.name for s in scenes if v in (s.name, s.spec)]
        if not match:
            raise InputError(f"--development {v}: not a scene of this suite (its scenes: {', '.join(s.name for s in scenes)})")
        if match[0] in names:
            raise InputError(f"--development lists the scene '{match[0]}' twice")
        names.append(match[0])
    return names


@dataclass
class SuiteConfig(SweepConfig):
    """A SweepConfig for every scene (its data, data_path, scene_seed and scene_void are set per
    scene; scene_frames applies to the built-in rooms only), the scenes and the development ones."""

    scenes: list[str] | None = None
    """the suite's scenes (SCENES_HELP); None: the stored suite's, for a new one DEFAULT_SCENES"""
    development: list[str] | None = None
    """the scenes on which settings were chosen (names or specs); None: the stored suite's, for a new one none"""
    output: Path = Path("runs/suite")
    """suite directory: OUT/<scene>/ (a compare sweep each), suite-config.json, suite.md, suite.json"""


def check_suite_output(out: Path) -> None:
    """`suite --output` names a suite directory: not a file, a run, a folder in a run, or a compare sweep."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--output {out}: is a file, not a suite directory")
    if (out / "config.json").is_file():
        raise InputError(f"--output {out} holds a run (config.json), not a suite: suite writes a sweep per scene "
                         "there, so choose another --output")
    for d in out.absolute().parents:
        if (d / "config.json").is_file() and (d / "regions.npz").is_file():
            raise InputError(f"--output {out} lies inside the run {d}: choose another --output")
    if not (out / CONFIG).exists() and ((out / "runs").is_dir() or (out / "reduction.json").is_file()):
        raise InputError(f"--output {out} holds a compare sweep (runs/, reduction.json), not a suite: choose another --output")


def read_suite_config(out: Path) -> dict | None:
    path = Path(out) / CONFIG
    if not path.exists():
        return None
    try:
        d = json.loads(path.read_text())
        scenes = [SuiteScene(**s) for s in d["scenes"]]
        development = [str(n) for n in d["development"]]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise InputError(f"{path} is not a suite's config ({type(e).__name__}: {e}); use another --output") from None
    return {"scenes": scenes, "development": development}


def write_suite_config(out: Path, scenes: list[SuiteScene], development: list[str]) -> None:
    atomic_write_json(Path(out) / CONFIG, {"scenes": [s.to_json() for s in scenes], "development": development})


def resolve_suite(config: SuiteConfig) -> tuple[list[SuiteScene], list[str]]:
    """The suite's scenes and development names: the given ones, checked against a stored suite in
    config.output (whose scenes may be added to, never dropped or changed, and whose development
    list is fixed); None takes the stored value (or the default of a new suite)."""
    stored = read_suite_config(config.output)
    given = parse_scenes(list(config.scenes)) if config.scenes is not None else None
    if stored is None:
        scenes = given if given is not None else parse_scenes(list(DEFAULT_SCENES))
        return scenes, development_names(list(config.development or []), scenes)
    where = Path(config.output) / CONFIG
    scenes = list(stored["scenes"])
    for s in scenes:
        if s.data_path is not None and not Path(s.data_path).exists():
            raise InputError(f"{where}: the scene '{s.name}' ({s.spec}) is no longer at {s.data_path}")
    if given is not None:
        by_name, by_stored = {s.name: s for s in given}, {s.name for s in scenes}
        for s in stored["scenes"]:
            if s.name not in by_name:
                raise InputError(f"--scenes leaves out the scene '{s.name}' ({s.spec}) of the suite in {where}; a resumed "
                                 "suite may add scenes but not drop them: list it, or use another --output")
            if by_name[s.name].key() != s.key():
                raise InputError(f"--scenes {by_name[s.name].spec} contradicts the suite in {where} (stored: "
                                 f"{s.name} is {s.spec}); use another --output")
        scenes += [s for s in given if s.name not in by_stored]  # a stored scene under another name: parse_scenes refused it
    development = stored["development"]
    if config.development is not None:
        asked = development_names(list(config.development), scenes)
        if sorted(asked) != sorted(development):
            raise InputError(f"--development contradicts the suite in {where} (stored: {' '.join(development) or 'none'}); "
                             "a suite's development scenes are fixed when it starts: use another --output")
    return scenes, development


def scene_sweep(config: SuiteConfig, scene: SuiteScene) -> SweepConfig:
    """The compare sweep of one scene: every option of the suite, the scene's data, OUT/<scene>."""
    base = {f.name: getattr(config, f.name) for f in dataclasses.fields(SweepConfig)}
    builtin = scene.data == "synthetic"
    base.update(data=scene.data, data_path=None if scene.data_path is None else Path(scene.data_path),
                scene_seed=scene.scene_seed, scene_void=scene.scene_void,
                scene_frames=config.scene_frames if builtin else None, output=Path(config.output) / scene.name)
    return SweepConfig(**base)


def _specs(sweep: SweepConfig):
    return sweep_specs(sweep.base().resolved(), list(sweep.strategies), list(sweep.seeds), list(sweep.granularities),
                       Path(sweep.output))


def suite(config: SuiteConfig, console) -> dict:
    """`semal-plugin suite`: check every scene's sweep, fix the suite's config, run the scenes in
    order (each a compare), and rewrite OUT/suite.{md,json} after each scene."""
    from .report import load_results
    from .suite_report import ROLES, suite_report, write_suite_report

    out = Path(config.output)
    check_suite_output(out)
    scenes, development = resolve_suite(config)
    sweeps = [scene_sweep(config, s) for s in scenes]
    for sweep in sweeps:  # everything checked before anything is written
        sweep.validate()
        check_sweep_output(Path(sweep.output))
        check_runs(_specs(sweep))  # a stored run that is not this sweep's is refused before any trains
    write_suite_config(out, scenes, development)
    entries = [{"name": s.name, "spec": s.spec, "role": "development" if s.name in development else "held_out", "results": None}
               for s in scenes]
    report = None
    for entry, sweep in zip(entries, sweeps):
        console.rule(f"scene {entry['name']} ({entry['spec']}), {ROLES[entry['role']]}")
        compare(sweep, console)
        entry["results"] = load_results([s.output for s in _specs(sweep)])
        report = suite_report(entries)
        write_suite_report(report, out)
    console.print(f"suite report in [bold]{out}[/]: suite.md, suite.json; each scene's sweep in {out}/<scene>/")
    return report
