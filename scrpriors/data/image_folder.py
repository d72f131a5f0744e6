"""A plain folder of images (jpg/png, sorted by name): no poses, no calibration.

Its intrinsics are ACE0's initial guess, a focal length of 0.7 x the image diagonal with
the principal point at the centre; the scene says it is uncalibrated, so reconstruction
refines the focal length unless told one.
"""

from __future__ import annotations

import math
from pathlib import Path

from scrpriors.data.images import IMAGE_SUFFIXES, image_size
from scrpriors.data.scene import DatasetError, Frame, Scene
from scrpriors.geometry import Intrinsics

INITIAL_FOCAL_OF_DIAGONAL = 0.7


def initial_intrinsics(width: int, height: int, exif_focal: float | None = None) -> Intrinsics:
    """The starting point for an uncalibrated camera: the focal length its EXIF states when
    known (as COLMAP starts), else ACE0's 0.7 x the diagonal."""
    focal = INITIAL_FOCAL_OF_DIAGONAL * math.hypot(width, height) if exif_focal is None else exif_focal
    return Intrinsics.from_focal(focal, width, height)


def image_files(folder: Path) -> list[Path]:
    return sorted(p for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def is_image_folder(folder: Path) -> bool:
    return bool(image_files(folder))


def read_image_folder(folder: Path) -> Scene:
    images = image_files(folder)
    if not images:
        raise DatasetError(f"{folder}: no images found (expected .jpg or .png files directly in the folder)")
    frames = []
    for path in images:
        width, height = image_size(path)
        frames.append(Frame(name=path.name, image_path=path, intrinsics=initial_intrinsics(width, height)))
    return Scene(Path(folder), tuple(frames), calibrated=False)
