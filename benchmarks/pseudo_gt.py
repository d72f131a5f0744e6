"""RedKitchen b100 against an SfM pseudo ground truth, as ACE scores 7-Scenes.

The b100 split (benchmarks/redkitchen.py) takes its poses from the dataset: KinectFusion's
depth-sensor poses moved to the RGB camera by the Kinect calibration. ACE's 7-Scenes
figures (98.6 % at 5cm/5deg on RedKitchen) are scored against the SfM pseudo ground truth
of Brachmann et al. (ICCV 2021, "On the limits of pseudo ground truth"), which maps and
scores with poses that COLMAP found from the RGB images alone. This script makes such a
pseudo ground truth for the split's 1000 images and rescores against it:

1. COLMAP (pycolmap): SIFT, focal fixed at the split's 525 px (principal point at the
   centre, no distortion, as ACE models the RGB camera), pairs of images 1-64 frames apart
   (TIME_OFFSETS: at 30 fps neighbours alone give too little baseline to start from) and
   of spatial neighbours in the dataset's poses (--neighbours, for the loop; the dataset's
   poses choose the pairs and nothing else), global mapping (GLOMAP: COLMAP's incremental
   mapper spent over 15 minutes in one global bundle adjustment at 747 images here).
2. The model is aligned to the dataset's poses by a similarity (RANSAC on camera centres,
   then least squares with the cameras' axes): metric scale and the dataset's frame.
3. It prints how far the two ground truths lie apart, writes OUT/mapping and OUT/query with
   the SfM poses (images, depth and calibration linked to the b100 split's files),
   OUT/poses.txt with the same poses as a pose list (`--pose-list`, named as the frames of
   ../shared/data/7scenes-redkitchen; benchmarks/specs/redkitchen-b100-sfm-poses.txt is
   one), and scores each --poses file (queries of the b100 split) against both.
4. With --reference, a pose list of the official SfM pseudo ground truth
   (`redkitchen_train.txt` of Brachmann et al., or an excerpt of it; b100's 1000 frames are
   frames 0-999 of its `seq-01`), it also scores both ground truths and each --poses file
   against the frames that list holds. Each is moved into the reference's frame by a
   similarity fitted on those frames' poses (ground truth to ground truth; the pose files
   go with the SfM pseudo ground truth's, whose frame they share).

--split is the b100 split that benchmarks/redkitchen.py writes on its first run.

    python benchmarks/pseudo_gt.py [--split runs/redkitchen-b100] [--out runs/redkitchen-b100-sfm]
        [--poses runs/redkitchen-b100/none.scrpriors.10000.poselib.poses.txt ...]
        [--reference redkitchen_train.txt [--sequence seq-01]]

Then `python benchmarks/redkitchen.py --out runs/redkitchen-b100-sfm --priors none` maps with
the SfM poses and scores against them: ACE's protocol. So does `scrpriors benchmark` with
the pose list (benchmarks/specs/encoders-redkitchen.toml).
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from scrpriors.atomic import write_text_atomically
from scrpriors.data import load_scene
from scrpriors.data.ace_format import write_frame_geometry
from scrpriors.data.pose_list import read_pose_list
from scrpriors.data.scene import DatasetError, Frame
from scrpriors.eval.alignment import Similarity, robust_similarity
from scrpriors.eval.metrics import AccuracySummary, summarise
from scrpriors.geometry import pose_errors, rotation_angle_deg
from scrpriors.localize.pose_file import read_pose_file, world_to_cam_fields

SPLITS = ("mapping", "query")
POSE_LIST = "poses.txt"
MAX_NEIGHBOUR_M = 0.75
MAX_NEIGHBOUR_DEG = 30.0
TIME_OFFSETS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)


def _frame_number(name: str) -> int:
    return int(re.search(r"frame-(\d+)", name).group(1))


def _frames(split: Path) -> dict[str, Frame]:
    """'mapping/NAME' -> its frame, for both splits."""
    return {f"{part}/{frame.name}": frame for part in SPLITS for frame in load_scene(split / part).frames}


def _pairs(names: list[str], cam_to_world: dict[str, np.ndarray], neighbours: int) -> list[tuple]:
    """Each image with those TIME_OFFSETS later and its `neighbours` nearest in space among
    those farther away in time (within MAX_NEIGHBOUR_M and MAX_NEIGHBOUR_DEG)."""
    ordered = sorted(names, key=_frame_number)
    centres = np.stack([cam_to_world[n][:3, 3] for n in ordered])
    axes = np.stack([cam_to_world[n][:3, 2] for n in ordered])
    pairs = set()
    for i in range(len(ordered)):
        pairs |= {(i, i + offset) for offset in TIME_OFFSETS if i + offset < len(ordered)}
        distance = np.linalg.norm(centres - centres[i], axis=1)
        angle = np.degrees(np.arccos(np.clip(axes @ axes[i], -1.0, 1.0)))
        far_in_time = np.abs(np.arange(len(ordered)) - i) > TIME_OFFSETS[-1]
        candidates = np.flatnonzero(far_in_time & (distance < MAX_NEIGHBOUR_M) & (angle < MAX_NEIGHBOUR_DEG))
        nearest = candidates[np.argsort(distance[candidates] + angle[candidates] / MAX_NEIGHBOUR_DEG)][:neighbours]
        pairs |= {(min(i, j), max(i, j)) for j in nearest}
    return [(ordered[i], ordered[j]) for i, j in sorted(pairs)]


def run_colmap(frames: dict[str, Frame], truth: dict[str, np.ndarray], out: Path, neighbours: int) -> dict:
    """COLMAP's camera-to-world poses of the images it registers, in its own frame and scale.
    Features, matches and model of an earlier run that matched the same pairs are reused."""
    import pycolmap

    k = next(iter(frames.values())).intrinsics
    pairs = "".join(f"{a} {b}\n" for a, b in _pairs(list(frames), truth, neighbours))
    images, database = out / "images", out / "database.db"
    print(f"COLMAP on {len(frames)} images, {pairs.count(chr(10))} pairs, f = {k.fx:g} px fixed")
    start = time.perf_counter()
    matched = out / "matched-pairs.txt"
    if not (database.is_file() and matched.is_file() and matched.read_text() == pairs):
        if out.exists():
            shutil.rmtree(out)
        for part in SPLITS:
            (images / part).mkdir(parents=True)
        for name, frame in frames.items():
            (images / name).symlink_to(frame.image_path.resolve())
        reader = pycolmap.ImageReaderOptions(camera_model="SIMPLE_PINHOLE", camera_params=f"{k.fx},{k.cx},{k.cy}")
        pycolmap.extract_features(
            database, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader, device=pycolmap.Device.cpu
        )
        print(f"  features {time.perf_counter() - start:.0f} s")
        (out / "pairs.txt").write_text(pairs)
        pycolmap.match_image_pairs(
            database,
            pairing_options=pycolmap.ImportedPairingOptions(match_list_path=str(out / "pairs.txt")),
            device=pycolmap.Device.cpu,
        )
        matched.write_text(pairs)
        print(f"  matches {time.perf_counter() - start:.0f} s")
    finished = sorted((out / "sparse").glob("*/images.bin"))
    if finished:
        models = [pycolmap.Reconstruction(path.parent) for path in finished]
        print(f"  reusing the model(s) in {out / 'sparse'}")
    else:
        options = pycolmap.GlobalPipelineOptions()
        options.mapper.bundle_adjustment.refine_focal_length = False
        options.mapper.bundle_adjustment.refine_extra_params = False
        options.mapper.global_positioning.use_gpu = False
        if (out / "sparse").exists():
            shutil.rmtree(out / "sparse")
        models = list(pycolmap.global_mapping(database, images, out / "sparse", options).values())
        print(f"  mapping {time.perf_counter() - start:.0f} s")
    print(f"  models of {[m.num_reg_images() for m in models]} images")
    model = max(models, key=lambda m: m.num_reg_images())
    posed = {}
    for image in model.images.values():
        world_to_cam = np.eye(4)
        world_to_cam[:3] = image.cam_from_world().matrix()
        posed[image.name] = np.linalg.inv(world_to_cam)
    return posed


def fit_similarity(posed: dict[str, np.ndarray], target: dict[str, np.ndarray]) -> Similarity:
    """The similarity taking `posed` onto `target` over the frames both hold."""
    names = sorted(set(posed) & set(target))
    target_poses = np.stack([target[n] for n in names])
    sfm = np.stack([posed[n] for n in names])
    similarity, inliers = robust_similarity(
        sfm[:, :3, 3], target_poses[:, :3, 3], 0.1, source_axes=sfm[:, :3, :3], target_axes=target_poses[:, :3, :3]
    )
    print(f"similarity: scale {similarity.scale:.4f}, {inliers.sum()} of {len(names)} centres within 10 cm")
    return similarity


def align_to_truth(posed: dict[str, np.ndarray], truth: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    similarity = fit_similarity(posed, truth)
    return {n: similarity.apply_pose(pose) for n, pose in posed.items()}


def read_reference(path: Path, sequence: str, frames: dict[str, Frame]) -> dict[str, np.ndarray]:
    """b100 name -> the reference's pose, for the frames of `sequence` that the list holds."""
    by_number = {_frame_number(name): name for name in frames}
    reference = {}
    for key, listed in read_pose_list(path).items():
        match = re.fullmatch(rf"{re.escape(sequence)}-frame-(\d+)\.color", key)
        if match and int(match.group(1)) in by_number:
            reference[by_number[int(match.group(1))]] = listed.cam_to_world
    return reference


