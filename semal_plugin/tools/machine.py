"""What a speed figure depends on, reported with every `bench` result: the CPU model, torch's CPU
capability (the vector ISA its kernels use), whether bf16 is native (AMX; CUDA with bf16 tensor
cores), the thread count and the torch version."""

from __future__ import annotations

import platform

import torch

from ..field.performance import cpu_has_amx, native_bf16


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; elsewhere what platform and torch report)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    caps = getattr(torch.cpu, "get_capabilities", None)
    return platform.processor() or (str(caps().get("cpu_name", "")) if callable(caps) else "") or "unknown"


def machine_info(device: torch.device | str = "cpu") -> dict:
    """What a speed figure depends on: CPU, torch's CPU capability, AMX / native bf16, threads."""
    device = torch.device(device)
    out = {
        "cpu": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "amx": cpu_has_amx(),
        "bf16_native": native_bf16(device),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }
    if device.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(device)
    return out
