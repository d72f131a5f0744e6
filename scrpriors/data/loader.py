"""One entry point that recognises a folder's format and selects frames from it."""

from __future__ import annotations

import logging
import re
from pathlib import Path

from scrpriors.data import ace_format, image_folder, seven_scenes
from scrpriors.data.scene import DatasetError, Scene

logger = logging.getLogger(__name__)

LAYOUTS = ("auto", "ace", "7scenes", "7scenes-flat", "flat", "images")
"""Folder layouts `load_scene` reads; 'auto' recognises them from the folder's content."""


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


def detect_layout(folder: Path) -> str:
    if ace_format.is_ace_split(folder):
        return "ace"
    if seven_scenes.is_original_layout(folder):
        return "7scenes"
    if seven_scenes.is_flat_folder(folder):
        if seven_scenes.looks_like_kinect_depth_intrinsics(folder):
            logger.info("%s: 7-Scenes Kinect depth intrinsics found; using the 7-Scenes RGB model", folder)
            return "7scenes-flat"
        return "flat"
    if image_folder.is_image_folder(folder):
        return "images"
    raise DatasetError(
        f"{folder}: not a readable scene folder. Expected an ACE split (rgb/, poses/, "
        "calibration/), a 7-Scenes scene (TrainSplit.txt, seq-XX/), or frame-XXXXXX.* files "
        "with camera-intrinsics.txt, or a folder of .jpg/.png images"
    )


def load_scene(folder: str | Path, split: str = "train", frames: str = "all", layout: str = "auto") -> Scene:
    """Read the frames of a scene folder in any supported layout.

    `split` chooses the 7-Scenes sequences ('train' or 'test'); `frames` selects among the
    frames in sorted order (see `select_frames`).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such folder")
    if layout not in LAYOUTS:
        raise DatasetError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    layout = detect_layout(folder) if layout == "auto" else layout
    if layout == "ace":
        scene = ace_format.read_ace_split(folder)
    elif layout == "7scenes":
        scene = seven_scenes.read_original_layout(folder, split)
    elif layout == "images":
        scene = image_folder.read_image_folder(folder)
    else:
        scene = seven_scenes.read_flat_folder(folder, kinect=layout == "7scenes-flat")
    indices = select_frames(len(scene), frames)
    if not indices:
        raise DatasetError(f"{folder}: frame selection {frames!r} leaves no frames of {len(scene)}")
    return scene.subset(indices)
