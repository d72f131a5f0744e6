"""Registering images against the current head: RANSAC-PnP on its scene coordinates, with
the inlier count as the confidence (as ACE0 registers). A pose held from COLMAP's start is
scored instead, and can be checked against RANSAC's: SIFT places a view on a plain or repeated
wall metres off now and then, and a map fitted to its neighbours then places it elsewhere with
more inliers (docs/results.md, "The SCR map can tell COLMAP's misplaced view")."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from scrpriors.data.scene import Frame
from scrpriors.geometry import Intrinsics, invert_pose, pose_errors
from scrpriors.localize.localizer import head_coordinates
from scrpriors.localize.ransac import RansacConfig, estimate_pose, reprojects_within
from scrpriors.nets.image_input import image_features
from scrpriors.progress import track
from scrpriors.sfm.poses_file import PAPER_MIN_CONFIDENCE

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ImagePoints:
    """An image's confident predictions: those that reproject within a threshold."""

    pixels_k2: np.ndarray
    """(K, 2) pixel (u, v) in the original image."""
    coords_k3: np.ndarray
    """(K, 3) world coordinates."""
    colours_k3: np.ndarray
    """(K, 3) uint8 RGB of the pixel."""


@dataclass(frozen=True)
class Release:
    """A held pose that RANSAC on the map contradicted, as it was held, so that a run shows what it dropped."""

    position: int
    """The image's position in the registered frames."""
    held_world_to_cam_44: np.ndarray
    held_inliers: int
    ransac_inliers: int
    apart_deg: float
    """Rotation between the held pose and RANSAC's."""
    apart_m: float
    """Distance between their camera centres, in the map's units."""


@dataclass
class Registration:
    world_to_cam_n44: np.ndarray
    """(N, 4, 4) pose of each image registered."""
    inliers_n: np.ndarray
    """(N,) inlier count (10 px) of each pose: its confidence."""
    points: list[ImagePoints] = field(default_factory=list)
    """Per image, when asked for."""
    released: list[Release] = field(default_factory=list)
    """Held images whose pose RANSAC contradicted: theirs is RANSAC's now (HeldCheck)."""

    @property
    def released_positions(self) -> list[int]:
        return [release.position for release in self.released]


@dataclass(frozen=True)
class HeldCheck:
    """When RANSAC on the map contradicts a held pose: it finds more inliers than the held pose
    has, and at least `min_inliers`, at a pose more than `max_deg` or `max_m` away from it, where
    the map does not itself register the held pose (more than PAPER_MIN_CONFIDENCE inliers: then
    the view is ambiguous, a repeated texture, and COLMAP's pose stays)."""

    max_deg: float
    max_m: float
    min_inliers: int

    @staticmethod
    def may_contradict(held_inliers: int) -> bool:
        """Whether RANSAC could contradict a held pose with this many inliers (else it need not run)."""
        return held_inliers <= PAPER_MIN_CONFIDENCE

    def contradicts(self, held_world_to_cam: np.ndarray, held_inliers: int, ransac_world_to_cam: np.ndarray,
                    ransac_inliers: int) -> bool:
        apart_deg, apart_m = pose_errors(invert_pose(ransac_world_to_cam), invert_pose(held_world_to_cam))
        supported = ransac_inliers > held_inliers and ransac_inliers >= self.min_inliers
        far = apart_deg > self.max_deg or apart_m > self.max_m
        return self.may_contradict(held_inliers) and supported and far

    @staticmethod
    def releases(contradicted: int, held: int) -> bool:
        """Whether the contradicted poses are released: not when half of the held ones or more are, as
        then the map (fitted too briefly, say) is in doubt rather than COLMAP."""
        return 2 * contradicted < held


def with_focal_factor(intrinsics: Intrinsics, factor: float) -> Intrinsics:
    return replace(intrinsics, fx=intrinsics.fx * factor, fy=intrinsics.fy * factor)


FEATURE_MEMORY_BYTES = 4 * 2**30
"""Memory kept for the images' encoder features between registrations; beyond it, the rest are
recomputed each time (200 images at 640x480 take 0.9 GiB in bf16)."""


class EncodedImages:
    """Each image's encoder features at ACE's test scale, computed once for a reconstruction.

    The encoder is frozen, so the seed candidates' scoring, every round's registration and the
    final one read the same features of an image; only the head and the focal length change.
    Keeping them saves the encoder's pass, about 60 % of an image's registration on a CPU
    (docs/results.md, "Where `reconstruct`'s time goes from ACE0's seed")."""

    def __init__(self, encoder: nn.Module, device: torch.device, memory_bytes: int = FEATURE_MEMORY_BYTES) -> None:
        self.encoder, self.device = encoder, device
        self.memory_bytes = memory_bytes
        self._kept: dict[Path, tuple[torch.Tensor, np.ndarray, Intrinsics]] = {}
        self._used = 0

    def _features(self, frame: Frame) -> tuple[torch.Tensor, np.ndarray, Intrinsics]:
        """(1, C, h, w) features, their (h * w, 2) pixels, and the resized image's intrinsics at
        the frame's own focal length."""
        kept = self._kept.get(frame.image_path)
        if kept is not None:
            return kept
        features, pixels_n2, resized = image_features(self.encoder, frame.load_rgb(), frame.intrinsics, self.device)
        size = features.numel() * features.element_size()
        if self._used + size <= self.memory_bytes:
            # Kept in host memory, where a GPU's is short; the copy back costs a millisecond.
            self._kept[frame.image_path] = (features.cpu(), pixels_n2, resized)
            self._used += size
        return features, pixels_n2, resized

    def coordinates(self, head: nn.Module, frame: Frame, focal_factor: float) -> tuple[np.ndarray, np.ndarray,
                                                                                        Intrinsics]:
        """(N, 2) pixels of the resized image, their (N, 3) world coordinates against `head`, and
        the resized image's intrinsics with the focal length scaled by `focal_factor`."""
        features, pixels_n2, resized = self._features(frame)
        coords_n3 = head_coordinates(head, features.to(self.device))
        return pixels_n2, coords_n3, with_focal_factor(resized, focal_factor)


