"""Posed training views with depth (gray image, depth, pose, intrinsics) of procedural
rooms, rendered and cached on disk."""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from scrpriors.atomic import write_atomically
from scrpriors.data.synthetic.renderer import Renderer
from scrpriors.data.synthetic.rooms import generate_room
from scrpriors.data.synthetic.trajectory import camera_path
from scrpriors.geometry import Intrinsics
from scrpriors.nets.image_input import to_gray
from scrpriors.progress import track

logger = logging.getLogger(__name__)

VARIANT_SHARES = {"textured": 0.8, "repeated": 0.1, "textureless": 0.1}
"""How often each room variant is drawn: the hard variants teach what cannot be told apart."""
CACHE_FORMAT = 2
"""Version of the cached views' file contents; part of their names."""


class RenderSettings(Protocol):
    """What rendering a room's views depends on (PretrainConfig and DepthTrainConfig have it)."""

    width: int
    height: int
    frames_per_room: int
    min_focal_ratio: float
    max_focal_ratio: float


@dataclass(frozen=True)
class SceneViews:
    """The training views of one scene, a rendered room or a real RGB-D scan, each with its head."""

    name: str
    """'room 1000' (its seed) or the scan's folder."""
    gray: np.ndarray
    """(F, H, W) uint8 luminance."""
    depth: np.ndarray
    """(F, H, W) float16 depth in metres, 0 where nothing was measured."""
    cam_to_world: np.ndarray
    """(F, 4, 4) float64 poses."""
    intrinsics_f4: np.ndarray
    """(F, 4) float64 fx, fy, cx, cy in pixels of these images."""

    def intrinsics(self, frame: int) -> Intrinsics:
        fx, fy, cx, cy = map(float, self.intrinsics_f4[frame])
        return Intrinsics(fx, fy, cx, cy, self.gray.shape[2], self.gray.shape[1])

    @property
    def centre(self) -> np.ndarray:
        """(3,) mean camera position, the head's output offset."""
        return self.cam_to_world[:, :3, 3].mean(0)


def render_room(seed: int, config: RenderSettings) -> SceneViews:
    rng = np.random.default_rng(seed)
    variant = rng.choice(list(VARIANT_SHARES), p=list(VARIANT_SHARES.values()))
    room = generate_room(seed, variant=str(variant))
    renderer = Renderer(room)
    poses = camera_path(room, config.frames_per_room, rng)
    focal = rng.uniform(config.min_focal_ratio, config.max_focal_ratio, len(poses)) * config.width
    gray, depth = [], []
    for cam_to_world, f in zip(poses, focal, strict=True):
        rgb, d = renderer.render(cam_to_world, Intrinsics.from_focal(f, config.width, config.height))
        gray.append(np.round(to_gray(rgb) * 255).astype(np.uint8))
        depth.append(d.astype(np.float16))
    centre = np.full_like(focal, config.width / 2), np.full_like(focal, config.height / 2)
    intrinsics = np.stack([focal, focal, *centre], 1)
    return SceneViews(f"room {seed}", np.stack(gray), np.stack(depth), np.stack(poses), intrinsics)


def save_views(path: Path, views: SceneViews) -> None:
    with open(path, "wb") as file:  # a file object, so that numpy does not append ".npz"
        np.savez(
            file,
            gray=views.gray,
            depth=views.depth,
            cam_to_world=views.cam_to_world,
            intrinsics_f4=views.intrinsics_f4,
        )


def load_views(path: Path, name: str) -> SceneViews:
    with np.load(path) as data:
        return SceneViews(name, data["gray"], data["depth"], data["cam_to_world"], data["intrinsics_f4"])


def _render_settings(config: RenderSettings) -> str:
    """What a cached render depends on besides its seed, for its file name."""
    settings = (config.min_focal_ratio, config.max_focal_ratio, tuple(VARIANT_SHARES.items()))
    digest = hashlib.sha256(repr(settings).encode()).hexdigest()[:8]
    return f"{config.width}x{config.height}-{config.frames_per_room}-{digest}-v{CACHE_FORMAT}"


def load_rooms(folder: Path, seeds: list[int], config: RenderSettings) -> list[SceneViews]:
    """The rooms' views, rendering (with progress) those not yet in `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    rooms = []
    for seed in track(seeds, desc="rooms", unit="room"):
        path = folder / f"room-{seed:06d}-{_render_settings(config)}.npz"
        if not path.is_file():
            write_atomically(path, lambda target, seed=seed: save_views(target, render_room(seed, config)))
        rooms.append(load_views(path, f"room {seed}"))
    if rooms:
        logger.info("%d rooms of %d views in %s", len(rooms), config.frames_per_room, folder)
    return rooms
