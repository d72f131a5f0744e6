"""nerfstudio's transforms.json: OpenGL camera-to-world poses, intrinsics, splits, point cloud.

The split follows ACE0's: every 8th image from index 4 (of all images, sorted) is a test
image; images without a pose are left out. Image paths are relative to the folder of
transforms.json, as nerfstudio reads them (its data folder joined with `file_path`), so the
export keeps working when it moves together with the images.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scrpriors.atomic import write_text_atomically
from scrpriors.geometry import Intrinsics

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiplied onto a camera-to-world pose: y and z axes flipped."""
TEST_EVERY, TEST_OFFSET = 8, 4


@dataclass(frozen=True)
class NerfstudioFrame:
    index: int
    """Position of the image among all input images, for the split."""
    image_path: Path
    cam_to_world: np.ndarray
    """OpenCV axes."""
    intrinsics: Intrinsics


def is_test_image(index: int) -> bool:
    return index % TEST_EVERY == TEST_OFFSET


def relative_image_path(image_path: Path, folder: Path) -> str:
    """`image_path` relative to `folder`, with forward slashes as nerfstudio's own exports have;
    absolute where no relative path exists (another drive on Windows)."""
    # Folders are resolved because '..' after a symlinked folder climbs out of its target, not
    # out of the link; the image's own name stays, so a linked image is read through its link.
    image = Path(image_path).parent.resolve() / Path(image_path).name
    try:
        return Path(os.path.relpath(image, Path(folder).resolve())).as_posix()
    except ValueError:
        return image.as_posix()


def write_transforms(path: Path, frames: list[NerfstudioFrame], ply_file: str | None) -> Path:
    """Write transforms.json at `path`; intrinsics are those of the images as stored on disk."""
    if not frames:
        raise ValueError("no posed images to write to transforms.json")
    entries, train, test = [], [], []
    for frame in frames:
        k = frame.intrinsics
        file_path = relative_image_path(frame.image_path, Path(path).parent)
        entries.append(
            {
                "file_path": file_path,
                "transform_matrix": (frame.cam_to_world @ OPENCV_TO_OPENGL).tolist(),
                "fl_x": k.fx,
                "fl_y": k.fy,
                "cx": k.cx,
                "cy": k.cy,
                "w": k.width,
                "h": k.height,
            }
        )
        (test if is_test_image(frame.index) else train).append(file_path)
    first = frames[0].intrinsics
    transforms = {
        "camera_model": "OPENCV",
        "fl_x": first.fx,
        "fl_y": first.fy,
        "cx": first.cx,
        "cy": first.cy,
        "w": first.width,
        "h": first.height,
        "k1": 0.0,
        "k2": 0.0,
        "p1": 0.0,
        "p2": 0.0,
        "frames": entries,
        "train_filenames": train,
        "val_filenames": test,
        "test_filenames": test,
    }
    if ply_file is not None:
        transforms["ply_file_path"] = ply_file
    return write_text_atomically(path, json.dumps(transforms, indent=2) + "\n")

