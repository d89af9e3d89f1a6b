"""mixed_precision="auto" picks bf16 only where it is native: AMX on the CPU, bf16
tensor cores on CUDA. The hardware is not faked: the probe's answer for this machine is compared
with torch's own report and the kernel's CPU flags, and the decision is checked on both answers."""

from __future__ import annotations

import dataclasses
import platform
from pathlib import Path

import pytest
import torch

from semal_plugin.adapters.semantic_nerf import SemanticNeRF
from semal_plugin.field.performance import choose_bf16, cpu_has_amx, native_bf16, use_bf16
from semal_plugin.scene import load_scene

CPU = torch.device("cpu")


def _cpuinfo_flags() -> set[str] | None:
    path = Path("/proc/cpuinfo")
    if platform.system() != "Linux" or not path.is_file():
        return None
    for line in path.read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return None


def test_cpu_probe_agrees_with_torch_and_the_cpu_flags():
    amx = cpu_has_amx()
    caps = getattr(torch.cpu, "get_capabilities", None)
    if callable(caps):
        c = caps()
        assert amx == bool(c.get("amx_bf16", False) and c.get("amx_tile", False))
    tile = getattr(torch.cpu, "_is_amx_tile_supported", None)
    if callable(tile) and not tile():
        assert not amx  # no AMX tiles: no AMX bf16
    flags = _cpuinfo_flags()
    if flags is not None and platform.machine() in ("x86_64", "AMD64"):
        assert amx == ({"amx_bf16", "amx_tile"} <= flags)
    assert native_bf16(CPU) == amx


def test_auto_follows_the_probe_and_is_fp32_without_native_bf16():
    # The decision table, for both answers of the probe.
    assert choose_bf16("auto", native=False) is False
    assert choose_bf16("auto", native=True) is True
    for native in (False, True):
        assert choose_bf16("off", native) is False
        assert choose_bf16("bf16", native) is True
    with pytest.raises(ValueError, match="mixed_precision"):
        choose_bf16("fp16", True)
    # This machine: auto is the probe's answer, and the explicit modes are what they say.
    assert use_bf16("auto", CPU) == native_bf16(CPU)
    assert use_bf16("off", CPU) is False and use_bf16("bf16", CPU) is True


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_probe_is_the_native_check():
    dev = torch.device("cuda")
    assert native_bf16(dev) == (torch.cuda.get_device_capability(dev) >= (8, 0))


def test_a_field_reports_the_precision_auto_chose(tiny_scene_dir):
    scene = load_scene("replica", tiny_scene_dir)
    tiny = SemanticNeRF.preset("tiny")
    assert tiny.mixed_precision == "auto" and SemanticNeRF.preset("fast").mixed_precision == "auto"
    auto = SemanticNeRF.create(scene, tiny, CPU, seed=0)
    assert auto.precision == ("bf16" if native_bf16(CPU) else "fp32")
    off = SemanticNeRF.create(scene, dataclasses.replace(tiny, mixed_precision="off"), CPU, seed=0)
    assert off.precision == "fp32"
    assert SemanticNeRF.preset("paper").mixed_precision == "off"  # the paper preset stays fp32
