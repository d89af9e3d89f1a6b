"""The `semal-data` dataparser: a scene read through nerfstudio's own dataset class and cameras
comes back as semal-plugin holds it, and --pool-from gives a run's labelled pool only.
(tests/conftest.py's `ns_output` runs `ns-train semantic-nerfw ... semal-data` on it.)"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from extras import extra

extra("nerfstudio", "nerfstudio")

from nerfstudio.data.datasets.semantic_dataset import SemanticDataset  # noqa: E402

from semal_plugin.cli.main import main  # noqa: E402
from semal_plugin.geometry.rays import pixel_rays  # noqa: E402
from semal_plugin.loop.oracle import GroundTruthOracle  # noqa: E402
from semal_plugin.loop.pool import LabelledPool  # noqa: E402
from semal_plugin.loop.regions import Regions  # noqa: E402
from semal_plugin.integrations.nerfstudio.dataparser import SemalDataParserConfig  # noqa: E402
from semal_plugin.integrations.nerfstudio.frame import UNLABELLED  # noqa: E402
from semal_plugin.scene import load_scene  # noqa: E402


def outputs(split: str, **config):
    return SemalDataParserConfig(**config).setup().get_dataparser_outputs(split=split)


def test_a_scene_round_trips_through_nerfstudios_dataset_and_cameras(tiny_scene_dir):
    scene = load_scene("replica", tiny_scene_dir)
    train = outputs("train", data=tiny_scene_dir, kind="replica")
    assert len(outputs("test", data=tiny_scene_dir, kind="replica").image_filenames) == len(scene.test_ids)
    semantics = train.metadata["semantics"]
    assert semantics.classes == [*scene.class_names, UNLABELLED] and semantics.mask_classes == [UNLABELLED]
    dataset = SemanticDataset(train)
    T, s = train.dataparser_transform.double().numpy(), float(train.dataparser_scale)
    w, h = scene.image_size
    u, v = np.array([0, 13, w - 1]), np.array([0, 29, h - 1])
    for i, frame in enumerate(scene.train_ids[:3]):
        item = dataset[i]
        assert np.array_equal(item["image"].numpy(), scene.images[frame].astype(np.float32) / 255)
        lab = scene.labels[frame]
        assert np.array_equal(item["semantics"][..., 0].numpy(), np.where(lab >= 0, lab, scene.num_classes))
        assert np.array_equal(item["mask"][..., 0].numpy(), lab >= 0)  # void: out of every nerfstudio loss
        # nerfstudio's rays through pixels (u, v), mapped back to the scene's world, are ours.
        rays = train.cameras.generate_rays(camera_indices=i, coords=torch.tensor(np.stack([v, u], -1) + 0.5, dtype=torch.float32))
        o = (rays.origins.double().numpy() / s - T[:, 3]) @ T[:, :3]
        d = rays.directions.double().numpy() @ T[:, :3]
        o_ref, d_ref = pixel_rays(scene.intrinsics[frame], scene.poses[frame], u, v)
        np.testing.assert_allclose(o, o_ref, atol=1e-5)
        np.testing.assert_allclose(d, d_ref / np.linalg.norm(d_ref, axis=1, keepdims=True), atol=1e-5)
    # The scene fits nerfstudio's box: sensor-depth points of the training frames land in [-1, 1]^3.
    frame = scene.train_ids[0]
    o_ref, d_ref = pixel_rays(scene.intrinsics[frame], scene.poses[frame], u, v)
    pts = o_ref + scene.depths[frame][v, u][:, None] * d_ref
    assert (np.abs(s * (pts @ T[:, :3].T + T[:, 3])) <= 1 + 1e-5).all()


@pytest.fixture(scope="module")
def finished_run(tiny_scene_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("pool") / "run"
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in ["run", "--model", "hash_grid", "--preset", "tiny", "--strategy", "random", "--data", "replica",
                               "--data-path", tiny_scene_dir, "--superpixels", "20", "--rounds", "2", "--output", out,
                               "--no-progress", "--model-config.steps", "5"]])
    assert e.value.code == 0
    return out


def test_pool_from_a_run_labels_only_its_pool(finished_run, tiny_scene_dir):
    scene = load_scene("replica", tiny_scene_dir)
    regions = Regions.load(finished_run / "regions.npz")
    round_of = LabelledPool.load(finished_run / "pool.npz").round_of
    for pool_round in (0, None):
        kept = round_of if pool_round is None else np.where(round_of <= pool_round, round_of, -1)
        expect = GroundTruthOracle(scene.labels[scene.train_ids], regions).label_maps(LabelledPool(len(kept), kept))
        dataset = SemanticDataset(outputs("train", pool_from=finished_run, pool_round=pool_round))
        got = np.stack([dataset[i]["semantics"][..., 0].numpy() for i in range(len(dataset))])
        assert np.array_equal(got, np.where(expect >= 0, expect, scene.num_classes))
        print(f"pool round {pool_round}: {(expect >= 0).mean():.3f} of the training pixels labelled")
    assert (round_of == 1).any() and (round_of == 0).any()
    test = SemanticDataset(outputs("test", pool_from=finished_run))
    assert np.array_equal(test[0]["semantics"][..., 0].numpy() < scene.num_classes, scene.labels[scene.test_ids[0]] >= 0)


def test_downscale_factor_gives_the_scene_at_that_size(tiny_scene_dir):
    """`ns-render --downscale-factor 2` sets the dataparser's downscale_factor: the frames and their
    cameras are the scene's resized to half its width and height."""
    scene = load_scene("replica", tiny_scene_dir)
    small = scene.resized(32, 24)
    out = outputs("train", data=tiny_scene_dir, kind="replica", downscale_factor=2.0)
    dataset = SemanticDataset(out)
    assert dataset[0]["image"].shape == (24, 32, 3)
    assert np.array_equal(dataset[1]["image"].numpy(), small.images[small.train_ids[1]].astype(np.float32) / 255)
    K = small.intrinsics[small.train_ids]
    np.testing.assert_allclose(out.cameras.fx[:, 0].numpy(), K[:, 0, 0], rtol=1e-6)
    np.testing.assert_allclose(out.cameras.cy[:, 0].numpy(), K[:, 1, 2], rtol=1e-6)
    assert int(out.cameras.width[0]) == 32 and int(out.cameras.height[0]) == 24


