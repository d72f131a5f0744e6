"""ACE's mapping-image augmentation with the matching change of intrinsics and pose."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scrpriors.geometry import Intrinsics, invert_pose, rotation_about_z
from scrpriors.mapping.config import MappingConfig
from scrpriors.nets.image_input import crop_to_stride


@dataclass
class AugmentedView:
    gray_hw: np.ndarray
    """float32 luminance in [0, 1]."""
    valid_hw: np.ndarray
    """bool: pixel shows the original image (not rotation padding)."""
    depth_hw: np.ndarray | None
    """metres, 0 = invalid, aligned with gray_hw: (H, W), or (H, W, C) for C depth maps warped alike."""
    intrinsics: Intrinsics
    cam_to_world: np.ndarray


def augment_view(
    gray_hw: np.ndarray,
    depth_hw: np.ndarray | None,
    intrinsics: Intrinsics,
    cam_to_world: np.ndarray,
    config: MappingConfig,
    rng: np.random.Generator,
) -> AugmentedView:
    """Rescale (shorter side `config.short_side` x U(min, max)), rotate in-plane about the principal point,
    and jitter brightness and contrast.

    Rotating the image by theta about the principal point equals rotating the camera about
    its optical axis: world-to-camera becomes Rz(theta) @ world-to-camera.
    """
    height, width = gray_hw.shape
    factor = config.short_side / min(height, width) * rng.uniform(config.aug_scale_min, config.aug_scale_max)
    k = intrinsics.scaled(factor)
    size = (k.width, k.height)
    gray = cv2.resize(gray_hw, size, interpolation=cv2.INTER_LINEAR)
    depth = None if depth_hw is None else cv2.resize(depth_hw, size, interpolation=cv2.INTER_NEAREST)

    theta = np.radians(rng.uniform(-config.aug_rotation_deg, config.aug_rotation_deg))
    c, s = np.cos(theta), np.sin(theta)
    affine = np.array([[c, -s, k.cx - c * k.cx + s * k.cy], [s, c, k.cy - s * k.cx - c * k.cy]], dtype=np.float64)
    gray = cv2.warpAffine(gray, affine, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    valid = cv2.warpAffine(np.ones(gray.shape, np.uint8), affine, size, flags=cv2.INTER_NEAREST, borderValue=0).astype(
        bool
    )
    if depth is not None:
        depth = cv2.warpAffine(depth, affine, size, flags=cv2.INTER_NEAREST, borderValue=0)

    brightness = rng.uniform(1 - config.aug_brightness, 1 + config.aug_brightness)
    contrast = rng.uniform(1 - config.aug_contrast, 1 + config.aug_contrast)
    gray = gray * brightness
    gray = np.clip((gray - gray.mean()) * contrast + gray.mean(), 0.0, 1.0).astype(np.float32)

    rotated_cam_to_world = cam_to_world @ invert_pose(rotation_about_z(theta))
    gray, valid = crop_to_stride(gray), crop_to_stride(valid)
    depth = None if depth is None else crop_to_stride(depth)
    height, width = gray.shape
    return AugmentedView(gray, valid, depth, k.with_size(width, height), rotated_cam_to_world)
