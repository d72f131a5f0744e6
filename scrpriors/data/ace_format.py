"""The ACE / DSAC* split folder: rgb/, poses/, calibration/ and optional depth/.

Files are paired by name: an image's name without its suffix and an optional '.color'
tag ('seq1_frame00000.color.png') names its 'seq1_frame00000.pose.txt', '.calibration.txt'
and '.depth.png' (the tags are optional). poses/*.txt hold 4x4 camera-to-world matrices,
calibration/*.txt one focal length (principal point at the image centre) or a 3x3 K,
depth/*.png 16-bit depth in millimetres registered to the RGB image (0 = invalid).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from scrpriors.atomic import atomic_folder
from scrpriors.data.images import IMAGE_SUFFIXES, image_size, write_depth_mm
from scrpriors.data.poses_io import read_cam_to_world, read_intrinsics, write_cam_to_world
from scrpriors.data.scene import DatasetError, DepthSource, Frame, Scene
from scrpriors.geometry import Intrinsics


def is_ace_split(folder: Path) -> bool:
    return (folder / "rgb").is_dir() and (folder / "calibration").is_dir()


FILE_TAGS = (".color", ".pose", ".calibration", ".depth")


def _sorted_files(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in suffixes)


def frame_key(path: Path) -> str:
    """The name a frame's files share: 'seq1_frame00000' for 'seq1_frame00000.pose.txt'."""
    stem = path.stem
    for tag in FILE_TAGS:
        stem = stem.removesuffix(tag)
    return stem


def _paired(images: list[Path], files: list[Path], folder: Path) -> list[Path]:
    """`files` in the order of `images`, matched by frame_key; refuses any image or file left without a partner."""
    keys = [frame_key(image) for image in images]
    if len(set(keys)) < len(keys):
        twin = next(image.name for image, key in zip(images, keys, strict=True) if keys.count(key) > 1)
        raise DatasetError(f"{folder.parent / 'rgb'}: {twin} shares its name with another image; rename one")
    by_key = {frame_key(f): f for f in files}
    missing = [image.name for image in images if frame_key(image) not in by_key]
    extra = sorted(set(by_key) - {frame_key(image) for image in images})
    if missing or extra:
        problem = f"no file for {missing[0]}" if missing else f"{by_key[extra[0]].name} matches no image in rgb/"
        raise DatasetError(
            f"{folder}: {problem} ({len(missing)} images without a file, {len(extra)} files without an image); "
            "files pair with images by name, e.g. rgb/X.color.png with X.pose.txt, X.calibration.txt, X.depth.png"
        )
    return [by_key[frame_key(image)] for image in images]


def read_ace_split(folder: Path) -> Scene:
    """Read an ACE split folder; poses/ may be absent for queries without ground truth."""
    folder = Path(folder)
    images = _sorted_files(folder / "rgb", IMAGE_SUFFIXES)
    if not images:
        raise DatasetError(f"{folder / 'rgb'}: no images found (expected .png or .jpg files)")
    calibrations = _sorted_files(folder / "calibration", (".txt",))
    if not calibrations:
        raise DatasetError(f"{folder / 'calibration'}: no calibration files found")
    calibrations = _paired(images, calibrations, folder / "calibration")
    poses = _sorted_files(folder / "poses", (".txt",)) if (folder / "poses").is_dir() else []
    poses = _paired(images, poses, folder / "poses") if poses else []
    depths = _sorted_files(folder / "depth", (".png",)) if (folder / "depth").is_dir() else []
    depths = _paired(images, depths, folder / "depth") if depths else []
    frames = []
    for i, image_path in enumerate(images):
        width, height = image_size(image_path)
        frames.append(
            Frame(
                name=image_path.name,
                image_path=image_path,
                intrinsics=read_intrinsics(calibrations[i], width, height),
                cam_to_world=read_cam_to_world(poses[i]) if poses else None,
                depth=DepthSource(depths[i]) if depths else None,
            )
        )
    return Scene(folder, tuple(frames))


def _calibration_text(intrinsics: Intrinsics) -> str:
    centred = (intrinsics.cx, intrinsics.cy) == (intrinsics.width / 2, intrinsics.height / 2)
    if intrinsics.fx == intrinsics.fy and centred:
        return f"{intrinsics.fx:.10g}\n"
    return "\n".join(" ".join(f"{v:.10g}" for v in row) for row in intrinsics.matrix) + "\n"


def make_split_folders(folder: Path, with_depth: bool) -> None:
    for sub in ("rgb", "poses", "calibration") + (("depth",) if with_depth else ()):
        (folder / sub).mkdir()


def write_frame_geometry(folder: Path, stem: str, cam_to_world: np.ndarray, intrinsics: Intrinsics) -> None:
    """poses/STEM.txt and calibration/STEM.txt of one frame."""
    write_cam_to_world(folder / "poses" / f"{stem}.txt", cam_to_world)
    (folder / "calibration" / f"{stem}.txt").write_text(_calibration_text(intrinsics))


def write_ace_split(scene: Scene, folder: Path) -> Path:
    """Write `scene` as an ACE split folder, atomically: nothing appears until complete.

    File stems start with the frame index so that sorted order equals scene order; depth
    is written registered to the RGB image.
    """
    if not scene.has_poses:
        raise DatasetError(f"{scene.root}: every frame needs a pose to be written as an ACE split")
    with atomic_folder(folder, "the ACE split") as staging:
        make_split_folders(staging, scene.has_depth)
        digits = max(6, len(str(len(scene))))
        for i, frame in enumerate(scene.frames):
            stem = f"{i:0{digits}d}-{Path(frame.name.replace('/', '-')).stem}"
            shutil.copyfile(frame.image_path, staging / "rgb" / f"{stem}{frame.image_path.suffix}")
            write_frame_geometry(staging, stem, frame.cam_to_world, frame.intrinsics)
            if scene.has_depth:
                write_depth_mm(staging / "depth" / f"{stem}.png", frame.load_depth_m())
    return Path(folder)
