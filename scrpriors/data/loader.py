"""One entry point that recognises a folder's format and selects frames from it."""

from __future__ import annotations

import logging
import re
from pathlib import Path

from scrpriors.data import (
    ace_format,
    cambridge,
    colmap_model,
    image_folder,
    indoor6,
    scannet,
    seven_scenes,
    twelve_scenes,
    video,
)
from scrpriors.data.pose_list import apply_pose_list, read_pose_list
from scrpriors.data.scene import DatasetError, Scene

logger = logging.getLogger(__name__)

LAYOUTS = (
    "auto", "ace", "7scenes", "7scenes-flat", "flat", "scannet", "12scenes", "cambridge", "indoor6", "colmap", "images",
    "video",
)
"""Layouts `load_scene` reads (folders, and video files); 'auto' recognises them from the content."""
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
    "12scenes": "a 12-Scenes scene: info.txt, split.txt and data/frame-XXXXXX.color.jpg, .pose.txt, .depth.png",
    "cambridge": "a Cambridge Landmarks scene: dataset_train.txt, dataset_test.txt, reconstruction.nvm, seqN/",
    "indoor6": "an Indoor6 scene: images/ (*.color.jpg, .pose.txt, .intrinsics.txt), SCENE_train.txt, SCENE_test.txt",
    "colmap": "a COLMAP project: images/ and a model (cameras, images .bin or .txt) in sparse/0/, sparse/ or beside",
    "images": "a folder of .jpg/.png images (for reconstruct)",
    "video": f"a video file ({', '.join(video.VIDEO_SUFFIXES)}; for reconstruct)",
}
"""What each layout expects to find, for the messages of a folder that matches none."""


def _matches(folder: Path, layout: str) -> bool:
    if layout == "video":
        return video.is_video_file(folder)
    if not folder.is_dir():
        return False
    if layout == "ace":
        return ace_format.is_ace_split(folder)
    if layout == "7scenes":
        return seven_scenes.is_original_layout(folder)
    if layout in ("7scenes-flat", "flat"):
        return seven_scenes.is_flat_folder(folder)
    if layout == "scannet":
        return scannet.is_scannet_export(folder)
    if layout == "12scenes":
        return twelve_scenes.is_twelve_scenes_scene(folder)
    if layout == "cambridge":
        return cambridge.is_cambridge_scene(folder)
    if layout == "indoor6":
        return indoor6.is_indoor6_scene(folder)
    if layout == "colmap":
        return colmap_model.is_colmap_project(folder)
    return image_folder.is_image_folder(folder)


def _layout_error(folder: Path, problem: str) -> DatasetError:
    expected = "; ".join(f"--layout {name}: {contents}" for name, contents in LAYOUT_CONTENTS.items())
    return DatasetError(f"{folder}: {problem}. Expected {expected}")


DETECTION_ORDER = ("video", "ace", "7scenes", "flat", "scannet", "12scenes", "cambridge", "indoor6", "colmap", "images")
"""Layouts tried in turn; a COLMAP project before a plain image folder, since its root may hold images too."""


def detect_layout(folder: Path) -> str:
    for layout in DETECTION_ORDER:
        if not _matches(folder, layout):
            continue
        if layout == "flat" and seven_scenes.looks_like_kinect_depth_intrinsics(folder):
            logger.info("%s: 7-Scenes Kinect depth intrinsics found; using the 7-Scenes RGB model", folder)
            return "7scenes-flat"
        return layout
    if folder.is_file():
        raise _layout_error(folder, "a file, but not a video file")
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


def _read(folder: Path, layout: str, split: str) -> Scene:
    if layout == "ace":
        return ace_format.read_ace_split(folder)
    if layout == "7scenes":
        return seven_scenes.read_original_layout(folder, split)
    if layout == "scannet":
        return scannet.read_scannet_export(folder)
    if layout == "12scenes":
        return twelve_scenes.read_twelve_scenes_scene(folder, split)
    if layout == "cambridge":
        return cambridge.read_cambridge_scene(folder, split)
    if layout == "indoor6":
        return indoor6.read_indoor6_scene(folder, split)
    if layout == "colmap":
        return colmap_model.read_colmap_project(folder)
    if layout == "images":
        return image_folder.read_image_folder(folder)
    return seven_scenes.read_flat_folder(folder, kinect=layout == "7scenes-flat")


def load_scene(
    folder: str | Path,
    split: str = "train",
    frames: str = "all",
    layout: str = "auto",
    pose_list: str | Path | None = None,
) -> Scene:
    """Read the frames of a scene folder, or a video file, in any supported layout.

    `split` chooses the train or test frames of the layouts that have a split (7-Scenes,
    12-Scenes, Cambridge Landmarks, Indoor6); `frames` selects among the frames in sorted
    order (see `select_frames`), and of a video before any frame is decoded; `pose_list`
    replaces the selected frames' poses (see `pose_list.apply_pose_list`), as the 7-Scenes
    pseudo ground truth does. The list is read first, so that a bad line stops before the
    folder is read.
    """
    folder = Path(folder)
    if not folder.exists():
        raise DatasetError(f"{folder}: no such folder or file")
    if split not in seven_scenes.SPLITS:
        raise DatasetError(f"split {split!r}: choose one of {', '.join(seven_scenes.SPLITS)}")
    listed = None if pose_list is None else read_pose_list(Path(pose_list))
    if layout not in LAYOUTS:
        raise DatasetError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    if layout == "auto":
        layout = detect_layout(folder)
    elif not _matches(folder, layout):
        raise _layout_error(folder, f"does not look like --layout {layout} ({LAYOUT_CONTENTS[layout]})")

    def selected(count: int) -> list[int]:
        indices = select_frames(count, frames)
        if not indices:
            raise DatasetError(f"{folder}: frame selection {frames!r} leaves no frames of {count}")
        return indices

    if layout == "video":
        scene = video.read_video(folder, selected)
    else:
        scene = _read(folder, layout, split)
        _check_consistent(scene)
        scene = scene.subset(selected(len(scene)))
    return scene if listed is None else apply_pose_list(scene, listed, Path(pose_list))
