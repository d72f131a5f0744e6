"""Poses for a scene's frames from one list file, replacing the poses its folder holds.

One line per image, `NAME qw qx qy qz tx ty tz [f]`: the pose world-to-camera (COLMAP's
convention, quaternion scalar first), f an optional focal length in pixels of the original
image. This is how the SfM pseudo ground truth of 7-Scenes and 12-Scenes ships (Brachmann
et al., ICCV 2021, "On the limits of pseudo ground truth in visual camera
re-localisation"), the poses that ACE, GLACE and the reconstruction priors paper map and
score with (for example `redkitchen_train.txt`, `redkitchen_test.txt`).

Names match a frame's name with '/' and '-' taken as the same and the image suffix
ignored, so that the pseudo ground truth's `seq-01/frame-000000.color.png` names the
7-Scenes frame of that path (PNG or a JPEG copy) and the `seq-01-frame-000000.color.png`
of an ACE split that ACE's setup script wrote. A focal length replaces the frame's, with
its principal point kept; depth from a separate sensor is then registered with it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from scrpriors.data.scene import DatasetError, Frame, Scene
from scrpriors.geometry import Intrinsics, cam_to_world_from_world_to_cam_fields

QUATERNION_NORM_TOLERANCE = 1e-3
"""Largest | |q| - 1 | accepted: files write unit quaternions, so more means misread columns."""


@dataclass(frozen=True)
class ListedPose:
    cam_to_world: np.ndarray
    focal: float | None
    """Focal length in pixels; None where the line holds none."""


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _key(name: str) -> str:
    key = name.replace("/", "-")
    suffix = Path(key).suffix
    return key.removesuffix(suffix) if suffix.lower() in IMAGE_SUFFIXES else key


def _parse_line(path: Path, number: int, parts: list[str]) -> ListedPose:
    where = f"{path}:{number}"
    if len(parts) not in (8, 9):
        raise DatasetError(f"{where}: expected 'NAME qw qx qy qz tx ty tz [f]' (8 or 9 fields), found {len(parts)}")
    try:
        values = np.array(parts[1:], dtype=np.float64)
    except ValueError as error:
        raise DatasetError(f"{where}: expected numbers after the image name ({error})") from error
    if not np.all(np.isfinite(values)):
        raise DatasetError(f"{where}: the pose of {parts[0]} holds NaN or inf")
    norm = float(np.linalg.norm(values[:4]))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise DatasetError(
            f"{where}: qw qx qy qz of {parts[0]} has norm {norm:.4g}, not a unit quaternion; "
            "the line must be 'NAME qw qx qy qz tx ty tz [f]', the pose world-to-camera"
        )
    focal = float(values[7]) if len(values) == 8 else None
    if focal is not None and focal <= 0:
        raise DatasetError(f"{where}: the focal length of {parts[0]} must be positive pixels, found {focal:g}")
    return ListedPose(cam_to_world_from_world_to_cam_fields(values[:7]), focal)


def read_pose_list(path: Path) -> dict[str, ListedPose]:
    """Frame-name key -> its listed pose; '#' lines and blank lines are skipped."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: pose list not found")
    poses: dict[str, ListedPose] = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        key = _key(parts[0])
        if key in poses:
            raise DatasetError(f"{path}:{number}: {parts[0]} is listed twice")
        poses[key] = _parse_line(path, number, parts)
    if not poses:
        raise DatasetError(f"{path}: no poses listed")
    return poses


def _with_focal(intrinsics: Intrinsics, focal: float | None) -> Intrinsics:
    return intrinsics if focal is None else replace(intrinsics, fx=focal, fy=focal)


def apply_pose_list(scene: Scene, poses: dict[str, ListedPose], source: Path) -> Scene:
    """The scene with every frame's pose (and focal length, where listed) from `poses`,
    read by `read_pose_list` from `source`.

    Every frame must be listed; the file may list more (a whole split for a frame selection).
    """
    missing = [frame.name for frame in scene.frames if _key(frame.name) not in poses]
    if missing:
        listed = next(iter(poses))
        raise DatasetError(
            f"{source}: no pose for {len(missing)} of the {len(scene)} frames of {scene.root}, "
            f"e.g. {missing[0]} (the file lists names such as {listed}); "
            "give the pose list of this scene and split"
        )

    def with_listed_pose(frame: Frame) -> Frame:
        listed = poses[_key(frame.name)]
        return replace(frame, cam_to_world=listed.cam_to_world, intrinsics=_with_focal(frame.intrinsics, listed.focal))

    return replace(scene, frames=tuple(with_listed_pose(frame) for frame in scene.frames))
