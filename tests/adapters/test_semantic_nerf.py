"""The Semantic-NeRF adapter: the paper preset's exact configuration and network, the fused network
held to the plain one, its training path, held-out quality of the tiny preset and network-level ONNX export (adapters/semantic_nerf.py).
What every adapter must do (seeds, render shapes, checkpoints, labels spreading) is
tests/adapters/test_contract.py's."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from semal_plugin.adapters.semantic_nerf import (
    FusedSemanticNeRFNet,
    SemanticNeRF,
    SemanticNeRFNet,
    band_major_columns,
    band_major_encoding,
    padded_width,
    positional_encoding,
)
from semal_plugin.scene.synthetic import synthetic_scene
from semal_plugin.loop.metrics import compute_metrics
from semal_plugin.field.renderer import activate_density

CPU = torch.device("cpu")
PAPER = SemanticNeRF.presets["paper"]


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    # The test machine's 2 cores are shared: two OpenMP threads on a busy box run ~10x slower than one.
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return synthetic_scene(seed=0, width=48, height=36, num_frames=30, cache_dir=tmp_path_factory.mktemp("synthetic"))


@pytest.fixture(scope="module")
def trained(scene):
    field = SemanticNeRF.create(scene, SemanticNeRF.preset("tiny"), CPU, seed=0)
    stats = field.fit(scene, scene.labels[scene.train_ids], progress=False)
    return field, stats


def _predict(field, scene, frames):
    return np.stack([field.render_frame(scene, int(f)).logits.argmax(-1).reshape(scene.labels.shape[1:]).numpy() for f in frames])


def test_paper_preset_is_the_reference_configuration():
    assert tuple(SemanticNeRF.presets) == ("tiny", "fast", "paper")
    c = PAPER
    assert (c.pos_freqs, c.dir_freqs, c.scene_scale) == (10, 4, 10.0)
    assert (c.depth, c.width, c.skips, c.rgb_width, c.semantic_width) == (8, 256, (4,), 128, 128)
    assert (c.n_coarse, c.n_fine, c.sigma_noise_std, c.density_activation) == (64, 128, 1.0, "relu")
    assert (c.rays_per_step, c.images_per_step, c.steps, c.image_width) == (1024, 1, 100_000, 320)
    assert (c.lr, c.semantic_weight) == (5e-4, 0.04)
    # No CPU departure is switched on.
    assert not c.depth_guided and c.depth_weight == 0 and c.labelled_ray_fraction == 0 and not c.class_balanced


def test_paper_network_parameter_count_and_shapes():
    C = 7
    net = SemanticNeRFNet(PAPER, C)
    assert (net.in_pts, net.in_dir) == (63, 27)
    # Hand count: trunk 63->256, 3 x 256->256, 256->256 (layer 4), then (256+63)->256 after the
    # skip, 2 x 256->256; heads: density 256->1, feature 256->256, (256+27)->128, 128->3,
    # semantic 256->128, 128->C (weights + biases).
    trunk = (63 * 256 + 256) + 4 * (256 * 256 + 256) + (319 * 256 + 256) + 2 * (256 * 256 + 256)
    heads = (256 + 1) + (256 * 256 + 256) + (283 * 128 + 128) + (128 * 3 + 3) + (256 * 128 + 128) + (128 * C + C)
    assert sum(p.numel() for p in net.parameters()) == trunk + heads == 628_740 + 129 * C
    assert [m.in_features for m in net.pts_linears] == [63, 256, 256, 256, 256, 319, 256, 256]
    r, s = 5, 3
    sigma, rgb, logits = net(torch.randn(r, s, 3), nn.functional.normalize(torch.randn(r, 3), dim=-1))
    assert sigma.shape == (r, s) and rgb.shape == (r, s, 3) and logits.shape == (r, s, C)
    assert ((rgb >= 0) & (rgb <= 1)).all()
    # The fused network the field runs has the same parameters, names and layout: the reference's
    # weights and every checkpoint so far load into either.
    fused = FusedSemanticNeRFNet(PAPER, C)
    keys = [f"pts_linears.{i}.{p}" for i in range(8) for p in ("weight", "bias")] + [
        f"{m}.{p}" for m in ("alpha_linear", "feature_linear", "views_linear", "rgb_linear", "semantic_linear.0", "semantic_linear.2")
        for p in ("weight", "bias")
    ]
    assert list(net.state_dict()) == list(fused.state_dict()) == keys
    assert [v.shape for v in net.state_dict().values()] == [v.shape for v in fused.state_dict().values()]
    fused.load_state_dict(net.state_dict())


def test_paper_field_has_separate_coarse_and_fine_networks_and_the_lr_schedule(scene):
    field = SemanticNeRF.create(scene, SemanticNeRF.preset("paper"), CPU, seed=0)
    assert field.fine is not None and field.grid is None
    assert not any(p is q for p in field.coarse.parameters() for q in field.fine.parameters())
    assert [p.shape for p in field.coarse.parameters()] == [p.shape for p in field.fine.parameters()]
    assert field.samples_per_ray == 64 + (64 + 128)
    assert field.lr_at(0) == pytest.approx(5e-4)
    assert field.lr_at(250_000) == pytest.approx(5e-5)
    assert field.lr_at(100_000) == pytest.approx(5e-4 * 0.1**0.4)


def nerf_embedding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """NeRF's embedder: identity, then sin and cos of each frequency band 2^k in turn."""
    out = [x]
    for k in range(n_freqs):
        out += [torch.sin(x * 2.0**k), torch.cos(x * 2.0**k)]
    return torch.cat(out, -1)


