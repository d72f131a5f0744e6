"""Mixed precision of the networks trained from scratch (the encoder's pre-training, the
diffusion prior, the depth network): bf16 on a GPU that computes it natively, else fp16 with
a loss scaler; on the CPU the runtime's compute type (bf16 where native, else fp32). The
mapping heads keep ACE's fp16 with a loss scaler on CUDA.

fp16 has 5 exponent bits: small gradients underflow to zero unless the loss is scaled up
before backward and the gradients scaled down before the step (torch.amp.GradScaler).
bf16 has fp32's exponent range and needs no scaler. Emulated bf16 (CUDA GPUs before
compute capability 8.0) counts as absent: it is slow there, and cuDNN has no bf16
convolutions to run the encoder with.
"""

from __future__ import annotations

import contextlib

import torch

from scrpriors.runtime import autocast, autocast_dtype


def training_dtype(device: torch.device) -> torch.dtype:
    """The compute type training autocasts to on `device`."""
    if device.type != "cuda":
        return autocast_dtype(device)
    return torch.bfloat16 if torch.cuda.is_bf16_supported(including_emulation=False) else torch.float16


def training_autocast(device: torch.device) -> contextlib.AbstractContextManager:
    """Autocast to `training_dtype` (fp32 master weights); none where that is fp32."""
    return autocast(device, training_dtype(device))


def loss_scaler(device: torch.device) -> torch.amp.GradScaler:
    """A GradScaler that scales only where training computes in fp16; elsewhere it is
    disabled and its `scale`, `step` and `update` are plain backward and step."""
    return torch.amp.GradScaler(device.type, enabled=training_dtype(device) == torch.float16)
