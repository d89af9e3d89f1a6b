"""`bench` results say what their figures depend on: CPU, torch's CPU capability,
AMX / native bf16, threads and the precision the field computed in."""

from __future__ import annotations

import dataclasses

import torch

from semal_plugin.field import get_adapter
from semal_plugin.field.performance import cpu_has_amx, native_bf16
from semal_plugin.scene import load_scene
from semal_plugin.tools.bench_fields import bench_render, bench_train
from semal_plugin.tools.machine import machine_info
from semal_plugin.tools.bench_select import bench_select

KEYS = {"cpu", "cpu_capability", "amx", "bf16_native", "threads", "torch"}


def test_machine_info_reports_the_probes_of_this_machine():
    info = machine_info("cpu")
    assert KEYS <= set(info) and info["cpu"]
    assert info["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert info["amx"] == cpu_has_amx() and info["bf16_native"] == native_bf16(torch.device("cpu"))
    assert info["threads"] == torch.get_num_threads()


def test_train_and_render_results_carry_machine_and_precision(tiny_scene_dir):
    scene = load_scene("replica", tiny_scene_dir)
    tiny = dataclasses.replace(get_adapter("semantic_nerf").preset("tiny"), mixed_precision="off")
    t = bench_train("semantic_nerf", tiny, steps=2, device="cpu", scene=scene, matmul=False)
    r = bench_render("semantic_nerf", tiny, rays=500, device="cpu", scene=scene)
    for res in (t, r):
        assert KEYS <= set(res) and res["precision"] == "fp32"


def test_select_result_carries_the_cpu():
    res = bench_select("coreset", regions=3000, k=150, repeats=1)
    assert res["cpu"] and res["precision"] == "fp32" and res["cpus"] >= 1
