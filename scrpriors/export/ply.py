"""Coloured point clouds as binary PLY: vertices of float x, y, z and uchar red, green, blue.

Written by hand rather than by trimesh, whose exporter adds an alpha column that
docs/formats.md does not promise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scrpriors.atomic import write_atomically

VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
HEADER = (
    "ply\nformat binary_little_endian 1.0\nelement vertex {count}\n"
    "property float x\nproperty float y\nproperty float z\n"
    "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
)


def write_ply(path: Path, points_n3: np.ndarray, colours_n3: np.ndarray) -> Path:
    """Binary little-endian PLY of (N, 3) points (stored as float32) and (N, 3) uint8 RGB."""
    points_n3, colours_n3 = np.asarray(points_n3), np.asarray(colours_n3)
    if points_n3.ndim != 2 or points_n3.shape[1] != 3 or colours_n3.shape != points_n3.shape:
        raise ValueError(f"points {points_n3.shape} and colours {colours_n3.shape} must both be (N, 3)")
    if colours_n3.dtype != np.uint8:
        # A cast would wrap 256 to 0 or truncate 0..1 floats to black without a word.
        raise TypeError(f"colours must be uint8 RGB, not {colours_n3.dtype}")
    vertices = np.empty(len(points_n3), VERTEX)
    for axis, name in enumerate(VERTEX.names):
        vertices[name] = points_n3[:, axis] if axis < 3 else colours_n3[:, axis - 3]
    data = HEADER.format(count=len(vertices)).encode("ascii") + vertices.tobytes()
    return write_atomically(path, lambda tmp: tmp.write_bytes(data))
