"""One entry point that recognises a folder's format and selects frames from it."""

from __future__ import annotations

import logging
import re
from pathlib import Path

from scrpriors.data import ace_format, image_folder, scannet, seven_scenes
from scrpriors.data.pose_list import apply_pose_list, read_pose_list
from scrpriors.data.scene import DatasetError, Scene

logger = logging.getLogger(__name__)

LAYOUTS = ("auto", "ace", "7scenes", "7scenes-flat", "flat", "scannet", "images")
"""Folder layouts `load_scene` reads; 'auto' recognises them from the folder's content."""
SEVEN_SCENES_LAYOUTS = ("7scenes", "7scenes-flat")
"""The layouts that are 7-Scenes data (evaluation data, which a shipped encoder must not train on)."""


def select_frames(count: int, spec: str) -> list[int]:
    """Indices chosen by a frame selection spec.

    'all'; 'every:K' or 'every:K:OFFSET' (i % K == OFFSET); 'blocks:N:even' or
    'blocks:N:odd' ((i // N) % 2 == 0 or 1); 'range:START:STOP'.
    """
    if spec == "all":
        return list(range(count))
    if match := re.fullmatch(r"every:(\d+)(?::(\d+))?", spec):
        step, offset = int(match.group(1)), int(match.group(2) or 0)
        return [i for i in range(count) if step > 0 and i % step == offset]
    if match := re.fullmatch(r"blocks:(\d+):(even|odd)", spec):
        size, parity = int(match.group(1)), int(match.group(2) == "odd")
        return [i for i in range(count) if size > 0 and (i // size) % 2 == parity]
    if match := re.fullmatch(r"range:(\d+):(\d+)", spec):
        return list(range(int(match.group(1)), min(int(match.group(2)), count)))
    raise ValueError(
        f"unknown frame selection {spec!r}: use 'all', 'every:K[:OFFSET]', 'blocks:N:even|odd' or 'range:START:STOP'"
    )


LAYOUT_CONTENTS = {
    "ace": "an ACE split: rgb/, calibration/, and poses/ and depth/ when known",
    "7scenes": "a 7-Scenes scene: TrainSplit.txt, TestSplit.txt and seq-XX/ folders",
    "7scenes-flat": "7-Scenes frames in one folder: frame-XXXXXX.color.png, .pose.txt, .depth.png",
    "flat": "frame-XXXXXX.color.png with .pose.txt (and .depth.png) files and camera-intrinsics.txt",
    "scannet": "ScanNet frames as SensReader exports them: color/, depth/, pose/, intrinsic/",
    "images": "a folder of .jpg/.png images (for reconstruct)",
}
"""What each layout expects to find, for the messages of a folder that matches none."""


def _matches(folder: Path, layout: str) -> bool:
    if layout == "ace":
        return ace_format.is_ace_split(folder)
    if layout == "7scenes":
        return seven_scenes.is_original_layout(folder)
    if layout in ("7scenes-flat", "flat"):
        return seven_scenes.is_flat_folder(folder)
    if layout == "scannet":
        return scannet.is_scannet_export(folder)
    return image_folder.is_image_folder(folder)


def _layout_error(folder: Path, problem: str) -> DatasetError:
    expected = "; ".join(f"--layout {name}: {contents}" for name, contents in LAYOUT_CONTENTS.items())
    return DatasetError(f"{folder}: {problem}. Expected {expected}")


def detect_layout(folder: Path) -> str:
    for layout in ("ace", "7scenes", "flat", "scannet", "images"):
        if not _matches(folder, layout):
            continue
        if layout == "flat" and seven_scenes.looks_like_kinect_depth_intrinsics(folder):
            logger.info("%s: 7-Scenes Kinect depth intrinsics found; using the 7-Scenes RGB model", folder)
            return "7scenes-flat"
        return layout
    raise _layout_error(folder, "not a readable scene folder")


def _check_consistent(scene: Scene) -> None:
    """Refuse depth for only some frames (a convert or an RGB-D prior would silently drop it
    all). Images of different sizes are for each command to judge (`map` uses each with its
    own intrinsics; `reconstruct`, sharing one camera, refuses them)."""
    with_depth = sum(frame.depth is not None for frame in scene.frames)
    if 0 < with_depth < len(scene):
        missing = next(frame for frame in scene.frames if frame.depth is None)
        raise DatasetError(
            f"{scene.root}: {missing.name} has no depth map, while {with_depth} of {len(scene)} frames have one; "
            "add the missing depth maps or remove those frames"
        )


def load_scene(
    folder: str | Path,
    split: str = "train",
    frames: str = "all",
    layout: str = "auto",
    pose_list: str | Path | None = None,
) -> Scene:
    """Read the frames of a scene folder in any supported layout.

    `split` chooses the 7-Scenes sequences ('train' or 'test'); `frames` selects among the
    frames in sorted order (see `select_frames`); `pose_list` replaces the selected frames'
    poses (see `pose_list.apply_pose_list`), as the 7-Scenes pseudo ground truth does. The
    list is read first, so that a bad line stops before the folder is read.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such folder")
    if split not in seven_scenes.SPLITS:
        raise DatasetError(f"split {split!r}: choose one of {', '.join(seven_scenes.SPLITS)}")
    listed = None if pose_list is None else read_pose_list(Path(pose_list))
    if layout not in LAYOUTS:
        raise DatasetError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    if layout == "auto":
        layout = detect_layout(folder)
    elif not _matches(folder, layout):
        raise _layout_error(folder, f"does not look like --layout {layout} ({LAYOUT_CONTENTS[layout]})")
    if layout == "ace":
        scene = ace_format.read_ace_split(folder)
    elif layout == "7scenes":
        scene = seven_scenes.read_original_layout(folder, split)
    elif layout == "scannet":
        scene = scannet.read_scannet_export(folder)
    elif layout == "images":
        scene = image_folder.read_image_folder(folder)
    else:
        scene = seven_scenes.read_flat_folder(folder, kinect=layout == "7scenes-flat")
    _check_consistent(scene)
    indices = select_frames(len(scene), frames)
    if not indices:
        raise DatasetError(f"{folder}: frame selection {frames!r} leaves no frames of {len(scene)}")
    scene = scene.subset(indices)
    return scene if listed is None else apply_pose_list(scene, listed, Path(pose_list))
