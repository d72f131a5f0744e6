"""`localize`: poses of query images against a map, with their errors when known."""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from scrpriors.data.scene import Frame, Scene
from scrpriors.eval.metrics import AccuracySummary, summarise
from scrpriors.geometry import Intrinsics, pose_errors
from scrpriors.global_features.descriptor import FILE
from scrpriors.localize.pose_file import pose_line, write_pose_file
from scrpriors.localize.ransac import PoseEstimate, RansacConfig, estimate_pose
from scrpriors.mapfile import load_map
from scrpriors.nets.encoder import for_inference, load_encoder, load_recorded_encoder
from scrpriors.nets.head import Head
from scrpriors.nets.image_input import image_features
from scrpriors.output_paths import check_output_file
from scrpriors.progress import track
from scrpriors.runtime import inference_context, resolve_device
from scrpriors.settings import check_settings, setting

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LocalizeConfig:
    """How `localize` estimates query poses."""

    encoder: str | None = setting(None, "encoder weights; default: the one the map records")
    global_features: str | None = setting(
        None, "the queries' features.npy, for a GLACE map trained on global features from a file"
    )
    device: str = setting("auto", "'cpu', 'cuda', or 'auto' (CUDA when present)")
    gate_heads: int = setting(
        2,
        "an ensemble runs only the heads of the clusters nearest the query, this many: each head ranked by its "
        "mapping image nearest the query by global descriptor; 0 runs every head",
        minimum=0,
    )
    ransac: RansacConfig = field(default_factory=RansacConfig)

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class QueryResult:
    name: str
    cam_to_world: np.ndarray
    inliers: int
    rotation_error_deg: float
    """nan without ground truth."""
    translation_error_m: float
    seconds: float
    heads: tuple[int, ...]
    """The map's heads that ran on this query: all of them, or those an ensemble's gate chose."""


@dataclass
class LocalizationResult:
    queries: list[QueryResult]
    summary: AccuracySummary | None
    """None when the queries have no ground-truth poses."""

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * float(np.mean([q.seconds for q in self.queries]))


class ScenePredictor:
    """A map with its encoder: scene coordinates for any frame, from each of the map's heads."""

    def __init__(self, map_path: Path, encoder: str | None = None, device: str = "auto") -> None:
        self.device = resolve_device(device)
        self.scene_map = load_map(map_path)
        for head in self.scene_map.heads:
            head.for_inference(self.device)
        self.encoder = for_inference(self._encoder(encoder), self.device)

    def _encoder(self, override: str | None) -> nn.Module:
        recorded = self.scene_map.encoder
        if override is None:
            if recorded is None:
                raise ValueError("this map is a bare ACE head that records no encoder; pass --encoder FILE")
            return load_recorded_encoder(recorded)
        encoder, identity = load_encoder(override)
        if recorded is not None and identity.sha256 != recorded.sha256:
            raise ValueError(
                f"--encoder {identity.source} (digest {identity.sha256[:12]}) is not the encoder this map was "
                f"trained with ({recorded.source}, digest {recorded.sha256[:12]}); pass that encoder's file, or "
                "leave out --encoder to use the one the map records"
            )
        return encoder

    def features(self, frame: Frame) -> tuple[torch.Tensor, np.ndarray, Intrinsics]:
        """The frame's (1, 512, h, w) encoder features, the (h * w, 2) pixels they see, and the
        intrinsics of the resized image those pixels refer to."""
        return image_features(self.encoder, frame.load_rgb(), frame.intrinsics, self.device, self.scene_map.short_side)

    def chosen_heads(self, features_1chw: torch.Tensor, gate_heads: int) -> list[int]:
        """The heads a frame with these encoder features runs: those the ensemble's gate
        chooses (`LocalizeConfig.gate_heads`), or every head (one head, a map without a gate,
        or gate_heads 0 or at least the number of heads)."""
        gate, count = self.scene_map.gate, len(self.scene_map.heads)
        if gate is None or not 0 < gate_heads < count:
            return list(range(count))
        return gate.choose(features_1chw, gate_heads)

    def coordinates(
        self, features_1chw: torch.Tensor, global_d: torch.Tensor | None = None, heads: Sequence[int] | None = None
    ) -> list[np.ndarray]:
        """(h * w, 3) world coordinates from each of `heads` (default: every head), in that
        order. `global_d` is the frame's descriptor from a features.npy; a map with the pooled
        descriptor computes its own."""
        descriptor = self.scene_map.global_descriptor
        if descriptor is not None and global_d is None:
            global_d = descriptor.from_features(features_1chw)[0]
        chosen = range(len(self.scene_map.heads)) if heads is None else heads
        return [head_coordinates(self.scene_map.heads[index], features_1chw, global_d) for index in chosen]

    def predict(self, frame: Frame) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
        """(N, 2) pixels, (N, 3) world coordinates, and the intrinsics of the resized image
        those pixels refer to; for a map with one head and no descriptor file."""
        if len(self.scene_map.heads) > 1:
            raise ValueError(
                f"this map is an ensemble of {len(self.scene_map.heads)} heads; only `localize` chooses "
                "between them, by their RANSAC inliers"
            )
        features, pixels_n2, intrinsics = self.features(frame)
        (coords_n3,) = self.coordinates(features)
        return pixels_n2, coords_n3, intrinsics


