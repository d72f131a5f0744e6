"""`localize`: poses of query images against a map, with their errors when known."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from scrpriors.data.scene import Frame, Scene
from scrpriors.eval.metrics import AccuracySummary, summarise
from scrpriors.geometry import Intrinsics, pose_errors
from scrpriors.localize.pose_file import pose_line, write_pose_file
from scrpriors.localize.ransac import RansacConfig, estimate_pose
from scrpriors.mapfile import load_map
from scrpriors.nets.encoder import load_encoder
from scrpriors.nets.image_input import (
    SHORT_SIDE,
    crop_to_stride,
    feature_pixels,
    normalise,
    resize_to_short_side,
    to_gray,
)
from scrpriors.output_paths import check_output_file
from scrpriors.runtime import inference_context, resolve_device
from scrpriors.settings import setting


@dataclass(frozen=True)
class LocalizeConfig:
    """How `localize` estimates query poses."""

    encoder: str | None = setting(None, "encoder weights; default: the one the map records")
    device: str = setting("auto", "'cpu', 'cuda', or 'auto' (CUDA when present)")
    ransac: RansacConfig = field(default_factory=RansacConfig)


@dataclass(frozen=True)
class QueryResult:
    name: str
    cam_to_world: np.ndarray
    inliers: int
    rotation_error_deg: float
    """nan without ground truth."""
    translation_error_m: float
    seconds: float


@dataclass
class LocalizationResult:
    queries: list[QueryResult]
    summary: AccuracySummary | None
    """None when the queries have no ground-truth poses."""

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * float(np.mean([q.seconds for q in self.queries]))


class ScenePredictor:
    """A map with its encoder: scene coordinates for any frame."""

    def __init__(self, map_path: Path, encoder: str | None = None, device: str = "auto") -> None:
        self.device = resolve_device(device)
        self.scene_map = load_map(map_path)
        self.scene_map.head.to(self.device).eval()
        self.encoder = self._encoder(encoder).to(self.device, memory_format=torch.channels_last)

    def _encoder(self, override: str | None) -> nn.Module:
        recorded = self.scene_map.encoder
        if override is None and recorded is None:
            raise ValueError("this map is a bare ACE head that records no encoder; pass --encoder FILE")
        encoder, identity = load_encoder(override or recorded.source)
        if recorded is not None and identity.sha256 != recorded.sha256:
            raise ValueError(
                f"encoder {identity.source} is not the one this map was trained with "
                f"({recorded.source}); pass that encoder's file with --encoder"
            )
        return encoder

    def predict(self, frame: Frame) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
        """(N, 2) pixels, (N, 3) world coordinates, and the intrinsics of the resized image
        those pixels refer to."""
        head, short_side = self.scene_map.head, self.scene_map.short_side
        return predict_coordinates(self.encoder, head, frame.load_rgb(), frame.intrinsics, self.device, short_side)


def predict_coordinates(
    encoder: nn.Module,
    head: nn.Module,
    rgb_hw3: np.ndarray,
    intrinsics: Intrinsics,
    device: torch.device,
    short_side: int = SHORT_SIDE,
) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
    """Scene coordinates of an image as ACE predicts them: (N, 2) pixels, (N, 3) world
    coordinates, and the intrinsics of the resized image those pixels refer to."""
    gray, intrinsics = resize_to_short_side(to_gray(rgb_hw3), intrinsics, short_side)
    gray = crop_to_stride(gray)
    intrinsics = intrinsics.with_size(gray.shape[1], gray.shape[0])
    with inference_context(device):
        features = encoder(normalise(gray).to(device, memory_format=torch.channels_last))
        coords_b3hw = head.predict_map(features)
    coords_n3 = coords_b3hw[0].float().reshape(3, -1).T.cpu().numpy()
    return feature_pixels(*gray.shape), coords_n3, intrinsics


def localize_scene(
    map_path: Path, scene: Scene, config: LocalizeConfig, poses_out: Path | None = None
) -> LocalizationResult:
    """Estimate every query's pose; write ACE's pose file to `poses_out` if given."""
    if poses_out is not None:
        check_output_file(poses_out, "the pose file")
    predictor = ScenePredictor(map_path, config.encoder, config.device)
    results = []
    for frame in tqdm(scene.frames, desc="localize", unit="img", leave=False, disable=None):
        start = time.perf_counter()
        pixels_n2, coords_n3, intrinsics = predictor.predict(frame)
        estimate = estimate_pose(pixels_n2, coords_n3, intrinsics, config.ransac)
        seconds = time.perf_counter() - start
        errors = (float("nan"), float("nan"))
        if frame.cam_to_world is not None:
            errors = pose_errors(estimate.cam_to_world, frame.cam_to_world)
        results.append(QueryResult(frame.name, estimate.cam_to_world, estimate.inliers, *errors, seconds))
    summary = None
    if scene.has_poses:
        summary = summarise(
            np.array([q.rotation_error_deg for q in results]),
            np.array([q.translation_error_m for q in results]),
        )
    if poses_out is not None:
        lines = [
            pose_line(q.name, q.cam_to_world, q.rotation_error_deg, q.translation_error_m, q.inliers) for q in results
        ]
        write_pose_file(poses_out, lines)
    return LocalizationResult(results, summary)
