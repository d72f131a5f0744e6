"""The batch every loss and prior sees: predictions with their geometry, kept together."""

from __future__ import annotations

from dataclasses import dataclass

import torch

MIN_DEPTH = 0.1
"""Predictions closer than this (metres) are invalid; depths are clamped to it before dividing."""
MAX_DEPTH = 1000.0
MAX_REPROJECTION_ERROR = 1000.0
"""Pixels; larger errors make a prediction invalid."""


@dataclass
class ScrBatch:
    """Scene coordinates predicted for B buffer samples, and what is known about them."""

    coords_world_b3: torch.Tensor
    coords_cam_b3: torch.Tensor
    """Predictions in the camera frame of the image each sample came from."""
    pixels_b2: torch.Tensor
    """(u, v) of each sample in its (augmented) image."""
    calibration_b33: torch.Tensor
    cam_to_world_b34: torch.Tensor
    reprojection_error_b: torch.Tensor
    """L1 pixel distance |du| + |dv| of the projected prediction."""
    measured_depth_b: torch.Tensor | None
    """Sensor depth at each sample in metres, 0 where invalid; None for RGB-only mapping."""
    iteration: int
    total_iterations: int
    network_depth_b2: torch.Tensor | None = None
    """(B, 2) metres: the depth network's depth at each sample and its Laplace scale; None without one."""

    @property
    def size(self) -> int:
        return self.coords_world_b3.shape[0]

    @property
    def depth_b(self) -> torch.Tensor:
        """Camera-frame depth of the predictions."""
        return self.coords_cam_b3[:, 2]

    @property
    def valid_b(self) -> torch.Tensor:
        """ACE's validity: in front of the camera, not absurdly far, reprojecting sensibly."""
        depth = self.depth_b
        return (depth >= MIN_DEPTH) & (depth <= MAX_DEPTH) & (self.reprojection_error_b <= MAX_REPROJECTION_ERROR)

    def rays_cam_b3(self) -> torch.Tensor:
        """K^-1 [u, v, 1]: camera-frame ray of each sample's pixel at unit depth."""
        k = self.calibration_b33
        x = (self.pixels_b2[:, 0] - k[:, 0, 2]) / k[:, 0, 0]
        y = (self.pixels_b2[:, 1] - k[:, 1, 2]) / k[:, 1, 1]
        return torch.stack([x, y, torch.ones_like(x)], 1)


def make_batch(
    coords_world_b3: torch.Tensor,
    world_to_cam_b34: torch.Tensor,
    cam_to_world_b34: torch.Tensor,
    calibration_b33: torch.Tensor,
    pixels_b2: torch.Tensor,
    measured_depth_b: torch.Tensor | None,
    iteration: int,
    total_iterations: int,
    network_depth_b2: torch.Tensor | None = None,
) -> ScrBatch:
    """Transform predictions into their cameras and measure their reprojection errors."""
    rotation = world_to_cam_b34[:, :, :3]
    translation = world_to_cam_b34[:, :, 3]
    coords_cam_b3 = torch.einsum("bij,bj->bi", rotation, coords_world_b3) + translation
    projected_b3 = torch.einsum("bij,bj->bi", calibration_b33, coords_cam_b3)
    depth_clamped = projected_b3[:, 2:].clamp(min=MIN_DEPTH)
    pixels_pred_b2 = projected_b3[:, :2] / depth_clamped
    error_b = (pixels_pred_b2 - pixels_b2).abs().sum(1)
    return ScrBatch(
        coords_world_b3,
        coords_cam_b3,
        pixels_b2,
        calibration_b33,
        cam_to_world_b34,
        error_b,
        measured_depth_b,
        iteration,
        total_iterations,
        network_depth_b2,
    )