def head_coordinates(head: Head, features_1chw: torch.Tensor, global_d: torch.Tensor | None = None) -> np.ndarray:
    """(h * w, 3) world coordinates of one image's (1, C, h, w) features; a GLACE head also
    takes the image's (D,) global descriptor, without training noise."""
    with inference_context(features_1chw.device):
        if global_d is None:
            coords_b3hw = head.predict_map(features_1chw)
            return coords_b3hw[0].float().reshape(3, -1).T.cpu().numpy()
        local_nc = features_1chw[0].flatten(1).T
        coords_n3 = head(local_nc, global_d.to(local_nc.device))
        return coords_n3.float().cpu().numpy()


def most_inliers(estimates: list[PoseEstimate]) -> PoseEstimate:
    """An ensemble's pose: the estimate of the head with the most RANSAC inliers (the first on a tie)."""
    return max(estimates, key=lambda estimate: estimate.inliers)


def localize_scene(
    map_path: Path, scene: Scene, config: LocalizeConfig, poses_out: Path | None = None
) -> LocalizationResult:
    """Estimate every query's pose; write ACE's pose file to `poses_out` if given."""
    if poses_out is not None:
        check_output_file(poses_out, "the pose file")
    predictor = ScenePredictor(map_path, config.encoder, config.device)
    descriptor = predictor.scene_map.global_descriptor
    global_fd = None
    if descriptor is not None and descriptor.source == FILE:
        global_fd = descriptor.read_file(
            None if config.global_features is None else Path(config.global_features), [f.name for f in scene.frames]
        )
    elif config.global_features is not None:
        raise ValueError(
            f"--global-features {config.global_features}: this map computes its own global descriptors "
            "(or has none); leave the option out"
        )
    if len(predictor.scene_map.heads) > 1 and predictor.scene_map.gate is None and config.gate_heads:
        logger.warning(
            "%s: this ensemble map has no gate (maps before format 3 have none), so every head runs on every "
            "query; map it again to run only the heads of each query's nearest mapping images",
            map_path,
        )
    results = []
    for index, frame in enumerate(track(scene.frames, desc="localize", unit="img")):
        start = time.perf_counter()
        features, pixels_n2, intrinsics = predictor.features(frame)
        heads = predictor.chosen_heads(features, config.gate_heads)
        coords = predictor.coordinates(features, None if global_fd is None else global_fd[index], heads)
        estimate = most_inliers(
            [estimate_pose(pixels_n2, coords_n3, intrinsics, config.ransac) for coords_n3 in coords]
        )
        seconds = time.perf_counter() - start
        errors = (float("nan"), float("nan"))
        if frame.cam_to_world is not None:
            errors = pose_errors(estimate.cam_to_world, frame.cam_to_world)
        results.append(
            QueryResult(frame.name, estimate.cam_to_world, estimate.inliers, *errors, seconds, tuple(heads))
        )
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
