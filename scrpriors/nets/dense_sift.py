"""Dense multi-scale RootSIFT: a training-free stand-in for the encoder.

Four SIFT descriptors (128 values each, patch sizes 8 to 64 pixels) computed by OpenCV
at every feature cell's pixel (8j + 4, 8i + 4) make the same 512-channel, stride-8 map
the encoder gives, so the same head and mapping code run on it. OpenCV's cost grows with
the patch area (4 s for 4800 patches of 64 px), so larger patches are described as
8-pixel patches of a downscaled image, as an image pyramid would (~0.35 s per 640x480
image on 2 cores).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import nn

from scrpriors.nets.features_contract import FEATURE_DIM, IMAGE_MEAN, IMAGE_STD, OUTPUT_STRIDE

SOURCE = "dense-sift"
PATCH_SIZES = (8, 16, 32, 64)
"""SIFT keypoint sizes in pixels of the input image; 4 x 128 = FEATURE_DIM channels."""
BASE_SIZE = 8
"""Patch size at which every descriptor is computed, on the image downscaled to match."""


class DenseSift(nn.Module):
    """(B, 1, H, W) normalised grayscale -> (B, 512, H/8, W/8) RootSIFT, each 128-block
    scaled to norm sqrt(128) so that a channel is of unit scale like the encoder's."""

    def _describe_scale(self, gray_hw: np.ndarray, size: int) -> np.ndarray:
        """(h * w, 128) RootSIFT of patches `size` wide at the feature cells' pixels."""
        rows, cols = gray_hw.shape[0] // OUTPUT_STRIDE, gray_hw.shape[1] // OUTPUT_STRIDE
        v, u = np.mgrid[0:rows, 0:cols] * OUTPUT_STRIDE + OUTPUT_STRIDE / 2
        factor = size / BASE_SIZE
        image = gray_hw
        if factor > 1:
            shape = (round(gray_hw.shape[1] / factor), round(gray_hw.shape[0] / factor))
            image = cv2.resize(gray_hw, shape, interpolation=cv2.INTER_AREA)
        centres = (np.stack([u.ravel(), v.ravel()], 1) + 0.5) / factor - 0.5
        keypoints = cv2.KeyPoint.convert(centres.astype(np.float32), size=BASE_SIZE)
        _, descriptors = cv2.SIFT_create().compute(image, keypoints)
        if descriptors is None or len(descriptors) != rows * cols:
            raise RuntimeError(f"OpenCV dropped dense SIFT patches of an image of {gray_hw.shape}")
        root = np.sqrt(descriptors / np.maximum(descriptors.sum(1, keepdims=True), 1e-6))
        return (root * np.sqrt(128.0)).astype(np.float32)

    def _describe(self, gray_hw: np.ndarray) -> np.ndarray:
        rows, cols = gray_hw.shape[0] // OUTPUT_STRIDE, gray_hw.shape[1] // OUTPUT_STRIDE
        blocks = [self._describe_scale(gray_hw, size) for size in PATCH_SIZES]
        return np.concatenate(blocks, 1).T.reshape(FEATURE_DIM, rows, cols)

    def forward(self, image_b1hw: torch.Tensor) -> torch.Tensor:
        gray = (image_b1hw.detach().float() * IMAGE_STD + IMAGE_MEAN).clamp(0, 1) * 255
        gray_bhw = gray[:, 0].round().to(torch.uint8).cpu().numpy()
        features = np.stack([self._describe(g) for g in gray_bhw])
        return torch.from_numpy(features).to(image_b1hw.device)
