"""The training buffer: encoder features of augmented mapping images, with their geometry."""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from scrpriors.data.scene import Scene
from scrpriors.geometry import invert_pose
from scrpriors.mapping.augment import AugmentedView, augment_view
from scrpriors.mapping.config import MappingConfig
from scrpriors.monodepth.network import DepthNetwork, append_network_maps, predicted_maps
from scrpriors.nets.features_contract import FEATURE_DIM, OUTPUT_STRIDE
from scrpriors.nets.image_input import feature_pixels, normalise, to_gray
from scrpriors.progress import progress
from scrpriors.runtime import inference_context

logger = logging.getLogger(__name__)


@dataclass
class TrainingBuffer:
    """N features drawn from M augmented views; per-view geometry is stored once."""

    features_nc: torch.Tensor
    """(N, 512) fp16."""
    pixels_n2: torch.Tensor
    """(N, 2) pixel (u, v) of each feature in its augmented view."""
    view_n: torch.Tensor
    """(N,) index of the view each feature came from."""
    measured_depth_n: torch.Tensor | None
    """(N,) sensor depth at each feature in metres (0 = none); None for RGB-only."""
    network_depth_n2: torch.Tensor | None
    """(N, 2) the depth network's depth and Laplace scale at each feature, metres; None without it."""
    world_to_cam_m34: torch.Tensor
    cam_to_world_m34: torch.Tensor
    calibration_m33: torch.Tensor
    frame_m: torch.Tensor
    """(M,) index of the scene frame each view was augmented from (GLACE's global descriptor)."""

    def __len__(self) -> int:
        return self.features_nc.shape[0]

    def to(self, device: torch.device) -> TrainingBuffer:
        moved = {f.name: getattr(self, f.name) for f in fields(self)}
        return TrainingBuffer(**{k: None if v is None else v.to(device) for k, v in moved.items()})

    def save(self, path: Path) -> None:
        torch.save({f.name: getattr(self, f.name) for f in fields(self)}, path)

    @classmethod
    def load(cls, path: Path) -> TrainingBuffer:
        return cls(**torch.load(path, map_location="cpu", weights_only=True))


def sample_view(
    view: AugmentedView, encoder: nn.Module, count: int, device: torch.device, rng: np.random.Generator
) -> tuple[torch.Tensor, np.ndarray, np.ndarray | None] | None:
    """`count` features drawn with replacement over the view's valid pixels: (count, 512)
    features, (count, 2) pixels and (count,) or (count, C) depths; None if no pixel is valid."""
    feature_map = encoder(normalise(view.gray_hw).to(device, memory_format=torch.channels_last))[0]
    channels, rows, cols = feature_map.shape
    pixels_f2 = feature_pixels(rows * OUTPUT_STRIDE, cols * OUTPUT_STRIDE)
    u, v = pixels_f2[:, 0].astype(int), pixels_f2[:, 1].astype(int)
    usable = np.flatnonzero(view.valid_hw[v, u])
    if usable.size == 0:
        return None
    chosen = rng.choice(usable, size=count, replace=True)
    features = feature_map.reshape(channels, -1)[:, torch.from_numpy(chosen).to(device)].T
    depths = None if view.depth_hw is None else view.depth_hw[v[chosen], u[chosen]]
    return features, pixels_f2[chosen], depths


def build_buffer(
    scene: Scene,
    encoder: nn.Module,
    config: MappingConfig,
    use_depth: bool,
    device: torch.device,
    rng: np.random.Generator,
    depth_network: DepthNetwork | None = None,
) -> TrainingBuffer:
    """Fill a buffer of `config.buffer_size` features, passing over the shuffled mapping
    images as often as needed, each time with a fresh augmentation; with `depth_network`,
    its depth and scale at every feature as well."""
    size = config.buffer_size
    features_nc = torch.empty((size, FEATURE_DIM), dtype=torch.float16)
    pixels_n2 = torch.empty((size, 2))
    view_n = torch.empty(size, dtype=torch.int64)
    depth_n = torch.zeros(size) if use_depth else None
    network_n2 = None if depth_network is None else torch.zeros((size, 2))
    network_maps: dict[int, np.ndarray] = {}
    """(H, W, 2) of each frame, predicted on its first augmentation."""
    world_to_cam, cam_to_world, calibration, frame_m = [], [], [], []
    filled = 0
    bar = progress(size, "buffer", "feat")
    with inference_context(device):
        while filled < size:
            for frame_index in rng.permutation(len(scene)):
                frame = scene.frames[frame_index]
                if depth_network is not None and frame_index not in network_maps:
                    network_maps[frame_index] = predicted_maps(depth_network, frame.load_rgb(), frame.intrinsics)
                depth = append_network_maps(frame.load_depth_m() if use_depth else None,
                                            network_maps.get(frame_index))
                view = augment_view(to_gray(frame.load_rgb()), depth, frame.intrinsics, frame.cam_to_world, config, rng)
                take = min(config.samples_per_image, size - filled)
                sample = sample_view(view, encoder, take, device, rng)
                if sample is None:
                    continue
                features, pixels, depths = sample
                rows = slice(filled, filled + take)
                features_nc[rows] = features.half().cpu()
                pixels_n2[rows] = torch.from_numpy(pixels)
                view_n[rows] = len(world_to_cam)
                if depths is not None:
                    depths = depths.astype(np.float32).reshape(take, -1)
                if depth_n is not None:
                    depth_n[rows] = torch.from_numpy(depths[:, 0])
                if network_n2 is not None:
                    network_n2[rows] = torch.from_numpy(depths[:, -2:])
                world_to_cam.append(invert_pose(view.cam_to_world)[:3])
                cam_to_world.append(view.cam_to_world[:3])
                calibration.append(view.intrinsics.matrix)
                frame_m.append(frame_index)
                filled += take
                bar.update(take)
                if filled >= size:
                    break
    bar.close()
    logger.info("buffer: %d features from %d augmented views", filled, len(world_to_cam))

    def stack(matrices: list[np.ndarray]) -> torch.Tensor:
        return torch.from_numpy(np.stack(matrices)).float()

    return TrainingBuffer(
        features_nc,
        pixels_n2,
        view_n,
        depth_n,
        network_n2,
        stack(world_to_cam),
        stack(cam_to_world),
        stack(calibration),
        torch.tensor(frame_m, dtype=torch.int64),
    )
