"""Poses, intrinsics, projection and rotation conversions.

Inside the package a pose is a camera-to-world 4x4 matrix with OpenCV camera axes
(x right, y down, z forward), in metres. Conversions to other conventions happen at the
edges (readers, writers), named for their direction.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

ROTATION_TOLERANCE = 1e-2
"""Largest |R^T R - I| entry accepted as a rotation; real 7-Scenes poses deviate by ~1e-4."""


class PoseError(ValueError):
    """A pose that is not a rigid transform."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an image, in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_focal(cls, focal: float, width: int, height: int) -> Intrinsics:
        """One focal length and the principal point at the image centre (ACE's convention)."""
        return cls(focal, focal, width / 2.0, height / 2.0, width, height)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 calibration matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    def scaled(self, factor: float) -> Intrinsics:
        """Intrinsics of the image resized by `factor` (pixel-corner convention)."""
        width = int(round(self.width * factor))
        height = int(round(self.height * factor))
        return Intrinsics(self.fx * factor, self.fy * factor, self.cx * factor, self.cy * factor, width, height)

    def with_size(self, width: int, height: int) -> Intrinsics:
        return replace(self, width=width, height=height)


def backproject(u: np.ndarray, v: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(N, 3) camera-frame points at pixels (u, v) and the given depths (z, not range)."""
    return np.stack(
        [(u - intrinsics.cx) / intrinsics.fx * depth, (v - intrinsics.cy) / intrinsics.fy * depth, depth], axis=1
    )


def check_rigid(cam_to_world: np.ndarray, source: str | Path) -> np.ndarray:
    """Return `cam_to_world` re-orthonormalised, or raise PoseError naming `source`.

    Real poses are not perfectly orthonormal, so small deviations are projected onto
    SO(3); anything clearly not a rotation (scale, shear, reflection, non-finite values, a
    bad last row) is rejected.
    """
    pose = np.asarray(cam_to_world, dtype=np.float64)
    if pose.shape != (4, 4):
        raise PoseError(f"{source}: expected a 4x4 pose matrix, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise PoseError(f"{source}: pose contains inf or NaN; remove this frame or fix its pose")
    if not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise PoseError(f"{source}: last row of the pose must be 0 0 0 1, got {pose[3].tolist()}")
    rotation = pose[:3, :3]
    deviation = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if deviation > ROTATION_TOLERANCE or np.linalg.det(rotation) < 0:
        raise PoseError(
            f"{source}: the 3x3 block is not a rotation (|R^T R - I| = {deviation:.3g}, "
            f"det = {np.linalg.det(rotation):.3g}); expected a rigid camera-to-world transform"
        )
    u, _, vt = np.linalg.svd(rotation)
    fixed = pose.copy()
    fixed[:3, :3] = u @ vt
    return fixed


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    inverse = np.eye(4)
    rotation_t = pose[:3, :3].T
    inverse[:3, :3] = rotation_t
    inverse[:3, 3] = -rotation_t @ pose[:3, 3]
    return inverse


def rotation_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (qw, qx, qy, qz) with qw >= 0 of a 3x3 rotation matrix."""
    r = rotation
    trace = np.trace(r)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    quaternion = np.array(q) / np.linalg.norm(q)
    return quaternion if quaternion[0] >= 0 else -quaternion


def quaternion_to_rotation(quaternion: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a quaternion (qw, qx, qy, qz); normalised first."""
    w, x, y, z = np.asarray(quaternion, dtype=np.float64) / np.linalg.norm(quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def cam_to_world_from_world_to_cam_fields(fields_7: np.ndarray) -> np.ndarray:
    """Camera-to-world 4x4 of the numbers `qw qx qy qz tx ty tz` of a world-to-camera pose,
    as COLMAP, ACE and the 7-Scenes pseudo ground truth write them."""
    world_to_cam = np.eye(4)
    world_to_cam[:3, :3] = quaternion_to_rotation(fields_7[:4])
    world_to_cam[:3, 3] = fields_7[4:7]
    return invert_pose(world_to_cam)


def rotation_about_z(angle_rad: float) -> np.ndarray:
    """4x4 rotation about the camera's optical axis."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    rotation = np.eye(4)
    rotation[:2, :2] = [[c, -s], [s, c]]
    return rotation


def rotation_angle_deg(rotations: np.ndarray) -> np.ndarray:
    """Angle in degrees of each rotation in a (..., 3, 3) array: the shape without the last two axes."""
    cos_angle = (np.trace(rotations, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos_angle, -1.0, 1.0)))


def pose_errors(cam_to_world_est: np.ndarray, cam_to_world_gt: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres between camera centres)."""
    rotation_deg = float(rotation_angle_deg(cam_to_world_est[:3, :3] @ cam_to_world_gt[:3, :3].T))
    translation_m = float(np.linalg.norm(cam_to_world_est[:3, 3] - cam_to_world_gt[:3, 3]))
    return rotation_deg, translation_m
