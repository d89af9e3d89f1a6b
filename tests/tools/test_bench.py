"""`semal-plugin bench` reports what it measured (never asserted against a time)."""

import pytest

from semal_plugin.field import get_adapter
from semal_plugin.scene import load_scene
from semal_plugin.tools.bench_fields import bench_render, bench_train


@pytest.mark.parametrize("model", ["semantic_nerf", "hash_grid"])
def test_bench_train_and_render_report_rates_and_memory(tiny_scene_dir, model):
    scene = load_scene("replica", tiny_scene_dir)
    tiny = get_adapter(model).preset("tiny")
    t = bench_train(model, tiny, steps=3, device="cpu", scene=scene, matmul=True)
    assert t["rays_per_s"] > 0 and t["peak_rss_mb"] > 0
    assert t["samples_per_ray"] == 6  # both tiny presets: 6 depth-guided samples, one network
    # the yardsticks: a square matmul and the network's own layer GEMMs, both positive rates
    assert t["matmul_gflops"] > 0 and t["layer_gemm_gflops"] > 0
    assert t["flop_efficiency"] == pytest.approx(t["gflops"] / t["matmul_gflops"])
    r = bench_render(model, tiny, rays=2000, device="cpu", scene=scene)
    assert r["rays"] == 2000 and r["rays_per_s"] > 0
