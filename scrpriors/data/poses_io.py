"""Reading small text files of matrices: poses and calibrations."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scrpriors.data.scene import DatasetError
from scrpriors.geometry import check_rigid


def read_matrix(path: Path) -> np.ndarray:
    """All numbers of a whitespace-separated text file as a float64 array."""
    try:
        text = path.read_text()
    except FileNotFoundError as error:
        raise DatasetError(f"{path}: file not found") from error
    try:
        values = np.array([float(token) for token in text.split()], dtype=np.float64)
    except ValueError as error:
        raise DatasetError(f"{path}: expected numbers only ({error})") from error
    return values


def read_cam_to_world(path: Path) -> np.ndarray:
    """A 4x4 camera-to-world pose file, checked to be a rigid transform."""
    values = read_matrix(path)
    if values.size != 16:
        raise DatasetError(f"{path}: expected 16 numbers (a 4x4 pose), found {values.size}")
    return check_rigid(values.reshape(4, 4), path)


def write_cam_to_world(path: Path, cam_to_world: np.ndarray) -> None:
    path.write_text("\n".join(" ".join(f"{v:.10g}" for v in row) for row in cam_to_world) + "\n")