@dataclass(frozen=True)
class _Predictions:
    """One image's scene coordinates against the head, and what its poses are scored by."""

    rgb_hw3: np.ndarray | None
    """The image, where its points' colours are wanted."""
    pixels_n2: np.ndarray
    """(N, 2) pixels of the predictions in the resized image."""
    coords_n3: np.ndarray
    resized: Intrinsics
    original: Intrinsics

    def inliers(self, world_to_cam: np.ndarray, threshold_px: float) -> int:
        return int(reprojects_within(self.pixels_n2, self.coords_n3, self.resized, world_to_cam, threshold_px).sum())

    def ransac_pose(self, ransac: RansacConfig) -> tuple[np.ndarray, int]:
        """RANSAC-PnP's world-to-camera pose and its inlier count."""
        estimate = estimate_pose(self.pixels_n2, self.coords_n3, self.resized, ransac)
        return invert_pose(estimate.cam_to_world), estimate.inliers

    def points(self, world_to_cam: np.ndarray, max_error_px: float) -> ImagePoints:
        """The predictions that reproject within `max_error_px` under `world_to_cam`."""
        keep = reprojects_within(self.pixels_n2, self.coords_n3, self.resized, world_to_cam, max_error_px)
        original_pixels = self.pixels_n2[keep] * (self.original.fx / self.resized.fx)
        columns = np.clip(original_pixels[:, 0].astype(int), 0, self.original.width - 1)
        rows = np.clip(original_pixels[:, 1].astype(int), 0, self.original.height - 1)
        return ImagePoints(original_pixels, self.coords_n3[keep], self.rgb_hw3[rows, columns])


def register_images(
    encoded: EncodedImages,
    head: nn.Module,
    frames: list[Frame],
    focal_factor: float,
    ransac: RansacConfig,
    desc: str = "register",
    points_within_px: float | None = None,
    held_world_to_cam: dict[int, np.ndarray] | None = None,
    check: HeldCheck | None = None,
) -> Registration:
    """The pose of each frame against `head`, its focal length scaled by `focal_factor`; with
    `points_within_px`, also each image's predictions that reproject within that many pixels.
    A frame in `held_world_to_cam` (by position in `frames`) keeps that pose, scored by the
    same rule as RANSAC's inliers: its predictions within the threshold of it; with `check`,
    unless RANSAC contradicts it, which releases it: it takes RANSAC's pose and count."""
    held_world_to_cam = held_world_to_cam or {}
    poses, inliers, points = [], [], []
    alternatives: dict[int, tuple[np.ndarray, int, _Predictions, int]] = {}  # RANSAC's and the held count
    head.eval()
    for position, frame in enumerate(track(frames, desc=desc, unit="img")):
        intrinsics = with_focal_factor(frame.intrinsics, focal_factor)
        rgb = frame.load_rgb() if points_within_px is not None else None
        predictions = _Predictions(rgb, *encoded.coordinates(head, frame, focal_factor), intrinsics)
        held = held_world_to_cam.get(position)
        if held is None:
            world_to_cam, count = predictions.ransac_pose(ransac)
        else:
            world_to_cam, count = held, predictions.inliers(held, ransac.threshold_px)
            if check is not None and check.may_contradict(count):
                estimate, estimate_count = predictions.ransac_pose(ransac)
                if check.contradicts(held, count, estimate, estimate_count):
                    alternatives[position] = (estimate, estimate_count, predictions, count)
        poses.append(world_to_cam)
        inliers.append(count)
        if points_within_px is not None:
            points.append(predictions.points(world_to_cam, points_within_px))
    registration = Registration(np.array(poses).reshape(-1, 4, 4), np.array(inliers, dtype=np.int64), points)
    if alternatives and not HeldCheck.releases(len(alternatives), len(held_world_to_cam)):
        logger.warning("RANSAC on the map contradicts %d of the %d held poses: the map is in doubt rather than "
                       "COLMAP, so none is released", len(alternatives), len(held_world_to_cam))
        return registration
    for position, (world_to_cam, count, predictions, held_count) in alternatives.items():
        held = held_world_to_cam[position]
        apart_deg, apart_m = pose_errors(invert_pose(world_to_cam), invert_pose(held))
        registration.world_to_cam_n44[position], registration.inliers_n[position] = world_to_cam, count
        if points_within_px is not None:
            registration.points[position] = predictions.points(world_to_cam, points_within_px)
        registration.released.append(Release(position, held, held_count, count, float(apart_deg), float(apart_m)))
    return registration