def test_band_major_encoding_is_nerfs_reordered_and_zero_padded():
    x = torch.randn(11, 3)
    for n_freqs in (4, 10):
        enc = band_major_encoding(x, n_freqs)
        nerf = nerf_embedding(x, n_freqs)
        assert torch.equal(positional_encoding(x, n_freqs), nerf)  # the plain network's encoding
        assert enc.shape == (11, padded_width(n_freqs)) and padded_width(n_freqs) % 8 == 0
        assert sorted(band_major_columns(n_freqs)) == list(range(nerf.shape[1]))
        assert torch.allclose(enc[:, : nerf.shape[1]], nerf[:, band_major_columns(n_freqs)], atol=1e-6, rtol=0)
        assert (enc[:, nerf.shape[1] :] == 0).all()


@pytest.mark.parametrize("skips", [(4,), ()])
def test_plain_network_is_nerfs_layers_on_nerfs_embedding(skips):
    """The plain network, written as the paper describes it, against the layers applied here by
    hand to NeRF's embedding (this file's nerf_embedding)."""
    torch.manual_seed(0)
    cfg = replace(PAPER, width=32, rgb_width=16, semantic_width=16, skips=skips)
    net = SemanticNeRFNet(cfg, 4)
    pts = torch.randn(6, 4, 3)
    dirs = nn.functional.normalize(torch.randn(6, 3), dim=-1)

    def nerf(pts, dirs):
        x = nerf_embedding(pts.reshape(-1, 3) / cfg.scene_scale, cfg.pos_freqs)
        h = x
        for i, layer in enumerate(net.pts_linears):
            h = torch.relu(layer(h))
            if i in cfg.skips:
                h = torch.cat([x, h], -1)
        d = nerf_embedding(dirs, cfg.dir_freqs).repeat_interleave(4, 0)
        hv = torch.relu(net.views_linear(torch.cat([net.feature_linear(h), d], -1)))
        return net.alpha_linear(h)[:, 0], torch.sigmoid(net.rgb_linear(hv)), net.semantic_linear(h)

    with torch.no_grad():
        ours = [t.reshape(-1, *t.shape[2:]) for t in net(pts, dirs)]
        for a, b in zip(ours, nerf(pts, dirs)):
            assert torch.allclose(a, b, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("skips, split_k", [((4,), False), ((), False), ((), True)])
def test_fused_network_equals_the_plain_one(skips, split_k, two_threads):
    """The fused network (what the field runs) reads the band-major embedding through reordered
    weight columns, stacks the heads and computes the view direction part once per ray (split_k:
    its GEMMs one per thread's block of rows); with the same parameters, its outputs and every
    parameter's gradient must equal the plain network's, NeRF's layers on NeRF's embedding."""
    torch.manual_seed(0)
    cfg = replace(PAPER, width=32, rgb_width=16, semantic_width=16, skips=skips, split_k=split_k)
    net = FusedSemanticNeRFNet(cfg, 4)
    assert net.gemm_blocks == (2 if split_k else 1)
    plain = SemanticNeRFNet(cfg, 4)
    plain.load_state_dict(net.state_dict())
    pts = torch.randn(6, 4, 3)
    dirs = nn.functional.normalize(torch.randn(6, 3), dim=-1)

    ours = [t.reshape(-1, *t.shape[2:]) for t in net(pts, dirs)]
    ref = [t.reshape(-1, *t.shape[2:]) for t in plain(pts, dirs)]
    weights = [torch.randn_like(t) for t in ref]
    grads = []
    for module, outs in ((net, ours), (plain, ref)):
        module.zero_grad()
        sum((w * t).sum() for w, t in zip(weights, outs)).backward()
        grads.append({n: torch.zeros_like(p) if p.grad is None else p.grad.clone() for n, p in module.named_parameters()})
    for a, b, atol in zip(ours, ref, (1e-5, 1e-6, 1e-5)):
        assert torch.allclose(a, b, atol=atol)
    assert list(grads[0]) == list(grads[1])
    for name in grads[1]:
        assert torch.allclose(grads[0][name], grads[1][name], atol=1e-5, rtol=1e-4), name


def test_paper_path_trains_and_renders_with_importance_sampling(scene):
    cfg = replace(PAPER, steps=3, rays_per_step=64, width=32, rgb_width=16, semantic_width=16, n_coarse=16, n_fine=16)
    field = SemanticNeRF.create(scene, cfg, CPU, seed=0)
    stats = field.fit(scene, scene.labels[scene.train_ids], progress=False)
    assert stats.steps == 3 and np.isfinite(stats.final_loss) and stats.samples_per_ray == 16 + 32
    out = field.render_pixels(scene, 0, np.array([0, 10, 47]), np.array([0, 20, 35]))
    assert out.logits.shape == (3, scene.num_classes) and out.depth.shape == (3,) and out.rgb.shape == (3, 3)
    assert torch.isfinite(out.depth).all() and (out.depth >= 0).all()


def test_tiny_preset_learns_held_out_semantics(scene, trained):
    field, stats = trained
    assert stats.steps == SemanticNeRF.presets["tiny"].steps and np.isfinite(stats.final_loss)
    test = scene.test_ids
    gt = scene.labels[test]
    untrained = SemanticNeRF.create(scene, SemanticNeRF.preset("tiny"), CPU, seed=0)
    m0 = compute_metrics(gt, _predict(untrained, scene, test), scene.num_classes)
    m = compute_metrics(gt, _predict(field, scene, test), scene.num_classes)
    # Chance is a few percent mIoU with 25 classes; the big classes alone make it clearly better.
    assert m.miou > 0.3 and m.accuracy > 0.8
    assert m.miou > m0.miou + 0.2
    # Rendered depth is z-depth: close to the sensor's on held-out views.
    d = field.render_frame(scene, int(test[0])).depth.reshape(scene.labels.shape[1:]).numpy()
    assert np.median(np.abs(d - scene.depths[test[0]])) < 0.15


def test_onnx_export_matches_torch(scene, trained, tmp_path):
    import onnx

    field, _ = trained
    path = tmp_path / "field.onnx"
    field.export_onnx(path)
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["semal_plugin.network"] == "coarse" and meta["semal_plugin.num_classes"] == str(scene.num_classes)
    _assert_onnx_matches_torch(field, path, scene)


def test_onnx_export_of_a_split_k_network_has_no_blocks(scene, tmp_path, two_threads):
    """Blocked GEMMs are a CPU-training arrangement: the exported network is plain, any N."""
    import onnx

    field = SemanticNeRF.create(scene, replace(SemanticNeRF.preset("tiny"), split_k=True), CPU, seed=0)
    assert field.coarse.gemm_blocks == 2
    path = tmp_path / "field.onnx"
    field.export_onnx(path)
    assert not {"Expand", "Einsum"} & {n.op_type for n in onnx.load(str(path)).graph.node}
    _assert_onnx_matches_torch(field, path, scene)


def _assert_onnx_matches_torch(field, path, scene):
    import onnxruntime as ort

    g = torch.Generator().manual_seed(0)
    lo, hi = field.bounds
    for n in (7, 500):  # the N axis is dynamic
        pts = lo + (hi - lo) * torch.rand(n, 3, generator=g)
        dirs = nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        sigma, rgb, logits = sess.run(None, {"points": pts.numpy(), "viewdirs": dirs.numpy()})
        with torch.no_grad():
            raw, rgb_t, logits_t = field.coarse(pts[:, None], dirs)
        assert sigma.shape == (n,) and rgb.shape == (n, 3) and logits.shape == (n, scene.num_classes)
        np.testing.assert_allclose(sigma, activate_density(raw[:, 0], field.config.density_activation).numpy(), atol=1e-4, rtol=1e-4)
        np.testing.assert_allclose(rgb, rgb_t[:, 0].numpy(), atol=1e-4)
        np.testing.assert_allclose(logits, logits_t[:, 0].numpy(), atol=1e-4, rtol=1e-4)


def test_chunked_training_step_equals_the_whole_batch(scene):
    cfg = replace(SemanticNeRF.presets["tiny"], steps=3, mixed_precision="off")
    labels = scene.labels[scene.train_ids]
    whole = SemanticNeRF.create(scene, replace(cfg, train_chunk_samples=1 << 30), CPU, seed=5)
    chunked = SemanticNeRF.create(scene, replace(cfg, train_chunk_samples=600), CPU, seed=5)  # 100 rays
    a = whole.fit(scene, labels, progress=False)
    b = chunked.fit(scene, labels, progress=False)
    assert a.final_loss == pytest.approx(b.final_loss, rel=1e-5)
    for (k, v), w in zip(whole.coarse.state_dict().items(), chunked.coarse.state_dict().values()):
        assert torch.allclose(v, w, atol=1e-5), k
