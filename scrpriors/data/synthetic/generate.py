"""`synth`: render procedural rooms into ACE split folders with their point clouds."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from scrpriors.atomic import atomic_folder
from scrpriors.data.ace_format import make_split_folders, write_frame_geometry
from scrpriors.data.images import write_depth_mm
from scrpriors.data.synthetic.pointcloud import sample_point_cloud
from scrpriors.data.synthetic.renderer import Renderer
from scrpriors.data.synthetic.rooms import LAYOUTS, VARIANTS, generate_room
from scrpriors.data.synthetic.trajectory import GAZES, camera_path
from scrpriors.export.ply import write_ply
from scrpriors.geometry import Intrinsics
from scrpriors.progress import track
from scrpriors.settings import check_settings, option_name, setting

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SynthConfig:
    """What `synth` renders for each scene."""

    width: int = setting(320, "image width, pixels (320x240 or 640x480)", minimum=16)
    height: int = setting(240, "image height, pixels", minimum=16)
    focal_ratio: float = setting(0.82, "focal length as a fraction of the width (0.82: Kinect-like)", above=0)
    mapping_frames: int = setting(
        200, "frames of the mapping trajectory (train/); 0 for the point cloud only", minimum=0
    )
    query_frames: int = setting(100, "frames of the separate query trajectory (test/); 0 for none", minimum=0)
    layout: str | None = setting(None, "rectangle, l-shape or two-rooms; default: random per scene", choices=LAYOUTS)
    variant: str = setting("textured", ", ".join(VARIANTS[:-1]) + " or " + VARIANTS[-1], choices=VARIANTS)
    gaze: str = setting(
        "around", "camera gaze: 'around' (about the walking direction) or 'inward' (across the room)", choices=GAZES
    )
    points: int = setting(200_000, "points sampled from the surfaces for point-cloud priors", minimum=1)

    def __post_init__(self) -> None:
        check_settings(self)
        for name in ("mapping_frames", "query_frames"):
            if getattr(self, name) == 1:
                raise ValueError(f"{option_name(name)} must be 0 or at least 2 (a camera path has two ends); got 1")

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_focal(self.focal_ratio * self.width, self.width, self.height)


@dataclass(frozen=True)
class SyntheticScene:
    folder: Path
    mapping: Path
    query: Path
    point_cloud: Path


def _write_split(folder: Path, renderer: Renderer, poses: list[np.ndarray], intrinsics: Intrinsics, desc: str) -> None:
    make_split_folders(folder, with_depth=True)
    for i, cam_to_world in enumerate(track(poses, desc=desc, unit="frame")):
        rgb, depth = renderer.render(cam_to_world, intrinsics)
        stem = f"frame-{i:06d}"
        if not cv2.imwrite(str(folder / "rgb" / f"{stem}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise OSError(f"{folder / 'rgb' / stem}.png: could not write image")
        write_depth_mm(folder / "depth" / f"{stem}.png", depth)
        write_frame_geometry(folder, stem, cam_to_world, intrinsics)


def synthesize_scene(seed: int, folder: Path, config: SynthConfig) -> SyntheticScene:
    """Render room `seed` into FOLDER/train, FOLDER/test and FOLDER/points.ply, atomically."""
    room = generate_room(seed, config.layout, config.variant)
    renderer = Renderer(room)
    rng = np.random.default_rng(seed + 1)
    mapping_poses = camera_path(room, config.mapping_frames, rng, config.gaze)
    query_poses = camera_path(room, config.query_frames, rng, config.gaze)
    folder = Path(folder)
    with atomic_folder(folder, "the scene") as staging:
        (staging / "train").mkdir()
        (staging / "test").mkdir()
        _write_split(staging / "train", renderer, mapping_poses, config.intrinsics, f"{folder.name} mapping")
        _write_split(staging / "test", renderer, query_poses, config.intrinsics, f"{folder.name} query")
        points, colours = sample_point_cloud(renderer, config.points, seed)
        write_ply(staging / "points.ply", points, colours)
        (staging / "scene.txt").write_text(
            f"seed {seed}\nlayout {room.layout}\nvariant {room.variant}\nheight_m {room.height:.3f}\n"
            f"materials {' '.join(m.name for m in room.materials)}\n"
        )
    logger.info("scene %d (%s, %s) written to %s", seed, room.layout, room.variant, folder)
    return SyntheticScene(folder, folder / "train", folder / "test", folder / "points.ply")
