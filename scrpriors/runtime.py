"""Device choice and the mixed-precision contexts used on each device."""

from __future__ import annotations

import contextlib
import re

import torch


def resolve_device(name: str = "auto") -> torch.device:
    """'auto' picks CUDA when present, else the CPU; 'cpu', 'cuda' and 'cuda:N' name one."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not re.fullmatch(r"cpu|cuda(:\d+)?", name):
        raise ValueError(f"--device {name!r} is not a device; use 'auto', 'cpu', 'cuda' or 'cuda:N'")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"--device {name} asked for, but PyTorch sees no CUDA device")
    return torch.device(name)


def autocast_dtype(device: torch.device) -> torch.dtype:
    """The mixed-precision compute type: bf16 on the CPU, fp16 on CUDA."""
    return torch.bfloat16 if device.type == "cpu" else torch.float16


def autocast(device: torch.device) -> contextlib.AbstractContextManager:
    """bf16 autocast on the CPU (fp32 master weights), fp16 AMP on CUDA."""
    return torch.autocast(device_type=device.type, dtype=autocast_dtype(device))


@contextlib.contextmanager
def inference_context(device: torch.device):
    with torch.inference_mode(), autocast(device):
        yield
