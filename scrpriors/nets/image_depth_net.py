"""A small monocular depth network that sees the image itself, trained from scratch: the
alternative to the depth decoder on the frozen SCR encoder's features (issue 32 asks which
serves). The encoder was trained to tell patches apart for regression, at stride 8 with an
81-px receptive field; this network learns its own features for depth, with context up to
stride 32 and a global pooled feature.

Gray input (as the SCR encoder's), five strided levels of residual blocks with batch norm, a
top-down path back to stride 8 where each cell's viewing ray joins, and the depth decoder's
output convention (log canonical depth, log relative scale), so that its loss, metric depth
and file handling are shared.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from scrpriors.nets.depth_decoder import cell_rays_b2hw, depth_and_scale_output

LEVEL_CHANNELS = (32, 64, 96, 128, 160)
"""Channels at strides 2, 4, 8, 16 and 32."""


def _conv_bn(channels_in: int, channels_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(channels_in, channels_out, 3, stride, 1, bias=False), nn.BatchNorm2d(channels_out))


class _Residual(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.first = _conv_bn(channels, channels)
        self.second = _conv_bn(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.second(F.relu(self.first(x))))


class ImageDepthNet(nn.Module):
    """(B, 1, H, W) normalised gray image (H, W multiples of 8) -> (B, 2, H / 8, W / 8):
    log canonical depth, log relative scale, as `DepthDecoder`."""

    def __init__(self, width: int = 96) -> None:
        super().__init__()
        self.width = width
        levels, channels_in = [], 1
        for channels in LEVEL_CHANNELS:
            levels.append(nn.Sequential(_conv_bn(channels_in, channels, 2), nn.ReLU(), _Residual(channels)))
            channels_in = channels
        self.levels = nn.ModuleList(levels)
        self.global_context = nn.Linear(LEVEL_CHANNELS[-1], width)
        self.lateral = nn.ModuleList(nn.Conv2d(c, width, 1) for c in LEVEL_CHANNELS[2:])
        self.smooth = nn.ModuleList(_conv_bn(width, width) for _ in LEVEL_CHANNELS[2:])
        self.rays = nn.Conv2d(2, width, 1)
        self.head = _conv_bn(width, width)
        self.out = depth_and_scale_output(width)

    def forward(self, gray_b1hw: torch.Tensor, focal_px_b: torch.Tensor) -> torch.Tensor:
        """`focal_px_b`: focal length of each input image in its pixels."""
        x, level_outputs = gray_b1hw, []
        for level in self.levels:
            x = level(x)
            level_outputs.append(x)
        stride8_up = level_outputs[2:]
        context = F.relu(self.global_context(x.mean(dim=(2, 3))))[:, :, None, None]
        top = self.lateral[-1](stride8_up[-1]) + context
        top = F.relu(self.smooth[-1](top))
        for index in range(len(stride8_up) - 2, -1, -1):
            lateral = self.lateral[index](stride8_up[index])
            up = F.interpolate(top, size=lateral.shape[2:], mode="bilinear", align_corners=False)
            top = F.relu(self.smooth[index](lateral + up))
        top = F.relu(self.head(top + self.rays(cell_rays_b2hw(top, focal_px_b))))
        return self.out(top)
