"""What `reconstruct` starts from: the images, their initial intrinsics and optional depth,
checked before any work."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from scrpriors.data.exif import exif_focal_px
from scrpriors.data.image_folder import initial_intrinsics
from scrpriors.data.images import check_readable
from scrpriors.data.scene import DatasetError, DepthSource, Frame, Scene
from scrpriors.geometry import Intrinsics


@dataclass(frozen=True)
class ReconstructionInput:
    frames: tuple[Frame, ...]
    """Every image in sorted order, without poses; intrinsics in original pixels."""
    seed_depth: tuple[DepthSource | None, ...]
    """Depth used only to seed (--seed-depth), per frame; all None when not given."""
    focal_known: bool
    """The focal length came from --focal or a calibration, rather than ACE0's guess."""

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def has_depth(self) -> bool:
        return all(frame.depth is not None for frame in self.frames)

    @property
    def has_seeding_depth(self) -> bool:
        """Measured or --seed-depth depth to seed from."""
        return self.has_depth or any(d is not None for d in self.seed_depth)


def _depth_candidates(image: Path, folder: Path) -> list[Path]:
    stem = image.stem
    names = [f"{stem}.png"]
    if stem.endswith(".color"):
        names.append(f"{stem[: -len('.color')]}.depth.png")
    return [folder / name for name in names]


def match_depth(frames: tuple[Frame, ...], folder: Path, option: str) -> tuple[DepthSource, ...]:
    """One 16-bit depth PNG per image, matched by name (IMAGE.png, or frame-X.depth.png for
    frame-X.color.jpg); refuses a folder that lacks one."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{option} {folder}: no such folder")
    sources = []
    for frame in frames:
        found = next((p for p in _depth_candidates(frame.image_path, folder) if p.is_file()), None)
        if found is None:
            expected = " or ".join(p.name for p in _depth_candidates(frame.image_path, folder))
            raise DatasetError(
                f"{option} {folder}: no depth map for {frame.name} (expected {expected}); "
                "every image needs one, matched by name"
            )
        sources.append(DepthSource(found))
    return tuple(sources)


def _check_images(frames: tuple[Frame, ...]) -> None:
    first = frames[0].intrinsics
    for frame in frames:
        size = (frame.intrinsics.width, frame.intrinsics.height)
        if size != (first.width, first.height):
            raise DatasetError(
                f"{frame.image_path}: {size[0]}x{size[1]}, but {frames[0].name} is {first.width}x{first.height}; "
                "reconstruction shares one camera, so resize the images to one size first"
            )
        try:
            check_readable(frame.image_path)
        except FileNotFoundError as error:
            raise DatasetError(f"{error}; remove or replace it") from error


def prepare_input(
    scene: Scene,
    focal: float | None = None,
    depth_folder: Path | None = None,
    seed_depth_folder: Path | None = None,
    use_scene_depth: bool = False,
) -> ReconstructionInput:
    """The scene's frames without poses. Intrinsics: `focal` (original pixels) when given,
    else the scene's calibration, else the first image's EXIF focal length, else 0.7 x the
    image diagonal. Depth: `depth_folder`, or the
    scene's own when `use_scene_depth`; none otherwise."""
    if len(scene) < 2:
        raise DatasetError(f"{scene.root}: {len(scene)} image(s); reconstruction needs at least two")
    if focal is not None and not (math.isfinite(focal) and focal > 0):
        raise ValueError(f"--focal {focal}: must be a positive number of pixels")
    exif_focal = None if focal is not None or scene.calibrated else exif_focal_px(scene.frames[0].image_path)
    frames = []
    for frame in scene.frames:
        k = frame.intrinsics
        if focal is not None:
            k = Intrinsics(focal, focal, k.cx, k.cy, k.width, k.height)
        elif not scene.calibrated:
            k = initial_intrinsics(k.width, k.height, exif_focal)
        frames.append(replace(frame, intrinsics=k, cam_to_world=None, depth=frame.depth if use_scene_depth else None))
    frames = tuple(frames)
    _check_images(frames)
    if depth_folder is not None:
        frames = tuple(
            replace(f, depth=d) for f, d in zip(frames, match_depth(frames, depth_folder, "--depth"), strict=True)
        )
    elif use_scene_depth and not all(f.depth is not None for f in frames):
        missing = next(f.name for f in frames if f.depth is None)
        raise DatasetError(f"{scene.root}: {missing} has no depth map; give --depth DIR or use an RGB prior")
    seed_depth = (None,) * len(frames)
    if seed_depth_folder is not None:
        seed_depth = match_depth(frames, seed_depth_folder, "--seed-depth")
    return ReconstructionInput(frames, seed_depth, focal is not None or scene.calibrated)
