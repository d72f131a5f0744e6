"""ScanNet frames as its SensReader exports them: color/, depth/, pose/, intrinsic/.

color/N.jpg (1296x968), depth/N.png (640x480, 16-bit mm), pose/N.txt (4x4 camera-to-world)
and intrinsic/intrinsic_color.txt, intrinsic_depth.txt (4x4, K in the top-left 3x3). Frame
numbers sort numerically. Depth and colour share the camera centre and axes (ScanNet's
extrinsic files are identities), so registering depth is a change of intrinsics only.
Tracking failures are written as poses of inf or NaN; those frames are skipped.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from scrpriors.data.images import image_size
from scrpriors.data.poses_io import cam_to_world_from, read_intrinsics, read_matrix
from scrpriors.data.registration import DepthRegistration
from scrpriors.data.scene import DatasetError, DepthSource, Frame, Scene

logger = logging.getLogger(__name__)

COLOR_INTRINSICS = "intrinsic/intrinsic_color.txt"
DEPTH_INTRINSICS = "intrinsic/intrinsic_depth.txt"


def is_scannet_export(folder: Path) -> bool:
    return (folder / "color").is_dir() and (folder / "pose").is_dir() and (folder / COLOR_INTRINSICS).is_file()


def _numbered(folder: Path, suffix: str) -> dict[int, Path]:
    if not folder.is_dir():
        return {}
    return {int(p.stem): p for p in folder.iterdir() if p.suffix.lower() == suffix and p.stem.isdigit()}


def read_scannet_export(folder: Path) -> Scene:
    """The frames with a finite pose, in frame-number order, with depth when depth/ exists."""
    colors = _numbered(folder / "color", ".jpg")
    if not colors:
        raise DatasetError(f"{folder / 'color'}: no numbered .jpg images (0.jpg, 1.jpg, ...)")
    poses, depths = _numbered(folder / "pose", ".txt"), _numbered(folder / "depth", ".png")
    missing = sorted(set(colors) - set(poses))
    if missing:
        raise DatasetError(
            f"{folder / 'pose'}: no {missing[0]}.txt for color/{missing[0]}.jpg ({len(missing)} poses missing)"
        )
    if depths and set(colors) - set(depths):
        number = min(set(colors) - set(depths))
        raise DatasetError(f"{folder / 'depth'}: no {number}.png for color/{number}.jpg")
    first = colors[min(colors)]
    color_intrinsics = read_intrinsics(folder / COLOR_INTRINSICS, *image_size(first))
    registration = None
    if depths:
        depth_intrinsics = read_intrinsics(folder / DEPTH_INTRINSICS, *image_size(depths[min(depths)]))
        registration = DepthRegistration(depth_intrinsics, np.eye(4))
    frames, skipped = [], 0
    for number in sorted(colors):
        pose_path = poses[number]
        values = read_matrix(pose_path)
        if values.size == 16 and not np.isfinite(values).all():
            skipped += 1
            continue
        frames.append(
            Frame(
                name=f"{number}.jpg",
                image_path=colors[number],
                intrinsics=color_intrinsics,
                cam_to_world=cam_to_world_from(values, pose_path),
                depth=DepthSource(depths[number], registration) if depths else None,
            )
        )
    if skipped:
        logger.info("%s: %d frames without a tracked pose (inf/NaN) skipped", folder, skipped)
    if not frames:
        raise DatasetError(f"{folder / 'pose'}: every pose is inf or NaN; no frame can be used")
    return Scene(folder, tuple(frames))
