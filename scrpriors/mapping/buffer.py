"""The training buffer: encoder features of augmented mapping images, with their geometry."""
from __future__ import annotations

import logging
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from scrpriors.data.scene import Scene
from scrpriors.geometry import invert_pose
from scrpriors.mapping.augment import augment_view
from scrpriors.mapping.config import MappingConfig
from scrpriors.nets.encoder import Encoder
from scrpriors.nets.image_input import feature_pixels, normalise, to_gray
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
    world_to_cam_m34: torch.Tensor
    cam_to_world_m34: torch.Tensor
    calibration_m33: torch.Tensor

    def __len__(self) -> int:
        return self.features_nc.shape[0]

    def to(self, device: torch.device) -> "TrainingBuffer":
        moved = {f.name: getattr(self, f.name) for f in fields(self)}
        return TrainingBuffer(**{k: None if v is None else v.to(device) for k, v in moved.items()})

    def save(self, path: Path) -> None:
        torch.save({f.name: getattr(self, f.name) for f in fields(self)}, path)

    @classmethod
    def load(cls, path: Path) -> "TrainingBuffer":
        return cls(**torch.load(path, map_location="cpu", weights_only=True))


def build_buffer(
    scene: Scene,
    encoder: Encoder,
    config: MappingConfig,
    use_depth: bool,
    device: torch.device,
    rng: np.random.Generator,
) -> TrainingBuffer:
    """Fill a buffer of `config.buffer_size` features, passing over the shuffled mapping
    images as often as needed, each time with a fresh augmentation."""
    features, pixels, views, depths = [], [], [], []
    world_to_cam, cam_to_world, calibration = [], [], []
    filled = 0
    progress = tqdm(total=config.buffer_size, desc="buffer", unit="feat", unit_scale=True, leave=False, disable=None)
    with inference_context(device):
        while filled < config.buffer_size:
            for frame_index in rng.permutation(len(scene)):
                frame = scene.frames[frame_index]
                depth = frame.load_depth_m() if use_depth else None
                view = augment_view(
                    to_gray(frame.load_rgb()), depth, frame.intrinsics, frame.cam_to_world, config, rng
                )
                image = normalise(view.gray_hw).to(device, memory_format=torch.channels_last)
                feature_map = encoder(image)[0]
                _, rows, cols = feature_map.shape
                pixels_f2 = feature_pixels(rows * 8, cols * 8)
                u, v = pixels_f2[:, 0].astype(int), pixels_f2[:, 1].astype(int)
                usable = np.flatnonzero(view.valid_hw[v, u])
                if usable.size == 0:
                    continue
                take = min(config.samples_per_image, config.buffer_size - filled)
                chosen = rng.choice(usable, size=take, replace=True)
                flat = feature_map.reshape(feature_map.shape[0], -1)
                features.append(flat[:, torch.from_numpy(chosen).to(device)].T.half().cpu())
                pixels.append(torch.from_numpy(pixels_f2[chosen]))
                views.append(torch.full((take,), len(world_to_cam), dtype=torch.int64))
                if depth is not None:
                    depths.append(torch.from_numpy(view.depth_hw[v[chosen], u[chosen]].astype(np.float32)))
                world_to_cam.append(invert_pose(view.cam_to_world)[:3])
                cam_to_world.append(view.cam_to_world[:3])
                calibration.append(view.intrinsics.matrix)
                filled += take
                progress.update(take)
                if filled >= config.buffer_size:
                    break
    progress.close()
    logger.info("buffer: %d features from %d augmented views", filled, len(world_to_cam))

    def stack(matrices: list[np.ndarray]) -> torch.Tensor:
        return torch.from_numpy(np.stack(matrices)).float()

    return TrainingBuffer(
        features_nc=torch.cat(features),
        pixels_n2=torch.cat(pixels),
        view_n=torch.cat(views),
        measured_depth_n=torch.cat(depths) if use_depth else None,
        world_to_cam_m34=stack(world_to_cam),
        cam_to_world_m34=stack(cam_to_world),
        calibration_m33=stack(calibration),
    )
