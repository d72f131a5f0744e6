"""Point clouds sampled from a room's surfaces, stored as ScanNet stores its scans."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from scrpriors.atomic import write_atomically
from scrpriors.data.synthetic.renderer import Renderer


def sample_point_cloud(renderer: Renderer, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 points (metres, z up, floor at z = 0) and (N, 3) uint8 colours,
    uniform over the surface area."""
    points, faces = trimesh.sample.sample_surface(renderer.mesh, count, seed=seed)
    colours = np.clip(np.round(renderer.colours(points, faces) * 255), 0, 255).astype(np.uint8)
    return points.astype(np.float32), colours


def write_ply(path: Path, points_n3: np.ndarray, colours_n3: np.ndarray) -> Path:
    """Binary PLY with x, y, z, red, green, blue, as ScanNet's *_vh_clean.ply vertices."""
    cloud = trimesh.PointCloud(points_n3, colors=colours_n3)
    return write_atomically(path, lambda tmp: tmp.write_bytes(cloud.export(file_type="ply")))


def read_points(path: Path) -> np.ndarray:
    """(N, 3) float32 xyz of a .ply (vertices) or .npz (`points`) file."""
    path = Path(path)
    if path.suffix == ".npz":
        return np.load(path)["points"].astype(np.float32)
    loaded = trimesh.load(path, process=False)
    return np.asarray(loaded.vertices, dtype=np.float32)
