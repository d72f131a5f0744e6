"""A monocular depth decoder on the frozen encoder's features: metric depth and a Laplace scale.

The decoder sees the encoder's 512-channel map at stride 8 and each cell's viewing ray
(x / z and y / z of the pixel's direction, from the focal length and the image centre: on an
upright camera the floor's depth follows from its ray alone), widens its context with two
strided levels and a global pooled feature (the encoder alone sees 81 px, too little to tell
a room's scale), then upsamples back to stride 8. It predicts depth for a canonical camera
(Metric3D's trick): a camera with focal f sees at depth d what the canonical camera
(REFERENCE_FOCAL_PX) sees at d * REFERENCE_FOCAL_PX / f, so depth = canonical * f / f_ref and
one network serves every focal length. The uncertainty is relative: b = depth * exp(s).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from scrpriors.nets.features_contract import FEATURE_DIM, OUTPUT_STRIDE

REFERENCE_FOCAL_PX = 256.0
"""Focal length of the canonical camera, in pixels of the network's input image."""
LOG_SCALE_RANGE = (-5.0, 1.0)
"""Bounds of log(b / depth): a relative Laplace scale between 0.7 % and 270 %."""
INITIAL_DEPTH_M = 2.0
"""Canonical depth the untrained decoder predicts everywhere (its last layer starts at zero)."""


def _conv(channels_in: int, channels_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(channels_in, channels_out, 3, stride, 1)


def depth_and_scale_output(width: int) -> nn.Conv2d:
    """The 1x1 layer that ends a depth network: log canonical depth and log relative scale,
    starting at INITIAL_DEPTH_M and a 20 % scale everywhere (its weights start at zero)."""
    out = nn.Conv2d(width, 2, 1)
    nn.init.zeros_(out.weight)
    with torch.no_grad():
        out.bias.copy_(torch.tensor([math.log(INITIAL_DEPTH_M), math.log(0.2)]))
    return out


class DepthDecoder(nn.Module):
    """(B, 512, h, w) features -> (B, 2, h, w): log canonical depth, log relative scale."""

    def __init__(self, width: int = 128) -> None:
        super().__init__()
        self.width = width
        self.reduce = nn.Conv2d(FEATURE_DIM, width, 1)
        self.rays = nn.Conv2d(2, width, 1)
        self.level0 = _conv(width, width)
        self.down1 = _conv(width, width, 2)
        self.down2 = _conv(width, width, 2)
        self.global_context = nn.Linear(width, width)
        self.middle = _conv(width, width)
        self.fuse1 = _conv(width, width)
        self.fuse0 = _conv(width, width)
        self.out = depth_and_scale_output(width)

    def forward(self, features_bchw: torch.Tensor, focal_px_b: torch.Tensor) -> torch.Tensor:
        """`focal_px_b`: focal length of each input image in its pixels."""
        x0 = F.relu(self.reduce(features_bchw) + self.rays(cell_rays_b2hw(features_bchw, focal_px_b)))
        x0 = F.relu(self.level0(x0))
        x1 = F.relu(self.down1(x0))
        x2 = F.relu(self.down2(x1))
        context = F.relu(self.global_context(x2.mean(dim=(2, 3))))[:, :, None, None]
        x2 = F.relu(self.middle(x2 + context))
        x1 = F.relu(self.fuse1(x1 + F.interpolate(x2, size=x1.shape[2:], mode="bilinear", align_corners=False)))
        x0 = F.relu(self.fuse0(x0 + F.interpolate(x1, size=x0.shape[2:], mode="bilinear", align_corners=False)))
        return self.out(x0)


def cell_rays_b2hw(features_bchw: torch.Tensor, focal_px_b: torch.Tensor) -> torch.Tensor:
    """(B, 2, h, w) x / z and y / z of the ray through each cell's pixel (8j + 4, 8i + 4),
    the principal point at the centre of the (8h, 8w) input image."""
    batch, _, rows, cols = features_bchw.shape
    u = torch.arange(cols, device=features_bchw.device, dtype=torch.float32) * OUTPUT_STRIDE + OUTPUT_STRIDE // 2
    v = torch.arange(rows, device=features_bchw.device, dtype=torch.float32) * OUTPUT_STRIDE + OUTPUT_STRIDE // 2
    focal = focal_px_b.float().view(batch, 1, 1)
    x = ((u - cols * OUTPUT_STRIDE / 2)[None, None, :] / focal).expand(batch, rows, cols)
    y = ((v - rows * OUTPUT_STRIDE / 2)[None, :, None] / focal).expand(batch, rows, cols)
    return torch.stack([x, y], 1).to(features_bchw.dtype)


def metric_depth_and_scale(
    output_b2hw: torch.Tensor, focal_px_b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, h, w) metric depth, log relative scale s and Laplace scale b = depth * exp(s), for
    input images of focal length `focal_px_b` (pixels of the network's input)."""
    log_depth_bhw = output_b2hw[:, 0] + torch.log(focal_px_b / REFERENCE_FOCAL_PX)[:, None, None]
    log_scale_bhw = output_b2hw[:, 1].clamp(*LOG_SCALE_RANGE)
    depth_bhw = log_depth_bhw.exp()
    return depth_bhw, log_scale_bhw, depth_bhw * log_scale_bhw.exp()


def depth_loss(output_b2hw: torch.Tensor, focal_px_b: torch.Tensor, truth_bhw: torch.Tensor) -> torch.Tensor:
    """Mean over pixels with true depth (> 0) of |log truth - log depth| (the depth's L1 term)
    plus the Laplace negative log-likelihood of that residual under the relative scale s,
    |r| / s + log s, with the residual held fixed: the scale learns how wrong the depth is
    without damping the depth's own gradient where the network is unsure (the trap of a
    learned variance, Seitzer et al. 2022)."""
    depth_bhw, log_scale_bhw, _ = metric_depth_and_scale(output_b2hw, focal_px_b)
    valid = truth_bhw > 0
    residual = (truth_bhw[valid].log() - depth_bhw[valid].log()).abs()
    scale_nll = residual.detach() / log_scale_bhw[valid].exp() + log_scale_bhw[valid]
    return (residual + scale_nll).mean()
