"""GLACE's head input: each local feature with its image's global descriptor in front.

In training the descriptor gets Gaussian noise and is re-normalised, so that the head
cannot key on one image's exact descriptor; at test time it is used as it is."""

from __future__ import annotations

import torch
import torch.nn.functional as F

GLOBAL_NOISE_STD = 0.1
"""GLACE's training noise on the global descriptor (per dimension)."""


def head_input(
    local_nc: torch.Tensor,
    global_nd: torch.Tensor,
    noise_std: float = 0.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """(N, D + C) = [global (N, D), local (N, C)]; noise only when `noise_std` > 0 (training)."""
    global_nd = global_nd.float()
    if noise_std > 0:
        noise = torch.randn(global_nd.shape, generator=generator, device=generator.device if generator else "cpu")
        global_nd = F.normalize(global_nd + noise_std * noise.to(global_nd.device), dim=1)
    return torch.cat([global_nd, local_nc.float()], dim=1)
