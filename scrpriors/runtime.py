"""Device choice and the mixed-precision contexts used on each device."""

from __future__ import annotations

import contextlib
import functools
import os
import platform
import re
from pathlib import Path

import torch

CPU_PRECISION_VARIABLE = "SCRPRIORS_CPU_PRECISION"
"""Environment variable that sets the CPU's compute type: 'auto' (the default), 'bf16' or 'fp32'."""
CPU_PRECISIONS = {"bf16": torch.bfloat16, "fp32": torch.float32}


def resolve_device(name: str = "auto") -> torch.device:
    """'auto' picks CUDA when present, else the CPU; 'cpu', 'cuda' and 'cuda:N' name one."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not re.fullmatch(r"cpu|cuda(:\d+)?", name):
        raise ValueError(f"--device {name!r} is not a device; use 'auto', 'cpu', 'cuda' or 'cuda:N'")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"--device {name} asked for, but PyTorch sees no CUDA device")
    return torch.device(name)


@functools.cache
def cpu_has_native_bf16() -> bool:
    """Whether this CPU multiplies bf16 in hardware: AVX512-BF16 or AMX on x86, the BF16
    extension on Arm (Linux). Elsewhere oneDNN emulates bf16, far slower than fp32."""
    for probe in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"):
        if getattr(torch.cpu, probe, lambda: False)():
            return True
    cpuinfo = Path("/proc/cpuinfo")
    if platform.machine().lower() in ("aarch64", "arm64") and cpuinfo.is_file():
        return any(line.startswith("Features") and " bf16" in line for line in cpuinfo.read_text().splitlines())
    return False


def cpu_compute_dtype() -> torch.dtype:
    """bf16 where the CPU computes it natively, else fp32; SCRPRIORS_CPU_PRECISION overrides."""
    choice = os.environ.get(CPU_PRECISION_VARIABLE, "auto")
    if choice == "auto":
        return torch.bfloat16 if cpu_has_native_bf16() else torch.float32
    if choice not in CPU_PRECISIONS:
        raise ValueError(
            f"{CPU_PRECISION_VARIABLE}={choice!r} is not a CPU precision; use auto, {' or '.join(CPU_PRECISIONS)}"
        )
    return CPU_PRECISIONS[choice]


def autocast_dtype(device: torch.device) -> torch.dtype:
    """The mixed-precision compute type: fp16 on CUDA; on the CPU, `cpu_compute_dtype`."""
    return cpu_compute_dtype() if device.type == "cpu" else torch.float16


def autocast(device: torch.device, dtype: torch.dtype | None = None) -> contextlib.AbstractContextManager:
    """Autocast to `dtype`, by default the device's compute type (fp32 master weights); none
    where that is fp32."""
    dtype = autocast_dtype(device) if dtype is None else dtype
    if dtype == torch.float32:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


@contextlib.contextmanager
def inference_context(device: torch.device):
    with torch.inference_mode(), autocast(device):
        yield
