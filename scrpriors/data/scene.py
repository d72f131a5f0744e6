"""The Scene and Frame types every reader produces and every stage consumes."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scrpriors.data.images import read_depth_mm, read_rgb
from scrpriors.data.registration import DepthRegistration, register_depth
from scrpriors.geometry import Intrinsics


class DatasetError(ValueError):
    """A dataset folder or file that cannot be read as asked; the message names it."""


@dataclass(frozen=True)
class DepthSource:
    """A 16-bit depth PNG in millimetres; 0 and 65535 mark invalid pixels."""

    path: Path
    registration: DepthRegistration | None = None
    """None when the depth is already registered to the RGB image."""


@dataclass(frozen=True)
class Frame:
    """One posed image of a scene."""

    name: str
    """Name written to pose files, unique within a scene."""
    image_path: Path
    intrinsics: Intrinsics
    cam_to_world: np.ndarray | None = field(default=None, repr=False)
    """4x4 camera-to-world pose (OpenCV axes, metres); None when unknown."""
    depth: DepthSource | None = None

    def load_rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB image."""
        return read_rgb(self.image_path)

    def load_depth_m(self, onto: Intrinsics | None = None) -> np.ndarray:
        """(H, W) float32 depth in metres registered to the RGB image; 0 where invalid.

        `onto`: register a separate sensor's depth straight onto a resized or cropped RGB
        image with these intrinsics (of the RGB image itself when None)."""
        if self.depth is None:
            raise DatasetError(f"{self.name}: this frame has no depth map")
        depth_m = read_depth_mm(self.depth.path).astype(np.float32) / 1000.0
        if self.depth.registration is None:
            return depth_m
        return register_depth(depth_m, self.depth.registration, onto or self.intrinsics)


@dataclass(frozen=True)
class Scene:
    """An ordered list of frames read from one folder."""

    root: Path
    frames: tuple[Frame, ...]
    calibrated: bool = True
    """False when the frames' intrinsics are a guess (a plain folder of images)."""

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def has_poses(self) -> bool:
        return all(frame.cam_to_world is not None for frame in self.frames)

    @property
    def has_depth(self) -> bool:
        return all(frame.depth is not None for frame in self.frames)

    def camera_centres_n3(self) -> np.ndarray:
        """(N, 3) world positions of the cameras; every frame needs a pose."""
        return np.stack([frame.cam_to_world[:3, 3] for frame in self.frames])

    def subset(self, indices: list[int]) -> Scene:
        return Scene(self.root, tuple(self.frames[i] for i in indices), self.calibrated)
