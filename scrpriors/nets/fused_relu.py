"""Linear or convolution + bias + ReLU as one oneDNN call, for bf16 inference on the CPU.

PyTorch's CPU `F.linear` first copies the bias into every output row, and `F.relu` is a
second pass over each output; oneDNN applies both inside the product. On 2 cores this makes
a 768-wide head layer on 4,800 features about 1.4x faster and the encoder about 1.3x
(benchmarks/reloc_time.py shows each stage). The ops are the ones PyTorch's own compiler
emits on the CPU. oneDNN's bf16 convolution needs AVX-512 (or AVX-NE-CONVERT) and refuses
to run on an AVX2 CPU, so the ops run only where the CPU computes bf16 natively; elsewhere,
where a build lacks them, and for training, CUDA and fp32, the plain two-step form runs.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from scrpriors.runtime import cpu_has_native_bf16

_ONEDNN = torch.backends.mkldnn.is_available()
_LINEAR = getattr(torch.ops.mkldnn, "_linear_pointwise", None) if _ONEDNN else None
_CONV = getattr(torch.ops.mkldnn, "_convolution_pointwise", None) if _ONEDNN else None


def _fusable(op: object, weight: torch.Tensor) -> bool:
    on_cpu_in_bf16 = weight.device.type == "cpu" and weight.dtype == torch.bfloat16
    return op is not None and on_cpu_in_bf16 and not torch.is_grad_enabled() and cpu_has_native_bf16()


def linear_relu(x_nc: torch.Tensor, weight_oc: torch.Tensor, bias_o: torch.Tensor) -> torch.Tensor:
    """relu(x_nc @ weight_oc.T + bias_o), (N, C) -> (N, O)."""
    if _fusable(_LINEAR, weight_oc):
        x_nc, bias_o = x_nc.to(torch.bfloat16).contiguous(), bias_o.to(torch.bfloat16)
        return _LINEAR(x_nc, weight_oc.contiguous(), bias_o, "relu", [], "")
    return F.relu(F.linear(x_nc, weight_oc, bias_o), inplace=True)


def conv_relu(conv: nn.Conv2d, x_bchw: torch.Tensor) -> torch.Tensor:
    """relu(conv(x_bchw))."""
    if _fusable(_CONV, conv.weight):
        geometry = list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups
        return _CONV(x_bchw.to(torch.bfloat16), conv.weight, conv.bias, *geometry, "relu", [], "")
    return F.relu(conv(x_bchw), inplace=True)
