"""Real RGB-D scans as pre-training scenes: any scene folder `map` reads that has depth
and poses, resized and centre-cropped to the training image size, cached on disk."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from scrpriors.atomic import write_atomically
from scrpriors.data.loader import load_scene
from scrpriors.data.scene import DatasetError, Frame, Scene
from scrpriors.geometry import Intrinsics
from scrpriors.nets.image_input import to_gray
from scrpriors.pretrain.views import CACHE_FORMAT, SceneViews, load_views, save_views
from scrpriors.progress import track

logger = logging.getLogger(__name__)


class ScanSettings(Protocol):
    """What reading a scan's views depends on (PretrainConfig and DepthTrainConfig have it)."""

    width: int
    height: int
    scene_frames: int


def _usable_scene(folder: Path) -> Scene:
    """The scene's frames, refused (naming the folder) without depth or poses."""
    scene = load_scene(folder)
    if not scene.has_poses:
        raise DatasetError(
            f"{folder}: has frames without a pose; pre-training needs posed RGB-D frames "
            "(their depth-derived scene coordinates are the heads' targets)"
        )
    if not scene.has_depth:
        raise DatasetError(
            f"{folder}: has no depth maps; pre-training needs posed RGB-D frames "
            "(their depth-derived scene coordinates are the heads' targets)"
        )
    return scene


def _scale_to_cover(frame: Frame, width: int, height: int) -> float:
    """The resize factor after which the image just covers a `width` x `height` crop."""
    size = frame.intrinsics
    scale = max(width / size.width, height / size.height)
    if scale > 1:
        raise DatasetError(
            f"{frame.image_path}: {size.width}x{size.height} is smaller than the {width}x{height} training images; "
            "pre-train with a smaller --width/--height or leave this scene out"
        )
    return scale


def _depth_m(frame: Frame, view: Intrinsics, resized: tuple[int, int], crop: tuple[slice, slice]) -> np.ndarray:
    """(H, W) depth of the training view. Depth from a separate sensor is registered straight
    onto the view's pixels: registered at full colour resolution first, a sensor coarser than
    the colour image would leave holes between its pixels that a resize then picks up."""
    if frame.depth.registration is None:
        return cv2.resize(frame.load_depth_m(), resized, interpolation=cv2.INTER_NEAREST)[crop]
    return frame.load_depth_m(onto=view)


def _training_view(frame: Frame, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gray (H, W) uint8, depth (H, W) float16 and fx, fy, cx, cy of the resized, centre-cropped frame."""
    scale = _scale_to_cover(frame, width, height)
    source = frame.intrinsics
    resized = (round(source.width * scale), round(source.height * scale))
    left, top = (resized[0] - width) // 2, (resized[1] - height) // 2
    crop = np.s_[top : top + height, left : left + width]
    # Exact scale factors of the rounded size, so that pixel corners stay where they were.
    sx, sy = resized[0] / source.width, resized[1] / source.height
    view = Intrinsics(source.fx * sx, source.fy * sy, source.cx * sx - left, source.cy * sy - top, width, height)
    gray = np.round(to_gray(frame.load_rgb()) * 255).astype(np.uint8)
    gray = cv2.resize(gray, resized, interpolation=cv2.INTER_AREA)[crop]
    depth = _depth_m(frame, view, resized, crop).astype(np.float16)
    return gray, depth, np.array([view.fx, view.fy, view.cx, view.cy])


def _evenly_spaced(count: int, most: int) -> list[int]:
    return sorted(set(np.linspace(0, count - 1, min(count, most)).round().astype(int).tolist()))


def _cache_name(folder: Path, frames: list[Frame], config: ScanSettings) -> str:
    key = repr((str(folder.resolve()), [f.name for f in frames], config.width, config.height, CACHE_FORMAT))
    return f"scene-{folder.name}-{hashlib.sha256(key.encode()).hexdigest()[:12]}.npz"


def select_scan_frames(folders: tuple[str, ...], config: ScanSettings) -> dict[Path, list[Frame]]:
    """At most `config.scene_frames` evenly spaced frames of each scan, every scan checked
    (depth, poses, image size) before any image is read."""
    selected = {}
    for folder in map(Path, folders):
        scene = _usable_scene(folder)
        frames = [scene.frames[i] for i in _evenly_spaced(len(scene), config.scene_frames)]
        for frame in frames:
            _scale_to_cover(frame, config.width, config.height)
        selected[folder] = frames
    return selected


def read_scans(selected: dict[Path, list[Frame]], cache: Path, config: ScanSettings) -> list[SceneViews]:
    """The selected frames of each scan as training views, read once into `cache`."""
    cache.mkdir(parents=True, exist_ok=True)
    scans = []
    for folder, frames in selected.items():
        path = cache / _cache_name(folder, frames, config)
        if not path.is_file():
            views = [_training_view(frame, config.width, config.height)
                     for frame in track(frames, desc=folder.name, unit="frame")]
            gray, depth, intrinsics = (np.stack(parts) for parts in zip(*views, strict=True))
            scan = SceneViews(str(folder), gray, depth, np.stack([f.cam_to_world for f in frames]), intrinsics)
            write_atomically(path, lambda target, scan=scan: save_views(target, scan))
        scans.append(load_views(path, str(folder)))
        logger.info("real scene %s: %d views", folder, len(frames))
    return scans