def test_the_built_in_room_takes_its_seed_and_frame_count():
    out = outputs("train", kind="synthetic", scene_seed=1, scene_frames=10, downscale_factor=8.0)
    scene = load_scene("synthetic", None, seed=1, num_frames=10)
    assert len(out.image_filenames) == len(scene.train_ids) == 2  # every 5th of 10 frames
    T, s = out.dataparser_transform.double().numpy(), float(out.dataparser_scale)
    position = (out.cameras.camera_to_worlds[:, :, 3].double().numpy() / s - T[:, 3]) @ T[:, :3]
    np.testing.assert_allclose(position, scene.poses[scene.train_ids, :3, 3], atol=1e-5)
    other = load_scene("synthetic", None, seed=0, num_frames=10)
    assert np.abs(other.poses[other.train_ids, :3, 3] - position).max() > 0.1  # seed 1's room, not seed 0's


def test_a_run_directory_names_its_experiment_and_is_read_as_its_pool(finished_run):
    import tyro
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion

    for args in (["semal-nerf-tiny", "semal-data", "--pool-from", str(finished_run)],
                 ["semantic-nerfw", "--data", str(finished_run), "semal-data"]):
        config = tyro.cli(AnnotatedBaseConfigUnion, args=args)
        if config.data:  # what train.main does with --data
            config.pipeline.datamanager.data = config.data
        config.set_experiment_name()
        assert config.experiment_name == finished_run.name, args
    pooled = SemanticDataset(outputs("train", pool_from=finished_run))
    as_data = SemanticDataset(outputs("train", data=finished_run))
    assert np.array_equal(pooled[2]["semantics"].numpy(), as_data[2]["semantics"].numpy())
    assert (pooled[2]["semantics"] == len(pooled.semantics.classes) - 1).any()  # unlabelled pixels there
