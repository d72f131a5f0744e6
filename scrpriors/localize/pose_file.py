"""ACE's pose file: one line per query with the world-to-camera pose and its errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scrpriors.atomic import write_text_atomically
from scrpriors.geometry import cam_to_world_from_world_to_cam_fields, invert_pose, rotation_to_quaternion


def pose_line(
    name: str, cam_to_world: np.ndarray, rotation_error_deg: float, translation_error_m: float, inliers: int
) -> str:
    """`name qw qx qy qz tx ty tz r_err t_err inliers`, pose world-to-camera; errors may be nan."""
    return f"{name} {world_to_cam_fields(cam_to_world)} {rotation_error_deg:.4f} {translation_error_m:.6f} {inliers}"


def world_to_cam_fields(cam_to_world: np.ndarray) -> str:
    """`qw qx qy qz tx ty tz` of the world-to-camera pose, as ACE and ACE0 write them."""
    world_to_cam = invert_pose(cam_to_world)
    qw, qx, qy, qz = rotation_to_quaternion(world_to_cam[:3, :3])
    tx, ty, tz = world_to_cam[:3, 3]
    return f"{qw:.8f} {qx:.8f} {qy:.8f} {qz:.8f} {tx:.6f} {ty:.6f} {tz:.6f}"


def write_pose_file(path: Path, lines: list[str]) -> Path:
    return write_text_atomically(path, "".join(line + "\n" for line in lines))


def read_pose_file(path: Path) -> dict[str, tuple[np.ndarray, int]]:
    """name -> (camera-to-world 4x4, inlier count)."""
    poses = {}
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 11:
            raise ValueError(f"{path}:{number}: expected 11 fields (name, 7 pose values, 2 errors, inliers)")
        poses[parts[0]] = (cam_to_world_from_world_to_cam_fields(np.array(parts[1:8], dtype=float)), int(parts[10]))
    return poses
