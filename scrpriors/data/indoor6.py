"""Indoor6 (Do et al., CVPR 2022, "Learning to detect scene landmarks for camera
localization"): one scene folder as its zip unpacks (scene1, scene2a, ...).

- images/image-XXXXXX.color.jpg, each with image-XXXXXX.pose.txt, a 3x4 world-to-camera
  matrix (COLMAP's pseudo ground truth), and image-XXXXXX.intrinsics.txt, one line
  `W H f cx cy ...`: the image size, one focal length and the principal point; the
  numbers after them are ignored, as the authors' loader ignores them.
- SCENE_train.txt, SCENE_val.txt, SCENE_test.txt: the colour file names of each split, one a
  line (SCENE the scene's name).

So read by the authors' loader (microsoft/SceneLandmarkLocalization, dataloader/indoor6.py)
and by the scr-priors and ACE-G setup scripts. The val split is not offered (`--split` is
train or test); train_test_val.pkl, the same split as a pickle, is not read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scrpriors.data.images import image_size
from scrpriors.data.poses_io import read_matrix
from scrpriors.data.scene import DatasetError, Frame, Scene
from scrpriors.geometry import Intrinsics, check_rigid, invert_pose

SPLITS = ("train", "test")


def _split_files(folder: Path, split: str) -> list[Path]:
    return sorted(folder.glob(f"*_{split}.txt"))


def is_indoor6_scene(folder: Path) -> bool:
    return (folder / "images").is_dir() and bool(_split_files(folder, "train")) and bool(_split_files(folder, "test"))


def _split_file(folder: Path, split: str) -> Path:
    """SCENE_{split}.txt: the one named after the folder, else the only one."""
    named = folder / f"{folder.name}_{split}.txt"
    if named.is_file():
        return named
    candidates = _split_files(folder, split)
    if len(candidates) != 1:
        found = ", ".join(p.name for p in candidates) or "none"
        raise DatasetError(f"{folder}: expected one SCENE_{split}.txt listing the {split} images, found {found}")
    return candidates[0]


def read_intrinsics_line(path: Path, width: int, height: int) -> Intrinsics:
    """`W H f cx cy ...` of an Indoor6 intrinsics file, for an image of `width` x `height`."""
    values = read_matrix(path)
    if values.size < 5:
        raise DatasetError(f"{path}: expected 'W H f cx cy' (at least 5 numbers), found {values.size}")
    file_width, file_height, focal, cx, cy = values[:5]
    if (file_width, file_height) != (width, height):
        raise DatasetError(
            f"{path}: states a {file_width:g}x{file_height:g} image, but its image is {width}x{height}; "
            "the images must be the originals"
        )
    if not (np.isfinite([focal, cx, cy]).all() and focal > 0 and 0 < cx < width and 0 < cy < height):
        raise DatasetError(
            f"{path}: expected a positive focal length and the principal point inside the image, "
            f"found f {focal:g}, cx {cx:g}, cy {cy:g}"
        )
    return Intrinsics(float(focal), float(focal), float(cx), float(cy), width, height)


def read_world_to_cam_pose(path: Path) -> np.ndarray:
    """Camera-to-world 4x4 of a 3x4 world-to-camera pose file."""
    values = read_matrix(path)
    if values.size != 12:
        raise DatasetError(f"{path}: expected 12 numbers (a 3x4 world-to-camera pose), found {values.size}")
    world_to_cam = np.eye(4)
    world_to_cam[:3] = values.reshape(3, 4)
    return invert_pose(check_rigid(world_to_cam, path))


def _stem(name: str) -> str:
    """'image-000000' for 'image-000000.color.jpg'."""
    return name.split(".")[0]


def read_indoor6_scene(folder: Path, split: str) -> Scene:
    """The images SCENE_{split}.txt lists, sorted by name."""
    folder = Path(folder)
    if split not in SPLITS:
        raise DatasetError(f"{folder}: Indoor6 splits offered are 'train' and 'test', got {split!r}")
    split_file = _split_file(folder, split)
    names = sorted({line.strip() for line in split_file.read_text().splitlines() if line.strip()})
    if not names:
        raise DatasetError(f"{split_file}: lists no images")
    images = folder / "images"
    frames = []
    for name in names:
        path = images / name
        if not path.is_file():
            raise DatasetError(f"{path}: listed in {split_file.name} but missing")
        stem = _stem(name)
        frames.append(
            Frame(
                name=name,
                image_path=path,
                intrinsics=read_intrinsics_line(images / f"{stem}.intrinsics.txt", *image_size(path)),
                cam_to_world=read_world_to_cam_pose(images / f"{stem}.pose.txt"),
            )
        )
    return Scene(folder, tuple(frames))
