"""Cambridge Landmarks (Kendall et al., PoseNet, ICCV 2015): a scene folder as its zip unpacks.

dataset_train.txt and dataset_test.txt: three header lines, then one line per image,
`seqN/frameXXXXX.png X Y Z W P Q R`: the camera centre in world coordinates and the
world-to-camera rotation as a quaternion, scalar first (as DSAC*'s setup_cambridge.py,
which ACE uses, reads them).

The focal lengths are not in those files but in reconstruction.nvm, the VisualSFM model
(NVM_V3) the poses come from: after the header and a camera count, one line per image,
`seqN/frameXXXXX.jpg f qw qx qy qz cx cy cz radial 0`, named .jpg where the images are .png;
f is in pixels of the full-size images. The principal point is the image centre and the
NVM's radial distortion is ignored, as ACE and DSAC* do. Images stay at full size
(1920x1080): mapping and localization resize every image to a shorter side of 480 and scale
its intrinsics (nets/image_input.py), which is what ACE's preparation (height 480, focal
scaled) does ahead of time. As DSAC*'s setup does, images the NVM does not list and poses
whose world-to-camera translation exceeds 10 km (outliers of the SfM) are skipped.
"""

from __future__ import annotations

import itertools
import logging
from pathlib import Path, PurePosixPath

import numpy as np

from scrpriors.data.images import image_size
from scrpriors.data.scene import DatasetError, Frame, Scene
from scrpriors.geometry import Intrinsics, check_rigid, quaternion_to_rotation

logger = logging.getLogger(__name__)

SPLIT_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
HEADER_LINES = 3
NVM_FILE = "reconstruction.nvm"
OUTLIER_TRANSLATION_M = 10_000.0
QUATERNION_NORM_TOLERANCE = 1e-2
"""The files write quaternions to 6 decimals; a norm further from 1 means a misread line."""


def is_cambridge_scene(folder: Path) -> bool:
    return all((folder / name).is_file() for name in SPLIT_FILES.values())


def _image_key(name: str) -> str:
    """'seq1/frame00001' for 'seq1/frame00001.png' and the NVM's 'seq1/frame00001.jpg'."""
    return str(PurePosixPath(name).with_suffix(""))


def read_nvm_focals(path: Path) -> dict[str, float]:
    """Image key -> focal length (pixels) of the first model of an NVM_V3 file; the 3D points
    after the cameras (most of the file) are not read."""
    with path.open() as file:
        lines = enumerate(file, 1)
        _, header = next(lines, (1, ""))
        if header.split()[:1] != ["NVM_V3"]:
            raise DatasetError(f"{path}: expected an NVM_V3 file (VisualSFM), whose first line starts with NVM_V3")
        number, count = next(((n, line.strip()) for n, line in lines if line.strip()), (1, ""))
        if not count.isdigit():
            raise DatasetError(f"{path}:{number}: expected the number of cameras after the NVM_V3 header")
        focals = {}
        for number, line in itertools.islice(lines, int(count)):
            fields = line.split()
            try:
                focal = float(fields[1])
            except (IndexError, ValueError) as error:
                raise DatasetError(f"{path}:{number}: expected 'NAME FOCAL qw qx qy qz cx cy cz radial 0'") from error
            if not (np.isfinite(focal) and focal > 0):
                raise DatasetError(f"{path}:{number}: the focal length of {fields[0]} is {focal:g}; expected > 0")
            focals[_image_key(fields[0])] = focal
    if len(focals) < int(count):
        raise DatasetError(f"{path}: states {count} cameras but lists {len(focals)}")
    return focals


def _cam_to_world(fields: list[str], where: str) -> np.ndarray:
    """Camera-to-world of `X Y Z W P Q R` (centre, world-to-camera quaternion wxyz)."""
    try:
        values = np.array(fields, dtype=np.float64)
    except ValueError as error:
        raise DatasetError(f"{where}: expected numbers after the image name ({error})") from error
    norm = float(np.linalg.norm(values[3:]))
    if not np.isfinite(values).all() or abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise DatasetError(
            f"{where}: W P Q R must be a unit quaternion, found norm {norm:.4g}; "
            "expected 'seqN/frameXXXXX.png X Y Z W P Q R' (camera centre, world-to-camera rotation)"
        )
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3] = quaternion_to_rotation(values[3:]).T
    cam_to_world[:3, 3] = values[:3]
    return check_rigid(cam_to_world, where)


def read_cambridge_scene(folder: Path, split: str) -> Scene:
    """The images listed in dataset_{split}.txt, sorted by name, with the NVM's focal lengths."""
    folder = Path(folder)
    if split not in SPLIT_FILES:
        raise DatasetError(f"{folder}: Cambridge Landmarks splits are 'train' and 'test', got {split!r}")
    nvm = folder / NVM_FILE
    if not nvm.is_file():
        raise DatasetError(
            f"{nvm}: not found. Cambridge Landmarks' focal lengths are only in this file, which every scene's "
            f"zip holds: put it back beside {SPLIT_FILES[split]}. To reconstruct without calibration instead, "
            f"give a sequence folder (e.g. {folder / 'seq1'}), read as a plain folder of images"
        )
    focals = read_nvm_focals(nvm)
    split_file = folder / SPLIT_FILES[split]
    frames, unlisted, outliers = [], 0, 0
    for number, line in enumerate(split_file.read_text().splitlines()[HEADER_LINES:], HEADER_LINES + 1):
        fields = line.split()
        if not fields:
            continue
        where = f"{split_file}:{number}"
        if len(fields) != 8:
            raise DatasetError(f"{where}: expected 'seqN/frameXXXXX.png X Y Z W P Q R' (8 fields), found {len(fields)}")
        name = fields[0]
        cam_to_world = _cam_to_world(fields[1:], where)
        if _image_key(name) not in focals:
            unlisted += 1
            continue
        world_to_cam_translation = -cam_to_world[:3, :3].T @ cam_to_world[:3, 3]
        if np.abs(world_to_cam_translation).max() > OUTLIER_TRANSLATION_M:
            outliers += 1
            continue
        path = folder / name
        if not path.is_file():
            raise DatasetError(f"{path}: listed in {split_file.name} but missing")
        frames.append(
            Frame(
                name=name,
                image_path=path,
                intrinsics=Intrinsics.from_focal(focals[_image_key(name)], *image_size(path)),
                cam_to_world=cam_to_world,
            )
        )
    if unlisted or outliers:
        logger.info(
            "%s: %d images not in %s and %d with a translation beyond %g m skipped, as DSAC* and ACE skip them",
            split_file, unlisted, NVM_FILE, outliers, OUTLIER_TRANSLATION_M,
        )
    if not frames:
        raise DatasetError(f"{split_file}: no usable image listed (after the {HEADER_LINES} header lines)")
    return Scene(folder, tuple(sorted(frames, key=lambda frame: frame.name)))
