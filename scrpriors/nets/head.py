"""ACE's scene coordinate regression head, and GLACE's wider one with a position decoder.

Parameters keep the official names and 1x1-convolution shapes (out, in, 1, 1), so heads
saved by ACE or GLACE load unchanged, but the head runs on flat (N, C) features with
`F.linear`, which is several times faster than 1x1 convolutions on the CPU.

ACE adds one scene mean to every prediction. GLACE's position decoder replaces it with a
per-feature mean: a softmax over K cluster centres of the mapping cameras (`fcc` gives the
K logits), so that the offset the last layer regresses stays small in a large scene.
"""

from __future__ import annotations

import math
import re

import torch
import torch.nn.functional as F
from torch import nn

from scrpriors.nets.fused_relu import linear_relu
from scrpriors.runtime import autocast_dtype

HEAD_WIDTH = 512
GLACE_WIDTH = 768
"""GLACE's head width: its input is [256-d global descriptor, 512-d local feature]."""
MAX_SCALE = 4.0
MIN_SCALE = 0.01


class PointwiseLinear(nn.Module):
    """A 1x1 convolution's parameters applied as a linear layer to (N, C) rows."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        conv = nn.Conv2d(in_channels, out_channels, 1)
        self.weight = nn.Parameter(conv.weight.detach())
        self.bias = nn.Parameter(conv.bias.detach())

    def _weight_bias(self, prefix_d: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        weight = self.weight.flatten(1)
        if prefix_d is None:
            return weight, self.bias
        split = prefix_d.numel()
        return weight[:, split:], torch.addmv(self.bias.float(), weight[:, :split].float(), prefix_d.float())

    def forward(self, x_nc: torch.Tensor, prefix_d: torch.Tensor | None = None) -> torch.Tensor:
        """(N, in) -> (N, out). With a (D,) `prefix_d`, `x_nc` is (N, in - D) and the layer
        sees [prefix_d, x_nc] in every row; the prefix's share is folded into the bias."""
        return F.linear(x_nc, *self._weight_bias(prefix_d))

    def relu(self, x_nc: torch.Tensor, prefix_d: torch.Tensor | None = None) -> torch.Tensor:
        """ReLU of `forward`, fused into the product for bf16 inference on the CPU."""
        return linear_relu(x_nc, *self._weight_bias(prefix_d))


def decode_positions(logits_nk: torch.Tensor, centres_k3: torch.Tensor) -> torch.Tensor:
    """GLACE's position decoder: (N, K) logits -> (N, 3) softmax-weighted cluster centres."""
    return torch.softmax(logits_nk.float(), dim=1) @ centres_k3.float()


