"""Everything `reconstruct` writes into OUT/, staged and renamed into place at once."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from scrpriors.atomic import atomic_folder, write_text_atomically
from scrpriors.export.colmap import ColmapImage, write_colmap_text
from scrpriors.export.nerfstudio import NerfstudioFrame, write_transforms
from scrpriors.export.ply import write_ply
from scrpriors.geometry import invert_pose
from scrpriors.mapfile import save_map
from scrpriors.nets.encoder import EncoderIdentity
from scrpriors.nets.head import Head
from scrpriors.sfm.config import ReconstructConfig
from scrpriors.sfm.figures import rounds_plot, top_view
from scrpriors.sfm.inputs import ReconstructionInput
from scrpriors.sfm.poses_file import (
    PAPER_MIN_CONFIDENCE,
    RECORD_FILE,
    PoseEntry,
    is_registered,
    write_poses_file,
)
from scrpriors.sfm.registration import Registration, with_focal_factor
from scrpriors.sfm.rounds import RoundRecord

POSES_FILE = "poses_final.txt"
MAP_FILE = "map.pt"
PLY_FILE = "point_cloud.ply"
POINTS_PER_IMAGE = 1000
"""Most points of one image in the exported point cloud and COLMAP model."""
REGISTERED_RULE = (f"more than {PAPER_MIN_CONFIDENCE} inliers (10 px) against the final map, the paper's criterion, "
                   "or a pose held from COLMAP's start (--init colmap)")


def _subsample(count: int, rng: np.random.Generator) -> np.ndarray:
    return np.sort(rng.permutation(count)[:POINTS_PER_IMAGE])


def _summary(
    inputs: ReconstructionInput,
    registered_n: np.ndarray,
    inliers_n: np.ndarray,
    held_n: np.ndarray,
    released: list[str],
    focal: float,
    history: list[RoundRecord],
    points: int,
    selection_confidence: int,
) -> str:
    count = len(inputs)
    lines = [
        "# Reconstruction",
        "",
        f"{int(registered_n.sum())} of {count} images registered ({100 * registered_n.mean():.1f} %), "
        f"focal length {focal:.1f} px, {points} points, {sum(r.seconds for r in history) / 60:.1f} min.",
        "",
        f"Registered: {REGISTERED_RULE}. Only registered images are in {PLY_FILE}, transforms.json and "
        f"colmap/, and `evaluate-poses` counts the same ones; {POSES_FILE} lists every image with its count.",
        "",
    ]
    if held_n.any():
        covered = int((held_n & is_registered(inliers_n)).sum())
        lines += [f"{int(held_n.sum())} poses held from COLMAP's start, registered by COLMAP ({covered} of them with "
                  f"more than {PAPER_MIN_CONFIDENCE} inliers against the final map); the others were registered by "
                  f"RANSAC against the map. {RECORD_FILE} names them (`held_from_colmap`).", ""]
    if released:
        lines += [f"Released from COLMAP's poses ({len(released)}): RANSAC on the final map found more inliers at a "
                  f"pose far from COLMAP's (--release-held), so these keep RANSAC's pose and count by their inliers: "
                  f"{', '.join(released)} (`released_from_colmap` in {RECORD_FILE}).", ""]
    if registered_n.sum() <= 1:
        what = "No image registered" if registered_n.sum() == 0 else "Only one image registered"
        lines += [f"**{what}**: the poses file lists every image with its best pose and inlier count.", ""]
    # The rounds count their own selection, which can differ from the registered images above.
    selected = f"above {selection_confidence} inliers"
    lines += [f"Each mapping round trains on the images {selected} (--registration-confidence), a selection "
              "for training, not the registration criterion.", "",
              f"| round | images mapped | {selected} after | focal px | iterations | seconds |",
              "|---|---|---|---|---|---|"]
    for r in history:
        name = "seed" if r.round == 0 else ("final refit" if r is history[-1] else str(r.round))
        lines.append(f"| {name} | {r.mapped} | {r.registered} | {r.focal:.1f} | {r.iterations} | {r.seconds:.0f} |")
    lines += ["", "![cameras and point cloud](top_view.png)", "", "![rounds](rounds.png)", ""]
    return "\n".join(lines)


def write_outputs(
    out: Path,
    inputs: ReconstructionInput,
    registration: Registration,
    focal_factor: float,
    head: Head,
    encoder: EncoderIdentity,
    config: ReconstructConfig,
    history: list[RoundRecord],
    held_n: np.ndarray,
) -> None:
    """`held_n` (N,) bool: the images whose pose was held from COLMAP's start, not registered by RANSAC;
    the ones `registration` released are not among them."""
    released = [inputs.frames[r.position].name for r in registration.released]
    # Exported and counted: the paper's registered images, not the rounds' training selection.
    registered_n = is_registered(registration.inliers_n, held=held_n)
    rng = np.random.default_rng(config.seed)
    entries, colmap_images, nerf_frames, clouds, colours = [], [], [], [], []
    for index, frame in enumerate(inputs.frames):
        cam_to_world = invert_pose(registration.world_to_cam_n44[index])
        intrinsics = with_focal_factor(frame.intrinsics, focal_factor)
        # Every image keeps its pose and real inlier count, so that another threshold can be applied later.
        entries.append(PoseEntry(frame.name, cam_to_world, intrinsics.fx, int(registration.inliers_n[index])))
        if not registered_n[index]:
            continue
        points = registration.points[index]
        keep = _subsample(len(points.coords_k3), rng)
        colmap_images.append(ColmapImage(frame.name, cam_to_world, intrinsics, points.pixels_k2[keep],
                                         points.coords_k3[keep], points.colours_k3[keep]))
        nerf_frames.append(NerfstudioFrame(index, frame.image_path, cam_to_world, intrinsics))
        clouds.append(points.coords_k3[keep])
        colours.append(points.colours_k3[keep])
    cloud_n3 = np.concatenate(clouds) if clouds else np.zeros((0, 3), np.float32)
    colour_n3 = np.concatenate(colours) if colours else np.zeros((0, 3), np.uint8)
    with atomic_folder(out, "the reconstruction") as staging:
        write_poses_file(staging / POSES_FILE, entries)
        save_map(staging / MAP_FILE, [head.cpu()], encoder, asdict(config))
        write_ply(staging / PLY_FILE, cloud_n3.astype(np.float32), colour_n3)
        if nerf_frames:
            write_transforms(staging / "transforms.json", nerf_frames, PLY_FILE)
        write_colmap_text(staging / "colmap", colmap_images)
        centres = np.stack([invert_pose(registration.world_to_cam_n44[i])[:3, 3]
                            for i in np.flatnonzero(registered_n)]) if registered_n.any() else np.zeros((0, 3))
        if len(centres):
            top_view(staging / "top_view.png", centres, cloud_n3, colour_n3)
        rounds_plot(staging / "rounds.png", list(range(len(history))),
                    [100 * r.registered / len(inputs) for r in history], [r.focal for r in history])
        focal = inputs.frames[0].intrinsics.fx * focal_factor
        write_text_atomically(staging / "summary.md",
                              _summary(inputs, registered_n, registration.inliers_n, held_n, released, focal, history,
                                       len(cloud_n3), config.registration_confidence))
        write_text_atomically(staging / RECORD_FILE, json.dumps(
            {"images": len(inputs), "registered": int(registered_n.sum()),
             "registered_min_inliers": PAPER_MIN_CONFIDENCE,
             "round_selection_min_inliers": config.registration_confidence,
             "focal_px": focal,
             "held_from_colmap": [inputs.frames[i].name for i in np.flatnonzero(held_n)],
             "released_from_colmap": released,
             "released_held_poses": [
                 {"name": name, "held_cam_to_world": invert_pose(r.held_world_to_cam_44).tolist(),
                  "held_inliers": r.held_inliers, "ransac_inliers": r.ransac_inliers,
                  "apart_deg": r.apart_deg, "apart_m": r.apart_m}
                 for name, r in zip(released, registration.released, strict=True)],
             "rounds": [asdict(r) for r in history]}, indent=2) + "\n")