def score_against_reference(
    reference: dict[str, np.ndarray],
    pseudo: dict[str, np.ndarray],
    truth: dict[str, np.ndarray],
    pose_files: list[Path],
) -> None:
    print(f"\nAgainst the reference pseudo ground truth ({len(reference)} frames)")
    to_reference = fit_similarity(pseudo, reference)
    candidates = {
        "SfM pseudo ground truth": {n: to_reference.apply_pose(p) for n, p in pseudo.items()},
        "dataset's poses": align_to_truth(truth, reference),
    }
    print(HEADER)
    for label, poses in candidates.items():
        for part in SPLITS:
            subset = {n: pose for n, pose in reference.items() if n.startswith(part)}
            if subset:
                print(_row(f"{label}, {part} images", _summary(poses, subset)))
    queries = {n: pose for n, pose in reference.items() if n.startswith("query")}
    for path in pose_files:
        estimates = {f"query/{name}": to_reference.apply_pose(pose) for name, (pose, _) in read_pose_file(path).items()}
        print(_row(f"{path.name} vs reference", _summary(estimates, queries)))


def _summary(estimates: dict[str, np.ndarray], truth: dict[str, np.ndarray]) -> AccuracySummary:
    errors = [pose_errors(estimates[n], truth[n]) if n in estimates else (np.inf, np.inf) for n in truth]
    rotation, translation = np.array(errors).reshape(-1, 2).T
    return summarise(rotation, translation)


