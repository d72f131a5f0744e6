"""Point clouds sampled from a room's surfaces, stored as ScanNet stores its scans."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from scrpriors.data.synthetic.renderer import Renderer


def sample_point_cloud(renderer: Renderer, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 points (metres, z up, floor at z = 0) and (N, 3) uint8 colours,
    uniform over the surface area."""
    points, faces = trimesh.sample.sample_surface(renderer.mesh, count, seed=seed)
    colours = np.clip(np.round(renderer.colours(points, faces) * 255), 0, 255).astype(np.uint8)
    return points.astype(np.float32), colours


POINT_FILES = (".ply", ".npz", ".bin")


def read_points(path: Path) -> np.ndarray:
    """(N, 3) float32 xyz of a .ply (vertices), .npz (`points`) or .bin file (float32 x, y,
    z, r, g, b per point, as mmdetection3d stores ScanNet rooms)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: point cloud not found")
    if path.suffix == ".npz":
        with np.load(path) as data:
            if "points" not in data:
                raise ValueError(f"{path}: no 'points' array (found {', '.join(data.files)})")
            points = data["points"][:, :3].astype(np.float32)
    elif path.suffix == ".bin":
        values = np.fromfile(path, dtype="<f4")
        if values.size % 6:
            raise ValueError(f"{path}: {values.size} float32 values are not 6 per point (x, y, z, r, g, b)")
        points = values.reshape(-1, 6)[:, :3].copy()
    elif path.suffix == ".ply":
        points = np.asarray(trimesh.load(path, process=False).vertices, dtype=np.float32)
    else:
        raise ValueError(f"{path}: not a point cloud file ({', '.join(POINT_FILES)})")
    if len(points) == 0 or not np.isfinite(points).all():
        raise ValueError(f"{path}: empty point cloud or non-finite coordinates")
    return points
