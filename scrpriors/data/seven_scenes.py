"""Microsoft 7-Scenes: the original layout and flat folders of its frames.

The Kinect's RGB and depth cameras are separate: RGB is modelled with f = 525 and the
principal point at the centre; the shipped poses and any depth belong to the depth camera
(f = 585). RGB poses are depth poses @ inverse(d_to_rgb), and depth is registered onto the
RGB image (../shared/data/README.md gives the calibration).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from scrpriors.data.images import image_size
from scrpriors.data.poses_io import read_cam_to_world, read_intrinsics, read_matrix
from scrpriors.data.registration import DepthRegistration
from scrpriors.data.scene import DatasetError, DepthSource, Frame, Scene
from scrpriors.geometry import Intrinsics, invert_pose

RGB_FOCAL = 525.0
DEPTH_FOCAL = 585.0
DEPTH_TO_RGB = np.array(
    [
        [9.9996518012567637e-01, 2.6765126468950343e-03, -7.9041012313000904e-03, -2.5558943178152542e-02],
        [-2.7409311281316700e-03, 9.9996302803027592e-01, -8.1504520778013286e-03, 1.0109636268061706e-04],
        [7.8819942130445332e-03, 8.1718328771890631e-03, 9.9993554558014031e-01, 2.0318321729487039e-03],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
"""Depth-to-RGB extrinsic of the 7-Scenes Kinect (LIRIS calibration)."""

_COLOR = re.compile(r"^(frame-\d+)\.color\.(png|jpg)$")


def is_original_layout(folder: Path) -> bool:
    return (folder / "TrainSplit.txt").is_file() and (folder / "TestSplit.txt").is_file()


def is_flat_folder(folder: Path) -> bool:
    return (folder / "camera-intrinsics.txt").is_file()


def _kinect_frame(color: Path, name: str, depth_intrinsics: Intrinsics) -> Frame:
    width, height = image_size(color)
    stem = _COLOR.match(color.name).group(1)
    depth_pose = read_cam_to_world(color.with_name(f"{stem}.pose.txt"))
    depth_path = color.with_name(f"{stem}.depth.png")
    registration = DepthRegistration(depth_intrinsics, DEPTH_TO_RGB)
    return Frame(
        name=name,
        image_path=color,
        intrinsics=Intrinsics.from_focal(RGB_FOCAL, width, height),
        cam_to_world=depth_pose @ invert_pose(DEPTH_TO_RGB),
        depth=DepthSource(depth_path, registration) if depth_path.is_file() else None,
    )


def _color_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if _COLOR.match(p.name))


SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
SPLITS = tuple(SPLIT_FILES)


def read_original_layout(folder: Path, split: str) -> Scene:
    """Frames of the sequences listed in TrainSplit.txt (split 'train') or TestSplit.txt."""
    if split not in SPLIT_FILES:
        raise DatasetError(f"{folder}: 7-Scenes split must be 'train' or 'test', got {split!r}")
    split_file = folder / SPLIT_FILES[split]
    sequences = re.findall(r"sequence(\d+)", split_file.read_text())
    if not sequences:
        raise DatasetError(f"{split_file}: no 'sequenceN' lines found")
    frames = []
    for number in sequences:
        sequence = folder / f"seq-{int(number):02d}"
        if not sequence.is_dir():
            raise DatasetError(f"{sequence}: listed in {split_file.name} but missing")
        for color in _color_files(sequence):
            with_size = Intrinsics.from_focal(DEPTH_FOCAL, *image_size(color))
            frames.append(_kinect_frame(color, f"{sequence.name}/{color.name}", with_size))
    if not frames:
        raise DatasetError(f"{folder}: no frame-XXXXXX.color.png/jpg files in the {split} sequences")
    return Scene(folder, tuple(frames))


def read_flat_folder(folder: Path, kinect: bool) -> Scene:
    """A folder of frame-XXXXXX.{color,depth,pose} files with camera-intrinsics.txt.

    With `kinect`, camera-intrinsics.txt and the poses are those of the 7-Scenes depth
    camera (as in the TSDF-fusion copy of RedKitchen); otherwise they describe the colour
    image and depth is already registered to it.
    """
    colors = _color_files(folder)
    if not colors:
        raise DatasetError(f"{folder}: no frame-XXXXXX.color.png/jpg files found")
    frames = []
    intrinsics_by_size: dict[tuple[int, int], Intrinsics] = {}
    for color in colors:
        size = image_size(color)
        if size not in intrinsics_by_size:
            intrinsics_by_size[size] = read_intrinsics(folder / "camera-intrinsics.txt", *size)
        file_intrinsics = intrinsics_by_size[size]
        if kinect:
            frames.append(_kinect_frame(color, color.name, file_intrinsics))
            continue
        stem = _COLOR.match(color.name).group(1)
        depth_path = color.with_name(f"{stem}.depth.png")
        frames.append(
            Frame(
                name=color.name,
                image_path=color,
                intrinsics=file_intrinsics,
                cam_to_world=read_cam_to_world(color.with_name(f"{stem}.pose.txt")),
                depth=DepthSource(depth_path) if depth_path.is_file() else None,
            )
        )
    return Scene(folder, tuple(frames))


def looks_like_kinect_depth_intrinsics(folder: Path) -> bool:
    """camera-intrinsics.txt equal to the 7-Scenes depth camera's (f 585, centre 320, 240)."""
    k = read_matrix(folder / "camera-intrinsics.txt")
    return k.size == 9 and np.allclose(k.reshape(3, 3)[[0, 1, 0, 1], [0, 1, 2, 2]], [585, 585, 320, 240])
