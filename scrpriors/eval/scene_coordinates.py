"""Comparing predicted scene coordinates with the geometry measured by depth."""

from __future__ import annotations

import numpy as np

from scrpriors.data.scene import Frame
from scrpriors.geometry import Intrinsics, backproject, invert_pose


def camera_depth(coords_world_n3: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """(N,) z of world points in the camera."""
    world_to_cam = invert_pose(cam_to_world)
    return coords_world_n3 @ world_to_cam[2, :3] + world_to_cam[2, 3]


def measured_depth(frame: Frame, pixels_n2: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(N,) depth (metres, 0 where invalid) that the frame's depth map measures at
    `pixels_n2`, given in the image of `intrinsics` (possibly resized), and those pixels
    in the original image."""
    depth = frame.load_depth_m()
    original = frame.intrinsics
    # The resize factor, not the width ratio: the resized image may also have been cropped.
    u = pixels_n2[:, 0] * original.fx / intrinsics.fx
    v = pixels_n2[:, 1] * original.fy / intrinsics.fy
    rows = np.clip(np.round(v).astype(int), 0, depth.shape[0] - 1)
    cols = np.clip(np.round(u).astype(int), 0, depth.shape[1] - 1)
    return depth[rows, cols], np.stack([u, v], 1)


def measured_coordinates(frame: Frame, pixels_n2: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """World points that the frame's depth map measures at `pixels_n2` (given in the
    image of `intrinsics`, possibly resized), and a mask of pixels with valid depth."""
    z, original_pixels = measured_depth(frame, pixels_n2, intrinsics)
    points_cam = backproject(original_pixels[:, 0], original_pixels[:, 1], z, frame.intrinsics)
    world = points_cam @ frame.cam_to_world[:3, :3].T + frame.cam_to_world[:3, 3]
    return world, z > 0
