"""Reading small text files of matrices: poses and calibrations."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scrpriors.data.scene import DatasetError
from scrpriors.geometry import Intrinsics, check_rigid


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
    return cam_to_world_from(read_matrix(path), path)


def cam_to_world_from(values: np.ndarray, path: Path) -> np.ndarray:
    """The numbers read from pose file `path` as a 4x4 pose, checked to be a rigid transform."""
    if values.size != 16:
        raise DatasetError(f"{path}: expected 16 numbers (a 4x4 pose), found {values.size}")
    return check_rigid(values.reshape(4, 4), path)


def write_cam_to_world(path: Path, cam_to_world: np.ndarray) -> None:
    path.write_text("\n".join(" ".join(f"{v:.10g}" for v in row) for row in cam_to_world) + "\n")


def read_intrinsics(path: Path, width: int, height: int) -> Intrinsics:
    """One focal length, a 3x3 K, or a 4x4 matrix with K in its top-left (as ScanNet writes),
    checked: positive finite focal lengths, K's last row 0 0 1, the principal point inside
    the image."""
    values = read_matrix(path)
    if values.size == 16:
        values = values.reshape(4, 4)[:3, :3].ravel()
    if values.size == 1:
        intrinsics = Intrinsics.from_focal(float(values[0]), width, height)
    elif values.size == 9:
        k = values.reshape(3, 3)
        if not np.allclose(k[2], [0, 0, 1]) or k[1, 0] != 0:
            raise DatasetError(
                f"{path}: a 3x3 K must be [[fx 0 cx] [0 fy cy] [0 0 1]]; found last rows {k[1:].tolist()}"
            )
        intrinsics = Intrinsics(*map(float, k[[0, 1, 0, 1], [0, 1, 2, 2]]), width, height)
    else:
        raise DatasetError(f"{path}: expected one focal length, a 3x3 K or a 4x4 matrix, found {values.size} numbers")
    if not all(np.isfinite([intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy])):
        raise DatasetError(f"{path}: the calibration holds NaN or inf")
    if intrinsics.fx <= 0 or intrinsics.fy <= 0:
        raise DatasetError(
            f"{path}: focal lengths must be positive pixels; found fx {intrinsics.fx:g}, fy {intrinsics.fy:g}"
        )
    if not (0 < intrinsics.cx < width and 0 < intrinsics.cy < height):
        raise DatasetError(
            f"{path}: principal point ({intrinsics.cx:g}, {intrinsics.cy:g}) is outside the {width}x{height} image"
        )
    return intrinsics
