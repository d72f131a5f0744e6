"""Encoder features of every image, augmented and sampled once for the whole reconstruction.

The encoder is frozen, so the features of an augmented view do not change between rounds;
only the poses and the focal length do. Each round trains on the rows of the images
registered so far, with the geometry of each view derived from its image's current pose:
world-to-camera of a view = its in-plane rotation @ world-to-camera of its image, and its
intrinsics are the image's scaled by the view's resize factor.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn

from scrpriors.data.images import read_depth_mm
from scrpriors.geometry import invert_pose
from scrpriors.mapping.augment import augment_view
from scrpriors.mapping.buffer import sample_view
from scrpriors.mapping.config import MappingConfig
from scrpriors.monodepth.network import DepthNetwork, append_network_maps, predicted_maps
from scrpriors.nets.features_contract import FEATURE_DIM
from scrpriors.nets.image_input import to_gray
from scrpriors.progress import progress, track
from scrpriors.runtime import inference_context
from scrpriors.sfm.inputs import ReconstructionInput

logger = logging.getLogger(__name__)

MEASURED, SEED = 0, 1
"""Columns of FeatureCache.depth_n2: sensor depth, and the depth used to seed."""
NETWORK_DEPTH, NETWORK_SCALE = 0, 1
"""Columns of FeatureCache.network_n2: the depth network's depth and its Laplace scale."""


@dataclass
class FeatureCache:
    features_nc: torch.Tensor
    """(N, 512) fp16."""
    pixels_n2: torch.Tensor
    """(N, 2) pixel (u, v) of each feature in its augmented view."""
    view_n: torch.Tensor
    """(N,) view of each feature."""
    depth_n2: torch.Tensor | None
    """(N, 2) metres, 0 = none: sensor depth and seeding depth; None without any depth."""
    network_n2: torch.Tensor | None
    """(N, 2) metres: the depth network's depth and Laplace scale; None without a depth network."""
    image_v: torch.Tensor
    """(V,) image index of each view."""
    rotation_v33: torch.Tensor
    """(V, 3, 3) in-plane rotation of each view: view world-to-camera = R @ image world-to-camera."""
    scale_v: torch.Tensor
    """(V,) resize factor of each view's intrinsics relative to its image's."""

    def rows_of(self, images: list[int]) -> torch.Tensor:
        """Indices of the features of the given images."""
        wanted = torch.zeros(int(self.image_v.max()) + 1, dtype=torch.bool)
        wanted[torch.as_tensor(images, dtype=torch.long)] = True
        return torch.nonzero(wanted[self.image_v[self.view_n]]).squeeze(1)


def _depth_stack(inputs: ReconstructionInput, index: int) -> np.ndarray | None:
    """(H, W, 2) sensor and seeding depth of one image; seeding falls back to the sensor's."""
    frame = inputs.frames[index]
    measured = frame.load_depth_m() if frame.depth is not None else None
    seed_source = inputs.seed_depth[index]
    seeding = None
    if seed_source is not None:
        seeding = read_depth_mm(seed_source.path).astype(np.float32) / 1000.0
    if measured is None and seeding is None:
        return None
    shape = (measured if measured is not None else seeding).shape
    measured = np.zeros(shape, np.float32) if measured is None else measured
    seeding = measured if seeding is None else seeding
    if seeding.shape != measured.shape:
        seeding = cv2.resize(seeding, measured.shape[::-1], interpolation=cv2.INTER_NEAREST)
    return np.stack([measured, seeding], axis=2)


def build_feature_cache(
    inputs: ReconstructionInput,
    encoder: nn.Module,
    augmentation: MappingConfig,
    passes: int,
    samples_per_image: int,
    device: torch.device,
    seed: int,
    depth_network: DepthNetwork | None = None,
) -> FeatureCache:
    """`passes` augmented views of every image, `samples_per_image` features from each; with
    `depth_network`, its depth and scale at every feature as well."""
    rng = np.random.default_rng(seed)
    count = len(inputs)
    with_depth = inputs.has_seeding_depth
    network_maps = None
    if depth_network is not None:
        frames = track(inputs.frames, desc="depth network", unit="img")
        network_maps = [predicted_maps(depth_network, frame.load_rgb(), frame.intrinsics) for frame in frames]
    size = passes * count * samples_per_image
    features_nc = torch.empty((size, FEATURE_DIM), dtype=torch.float16)
    pixels_n2 = torch.empty((size, 2))
    view_n = torch.empty(size, dtype=torch.int64)
    depth_n2 = torch.zeros((size, 2)) if with_depth else None
    network_n2 = None if network_maps is None else torch.zeros((size, 2))
    image_v, rotation_v, scale_v = [], [], []
    filled = 0
    encoder = encoder.to(device, memory_format=torch.channels_last)
    bar = progress(passes * count, "features", "view")
    with inference_context(device):
        for _ in range(passes):
            for index in rng.permutation(count):
                frame = inputs.frames[index]
                # Every depth map of the image is warped with it: sensor and seeding, then the network's.
                depth = append_network_maps(_depth_stack(inputs, index) if with_depth else None,
                                            None if network_maps is None else network_maps[index])
                view = augment_view(to_gray(frame.load_rgb()), depth, frame.intrinsics, np.eye(4), augmentation, rng)
                bar.update(1)
                sample = sample_view(view, encoder, samples_per_image, device, rng)
                if sample is None:
                    continue
                features, pixels, depths = sample
                rows = slice(filled, filled + samples_per_image)
                features_nc[rows] = features.half().cpu()
                pixels_n2[rows] = torch.from_numpy(pixels)
                view_n[rows] = len(image_v)
                if depth_n2 is not None:
                    depth_n2[rows] = torch.from_numpy(depths[:, :2].astype(np.float32))
                if network_n2 is not None:
                    network_n2[rows] = torch.from_numpy(depths[:, -2:].astype(np.float32))
                image_v.append(int(index))
                rotation_v.append(invert_pose(view.cam_to_world)[:3, :3])
                scale_v.append(view.intrinsics.fx / frame.intrinsics.fx)
                filled += samples_per_image
    bar.close()
    logger.info("feature cache: %d features from %d augmented views of %d images", filled, len(image_v), count)
    return FeatureCache(
        features_nc[:filled],
        pixels_n2[:filled],
        view_n[:filled],
        None if depth_n2 is None else depth_n2[:filled],
        None if network_n2 is None else network_n2[:filled],
        torch.tensor(image_v, dtype=torch.int64),
        torch.from_numpy(np.stack(rotation_v)).float(),
        torch.tensor(scale_v, dtype=torch.float32),
    )
