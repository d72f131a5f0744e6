"""Indoor point clouds for training the diffusion prior: discovery, centring, sampling
with the paper's augmentation, and normalisation to the model's scale."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from scrpriors.data.synthetic.pointcloud import POINT_FILES, read_points
from scrpriors.nets.diffusion import POINT_SCALE

logger = logging.getLogger(__name__)

MAX_POINTS_PER_CLOUD = 500_000
"""Clouds are subsampled to this many points when loaded, as the paper does."""


def find_point_clouds(sources: list[Path]) -> list[Path]:
    """Files given directly, and inside folders: ScanNet's scans/<s>/<s>_vh_clean.ply, the
    points.ply of `synth` scenes, or any other .ply / .npz / .bin."""
    found = []
    for source in map(Path, sources):
        if source.is_file():
            found.append(source)
        elif source.is_dir():
            scans = sorted(source.rglob("*_vh_clean.ply"))
            found += scans or sorted(p for p in source.rglob("*") if p.suffix in POINT_FILES and p.is_file())
        else:
            raise FileNotFoundError(f"{source}: no such point cloud file or folder")
    if not found:
        raise ValueError(f"no point clouds ({', '.join(POINT_FILES)}) in {', '.join(map(str, sources))}")
    return found


def load_centred(path: Path, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) points of one room, subsampled, centred in x and y (z keeps the floor height)."""
    points = read_points(path)
    if len(points) > MAX_POINTS_PER_CLOUD:
        points = points[rng.choice(len(points), MAX_POINTS_PER_CLOUD, replace=False)]
    centre = points.mean(0)
    return points - np.array([centre[0], centre[1], 0.0], np.float32)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) rotation uniform over SO(3)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def training_sample(cloud_n3: np.ndarray, points: int, rng: np.random.Generator) -> np.ndarray:
    """(3, points) model-scale sample: drawn with replacement, rotated uniformly, scaled by
    U(0.5, 1.5), shifted by N(0, I) metres, times 1/20."""
    drawn = cloud_n3[rng.integers(len(cloud_n3), size=points)]
    moved = rng.uniform(0.5, 1.5) * drawn @ random_rotation(rng).T + rng.normal(size=3)
    return (moved * POINT_SCALE).T.astype(np.float32)
