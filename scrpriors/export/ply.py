"""Coloured point clouds as binary PLY."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from scrpriors.atomic import write_atomically


def write_ply(path: Path, points_n3: np.ndarray, colours_n3: np.ndarray) -> Path:
    """Binary PLY with x, y, z, red, green, blue, as ScanNet's *_vh_clean.ply vertices."""
    cloud = trimesh.PointCloud(points_n3, colors=colours_n3)
    return write_atomically(path, lambda tmp: tmp.write_bytes(cloud.export(file_type="ply")))
