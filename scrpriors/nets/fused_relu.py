"""Linear or convolution + bias + ReLU as one oneDNN call, for bf16 inference on the CPU.

PyTorch's CPU `F.linear` first copies the bias into every output row, and `F.relu` is a
second pass over each output; oneDNN applies both inside the product. On 2 cores this makes
a 768-wide head layer on 4,800 features about 1.4x faster and the encoder about 1.3x
(benchmarks/reloc_time.py shows each stage). The ops are the ones PyTorch's own compiler
emits on the CPU. oneDNN's bf16 convolution needs AVX-512 (or AVX-NE-CONVERT) and refuses
to run on an AVX2 CPU, so the ops run only where the CPU computes bf16 natively; elsewhere,
where a build lacks them, and for training, CUDA and fp32, the plain two-step form runs.

The ops are PyTorch internals, not a public API: their signature may change in any
release. An op whose call fails is given up for the rest of the process, with one
warning, and the plain layers (the same numbers, slower) run instead.
"""

from __future__ import annotations

import logging

import torch
import torch.nn.functional as F
from torch import nn

from scrpriors.runtime import cpu_has_native_bf16

logger = logging.getLogger(__name__)


class _FusedOp:
    """One oneDNN op of torch.ops.mkldnn; `op` is None where the build lacks it, and once a call failed."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.op = getattr(torch.ops.mkldnn, name, None) if torch.backends.mkldnn.is_available() else None

    def __call__(self, *args: object) -> torch.Tensor | None:
        """The op's output, or None when it is unavailable or this call failed."""
        if self.op is None:
            return None
        try:
            return self.op(*args)
        except Exception as error:  # a changed signature or a refusing oneDNN: whatever it raises
            self.op = None
            logger.warning("torch.ops.mkldnn.%s failed, so the plain layers run instead (slower): %r", self.name, error)
            return None


_LINEAR = _FusedOp("_linear_pointwise")
_CONV = _FusedOp("_convolution_pointwise")


def _fusable(weight: torch.Tensor) -> bool:
    """Whether a layer with `weight` runs fused (where its op is there and has not failed).
    Its inputs are cast to bf16 then either way, so that the plain layers that run instead of
    a missing or failed op compute the same numbers, with or without autocast."""
    on_cpu_in_bf16 = weight.device.type == "cpu" and weight.dtype == torch.bfloat16
    return on_cpu_in_bf16 and not torch.is_grad_enabled() and cpu_has_native_bf16()


def linear_relu(x_nc: torch.Tensor, weight_oc: torch.Tensor, bias_o: torch.Tensor) -> torch.Tensor:
    """relu(x_nc @ weight_oc.T + bias_o), (N, C) -> (N, O)."""
    if _fusable(weight_oc):
        x_nc, bias_o = x_nc.to(torch.bfloat16).contiguous(), bias_o.to(torch.bfloat16)
        fused = _LINEAR(x_nc, weight_oc.contiguous(), bias_o, "relu", [], "")
        if fused is not None:
            return fused
    return F.relu(F.linear(x_nc, weight_oc, bias_o), inplace=True)


def conv_relu(conv: nn.Conv2d, x_bchw: torch.Tensor) -> torch.Tensor:
    """relu(conv(x_bchw))."""
    if _fusable(conv.weight):
        x_bchw = x_bchw.to(torch.bfloat16)
        geometry = list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups
        fused = _CONV(x_bchw, conv.weight, conv.bias, *geometry, "relu", [], "")
        if fused is not None:
            return fused
    return F.relu(conv(x_bchw), inplace=True)
