"""Refining the mapped images' poses and the shared focal length while mapping (ACE0).

Poses are refined by a small MLP that sees the 12 values of each initial world-to-camera
3x4 matrix and outputs a correction; the corrected rotation is orthonormalised by
Gram-Schmidt. The MLP starts as the identity map (its last layer is zero), so refinement
begins at the initial poses. The focal length is one shared scalar, f = (1 + g) f0.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

POSE_VALUES = 12
WIDTH = 128
CORRECTION_SCALE = 0.1
"""The MLP's output is scaled by this before it is added to the initial pose values."""


def gram_schmidt_b33(matrix_b33: torch.Tensor) -> torch.Tensor:
    """The rotation nearest in Gram-Schmidt's sense: columns 1 and 2 orthonormalised, 3 = 1 x 2."""
    first = F.normalize(matrix_b33[:, :, 0], dim=1)
    second = matrix_b33[:, :, 1]
    second = F.normalize(second - (first * second).sum(1, keepdim=True) * first, dim=1)
    third = torch.cross(first, second, dim=1)
    return torch.stack([first, second, third], dim=2)


class PoseRefiner(nn.Module):
    """world-to-camera (M, 3, 4) initial poses -> refined (M, 3, 4), differentiable."""

    def __init__(self, initial_world_to_cam_m34: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("initial_m12", initial_world_to_cam_m34.reshape(-1, POSE_VALUES).float().clone())
        self.layers = nn.ModuleList(
            [nn.Linear(POSE_VALUES, WIDTH), nn.Linear(WIDTH, WIDTH), nn.Linear(WIDTH, WIDTH)]
            + [nn.Linear(WIDTH, WIDTH), nn.Linear(WIDTH, WIDTH)]
        )
        self.skip = nn.Linear(POSE_VALUES, WIDTH)
        self.out = nn.Linear(WIDTH, POSE_VALUES)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self) -> torch.Tensor:
        x = self.initial_m12
        hidden = x
        for i, layer in enumerate(self.layers):
            hidden = F.relu(layer(hidden))
            if i == 2:
                hidden = hidden + self.skip(x)
        refined_m34 = (x + CORRECTION_SCALE * self.out(hidden)).view(-1, 3, 4)
        return torch.cat([gram_schmidt_b33(refined_m34[:, :, :3]), refined_m34[:, :, 3:]], dim=2)


class FocalRefiner(nn.Module):
    """One relative correction g of the focal length shared by all images."""

    def __init__(self) -> None:
        super().__init__()
        self.g = nn.Parameter(torch.zeros(()))

    def forward(self) -> torch.Tensor:
        return 1.0 + self.g
