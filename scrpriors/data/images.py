"""Reading and writing images and 16-bit depth maps."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
INVALID_DEPTH_MM = (0, 65535)


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; raises FileNotFoundError naming a missing or unreadable file."""
    image_bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image_bgr is None:
        raise FileNotFoundError(f"{path}: missing or not a readable image")
    return cv2.cvtColor(image_bgr, cv2.COLOR_BGR2RGB)


def read_depth_mm(path: Path) -> np.ndarray:
    """(H, W) uint16 depth in millimetres with invalid pixels (0 or 65535) set to 0."""
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise FileNotFoundError(f"{path}: missing or not a readable depth image")
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise ValueError(
            f"{path}: expected a single-channel 16-bit depth PNG in millimetres, "
            f"got {depth.dtype} with shape {depth.shape}"
        )
    depth = depth.copy()
    depth[depth == 65535] = 0
    return depth


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image, reading only its header."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            return image.size
    except (FileNotFoundError, OSError) as error:
        raise FileNotFoundError(f"{path}: missing or not a readable image ({error})") from error


def write_depth_mm(path: Path, depth_m: np.ndarray) -> None:
    """Write depth in metres as a 16-bit PNG in millimetres (0 = invalid)."""
    depth_mm = np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)
    if not cv2.imwrite(str(path), depth_mm):
        raise OSError(f"{path}: could not write depth image")