class Head(nn.Module):
    """Features (N, in_channels) -> scene coordinates (N, 3) in metres, world frame.

    `origin_xyz` is ACE's scene mean, shape (3,), or GLACE's K > 1 cluster centres, (K, 3),
    which turn the position decoder on."""

    def __init__(
        self,
        origin_xyz: torch.Tensor,
        num_head_blocks: int = 1,
        homogeneous: bool = True,
        in_channels: int = 512,
        width: int = HEAD_WIDTH,
    ) -> None:
        super().__init__()
        self.num_head_blocks = num_head_blocks
        self.homogeneous = homogeneous
        self.in_channels = in_channels
        self.head_skip = nn.Identity() if in_channels == width else PointwiseLinear(in_channels, width)
        self.res3_conv1 = PointwiseLinear(in_channels, width)
        self.res3_conv2 = PointwiseLinear(width, width)
        self.res3_conv3 = PointwiseLinear(width, width)
        for block in range(num_head_blocks):
            for layer in range(3):
                self.add_module(f"{block}c{layer}", PointwiseLinear(width, width))
        self.fc1 = PointwiseLinear(width, width)
        self.fc2 = PointwiseLinear(width, width)
        self.decodes_positions = origin_xyz.numel() > 3
        if self.decodes_positions:
            self.fcc = PointwiseLinear(width, origin_xyz.shape[0])
        self.fc3 = PointwiseLinear(width, 4 if homogeneous else 3)
        if homogeneous:
            # ACE's buffer names are inverted w.r.t. their use: max_inv_scale = 1 / max_scale
            # is the smallest homogeneous coordinate, min_inv_scale = 1 / min_scale the largest.
            self.register_buffer("max_scale", torch.tensor([MAX_SCALE]))
            self.register_buffer("min_scale", torch.tensor([MIN_SCALE]))
            self.register_buffer("max_inv_scale", 1.0 / self.max_scale)
            self.register_buffer("h_beta", math.log(2) / (1.0 - self.max_inv_scale))
            self.register_buffer("min_inv_scale", 1.0 / self.min_scale)
        if self.decodes_positions:
            self.register_buffer("centers", origin_xyz.detach().float().clone().view(1, -1, 3, 1, 1))
        else:
            self.register_buffer("mean", origin_xyz.detach().float().clone().view(1, 3, 1, 1))

    def _block(self, block: int, layer: int) -> PointwiseLinear:
        return getattr(self, f"{block}c{layer}")

    def _skip(self, features_nc: torch.Tensor, global_d: torch.Tensor | None) -> torch.Tensor:
        if global_d is None:
            return self.head_skip(features_nc)
        if isinstance(self.head_skip, PointwiseLinear):
            return self.head_skip(features_nc, global_d)
        return torch.cat([global_d.to(features_nc.dtype).expand(len(features_nc), -1), features_nc], 1)

    def forward(self, features_nc: torch.Tensor, global_d: torch.Tensor | None = None) -> torch.Tensor:
        """(N, in_channels) features -> (N, 3). Given one image's (D,) global descriptor
        `global_d`, `features_nc` is only its (N, in_channels - D) local part: the descriptor's
        share of the first layer is computed once, not for N concatenated rows (test time)."""
        x = self.res3_conv1.relu(features_nc, global_d)
        x = self.res3_conv2.relu(x)
        x = self.res3_conv3.relu(x)
        res = self._skip(features_nc, global_d) + x
        for block in range(self.num_head_blocks):
            x = self._block(block, 0).relu(res)
            x = self._block(block, 1).relu(x)
            x = self._block(block, 2).relu(x)
            res = res + x
        x = self.fc1.relu(res)
        x = self.fc2.relu(x)
        # The last layers stay in fp32 under bf16 autocast: coordinates need their precision.
        with torch.autocast(device_type=x.device.type, enabled=False):
            if self.decodes_positions:
                origin_n3 = decode_positions(self.fcc(x.float()), self.centers.view(-1, 3))
            else:
                origin_n3 = self.mean.view(1, 3)
            out = self.fc3(x.float())
            if self.homogeneous:
                h = F.softplus(out[:, 3:], beta=float(self.h_beta)) + self.max_inv_scale
                h = h.clamp(max=float(self.min_inv_scale))
                xyz = out[:, :3] / h
            else:
                xyz = out
            return xyz + origin_n3

    def for_inference(self, device: torch.device) -> Head:
        """This head on `device`, in eval mode, with its hidden layers stored in the device's
        autocast type so that prediction skips autocast's weight casts on every call; the
        output layers stay fp32. In place, for a head that is done training."""
        self.to(device)
        for name, layer in self.named_children():
            if name not in ("fcc", "fc3"):
                layer.to(autocast_dtype(device))
        return self.eval()

    def predict_map(self, features_bchw: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) features -> (B, 3, H, W) scene coordinates."""
        b, c, h, w = features_bchw.shape
        flat = features_bchw.permute(0, 2, 3, 1).reshape(-1, c)
        return self(flat).view(b, h, w, 3).permute(0, 3, 1, 2)

    @classmethod
    def from_state_dict(cls, state: dict[str, torch.Tensor]) -> Head:
        """A head whose architecture is read off the keys, as ACE infers it."""
        blocks = sum(1 for key in state if re.fullmatch(r"\d+c0\.weight", key))
        homogeneous = state["fc3.weight"].shape[0] == 4
        width, in_channels = state["res3_conv1.weight"].shape[:2]
        origin = state["centers"].view(-1, 3) if "centers" in state else state["mean"].view(3)
        head = cls(origin, blocks, homogeneous, in_channels, width)
        head.load_state_dict({key: value.float() for key, value in state.items()})
        return head
