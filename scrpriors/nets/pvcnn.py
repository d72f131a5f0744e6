"""PVCNN2 noise estimator with a timestep embedding (as in PC^2 / PVD), for the
point-cloud diffusion prior.

Four set-abstraction stages (point-voxel convolutions at voxel resolutions 32 / 16 / 8,
then farthest-point sampling, ball query and a shared MLP with max pooling), global
attention on the coarsest points, and four feature-propagation stages (3-NN
interpolation back to the finer points, a shared MLP, point-voxel convolutions) that end
at every input point. The timestep embedding is joined to the features at every stage.
`width` scales every channel count, for a lighter model on the CPU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from scrpriors.nets.point_ops import (
    average_voxelize,
    ball_query,
    farthest_point_sample,
    gather_points,
    three_nn_interpolate,
    trilinear_devoxelize,
    voxel_coordinates,
)

GROUPS = 8
"""GroupNorm groups, as in PVCNN."""


@dataclass(frozen=True)
class SetAbstractionSpec:
    pvconv: tuple[int, int, int] | None
    """(out channels, blocks, voxel resolution) of the point-voxel convolutions, or None."""
    centres: int
    radius: float
    neighbours: int
    mlp: tuple[int, ...]


@dataclass(frozen=True)
class PropagationSpec:
    mlp: tuple[int, ...]
    pvconv: tuple[int, int, int]


SET_ABSTRACTION = (
    SetAbstractionSpec((32, 2, 32), 1024, 0.1, 32, (32, 64)),
    SetAbstractionSpec((64, 1, 16), 256, 0.2, 32, (64, 128)),
    SetAbstractionSpec((128, 1, 8), 64, 0.4, 32, (128, 256)),
    SetAbstractionSpec(None, 16, 0.8, 32, (256, 256, 512)),
)
"""The paper's stages; after the first, one point-voxel convolution per stage is built,
as the reference implementation does."""
PROPAGATION = (
    PropagationSpec((256, 256), (256, 3, 8)),
    PropagationSpec((256, 256), (256, 3, 8)),
    PropagationSpec((256, 128), (128, 2, 16)),
    PropagationSpec((128, 128, 64), (64, 2, 32)),
)


def _scaled(channels: int, width: float) -> int:
    return max(GROUPS, int(round(channels * width / GROUPS)) * GROUPS)


def _mlp1d(channels: list[int]) -> nn.Sequential:
    layers = []
    for cin, cout in zip(channels[:-1], channels[1:], strict=True):
        layers += [nn.Conv1d(cin, cout, 1), nn.GroupNorm(GROUPS, cout), nn.SiLU()]
    return nn.Sequential(*layers)


class PVConv(nn.Module):
    """Voxel branch (average voxelization, two 3x3x3 convolutions, trilinear devoxelization)
    plus a point branch (a shared MLP)."""

    def __init__(self, cin: int, cout: int, resolution: int, dropout: float) -> None:
        super().__init__()
        self.resolution = resolution
        self.voxel = nn.Sequential(
            nn.Conv3d(cin, cout, 3, padding=1),
            nn.GroupNorm(GROUPS, cout),
            nn.SiLU(),
            nn.Dropout(dropout),
            nn.Conv3d(cout, cout, 3, padding=1),
            nn.GroupNorm(GROUPS, cout),
            nn.SiLU(),
        )
        self.point = _mlp1d([cin, cout])

    def forward(self, features_bcn: torch.Tensor, coords_b3n: torch.Tensor) -> torch.Tensor:
        voxel_coords = voxel_coordinates(coords_b3n, self.resolution)
        grid = average_voxelize(features_bcn, voxel_coords, self.resolution)
        return trilinear_devoxelize(self.voxel(grid), voxel_coords) + self.point(features_bcn)


class SetAbstraction(nn.Module):
    def __init__(self, spec: SetAbstractionSpec, cin: int, embed: int, width: float, dropout: float) -> None:
        super().__init__()
        self.spec = spec
        self.convs = nn.ModuleList()
        channels = cin + embed
        if spec.pvconv is not None:
            out, blocks, resolution = spec.pvconv
            for _ in range(blocks):
                self.convs.append(PVConv(channels, _scaled(out, width), resolution, dropout))
                channels = _scaled(out, width)
        mlp = [channels + 3] + [_scaled(c, width) for c in spec.mlp]
        layers = []
        for a, b in zip(mlp[:-1], mlp[1:], strict=True):
            layers += [nn.Conv2d(a, b, 1), nn.GroupNorm(GROUPS, b), nn.SiLU()]
        self.mlp = nn.Sequential(*layers)
        self.out_channels = mlp[-1]

    def forward(
        self, features_bcn: torch.Tensor, coords_b3n: torch.Tensor, time_bt: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        features = torch.cat([features_bcn, time_bt[:, :, None].expand(-1, -1, coords_b3n.shape[2])], 1)
        for conv in self.convs:
            features = conv(features, coords_b3n)
        centre_index = farthest_point_sample(coords_b3n, min(self.spec.centres, coords_b3n.shape[2]))
        centres_b3m = gather_points(coords_b3n, centre_index)
        neighbour_index = ball_query(centres_b3m, coords_b3n, self.spec.radius, self.spec.neighbours)
        offsets = gather_points(coords_b3n, neighbour_index) - centres_b3m[:, :, :, None]
        grouped = torch.cat([offsets, gather_points(features, neighbour_index)], 1)
        return self.mlp(grouped).amax(3), centres_b3m


class FeaturePropagation(nn.Module):
    def __init__(self, spec: PropagationSpec, coarse: int, skip: int, embed: int, width: float, dropout: float):
        super().__init__()
        mlp = [coarse + embed + skip] + [_scaled(c, width) for c in spec.mlp]
        self.mlp = _mlp1d(mlp)
        out, blocks, resolution = spec.pvconv
        channels = mlp[-1]
        self.convs = nn.ModuleList()
        for _ in range(blocks):
            self.convs.append(PVConv(channels, _scaled(out, width), resolution, dropout))
            channels = _scaled(out, width)
        self.out_channels = channels

    def forward(
        self,
        coarse_features_bcm: torch.Tensor,
        coarse_b3m: torch.Tensor,
        skip_features_bcn: torch.Tensor,
        fine_b3n: torch.Tensor,
        time_bt: torch.Tensor,
    ) -> torch.Tensor:
        coarse = torch.cat([coarse_features_bcm, time_bt[:, :, None].expand(-1, -1, coarse_b3m.shape[2])], 1)
        features = torch.cat([three_nn_interpolate(fine_b3n, coarse_b3m, coarse), skip_features_bcn], 1)
        features = self.mlp(features)
        for conv in self.convs:
            features = conv(features, fine_b3n)
        return features


class GlobalAttention(nn.Module):
    """Single-head self-attention over all points, with a residual connection."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.query, self.key, self.value = (nn.Conv1d(channels, channels, 1) for _ in range(3))
        self.out = nn.Conv1d(channels, channels, 1)
        self.norm = nn.GroupNorm(GROUPS, channels)

    def forward(self, features_bcn: torch.Tensor) -> torch.Tensor:
        q, k, v = self.query(features_bcn), self.key(features_bcn), self.value(features_bcn)
        weights = torch.softmax(q.transpose(1, 2) @ k / math.sqrt(q.shape[1]), dim=2)
        return features_bcn + self.norm(self.out(v @ weights.transpose(1, 2)))