def _row(label: str, summary: AccuracySummary) -> str:
    within = " | ".join(f"{summary.percent_within[k]:.1f}" for k in ("5cm/5deg", "2cm/2deg", "1cm/1deg"))
    median = f"{summary.median_translation_m * 100:.1f} / {summary.median_rotation_deg:.2f}"
    return f"| {label} | {summary.count} | {within} | {median} |"


HEADER = "| | images | 5cm/5deg % | 2cm/2deg % | 1cm/1deg % | median cm / deg |\n|---|---|---|---|---|---|"


def print_offsets(pseudo: dict[str, np.ndarray], truth: dict[str, np.ndarray]) -> None:
    """How the SfM poses depart from the dataset's: the constant part of the rotation in the
    camera frame (a depth-to-RGB calibration error would be one), and the median per block of
    100 frames along the path."""
    names = sorted(pseudo, key=_frame_number)
    offsets = np.stack([truth[n][:3, :3].T @ pseudo[n][:3, :3] for n in names])
    u, _, vt = np.linalg.svd(offsets.mean(0))
    constant = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    angles = rotation_angle_deg(offsets)
    residual = rotation_angle_deg(np.einsum("ji,njk->nik", constant, offsets))
    print(
        f"\ncamera-frame rotation from the dataset's poses to the SfM poses: constant part "
        f"{rotation_angle_deg(constant):.2f} deg; median angle {np.median(angles):.2f} deg, "
        f"{np.median(residual):.2f} deg without the constant part"
    )
    distances = np.array([np.linalg.norm(pseudo[n][:3, 3] - truth[n][:3, 3]) for n in names])
    blocks = np.array([_frame_number(n) // 100 for n in names])
    print("| frames | median cm | median deg |\n|---|---|---|")
    for block in np.unique(blocks):
        chosen = blocks == block
        span = f"{block * 100}-{block * 100 + 99}"
        print(f"| {span} | {np.median(distances[chosen]) * 100:.1f} | {np.median(angles[chosen]):.2f} |")


def write_split(frames: dict[str, Frame], pseudo: dict[str, np.ndarray], out: Path) -> None:
    """OUT/mapping and OUT/query: the b100 split's files, linked, with the SfM poses."""
    for part in SPLITS:
        folder = out / part
        if folder.exists():
            shutil.rmtree(folder)
        for sub in ("rgb", "depth", "calibration", "poses"):
            (folder / sub).mkdir(parents=True)
    for name, frame in frames.items():
        if name not in pseudo:
            continue
        part, image = name.split("/")
        stem = Path(image).stem
        (out / part / "rgb" / image).symlink_to(frame.image_path.resolve())
        if frame.depth is not None:
            (out / part / "depth" / f"{stem}.png").symlink_to(frame.depth.path.resolve())
        write_frame_geometry(out / part, stem, pseudo[name], frame.intrinsics)


def write_pose_list(pseudo: dict[str, np.ndarray], path: Path, command: str) -> Path:
    """The SfM poses as a pose list (`NAME qw qx qy qz tx ty tz`, world-to-camera) naming
    the frames as the RedKitchen folder does, so that `--pose-list` applies them there."""
    lines = [f"# SfM pseudo ground truth of RedKitchen b100's 1000 frames, made by: {command}\n"]
    for name in sorted(pseudo, key=_frame_number):
        lines.append(f"frame-{_frame_number(name):06d}.color.jpg {world_to_cam_fields(pseudo[name])}\n")
    return write_text_atomically(path, "".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--split", type=Path, default=Path("runs/redkitchen-b100"), help="the b100 split's folder")
    parser.add_argument("--out", type=Path, default=Path("runs/redkitchen-b100-sfm"))
    parser.add_argument("--neighbours", type=int, default=5, help="pairs with this many nearest images in space")
    parser.add_argument("--poses", type=Path, nargs="*", default=[], help="query pose files to score against both")
    parser.add_argument(
        "--reference", type=Path, help="a pose list of the official SfM pseudo ground truth, e.g. redkitchen_train.txt"
    )
    parser.add_argument("--sequence", default="seq-01", help="the reference's sequence that b100's frames come from")
    args = parser.parse_args()
    try:
        frames = _frames(args.split)
    except DatasetError as error:
        parser.error(f"--split: {error} (benchmarks/redkitchen.py writes the b100 split on its first run)")
    reference = {}
    if args.reference is not None:
        try:
            reference = read_reference(args.reference, args.sequence, frames)
        except DatasetError as error:
            parser.error(f"--reference: {error}")
        if len(reference) < 3:
            found = f"{len(reference)} of b100's frames ({args.sequence})"
            parser.error(f"--reference: {args.reference} holds {found}; at least 3 are needed")
    truth = {name: frame.cam_to_world for name, frame in frames.items()}
    posed = run_colmap(frames, truth, args.out / "colmap", args.neighbours)
    pseudo = align_to_truth(posed, truth)
    write_split(frames, pseudo, args.out)
    write_pose_list(pseudo, args.out / POSE_LIST, "python " + " ".join(sys.argv))
    print("\nSfM pseudo ground truth against the dataset's poses\n" + HEADER)
    for part in SPLITS:
        subset = {n: t for n, t in truth.items() if n.startswith(part)}
        print(_row(f"{part} images", _summary(pseudo, subset)))
    print_offsets(pseudo, truth)
    if args.poses:
        print("\nQuery pose files against each ground truth\n" + HEADER)
    for path in args.poses:
        estimates = {f"query/{name}": pose for name, (pose, _) in read_pose_file(path).items()}
        queries = {n: t for n, t in truth.items() if n.startswith("query")}
        print(_row(f"{path.name} vs dataset", _summary(estimates, queries)))
        print(_row(f"{path.name} vs SfM", _summary(estimates, {n: pseudo[n] for n in queries if n in pseudo})))
    if reference:
        score_against_reference(reference, pseudo, truth, args.poses)


if __name__ == "__main__":
    main()
