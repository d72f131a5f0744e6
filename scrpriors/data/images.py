"""Reading and writing images and 16-bit depth maps.

Images are read by one library (Pillow) as they are stored: their EXIF orientation is
ignored, as COLMAP and ACE ignore it, so that calibration, poses, exports and `image_size`
all refer to the stored pixel grid. A truncated file is an error, not a grey image.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
INVALID_DEPTH_MM = (0, 65535)


def _unreadable(path: Path, error: Exception) -> FileNotFoundError:
    return FileNotFoundError(f"{path}: missing, truncated or not a readable image ({error})")


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB as stored; raises FileNotFoundError naming a missing, truncated or
    unreadable file."""
    try:
        with Image.open(path) as image:
            return np.asarray(image.convert("RGB"))
    except (OSError, SyntaxError, ValueError) as error:
        raise _unreadable(path, error) from error


def check_readable(path: Path) -> None:
    """Decode `path` (JPEGs at 1/8 scale, which still reads every byte) or raise as `read_rgb` would."""
    try:
        with Image.open(path) as image:
            image.draft("L", (image.width // 8, image.height // 8))
            image.load()
    except (OSError, SyntaxError, ValueError) as error:
        raise _unreadable(path, error) from error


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
    """(width, height) of an image as stored, reading only its header."""
    try:
        with Image.open(path) as image:
            return image.size
    except (OSError, SyntaxError, ValueError) as error:
        raise _unreadable(path, error) from error


def write_depth_mm(path: Path, depth_m: np.ndarray) -> None:
    """Write depth in metres as a 16-bit PNG in millimetres (0 = invalid)."""
    depth_mm = np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)
    if not cv2.imwrite(str(path), depth_mm):
        raise OSError(f"{path}: could not write depth image")
