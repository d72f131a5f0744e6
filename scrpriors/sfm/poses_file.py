"""ACE0's pose file: `name qw qx qy qz tx ty tz focal confidence` per image, the pose
world-to-camera (OpenCV axes), the focal length in pixels of the original image, the
confidence an inlier count. ACE's relocalization files (11 fields) read as well.

Which images of a pose file count as registered is decided here, once, for every reader of
it (the exports of `reconstruct`, its summary, `evaluate-poses`): more than
PAPER_MIN_CONFIDENCE inliers, the paper's criterion, or a pose held from COLMAP's start
(`reconstruct --init colmap`): COLMAP registered that image, and its inlier count against the
final map says how well the map covers it, not whether its pose is right. The file's format
is ACE0's, so the held images are named beside it, in the reconstruction's RECORD_FILE. The
mapping rounds of `reconstruct` choose the images they train on with a threshold of their own
(--registration-confidence); that is a selection for training, not this."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from scrpriors.atomic import write_text_atomically
from scrpriors.geometry import cam_to_world_from_world_to_cam_fields
from scrpriors.localize.pose_file import world_to_cam_fields

PAPER_MIN_CONFIDENCE = 1000
"""Inliers (10 px) an image needs more than to count as registered (ACE0 and the paper)."""
RECORD_FILE = "reconstruction.json"
"""The reconstruction's record beside its pose file; its `held_from_colmap` names the held images."""


@dataclass(frozen=True)
class PoseEntry:
    name: str
    cam_to_world: np.ndarray
    focal: float
    """nan where the file holds none (ACE's format)."""
    confidence: int
    held: bool = False
    """The pose is COLMAP's, held by `reconstruct --init colmap`: registered whatever its confidence."""

    def registered(self, min_confidence: int = PAPER_MIN_CONFIDENCE) -> bool:
        return bool(is_registered(self.confidence, min_confidence, self.held))


def is_registered(confidence: np.ndarray | int, min_confidence: int = PAPER_MIN_CONFIDENCE,
                  held: np.ndarray | bool = False) -> np.ndarray | bool:
    """Whether a confidence (or an array of them) counts as registered: strictly above the
    threshold, or held from COLMAP's start."""
    return (np.asarray(confidence) > min_confidence) | np.asarray(held, bool)


def pose_entry_line(entry: PoseEntry) -> str:
    return f"{entry.name} {world_to_cam_fields(entry.cam_to_world)} {entry.focal:.4f} {entry.confidence}"


def write_poses_file(path: Path, entries: list[PoseEntry]) -> Path:
    for entry in entries:
        if " " in entry.name:
            raise ValueError(f"{entry.name!r}: image names in a pose file cannot contain spaces")
    return write_text_atomically(path, "".join(pose_entry_line(e) + "\n" for e in entries))


def read_poses_file(path: Path) -> list[PoseEntry]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: pose file not found")
    entries = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) not in (10, 11):
            raise ValueError(
                f"{path}:{number}: expected 10 fields (name qw qx qy qz tx ty tz focal confidence) "
                f"or ACE's 11, found {len(parts)}"
            )
        try:
            values = np.array(parts[1:], dtype=np.float64)
        except ValueError as error:
            raise ValueError(f"{path}:{number}: {error}") from error
        if not np.all(np.isfinite(values[:7])):
            raise ValueError(f"{path}:{number}: the pose of {parts[0]} is not finite")
        focal = values[7] if len(parts) == 10 else float("nan")
        entries.append(
            PoseEntry(parts[0], cam_to_world_from_world_to_cam_fields(values[:7]), float(focal), int(values[-1]))
        )
    held = _held_beside(path)
    return [replace(e, held=True) if e.name in held else e for e in entries]


def _held_beside(path: Path) -> set[str]:
    """The images the reconstruction's record beside `path` names as held from COLMAP's start."""
    record = path.parent / RECORD_FILE
    if not record.is_file():
        return set()
    try:
        return set(json.loads(record.read_text()).get("held_from_colmap", []))
    except (json.JSONDecodeError, AttributeError, TypeError) as error:
        raise ValueError(f"{record}: not a reconstruction record ({error}); move it away from {path.name} "
                         "or write it again with `scrpriors reconstruct`") from error
