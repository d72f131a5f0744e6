"""Registering a depth map from a separate depth sensor onto the RGB image."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scrpriors.geometry import Intrinsics, backproject


@dataclass(frozen=True)
class DepthRegistration:
    """How to map a depth image taken by another sensor onto the RGB image."""

    depth_intrinsics: Intrinsics
    depth_to_rgb: np.ndarray = field(repr=False)
    """4x4 transform of points from the depth camera frame to the RGB camera frame."""


def register_depth(depth_m: np.ndarray, registration: DepthRegistration, rgb: Intrinsics) -> np.ndarray:
    """Depth (metres, 0 = invalid) seen from the RGB camera, nearest surface per pixel.

    Pixel coordinates are pixel indices (principal point at W/2 means the centre pixel).
    Every valid depth pixel is back-projected with the depth intrinsics, moved into the
    RGB camera frame and projected with the RGB intrinsics; where several land on one RGB
    pixel the nearest wins.
    """
    depth_k = registration.depth_intrinsics
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)
    points_n3 = backproject(u, v, z, depth_k)
    depth_to_rgb = registration.depth_to_rgb
    points_rgb_n3 = points_n3 @ depth_to_rgb[:3, :3].T + depth_to_rgb[:3, 3]
    z_rgb = points_rgb_n3[:, 2]
    in_front = z_rgb > 1e-3
    points_rgb_n3, z_rgb = points_rgb_n3[in_front], z_rgb[in_front]
    u_rgb = np.round(points_rgb_n3[:, 0] / z_rgb * rgb.fx + rgb.cx).astype(np.int64)
    v_rgb = np.round(points_rgb_n3[:, 1] / z_rgb * rgb.fy + rgb.cy).astype(np.int64)
    inside = (u_rgb >= 0) & (u_rgb < rgb.width) & (v_rgb >= 0) & (v_rgb < rgb.height)
    flat_index = v_rgb[inside] * rgb.width + u_rgb[inside]
    z_inside = z_rgb[inside]
    registered = np.full(rgb.width * rgb.height, np.inf)
    np.minimum.at(registered, flat_index, z_inside)
    registered[np.isinf(registered)] = 0.0
    return registered.reshape(rgb.height, rgb.width).astype(np.float32)
