"""Registering images against the current head: RANSAC-PnP on its scene coordinates, with
the inlier count as the confidence (as ACE0 registers)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import nn

from scrpriors.data.scene import Frame
from scrpriors.geometry import Intrinsics, invert_pose
from scrpriors.localize.localizer import predict_coordinates
from scrpriors.localize.ransac import RansacConfig, estimate_pose, reprojects_within
from scrpriors.progress import track


@dataclass(frozen=True)
class ImagePoints:
    """An image's confident predictions: those that reproject within a threshold."""

    pixels_k2: np.ndarray
    """(K, 2) pixel (u, v) in the original image."""
    coords_k3: np.ndarray
    """(K, 3) world coordinates."""
    colours_k3: np.ndarray
    """(K, 3) uint8 RGB of the pixel."""


@dataclass
class Registration:
    world_to_cam_n44: np.ndarray
    """(N, 4, 4) pose of each image registered."""
    inliers_n: np.ndarray
    """(N,) inlier count (10 px) of each pose: its confidence."""
    points: list[ImagePoints] = field(default_factory=list)
    """Per image, when asked for."""


def with_focal_factor(intrinsics: Intrinsics, factor: float) -> Intrinsics:
    return replace(intrinsics, fx=intrinsics.fx * factor, fy=intrinsics.fy * factor)


def _confident_points(
    rgb_hw3: np.ndarray,
    pixels_n2: np.ndarray,
    coords_n3: np.ndarray,
    resized: Intrinsics,
    original: Intrinsics,
    world_to_cam: np.ndarray,
    max_error_px: float,
) -> ImagePoints:
    keep = reprojects_within(pixels_n2, coords_n3, resized, world_to_cam, max_error_px)
    original_pixels = pixels_n2[keep] * (original.fx / resized.fx)
    columns = np.clip(original_pixels[:, 0].astype(int), 0, original.width - 1)
    rows = np.clip(original_pixels[:, 1].astype(int), 0, original.height - 1)
    return ImagePoints(original_pixels, coords_n3[keep], rgb_hw3[rows, columns])


def register_images(
    encoder: nn.Module,
    head: nn.Module,
    frames: list[Frame],
    focal_factor: float,
    ransac: RansacConfig,
    device: torch.device,
    desc: str = "register",
    points_within_px: float | None = None,
    held_world_to_cam: dict[int, np.ndarray] | None = None,
) -> Registration:
    """The pose of each frame against `head`, its focal length scaled by `focal_factor`; with
    `points_within_px`, also each image's predictions that reproject within that many pixels.
    A frame in `held_world_to_cam` (by position in `frames`) keeps that pose, scored by the
    same rule as RANSAC's inliers: its predictions within the threshold of it."""
    held_world_to_cam = held_world_to_cam or {}
    poses, inliers, points = [], [], []
    head.eval()
    for position, frame in enumerate(track(frames, desc=desc, unit="img")):
        intrinsics = with_focal_factor(frame.intrinsics, focal_factor)
        rgb = frame.load_rgb()
        pixels_n2, coords_n3, resized = predict_coordinates(encoder, head, rgb, intrinsics, device)
        if position in held_world_to_cam:
            world_to_cam = held_world_to_cam[position]
            count = int(reprojects_within(pixels_n2, coords_n3, resized, world_to_cam, ransac.threshold_px).sum())
        else:
            estimate = estimate_pose(pixels_n2, coords_n3, resized, ransac)
            world_to_cam, count = invert_pose(estimate.cam_to_world), estimate.inliers
        poses.append(world_to_cam)
        inliers.append(count)
        if points_within_px is not None:
            points.append(
                _confident_points(rgb, pixels_n2, coords_n3, resized, intrinsics, world_to_cam, points_within_px)
            )
    return Registration(np.array(poses).reshape(-1, 4, 4), np.array(inliers, dtype=np.int64), points)