def timestep_embedding(t_b: torch.Tensor, dim: int) -> torch.Tensor:
    """(B, dim) sinusoidal embedding of integer timesteps."""
    half = dim // 2
    frequencies = torch.exp(-math.log(10000) * torch.arange(half, device=t_b.device) / (half - 1))
    angles = t_b.float()[:, None] * frequencies[None]
    return torch.cat([angles.sin(), angles.cos()], 1)


class PVCNN2(nn.Module):
    """(B, 3, N) noisy points and (B,) timesteps -> (B, 3, N) noise estimate."""

    def __init__(self, width: float = 1.0, embed_dim: int = 64, dropout: float = 0.1) -> None:
        super().__init__()
        self.width, self.embed_dim = width, embed_dim
        self.time_mlp = nn.Sequential(
            nn.Linear(embed_dim, embed_dim), nn.LeakyReLU(0.1), nn.Linear(embed_dim, embed_dim)
        )
        self.down = nn.ModuleList()
        skips, channels = [], 3
        for spec in SET_ABSTRACTION:
            skips.append(channels)
            stage = SetAbstraction(spec, channels, embed_dim, width, dropout)
            self.down.append(stage)
            channels = stage.out_channels
        self.attention = GlobalAttention(channels)
        self.up = nn.ModuleList()
        for spec, skip in zip(PROPAGATION, reversed(skips), strict=True):
            stage = FeaturePropagation(spec, channels, skip, embed_dim, width, dropout)
            self.up.append(stage)
            channels = stage.out_channels
        hidden = _scaled(128, width)
        self.classifier = nn.Sequential(
            nn.Conv1d(channels, hidden, 1), nn.GroupNorm(GROUPS, hidden), nn.SiLU(), nn.Dropout(dropout)
        )
        self.output = nn.Conv1d(hidden, 3, 1)
        nn.init.normal_(self.output.weight, 0.0, 1e-6)
        nn.init.zeros_(self.output.bias)

    def forward(self, points_b3n: torch.Tensor, t_b: torch.Tensor) -> torch.Tensor:
        time = self.time_mlp(timestep_embedding(t_b, self.embed_dim))
        features, coords = points_b3n, points_b3n
        levels = []
        for stage in self.down:
            levels.append((features, coords))
            features, coords = stage(features, coords, time)
        features = self.attention(features)
        for stage, (skip_features, fine) in zip(self.up, reversed(levels), strict=True):
            features = stage(features, coords, skip_features, fine, time)
            coords = fine
        return self.output(self.classifier(features))
