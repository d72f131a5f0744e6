"""12-Scenes (Valentin et al., 3DV 2016): one scene folder as downloaded (apt1/kitchen, ...).

- info.txt: `key = value` lines of the capture: m_colorWidth / m_colorHeight (1296 x 968),
  m_depthWidth / m_depthHeight (640 x 480), m_depthShift (1000: depth in millimetres), and
  m_calibrationColorIntrinsic, m_calibrationDepthIntrinsic, m_calibrationColorExtrinsic,
  m_calibrationDepthExtrinsic as 16 numbers, a row-major 4x4 with K in its top-left.
- data/frame-XXXXXX.color.jpg, .depth.png (16-bit mm, 0 invalid) and .pose.txt (4x4
  camera-to-world of the colour camera). Frames that tracking lost hold infinite poses and
  are skipped, as DSAC*'s setup_12scenes.py skips them: it looks for 'INF' in the file, since
  the spelling depends on the C runtime that wrote it ('-inf', or MSVC's '-1.#INF').
- split.txt: its first line, `sequence0 [frames=N]  [start=0 ; end=N-1]`, is the test
  split; every other frame is training (DSAC*'s setup, which ACE uses, reads it so).

Intrinsics are the colour K of info.txt (apt1: fx 1158.3, fy 1153.53, cx 649, cy 483.5);
ACE and DSAC* use f = (fx + fy) / 2 at the image centre instead, and the SfM pseudo ground
truth lists its own focal, which `--pose-list` applies. Both extrinsics are identities in
every scene: depth and colour share the camera centre and axes, so depth is registered by
its intrinsics alone (as ScanNet's); other extrinsics are refused rather than guessed at.
Frames are named `data/frame-XXXXXX.color.jpg`, as the pseudo ground truth names them.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from scrpriors.data.images import image_size
from scrpriors.data.poses_io import read_cam_to_world
from scrpriors.data.registration import DepthRegistration
from scrpriors.data.scene import DatasetError, DepthSource, Frame, Scene
from scrpriors.geometry import Intrinsics

logger = logging.getLogger(__name__)

SPLITS = ("train", "test")
DEPTH_SHIFT_MM = 1000.0
_COLOR = re.compile(r"^frame-(\d+)\.color\.(jpg|png)$")
_TEST_SEQUENCE = re.compile(r"^\s*sequence0\s*\[frames=(\d+)\](?:\s*\[start=(\d+)\s*;\s*end=(\d+)\])?")


def is_twelve_scenes_scene(folder: Path) -> bool:
    return (folder / "info.txt").is_file() and (folder / "data").is_dir()


def read_info(path: Path) -> dict[str, str]:
    """The `key = value` lines of an info.txt."""
    info = {}
    for line in path.read_text().splitlines():
        key, separator, value = line.partition("=")
        if separator:
            info[key.strip()] = value.strip()
    return info


def _numbers(info: dict[str, str], key: str, count: int, path: Path) -> np.ndarray:
    if key not in info:
        raise DatasetError(f"{path}: no '{key} = ...' line")
    try:
        values = np.array([float(token) for token in info[key].split()])
    except ValueError as error:
        raise DatasetError(f"{path}: {key} must be numbers ({error})") from error
    if values.size != count:
        raise DatasetError(f"{path}: {key} must hold {count} numbers, found {values.size}")
    return values


def _intrinsics(info: dict[str, str], camera: str, path: Path) -> Intrinsics:
    """K of `camera` ('Color' or 'Depth') with that camera's image size."""
    width, height = (int(_numbers(info, f"m_{camera.lower()}{side}", 1, path)[0]) for side in ("Width", "Height"))
    k = _numbers(info, f"m_calibration{camera}Intrinsic", 16, path).reshape(4, 4)
    intrinsics = Intrinsics(*(float(v) for v in k[[0, 1, 0, 1], [0, 1, 2, 2]]), width, height)
    if not (intrinsics.fx > 0 and intrinsics.fy > 0 and 0 < intrinsics.cx < width and 0 < intrinsics.cy < height):
        raise DatasetError(
            f"{path}: m_calibration{camera}Intrinsic must have positive focal lengths and the principal point "
            f"inside the {width}x{height} image; found {k[:3, :3].tolist()}"
        )
    return intrinsics


