"""Turning an RGB image into the encoder's input, as ACE prepares it."""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import nn

from scrpriors.geometry import Intrinsics
from scrpriors.nets.features_contract import IMAGE_MEAN, IMAGE_STD, OUTPUT_STRIDE
from scrpriors.runtime import inference_context

SHORT_SIDE = 480
"""ACE resizes every image so that its shorter side has this many pixels."""


def to_gray(rgb_hw3: np.ndarray) -> np.ndarray:
    """(H, W) float32 luminance in [0, 1]."""
    return cv2.cvtColor(rgb_hw3, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


def resize_to_short_side(
    gray_hw: np.ndarray, intrinsics: Intrinsics, short_side: int = SHORT_SIDE
) -> tuple[np.ndarray, Intrinsics]:
    height, width = gray_hw.shape
    factor = short_side / min(height, width)
    if abs(factor - 1.0) < 1e-9:
        return gray_hw, intrinsics
    scaled = intrinsics.scaled(factor)
    resized = cv2.resize(gray_hw, (scaled.width, scaled.height), interpolation=cv2.INTER_LINEAR)
    return resized, scaled


def crop_to_stride(image_hw: np.ndarray) -> np.ndarray:
    """Drop the last rows and columns so both sides are multiples of the output stride,
    making feature (i, j) see pixel (8j + 4, 8i + 4) for every feature; K is unchanged."""
    height, width = image_hw.shape[:2]
    return image_hw[: height - height % OUTPUT_STRIDE, : width - width % OUTPUT_STRIDE]


def normalise(gray_hw: np.ndarray) -> torch.Tensor:
    """(1, 1, H, W) network input."""
    return torch.from_numpy((gray_hw - IMAGE_MEAN) / IMAGE_STD)[None, None]


def feature_pixels(height: int, width: int) -> np.ndarray:
    """(h * w, 2) pixel (u, v) seen by each feature of an H x W image, row-major."""
    rows, cols = height // OUTPUT_STRIDE, width // OUTPUT_STRIDE
    v, u = np.mgrid[0:rows, 0:cols]
    pixels = np.stack([u.ravel(), v.ravel()], 1) * OUTPUT_STRIDE + OUTPUT_STRIDE // 2
    return pixels.astype(np.float32)


def image_features(
    encoder: nn.Module,
    rgb_hw3: np.ndarray,
    intrinsics: Intrinsics,
    device: torch.device,
    short_side: int = SHORT_SIDE,
) -> tuple[torch.Tensor, np.ndarray, Intrinsics]:
    """An image's encoder features as ACE computes them at test time: (1, 512, h, w), the
    (h * w, 2) pixels they see, and the intrinsics of the resized image those pixels refer to."""
    gray, intrinsics = resize_to_short_side(to_gray(rgb_hw3), intrinsics, short_side)
    gray = crop_to_stride(gray)
    intrinsics = intrinsics.with_size(gray.shape[1], gray.shape[0])
    with inference_context(device):
        features = encoder(normalise(gray).to(device, memory_format=torch.channels_last))
    return features, feature_pixels(*gray.shape), intrinsics
