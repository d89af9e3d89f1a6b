"""Bad input, table-driven: every row must end with exit status 2, exactly one line on stderr that
names the problem (no traceback), and the watched directory byte for byte as it was (absent stays
absent). New flags and file formats add their rows here."""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest

from extras import extra
from scene_files import write_nerfstudio, write_scannet
from semal_plugin.cli.main import main


def cli(args, capsys) -> tuple[int, str]:
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code, capsys.readouterr().err


def snapshot(path: Path | None):
    if path is None or not path.exists():
        return None
    if path.is_file():
        return path.read_bytes()
    return {p.relative_to(path): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@dataclass
class Ctx:
    tmp: Path
    scene: Path  # the tiny built-in room (Replica layout), read-only
    run: Path  # a finished 2-round tiny run, read-only
    request: pytest.FixtureRequest  # for fixtures only some rows need (ns_output)

    def ns_output_copy(self) -> Path:
        """config.yml of a copy of tests/conftest.py's ns-train output (its checkpoint beside it)."""
        src = self.request.getfixturevalue("ns_output").parent
        dst = self.tmp / "ns_output"
        shutil.copytree(src, dst)
        return dst / "config.yml"

    def scene_copy(self) -> Path:
        dst = self.tmp / "scene"
        shutil.copytree(self.scene, dst)
        return dst

    def run_copy(self) -> Path:
        dst = self.tmp / "run"
        shutil.copytree(self.run, dst)
        return dst

    def base(self, out: Path, *extra) -> list:
        return ["run", "--model", "hash_grid", "--preset", "tiny", "--strategy", "random", "--data", "replica",
                "--data-path", self.scene, "--superpixels", "20", "--rounds", "2", "--output", out, "--no-progress", *extra]


@dataclass
class Case:
    id: str
    make: Callable[[Ctx], tuple[list, Path | None]]  # -> (argv, the directory that must not change)
    expect: str  # in the one line of stderr
    extra: str | None = None  # the row needs this extra (tests/extras.py), and its module of the same name
    without: str | None = None  # the command runs as if this module were not installed


def _traj_line(ctx: Ctx, line: int, matrix: np.ndarray):
    scene = ctx.scene_copy()
    traj = scene / "Sequence_1" / "traj_w_c.txt"
    rows = np.loadtxt(traj)
    rows[line] = matrix.reshape(16)
    np.savetxt(traj, rows)
    return ["info", "--data", "replica", "--data-path", scene], scene


def _pose(ctx: Ctx, change) -> np.ndarray:
    pose = np.loadtxt(ctx.scene / "Sequence_1" / "traj_w_c.txt")[3].reshape(4, 4)
    change(pose)
    return pose


def _scene_edit(edit):
    def make(ctx: Ctx):
        scene = ctx.scene_copy()
        edit(scene / "Sequence_1")
        return ["info", "--data", "replica", "--data-path", scene], scene

    return make


def _nerfstudio(change):
    def make(ctx: Ctx):
        root = ctx.tmp / "ns"
        write_nerfstudio(root)
        meta = json.loads((root / "transforms.json").read_text())
        change(meta)
        (root / "transforms.json").write_text(json.dumps(meta))
        return ["info", "--data", "nerfstudio", "--data-path", root], root

    return make


def _scannet(edit):
    def make(ctx: Ctx):
        root = ctx.tmp / "scene0000_00"
        write_scannet(root)
        edit(root)
        return ["info", "--data", "scannet", "--data-path", root], root

    return make


def _run(*extra):
    return lambda ctx: (ctx.base(ctx.tmp / "out", *extra), ctx.tmp / "out")


def _run_nerf(*extra):
    """`run` of the semantic_nerf tiny preset (Ctx.base runs hash_grid)."""
    def make(ctx: Ctx):
        args = ctx.base(ctx.tmp / "out", *extra)
        args[args.index("hash_grid")] = "semantic_nerf"
        return args, ctx.tmp / "out"

    return make


def _config_value(name: str, value):
    def prepare(run: Path):
        d = json.loads((run / "config.json").read_text())
        d[name] = value
        (run / "config.json").write_text(json.dumps(d))

    return prepare


def _truncate(name: str):
    return lambda run: (run / name).write_bytes((run / name).read_bytes()[:100])


def _save_ids(name: str, ids):
    return lambda run: np.save(run / name, np.asarray(ids, np.int64))


def _label_file_value(value: int):
    """Every region of labelling step 0 labelled with class 0, then one pixel of frame 0's file set to `value`."""
    def prepare(run: Path):
        _label_all(run)
        f = sorted((run / "labels").glob("frame_*.npy"))[0]
        a = np.load(f)
        a.flat[0] = value
        np.save(f, a)

    return prepare


def _on_run(prepare, *extra):
    """A command on a copy of the finished run, after `prepare(run_dir)`; RUN and RUN/... name it."""

    def make(ctx: Ctx):
        run = ctx.run_copy()
        prepare(run)
        return [run / a.removeprefix("RUN/") if a.startswith("RUN/") else run if a == "RUN" else a for a in extra], run

    return make


def _compare(*extra):
    return lambda ctx: (["compare", "--model", "hash_grid", "--preset", "tiny", "--data", "replica", "--data-path", ctx.scene,
                         "--rounds", "2", "--superpixels", "20", "--output", ctx.tmp / "sweep", "--no-progress", *extra], ctx.tmp / "sweep")


def _compare_into_suite(ctx: Ctx):
    """`compare --output` at a scene suite's folder (`semal-plugin suite`)."""
    suite = ctx.tmp / "suite"
    suite.mkdir()
    (suite / "suite-config.json").write_text("{}")
    args, _ = _compare()(ctx)
    args[args.index("--output") + 1] = suite
    return args, suite


def _compare_on_run(target: str, *extra):
    """`compare --output` at a copy of the finished run, or at a path in it (`target`: RUN/...)."""
    def make(ctx: Ctx):
        run = ctx.run_copy()
        args, _ = _compare("--strategies", "random", *extra)(ctx)
        args[args.index("--output") + 1] = Path(target.replace("RUN", str(run)))
        return args, run

    return make


def _compare_over_run(prepare, *extra, steps: int = 5):
    """`compare` into a sweep whose run of random, seed 0 is a copy of the finished run, after
    `prepare(run_dir)`; the sweep's config is otherwise that run's (5 steps; 32 pixels per region, as `run`)."""
    def make(ctx: Ctx):
        sweep = ctx.tmp / "sweep"
        shutil.copytree(ctx.run, sweep / "runs" / "superpixel-random-seed0")
        prepare(sweep / "runs" / "superpixel-random-seed0")
        args, _ = _compare("--strategies", "random", "--seeds", "0", "--pixels-per-region", "32", "--model-config.steps", steps, *extra)(ctx)
        return args, sweep

    return make


def _stopped_after_round0(run: Path):
    """The finished 2-round run as it was when it stopped after round 0."""
    m = json.loads((run / "metrics.json").read_text())
    (run / "metrics.json").write_text(json.dumps(m | {"rounds": m["rounds"][:1]}))
    shutil.rmtree(run / "rounds" / "1")


def _write(path: str, text: str):
    return lambda run: (run / path).write_text(text)


def _as_8bit(seq: Path):
    d = cv2.imread(str(seq / "depth" / "depth_5.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(seq / "depth" / "depth_5.png"), (d // 256).astype(np.uint8))


def _odd_frame0(seq: Path):
    im = cv2.imread(str(seq / "rgb" / "rgb_0.png"))
    cv2.imwrite(str(seq / "rgb" / "rgb_0.png"), cv2.resize(im, (im.shape[1] + 2, im.shape[0])))


def _set(key, value, frame=None):
    def change(meta):
        (meta if frame is None else meta["frames"][frame])[key] = value

    return change


def _person_run(ctx: Ctx) -> Path:
    """A person's run (--oracle person) stopped at labelling step 0."""
    out = ctx.tmp / "person"
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in ctx.base(out, "--oracle", "person", "--model-config.steps", "5")])
    assert e.value.code == 0
    return out


def _on_person(prepare, *extra):
    """A command on a person's run stopped at step 0, after `prepare(run_dir)`; PNGS = a label folder."""

    def make(ctx: Ctx):
        run = _person_run(ctx)
        prepare(run)
        return [{"RUN": run, "RUN/f": run / "f", "RUN/mine": run / "mine", "PNGS": ctx.tmp / "pngs"}.get(a, a) for a in extra], run

    return make


def _label_all(run: Path):
    from semal_plugin.labelling.session import open_labelling

    s = open_labelling(run).labeller
    for r in s.region_ids:
        s.label_region(int(s.store.regions.frames[r]), int(r), 0)


def _label_pngs(change):
    """Label PNGs for every frame of step 0 (all class 0), then `change(folder, labelling)`."""

    def prepare(run: Path):
        from semal_plugin.labelling.session import open_labelling

        lab = open_labelling(run)
        folder = run.parent / "pngs"
        folder.mkdir()
        for t in lab.labeller.frames:
            cv2.imwrite(str(folder / f"{lab.frame_names[t]}.png"), np.ones(lab.regions.maps.shape[1:], np.uint8))
        change(folder, lab)

    return prepare


def _png_of_first(image):
    return lambda folder, lab: cv2.imwrite(str(folder / f"{lab.frame_names[lab.labeller.frames[0]]}.png"), image(lab.regions.maps.shape[1:]))


def _users_folder(run: Path):
    """A folder of the user's own files where `label export --output` points."""
    (run / "mine" / "images").mkdir(parents=True)
    (run / "mine" / "images" / "rgb_0.png").write_bytes(b"the user's own image")
    (run / "mine" / "manifest.json").write_text('{"mine": true}')


def _export_then_images_a_file(run: Path):
    """An earlier `label export` of step 0 into RUN/mine whose images/ folder became a file."""
    from semal_plugin.labelling.session import open_labelling
    from semal_plugin.labelling.transfer import export_step

    export_step(open_labelling(run), run / "mine")
    shutil.rmtree(run / "mine" / "images")
    (run / "mine" / "images").write_text("x")


def _jpeg_named_png(folder, lab):
    name = lab.frame_names[lab.labeller.frames[0]]
    cv2.imwrite(str(folder / f"{name}.jpg"), np.ones(lab.regions.maps.shape[1:], np.uint8))
    (folder / f"{name}.jpg").replace(folder / f"{name}.png")


def _folder_named_png(folder, lab):
    path = folder / f"{lab.frame_names[lab.labeller.frames[0]]}.png"
    path.unlink()
    path.mkdir()


def _labels_twice(folder, lab):
    (folder / "SegmentationClass").mkdir()
    name = lab.frame_names[lab.labeller.frames[0]]
    cv2.imwrite(str(folder / "SegmentationClass" / f"{name}.png"), np.full(lab.regions.maps.shape[1:], 2, np.uint8))


def _classes_file(text: str):
    def make(ctx: Ctx):
        (ctx.tmp / "classes.json").write_text(text)
        return ctx.base(ctx.tmp / "out", "--classes", ctx.tmp / "classes.json"), ctx.tmp / "out"

    return make


def _png_of_unselected_frame(folder, lab):
    t = next(t for t in range(lab.regions.maps.shape[0]) if t not in lab.labeller.frames)
    cv2.imwrite(str(folder / f"{lab.frame_names[t]}.png"), np.ones(lab.regions.maps.shape[1:], np.uint8))


def _ns(make_config):
    """`run --model nerfstudio` from an ns-train output made by `make_config(ctx)` -> config.yml."""

    def make(ctx: Ctx):
        out = ctx.tmp / "out"
        return ctx.base(out, "--model", "nerfstudio", "--model-config.nerfstudio-config", make_config(ctx)), out

    return make


def _ns_checkpoint(change):
    """A copy of the ns-train output with its checkpoint's state changed by `change(state)`."""

    def make_config(ctx: Ctx) -> Path:
        import torch

        from semal_plugin.integrations.nerfstudio.loading import checkpoint_globals

        config = ctx.ns_output_copy()
        ckpt = next((config.parent / "nerfstudio_models").glob("step-*.ckpt"))
        with torch.serialization.safe_globals(checkpoint_globals()):
            state = torch.load(ckpt, weights_only=True)
        change(state)
        torch.save(state, ckpt)
        return config

    return make_config


def _widen_first_field_tensor(state):
    key = next(k for k, v in state["pipeline"].items() if k.startswith("_model.field.") and v.ndim == 2)
    state["pipeline"][key] = torch_zeros_like_wider(state["pipeline"][key])


def torch_zeros_like_wider(t):
    import torch

    return torch.zeros(t.shape[0] + 1, *t.shape[1:])


def _nerfacto_output(ctx: Ctx) -> Path:
    """nerfstudio's own nerfacto config, written as ns-train writes it (no semantic head)."""
    from nerfstudio.configs.method_configs import method_configs

    config = method_configs["nerfacto"]
    config.output_dir, config.experiment_name, config.timestamp = ctx.tmp / "outputs", "room", "t"
    config.save_config()
    return config.get_base_dir() / "config.yml"


def _other_classes(ctx: Ctx) -> Path:
    names = json.loads((ctx.scene / "classes.json").read_text())
    path = ctx.tmp / "other-classes.json"
    path.write_text(json.dumps({k: f"other_{v}" for k, v in names.items()}))
    return path


def _bare_scene(ctx: Ctx) -> Path:
    scene = ctx.scene_copy()
    shutil.rmtree(scene / "Sequence_1" / "semantic_class")
    (scene / "classes.json").unlink()
    return scene


def _scene_of_other_kind(run: Path):
    """The run's config pointed at a nerfstudio scene (frames named frame_<i>)."""
    write_nerfstudio(run / "ns_scene")
    _config_value("data", "nerfstudio")(run)
    _config_value("data_path", str(run / "ns_scene" / "transforms.json"))(run)


def _scene_changed(run: Path):
    """The run's scene replaced by another one with other frames (its regions no longer fit)."""
    from scene_files import write_replica

    write_replica(run / "other_scene", n=13)
    _config_value("data_path", str(run / "other_scene"))(run)


def _ns_on_scene(make_scene):
    """`run --model nerfstudio` of the ns-train output (trained on the tiny room) on the scene
    `make_scene(ctx)` -> its folder (issue 29, item 5: a field of another scene is refused)."""

    def make(ctx: Ctx):
        out = ctx.tmp / "out"
        args = ctx.base(out, "--model", "nerfstudio", "--model-config.nerfstudio-config", ctx.ns_output_copy(), "--model-config.steps", "0")
        args[args.index("--data-path") + 1] = make_scene(ctx)
        return args, out

    return make


def _other_room(ctx: Ctx) -> Path:
    from semal_plugin.scene.synthetic import generate_synthetic

    return generate_synthetic(ctx.tmp / "room1", seed=1, width=64, height=48, num_frames=40)


def _room_with_other_images(ctx: Ctx) -> Path:
    """The tiny room's cameras with another room's pictures."""
    scene, other = ctx.scene_copy(), _other_room(ctx)
    shutil.rmtree(scene / "Sequence_1" / "rgb")
    shutil.copytree(other / "Sequence_1" / "rgb", scene / "Sequence_1" / "rgb")
    return scene


def _suite(*extra, prepare=None):
    """`suite` into ctx.tmp/suite (after `prepare(ctx, suite_dir)`); SCENE in `extra` is the tiny room,
    RUN (or RUN/...) a copy of the finished run."""
    def make(ctx: Ctx):
        out = ctx.tmp / "suite"
        run = ctx.run_copy() if any("RUN" in str(a) for a in extra) else None
        if prepare is not None:
            prepare(ctx, out)
        args = [str(a).replace("SCENE", str(ctx.scene)).replace("RUN", str(run)) for a in extra]
        if "--output" not in args:
            args += ["--output", out]
        return ["suite", "--model", "hash_grid", "--preset", "tiny", "--rounds", "2", "--superpixels", "20", "--no-progress",
                "--strategies", "random", *args], out if run is None else run

    return make


def _stored_suite(ctx: Ctx, out: Path):
    """A suite started on the tiny room (as 'a') and room 0, with 'a' its development scene."""
    from semal_plugin.experiments.suite import parse_scenes, write_suite_config

    write_suite_config(out, parse_scenes([f"a=replica:{ctx.scene}", "room:0"]), ["a"])


def _ns_resume(prepare, config=lambda ctx: ctx.ns_output_copy(), *extra):
    """`run --resume` of a copy of a finished 1-round nerfstudio run (the `ns_finished_run` fixture),
    after `prepare(ctx, run)`, with the field `config(ctx)` brought in (issue 29, item 4)."""

    def make(ctx: Ctx):
        run = ctx.tmp / "ns_run"
        shutil.copytree(ctx.request.getfixturevalue("ns_finished_run"), run)
        prepare(ctx, run)
        return ["run", "--resume", run, "--model-config.nerfstudio-config", config(ctx), "--model-config.steps", "0", *extra], run

    return make


def _pool_of(run_of):
    """A copy of the ns-train output whose config.yml says it was trained on the pool of `run_of(ctx)`."""

    def config(ctx: Ctx) -> Path:
        import yaml

        path = ctx.ns_output_copy()
        trainer = yaml.load(path.read_text(), Loader=yaml.Loader)
        trainer.pipeline.datamanager.data = None
        trainer.pipeline.datamanager.dataparser.pool_from = run_of(ctx)
        path.write_text(yaml.dump(trainer))
        return path

    return config


CASES = [
    # scenes: poses that are no rigid transform, incomplete frames, mixed depth encodings
    Case("pose-zeros", lambda c: _traj_line(c, 3, np.zeros((4, 4))), "line 4 (frame 3)"),
    Case("pose-scaled", lambda c: _traj_line(c, 3, _pose(c, lambda p: p[:3, :3].__imul__(2))), "not orthonormal"),
    Case("pose-mirrored", lambda c: _traj_line(c, 3, _pose(c, lambda p: p[:3, 0].__imul__(-1))), "determinant"),
    Case("pose-last-row", lambda c: _traj_line(c, 3, _pose(c, lambda p: p[3].__setitem__(0, 1.0))), "last row"),
    Case("replica-rgb-missing", _scene_edit(lambda s: (s / "rgb" / "rgb_5.png").unlink()), "rgb_5.png: missing"),
    Case("replica-depth-8bit", _scene_edit(_as_8bit), "depth_5.png: depth is 8-bit"),
    Case("replica-odd-frame-0", _scene_edit(_odd_frame0), "rgb_0.png: image size"),
    Case("replica-traj-empty", _scene_edit(lambda s: (s / "traj_w_c.txt").write_text("")), "traj_w_c.txt: the file is empty"),
    Case("scannet-no-intrinsics", _scannet(lambda r: shutil.rmtree(r / "intrinsic")), "intrinsic_color.txt: file not found"),
    Case("scannet-tsv-columns", _scannet(lambda r: (r / "scannetv2-labels.combined.tsv").write_text("a\tb\n1\t2\n")), "has no column id or nyu40id"),
    Case("nerfstudio-negative-fl", _nerfstudio(_set("fl_x", -12.0)), "'fl_x' must be positive"),
    Case("nerfstudio-fl-string", _nerfstudio(_set("fl_x", "12")), "'fl_x' must be a number"),
    Case("nerfstudio-w-zero", _nerfstudio(_set("w", 0)), "'w' must be positive"),
    Case("nerfstudio-frames-ints", _nerfstudio(_set("frames", [1, 2])), "frame 0 is not an object"),
    Case("nerfstudio-file-path-int", _nerfstudio(_set("file_path", 3, frame=0)), "'file_path' must be a file path string"),
    Case("nerfstudio-depth-scale-string", _nerfstudio(_set("depth_unit_scale_factor", "mm")), "'depth_unit_scale_factor' must be a number"),
    Case("nerfstudio-matrix-string", _nerfstudio(_set("transform_matrix", "eye", frame=0)), "'transform_matrix' must be 4 rows"),
    Case("nerfstudio-matrix-ragged", _nerfstudio(_set("transform_matrix", [[1, 0, 0], [0, 1, 0, 0]], frame=1)), "'transform_matrix' must be 4 rows"),
    Case("nerfstudio-matrix-zero", _nerfstudio(_set("transform_matrix", np.zeros((4, 4)).tolist(), frame=1)), "not a rigid camera-to-world"),
    # run options
    Case("superpixels-0", _run("--superpixels", "0"), "--superpixels must be at least 1"),
    # OpenCV's SEEDS segfaults or hangs on a request its block grid cannot hold (loop/regions.py)
    Case("superpixels-beyond-seeds", _run("--superpixels", "2000"), "more than SEEDS can make"),
    Case("image-too-small-for-seeds", _run("--model-config.image-width", "3"), "too small for SEEDS"),
    Case("label-port-too-large", _on_run(lambda r: None, "label", "--run", "RUN", "--port", "70000"), "--port must be 0"),
    Case("label-port-negative", _on_run(lambda r: None, "label", "--run", "RUN", "--port", "-1"), "--port must be 0"),
    Case("output-empty", lambda c: (c.base(""), None), "--output must name a run directory"),
    Case("initial-fraction-all", _run("--initial-fraction", "1"), "--rounds 2 is more than this budget allows"),
    Case("seed-negative", _run("--seed", "-1"), "--seed must be an integer in 0..4294967295"),
    Case("seed-beyond-64-bits", _run("--seed", "18446744073709551616"), "--seed must be an integer in 0..4294967295"),
    Case("scene-seed-negative", _run("--scene-seed", "-1"), "--scene-seed must be an integer in 0..4294967295"),
    # every float of a model config finite, every size in range, before anything is written
    Case("model-config-lr-nan", _run("--model-config.lr", "nan"), "--model-config.lr must be a finite number, got nan"),
    Case("model-config-smoothness-inf", _run("--model-config.semantic-smoothness", "inf"), "--model-config.semantic-smoothness must be a finite"),
    Case("hash-grid-sh-degree-10", _run("--model-config.sh-degree", "10"), "--model-config.sh-degree must be <= 4"),
    Case("hash-grid-num-levels-0", _run("--model-config.num-levels", "0"), "--model-config.num-levels must be >= 1"),
    Case("hash-grid-features-per-level-0", _run("--model-config.features-per-level", "0"), "--model-config.features-per-level must be >= 1"),
    # The occupancy grid's resolution, depth-guided or learned (issue 30).
    Case("grid-resolution-2000", _run_nerf("--model-config.grid-resolution", "2000"), "--model-config.grid-resolution must be <= 1024, got 2000"),
    Case("grid-resolution-1", _run_nerf("--no-depth", "--model-config.grid-resolution", "1"), "--model-config.grid-resolution must be >= 2, got 1"),
    Case("nerf-pos-freqs-negative", _run_nerf("--model-config.pos-freqs", "-1"), "--model-config.pos-freqs must be >= 0"),
    Case("nerf-width-0", _run_nerf("--model-config.width", "0"), "--model-config.width must be >= 1"),
    Case("nerf-depth-negative", _run_nerf("--model-config.depth", "-1"), "--model-config.depth must be >= 1"),
    Case("nerf-rgb-width-0", _run_nerf("--model-config.rgb-width", "0"), "--model-config.rgb-width must be >= 1"),
    Case("nerf-scene-scale-0", _run_nerf("--model-config.scene-scale", "0"), "--model-config.scene-scale must be > 0"),
    Case("nerf-skip-beyond-the-trunk", _run_nerf("--model-config.skips", "99"), "--model-config.skips must name trunk layers"),
    Case("scene-frames-4", _run("--scene-frames", "4"), "--scene-frames must be at least 5"),
    Case("scene-frames-not-builtin", _run("--scene-frames", "900"), "--scene-frames applies to the built-in room"),
    Case("scene-void-not-synthetic", _run("--scene-void"), "--scene-void applies to the built-in room"),
    Case("rounds-0", _run("--rounds", "0"), "--rounds must be at least 1"),
    Case("eval-stride-0", _run("--eval-stride", "0"), "--eval-stride must be at least 1"),
    Case("pixels-per-region-0", _run("--pixels-per-region", "0"), "--pixels-per-region must be positive"),
    Case("image-width-negative", _run("--model-config.image-width", "-2"), "--model-config.image-width must be 0"),
    Case("steps-negative", _run("--model-config.steps", "-1"), "--model-config.steps must be >= 0"),
    Case("lr-zero", _run("--model-config.lr", "0"), "--model-config.lr must be > 0"),
    Case("semantic-smoothness-negative", _run("--model-config.semantic-smoothness", "-1"), "--model-config.semantic-smoothness must be >= 0"),
    Case("smoothness-radius-zero", _run("--model-config.smoothness-radius", "0"), "--model-config.smoothness-radius must be > 0"),
    Case("smoothness-colour-tau-zero", _run("--model-config.smoothness-colour-tau", "0"), "--model-config.smoothness-colour-tau must be > 0"),
    Case("device-cuda", _run("--device", "cuda"), "device 'cuda' is not available"),
    Case("device-mps", _run("--device", "mps"), "device 'mps' is not available"),
    Case("device-unknown", _run("--device", "tpu9"), "unknown device 'tpu9'"),
    Case("model-unknown", lambda c: (c.base(c.tmp / "out") + ["--model", "nerfx"], c.tmp / "out"), "unknown model 'nerfx'"),
    Case("strategy-unknown", _run("--strategy", "maxmn"), "unknown strategy 'maxmn'"),
    Case("preset-unknown", _run("--preset", "huge"), "unknown preset 'huge' for model 'hash_grid'"),
    Case("model-cannot-train", lambda c: (c.base(c.tmp / "out") + ["--model", "onnx"], c.tmp / "out"), "cannot train"),
    # the nerfstudio adapter: nerfstudio missing, ns-train outputs that are none, do not match or have no semantic head
    Case("nerfstudio-not-installed", _run("--model", "nerfstudio"), "needs nerfstudio, which is not installed", without="nerfstudio"),
    Case("nerfstudio-config-missing", _ns(lambda c: c.tmp / "outputs" / "config.yml"), "config.yml: file not found", extra="nerfstudio"),
    Case("nerfstudio-config-not-an-output", _ns(lambda c: (c.tmp / "config.yml").write_text("a: 1\n") and c.tmp / "config.yml"),
         "not a nerfstudio output's config.yml (it holds no TrainerConfig)", extra="nerfstudio"),
    Case("nerfstudio-config-not-yaml", _ns(lambda c: (c.tmp / "config.yml").write_text("a: [\n") and c.tmp / "config.yml"),
         "not a nerfstudio output's config.yml (", extra="nerfstudio"),
    Case("nerfstudio-no-semantic-head", _ns(_nerfacto_output), "model 'nerfacto' (NerfactoModelConfig) has no semantic head", extra="nerfstudio"),
    Case("nerfstudio-no-checkpoint", _ns(lambda c: ([p.unlink() for p in (c.ns_output_copy().parent / "nerfstudio_models").iterdir()],
                                                    c.tmp / "ns_output" / "config.yml")[1]), "no checkpoint in", extra="nerfstudio"),
    Case("nerfstudio-checkpoint-garbage", _ns(lambda c: ([p.write_bytes(b"not a checkpoint") for p in (c.ns_output_copy().parent / "nerfstudio_models").iterdir()],
                                                         c.tmp / "ns_output" / "config.yml")[1]), "not a readable nerfstudio checkpoint", extra="nerfstudio"),
    Case("nerfstudio-checkpoint-mismatch", _ns(_ns_checkpoint(_widen_first_field_tensor)), "does not match the model of config.yml", extra="nerfstudio"),
    Case("nerfstudio-checkpoint-incomplete", _ns(_ns_checkpoint(lambda st: st["pipeline"].pop(next(k for k in st["pipeline"] if k.startswith("_model.field."))))),
         "does not match the model of config.yml (it lacks 1 of its tensors", extra="nerfstudio"),
    Case("nerfstudio-other-classes", lambda c: (_ns(lambda c: c.ns_output_copy())(c)[0] + ["--classes", _other_classes(c)], c.tmp / "out"),
         "are not the scene's 25 (other_wall", extra="nerfstudio"),
    Case("nerfstudio-field-of-another-room", _ns_on_scene(_other_room), "a field of another scene, not of the scene it is asked to score",
         extra="nerfstudio"),
    Case("nerfstudio-field-other-images", _ns_on_scene(_room_with_other_images), "is not the scene's frame", extra="nerfstudio"),
    # a field trained with ns-train chooses a resumed run's next round (issue 29, item 4)
    Case("resume-field-option-of-another-model", _on_run(lambda r: None, "run", "--resume", "RUN", "--model-config.nerfstudio-config", "x.yml"),
         "--model-config.nerfstudio-config is not an option of model 'hash_grid', which the resumed run trains"),
    Case("resume-field-all-rounds-finished", _ns_resume(lambda c, r: None), "has finished all its 1 rounds: pass --rounds 2", extra="nerfstudio"),
    Case("resume-field-round-chose-already", _ns_resume(lambda c, r: shutil.copy(r / "initial.npy", r / "rounds" / "0" / "selected.npy"),
                                                        lambda c: c.ns_output_copy(), "--rounds", "2"),
         "round 0 of", extra="nerfstudio"),
    Case("resume-field-not-trained-on-the-pool", _ns_resume(lambda c, r: None, lambda c: c.ns_output_copy(), "--rounds", "2"),
         "(all of its labels), not on the labelled pool of", extra="nerfstudio"),
    Case("resume-field-pool-of-another-run", _ns_resume(lambda c, r: None, _pool_of(lambda c: c.run), "--rounds", "2"),
         "trained on the labelled pool of", extra="nerfstudio"),
    Case("export-nerfstudio-of-a-built-in-field", _on_run(lambda r: None, "export", "--run", "RUN", "--nerfstudio"),
         "--nerfstudio writes nerfstudio fields as ns-train outputs, and this run's 'hash_grid' field is no nerfstudio model"),
    # run directories
    Case("output-a-file", lambda c: ((c.tmp / "f").write_text("x"), c.base(c.tmp / "f"))[1:] + (c.tmp / "f",), "is a file"),
    Case("output-unwritable", lambda c: (c.base("/proc/semal-plugin-test/run"), None), "cannot create the run directory"),
    Case("output-old-run-without-config", _on_run(lambda r: (r / "config.json").unlink(), "run", "--model", "hash_grid", "--preset", "tiny",
         "--strategy", "coreset", "--superpixels", "20", "--rounds", "2", "--output", "RUN", "--no-progress"), "holds files but no run"),
    Case("output-holds-a-run", _on_run(lambda r: None, "run", "--model", "hash_grid", "--preset", "tiny", "--superpixels", "20",
         "--rounds", "2", "--output", "RUN", "--no-progress"), "already holds a run"),
    Case("resume-a-file", lambda c: ((c.tmp / "f").write_text("x"), ["run", "--resume", c.tmp / "f"])[1:] + (c.tmp / "f",), "not a run directory"),
    Case("resume-missing", lambda c: (["run", "--resume", c.tmp / "nope"], c.tmp / "nope"), "not a run directory"),
    Case("resume-config-list", _on_run(_write("config.json", "[]"), "run", "--resume", "RUN"), "not a valid run config"),
    Case("resume-config-rounds-a-word", _on_run(_config_value("rounds", "two"), "run", "--resume", "RUN"), "'rounds' must be int, got \"two\""),
    Case("resume-field-truncated", _on_run(_truncate("rounds/1/field.ckpt"), "run", "--resume", "RUN", "--rounds", "3"), "rounds/1/field.ckpt"),
    Case("resume-regions-truncated", _on_run(_truncate("regions.npz"), "run", "--resume", "RUN", "--rounds", "3"), "regions.npz: not a readable region file"),
    Case("label-regions-truncated", _on_person(_truncate("regions.npz"), "label", "--run", "RUN"), "regions.npz: not a readable region file"),
    Case("person-label-file-class-outside", _on_person(_label_file_value(77), "run", "--resume", "RUN"), "holds the value 77, but the run has"),
    Case("resume-metrics-empty", _on_run(_write("metrics.json", "{}"), "run", "--resume", "RUN"), "not a semal-plugin metrics file"),
    Case("resume-metrics-not-json", _on_run(_write("metrics.json", "{"), "run", "--resume", "RUN"), "metrics.json: not valid JSON"),
    Case("resume-other-strategy", _on_run(lambda r: None, "run", "--resume", "RUN", "--strategy", "coreset"), "--strategy contradicts the run"),
    Case("resume-other-model-config", _on_run(lambda r: None, "run", "--resume", "RUN", "--model-config.steps", "3"), "--model-config.steps contradicts the run"),
    Case("compare-output-a-suite", _compare_into_suite, "holds a scene suite (suite-config.json)"),
    Case("resume-without-depth", _on_run(lambda r: None, "run", "--resume", "RUN", "--no-depth"), "--depth contradicts the run"),
    Case("scene-void-on-a-scene-from-disk", lambda c: (c.base(c.tmp / "out", "--data", "synthetic", "--scene-void"), c.tmp / "out"),
         "--scene-void applies to the built-in room (--data synthetic without --data-path)"),
    Case("resume-fewer-rounds", _on_run(lambda r: None, "run", "--resume", "RUN", "--rounds", "1"), "has 2 finished rounds"),
    Case("resume-fewer-rounds-than-stored", _on_run(_stopped_after_round0, "run", "--resume", "RUN", "--rounds", "1"),
         "was started with 2 rounds and --resume only adds rounds: --rounds 1 would remove some"),
    Case("export-not-a-run", lambda c: ((c.tmp / "d").mkdir(), ["export", "--run", c.tmp / "d"])[1:] + (c.tmp / "d",), "not a run directory (no config.json)"),
    Case("export-round-missing", _on_run(lambda r: None, "export", "--run", "RUN", "--round", "7"), "rounds with a selection are 0"),
    # sweeps: every name and value checked before anything is trained or written
    Case("compare-misspelled", _compare("--strategies", "random", "maxmn"), "unknown strategy 'maxmn'"),
    Case("info-scene-seed-negative", lambda c: (["info", "--scene-seed", "-1"], None), "--scene-seed must be an integer in 0.."),
    Case("bench-select-no-regions", lambda c: (["bench", "select", "--regions", "0", "--k", "0"], None), "--regions must be at least 2"),
    Case("bench-select-k-beyond-regions", lambda c: (["bench", "select", "--regions", "10", "--k", "11"], None), "--k must be at most --regions"),
    Case("bench-train-steps-negative", lambda c: (["bench", "train", "--steps", "-1"], None), "--steps must be at least 1"),
    Case("bench-render-no-rays", lambda c: (["bench", "render", "--rays", "0"], None), "--rays must be at least 1"),
    Case("bench-train-scene-frames-2", lambda c: (["bench", "train", "--scene-frames", "2"], None), "--scene-frames must be at least 5"),
    Case("bench-train-data-without-path", lambda c: (["bench", "train", "--data", "replica"], None), "--data replica needs a path"),
    Case("bench-render-scene-missing", lambda c: (["bench", "render", "--data", "replica", "--data-path", c.tmp / "nope"], None), "nope: directory not found"),
    Case("bench-export-not-a-run", lambda c: (["bench", "export", "--run", c.tmp / "nope"], None), "nope: not a run directory"),
    Case("bench-export-round-without-field", _on_run(lambda r: None, "bench", "export", "--run", "RUN", "--round", "5"), "round 5 has no trained field"),
    # the contract suites: a name that is not installed is bad input, not a failed check
    Case("check-adapter-unknown", lambda c: (["check-adapter", "no_such_model"], None), "unknown model 'no_such_model': available are"),
    Case("check-adapter-unknown-preset", lambda c: (["check-adapter", "hash_grid", "--preset", "nope"], None), "unknown preset 'nope' for model 'hash_grid'"),
    Case("check-adapter-device-missing", lambda c: (["check-adapter", "hash_grid", "--device", "cuda:7"], None), "device 'cuda:7' is not available"),
    Case("check-strategy-unknown", lambda c: (["check-strategy", "maxmn"], None), "unknown strategy 'maxmn': available are"),
    Case("compare-no-strategies", _compare("--strategies"), "--strategies needs at least one value"),
    Case("compare-seed-twice", _compare("--strategies", "random", "--seeds", "0", "0"), "--seeds lists a value twice"),
    Case("compare-workers-0", _compare("--strategies", "random", "--workers", "0"), "--workers must be at least 1"),
    Case("compare-rounds-0", _compare("--strategies", "random", "--rounds", "0"), "--rounds must be at least 1"),
    Case("compare-seed-negative", _compare("--strategies", "random", "--seeds", "-1"), "--seeds must be an integer in 0..4294967295"),
    Case("compare-seed-beyond-64-bits", _compare("--strategies", "random", "--seeds", "18446744073709551616"), "--seeds must be an integer in 0.."),
    Case("compare-address-without-ray", _compare("--strategies", "random", "--address", "auto"), "--address names a Ray cluster"),
    Case("compare-output-a-run", _compare_on_run("RUN"), "holds a run (config.json), not a sweep"),
    Case("compare-output-inside-a-run", _compare_on_run("RUN/rounds"), "lies inside the run"),
    Case("compare-output-a-file", _compare_on_run("RUN/config.json"), "config.json: is a file, not a sweep directory"),
    Case("compare-over-a-run-of-other-steps", _compare_over_run(lambda r: None, steps=7),
         "superpixel-random-seed0/config.json: model_config.steps is 5, this sweep asks for 7; use another --output"),
    Case("compare-over-a-run-of-more-rounds", _compare_over_run(_config_value("rounds", 3)),
         "superpixel-random-seed0/config.json: rounds is 3, this sweep asks for 2; a sweep adds rounds to its runs but never removes them"),
    Case("compare-ray-over-a-run-of-other-steps", _compare_over_run(lambda r: None, "--backend", "ray", steps=7),
         "model_config.steps is 5, this sweep asks for 7", extra="ray"),
    Case("compare-cpus-per-run-0", _compare("--strategies", "random", "--backend", "ray", "--cpus-per-run", "0"), "--cpus-per-run must be positive"),
    # a person in the loop: runs, the labelling page and label PNGs from other tools
    Case("person-resume-unlabelled", _on_person(lambda r: None, "run", "--resume", "RUN"), "regions of labelling step 0 are not labelled yet"),
    Case("allow-partial-ground-truth", _run("--allow-partial"), "--allow-partial applies only to --oracle person"),
    Case("classes-file-missing", lambda c: (c.base(c.tmp / "out", "--classes", c.tmp / "nope.json"), c.tmp / "out"), "--classes file not found"),
    Case("classes-for-synthetic", lambda c: (c.base(c.tmp / "out", "--data", "synthetic", "--classes", c.scene / "classes.json"), c.tmp / "out"),
         "--classes applies to --data replica or nerfstudio"),
    Case("person-scene-without-classes", lambda c: (c.base(c.tmp / "out", "--data-path", _bare_scene(c), "--oracle", "person"), c.tmp / "out"),
         "so its classes must come from --classes"),
    Case("label-ground-truth-run", _on_run(lambda r: None, "label", "--run", "RUN"), "its labels come from the scene"),
    Case("label-not-a-run", lambda c: ((c.tmp / "d").mkdir(), ["label", "--run", c.tmp / "d"])[1:] + (c.tmp / "d",), "not a run directory (no config.json)"),
    Case("label-every-step-labelled", _on_person(_label_all, "label", "--run", "RUN"), "is at no labelling step"),
    Case("label-step-missing", _on_person(lambda r: None, "label", "--run", "RUN", "--round", "5"), "there is no labelling step 5"),
    # --host opens the page beyond this machine only where it names one of its addresses (docs/labelling.md#security)
    Case("label-host-not-this-machine", _on_person(lambda r: None, "label", "--run", "RUN", "--host", "192.0.2.1", "--port", "0"),
         "cannot serve on 192.0.2.1:0"),
    Case("label-host-unknown-name", _on_person(lambda r: None, "label", "--run", "RUN", "--host", "not-a-host.invalid", "--port", "0"),
         "pass another --host"),
    Case("label-export-to-a-file", _on_person(lambda r: (r / "f").write_text("x"), "label", "export", "--run", "RUN", "--output", "RUN/f"),
         "is a file, not a folder"),
    Case("label-export-over-users-files", _on_person(_users_folder, "label", "export", "--run", "RUN", "--output", "RUN/mine"),
         "holds files that are not an export of this run"),
    Case("label-import-jpeg-named-png", _on_person(_label_pngs(_jpeg_named_png), "label", "import", "--run", "RUN", "--labels", "PNGS"),
         "is not a PNG file"),
    Case("label-import-folder-named-png", _on_person(_label_pngs(_folder_named_png), "label", "import", "--run", "RUN", "--labels", "PNGS"),
         "file not found"),
    Case("label-import-frame-twice", _on_person(_label_pngs(_labels_twice), "label", "import", "--run", "RUN", "--labels", "PNGS"),
         "has labels in"),
    Case("classes-name-not-a-string", _classes_file('{"3": 5}'), "the name of class 3 must be a non-empty string"),
    Case("classes-empty", _classes_file("{}"), "names no class"),
    Case("label-import-no-folder", _on_person(lambda r: None, "label", "import", "--run", "RUN", "--labels", "PNGS"), "not a folder of label PNGs"),
    Case("label-import-wrong-size", _on_person(_label_pngs(_png_of_first(lambda hw: np.ones((hw[0], hw[1] + 3), np.uint8))), "label", "import",
         "--run", "RUN", "--labels", "PNGS"), "the label image is 67x48 but the run's frames are 64x48"),
    Case("label-import-class-outside", _on_person(_label_pngs(_png_of_first(lambda hw: np.full(hw, 99, np.uint8))), "label", "import",
         "--run", "RUN", "--labels", "PNGS"), "value 99 at pixel"),
    # export labels: the labelled scene
    Case("export-labels-format-the-scene-cannot-take", _on_run(_scene_of_other_kind, "export", "labels", "--run", "RUN", "--format", "replica"),
         "names frames by number, but frame 'frame_1' of this nerfstudio scene has none"),
    Case("export-labels-round-without-field", _on_run(lambda r: None, "export", "labels", "--run", "RUN", "--round", "5"),
         "round 5 has no trained field"),
    Case("export-labels-trajectory-malformed", _on_run(lambda r: (r / "views.txt").write_text("1 0 0 0\n"), "export", "labels", "--run", "RUN",
                                                       "--frames", "RUN/views.txt"), "expected one flattened 4x4 matrix (16 numbers) per line"),
    Case("export-labels-trajectory-not-rigid", _on_run(lambda r: (r / "views.txt").write_text(" ".join(["2"] * 16) + "\n"), "export", "labels",
                                                       "--run", "RUN", "--frames", "RUN/views.txt"), "views.txt, line 1: the pose"),
    Case("export-labels-trajectory-missing", _on_run(lambda r: None, "export", "labels", "--run", "RUN", "--frames", "RUN/views.txt"),
         "views.txt: file not found"),
    Case("export-labels-output-holds-files", _on_run(lambda r: None, "export", "labels", "--run", "RUN", "--output", "RUN/rounds"),
         "the folder already holds files"),
    Case("export-labels-output-a-file", _on_run(lambda r: None, "export", "labels", "--run", "RUN", "--output", "RUN/config.json"),
         "--output is a file, not a folder"),
    Case("export-labels-voxel-0", _on_run(lambda r: None, "export", "labels", "--run", "RUN", "--voxel", "0"), "--voxel must be a positive size"),
    Case("export-labels-scene-moved", _on_run(_config_value("data_path", "/nonexistent/scene"), "export", "labels", "--run", "RUN"),
         "/nonexistent/scene: directory not found"),
    Case("export-labels-scene-changed", _on_run(_scene_changed, "export", "labels", "--run", "RUN"), "the scene moved or changed since the run"),
    Case("view-neither-run-nor-labels", lambda c: (["view"], None), "view takes one of --run DIR"),
    Case("view-run-and-labels", _on_run(lambda r: None, "view", "--run", "RUN", "--labels", "RUN"), "view takes one of --run DIR"),
    Case("view-labels-not-an-export", _on_run(lambda r: None, "view", "--labels", "RUN"), "not an `export labels` folder (it has no legend.json)"),
    Case("view-labels-with-round", _on_run(lambda r: None, "view", "--labels", "RUN", "--round", "1"), "--round goes with --run"),
    Case("label-import-unselected-frame", _on_person(_label_pngs(_png_of_unselected_frame), "label", "import", "--run", "RUN", "--labels", "PNGS"),
         "has no regions to label in step 0"),
    # export selection: never over a file or a folder it did not write (tools/export.py check_export_dir)
    Case("export-selection-output-a-file", _on_run(lambda r: None, "export", "--run", "RUN", "--output", "RUN/config.json"),
         "config.json: --output is a file, not a folder"),
    Case("export-selection-over-users-files", _on_run(lambda r: None, "export", "selection", "--run", "RUN", "--output", "RUN/rounds"),
         "holds files that are not an export of round 0 of this run"),
    # a person's run checked as it is opened, whatever command opens it
    Case("person-resume-partial-regions-truncated", _on_person(_truncate("regions.npz"), "run", "--resume", "RUN", "--allow-partial"),
         "regions.npz: not a readable region file"),
    Case("label-serve-class-outside", _on_person(_label_file_value(77), "label", "--run", "RUN", "--round", "0", "--port", "0"),
         "holds the value 77, but the run has"),
    Case("label-export-class-outside", _on_person(_label_file_value(77), "label", "export", "--run", "RUN", "--round", "0", "--output", "RUN/f"),
         "holds the value 77, but the run has"),
    Case("label-host-ipv6-not-this-machine", _on_person(lambda r: None, "label", "--run", "RUN", "--host", "2001:db8::1", "--port", "0"),
         "pass another --host"),
    Case("resume-initial-region-outside", _on_run(_save_ids("initial.npy", [10**6]), "run", "--resume", "RUN", "--rounds", "3"),
         "initial.npy: region id 1000000 is not one of the run's"),
    Case("resume-selection-labelled-before", _on_run(lambda r: _save_ids("rounds/0/selected.npy", np.load(r / "initial.npy")[:2])(r),
                                                     "run", "--resume", "RUN", "--rounds", "3"), "was labelled in an earlier step already"),
    Case("export-pool-truncated", _on_run(_truncate("pool.npz"), "export", "--run", "RUN", "--output", "RUN/f"), "pool.npz: not a readable pool file"),
    Case("replica-rgb-corrupt", _scene_edit(lambda s: (s / "rgb" / "rgb_0.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"0" * 50)),
         "rgb_0.png: cannot decode the image"),  # OpenCV's own log line stays silent (tests/scene/test_read_image.py)
    Case("label-export-images-a-file", _on_person(_export_then_images_a_file, "label", "export", "--run", "RUN", "--output", "RUN/mine"),
         "mine/images: is a file where the export writes a folder"),
    # suite: the scene suite
    Case("suite-unknown-scene", _suite("--scenes", "replica:SCENE", "kitchen:SCENE"), "--scenes: unknown scene 'kitchen:"),
    Case("suite-scene-path-missing", _suite("--scenes", "replica:/nonexistent/scene"), "--scenes replica:/nonexistent/scene: /nonexistent/scene does not exist"),
    Case("suite-scene-twice", _suite("--scenes", "replica:SCENE", "b=replica:SCENE"), "--scenes lists one scene twice: b=replica:"),
    Case("suite-development-not-a-scene", _suite("--scenes", "replica:SCENE", "--development", "office"),
         "--development office: not a scene of this suite"),
    Case("suite-resumed-other-development", _suite("--development", "room0", prepare=_stored_suite),
         "--development contradicts the suite in"),
    Case("suite-resumed-drops-a-scene", _suite("--scenes", "a=replica:SCENE", prepare=_stored_suite),
         "--scenes leaves out the scene 'room0' (room:0) of the suite in"),
    Case("suite-config-not-json", _suite(prepare=lambda ctx, out: (out.mkdir(), (out / "suite-config.json").write_text("{"))),
         "suite-config.json is not a suite's config"),
    Case("suite-output-a-run", _suite("--scenes", "replica:SCENE", "--output", "RUN"), "holds a run (config.json), not a suite"),
    Case("suite-output-a-file", _suite("--scenes", "replica:SCENE", "--output", "RUN/config.json"), "config.json: is a file, not a suite directory"),
    Case("suite-output-a-compare-sweep", _suite("--scenes", "replica:SCENE", prepare=lambda ctx, out: (out / "runs").mkdir(parents=True)),
         "holds a compare sweep (runs/, reduction.json), not a suite"),
    Case("suite-option-for-every-scene", _suite("--scenes", "replica:SCENE", "--strategies", "random", "maxmn"), "unknown strategy 'maxmn'"),
]


@pytest.fixture(scope="module")
def ns_finished_run(tiny_scene_dir, tmp_path_factory):
    """A finished 1-round tiny `nerfstudio` run on the tiny room (rows of issue 29, item 4)."""
    out = tmp_path_factory.mktemp("ns_finished") / "run"
    args = ["run", "--model", "nerfstudio", "--preset", "tiny", "--strategy", "random", "--data", "replica", "--data-path",
            tiny_scene_dir, "--superpixels", "20", "--rounds", "1", "--output", out, "--no-progress", "--model-config.steps", "2"]
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    assert e.value.code == 0
    return out


@pytest.fixture(scope="module")
def finished_run(tiny_scene_dir, tmp_path_factory, capsys_module=None):
    out = tmp_path_factory.mktemp("finished") / "run"
    args = ["run", "--model", "hash_grid", "--preset", "tiny", "--strategy", "random", "--data", "replica", "--data-path",
            tiny_scene_dir, "--superpixels", "20", "--rounds", "2", "--output", out, "--no-progress", "--model-config.steps", "5"]
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    assert e.value.code == 0
    return out


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_one_sentence_exit_2_and_nothing_written(case, tiny_scene_dir, finished_run, tmp_path, capsys, request, monkeypatch):
    if case.extra:
        extra(case.extra, case.extra)
    ctx = Ctx(tmp_path, tiny_scene_dir, finished_run, request)
    args, watched = case.make(ctx)
    before = snapshot(watched)
    run_before = snapshot(finished_run)
    if case.without:
        monkeypatch.setitem(sys.modules, case.without, None)  # `import` of it raises ImportError
    code, err = cli(args, capsys)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("semal-plugin: error:") and case.expect in lines[0], lines[0]
    assert snapshot(watched) == before
    assert snapshot(finished_run) == run_before


def test_the_table_has_distinct_rows():
    assert len({c.id for c in CASES}) == len(CASES)