def _check_shared_pose(info: dict[str, str], path: Path) -> None:
    for key in ("m_calibrationColorExtrinsic", "m_calibrationDepthExtrinsic"):
        if key in info and not np.allclose(_numbers(info, key, 16, path).reshape(4, 4), np.eye(4), atol=1e-6):
            raise DatasetError(
                f"{path}: {key} is not the identity; this reader reads captures whose colour and depth cameras "
                "share one pose, as every 12-Scenes scene does"
            )


def _test_frames(path: Path) -> range:
    """Frame numbers of the test split: sequence0 of split.txt."""
    if not path.is_file():
        raise DatasetError(f"{path}: not found; 12-Scenes' split.txt names the test frames (its sequence0)")
    match = _TEST_SEQUENCE.match(path.read_text())
    if match is None:
        raise DatasetError(f"{path}: expected a first line 'sequence0 [frames=N]  [start=0 ; end=N-1]'")
    count, start, end = match.groups()
    if start is None:
        return range(int(count))
    if int(end) - int(start) + 1 != int(count):
        raise DatasetError(f"{path}: sequence0 states {count} frames but the range {start}..{end}")
    return range(int(start), int(end) + 1)


def _lost_pose(path: Path) -> bool:
    """Whether a pose file holds an infinite or undefined value, in any C runtime's spelling."""
    try:
        text = path.read_text().upper()
    except FileNotFoundError as error:
        raise DatasetError(f"{path}: file not found") from error
    return any(word in text for word in ("INF", "NAN", "#IND"))


def _registration(info: dict[str, str], path: Path, first_depth: Path) -> DepthRegistration:
    shift = float(_numbers(info, "m_depthShift", 1, path)[0]) if "m_depthShift" in info else DEPTH_SHIFT_MM
    if shift != DEPTH_SHIFT_MM:
        raise DatasetError(f"{path}: m_depthShift is {shift:g}; depth PNGs are read in millimetres (1000)")
    depth_intrinsics = _intrinsics(info, "Depth", path)
    if image_size(first_depth) != (depth_intrinsics.width, depth_intrinsics.height):
        raise DatasetError(
            f"{first_depth}: {'x'.join(map(str, image_size(first_depth)))}, but {path} states a "
            f"{depth_intrinsics.width}x{depth_intrinsics.height} depth image"
        )
    return DepthRegistration(depth_intrinsics, np.eye(4))


def read_twelve_scenes_scene(folder: Path, split: str) -> Scene:
    """The frames of `split` with a finite pose, in frame order, with depth where data/ has it."""
    folder = Path(folder)
    if split not in SPLITS:
        raise DatasetError(f"{folder}: 12-Scenes splits are 'train' and 'test', got {split!r}")
    info_path = folder / "info.txt"
    info = read_info(info_path)
    _check_shared_pose(info, info_path)
    color_intrinsics = _intrinsics(info, "Color", info_path)
    test = _test_frames(folder / "split.txt")
    colors = sorted(
        (int(match.group(1)), path)
        for path in (folder / "data").iterdir()
        if (match := _COLOR.match(path.name))
    )
    chosen = [(number, path) for number, path in colors if (number in test) == (split == "test")]
    if not chosen:
        raise DatasetError(f"{folder / 'data'}: no frame-XXXXXX.color.jpg files in the {split} split")
    first = chosen[0][1]
    if image_size(first) != (color_intrinsics.width, color_intrinsics.height):
        raise DatasetError(
            f"{first}: {'x'.join(map(str, image_size(first)))}, but {info_path} states a "
            f"{color_intrinsics.width}x{color_intrinsics.height} colour image; the images must be the originals"
        )
    depth_paths = [path.with_name(path.name.split(".")[0] + ".depth.png") for _, path in chosen]
    first_depth = next((depth for depth in depth_paths if depth.is_file()), None)
    registration = None if first_depth is None else _registration(info, info_path, first_depth)
    frames, lost = [], 0
    for (_, color), depth in zip(chosen, depth_paths, strict=True):
        pose_path = color.with_name(color.name.split(".")[0] + ".pose.txt")
        if _lost_pose(pose_path):
            lost += 1
            continue
        frames.append(
            Frame(
                name=f"data/{color.name}",
                image_path=color,
                intrinsics=color_intrinsics,
                cam_to_world=read_cam_to_world(pose_path),
                depth=DepthSource(depth, registration) if depth.is_file() else None,
            )
        )
    if lost:
        logger.info("%s: %d %s frames without a tracked pose (inf) skipped", folder, lost, split)
    if not frames:
        raise DatasetError(f"{folder / 'data'}: every pose of the {split} split is inf; no frame can be used")
    return Scene(folder, tuple(frames))
