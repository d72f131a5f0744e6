"""`evaluate-poses`: a reconstruction's poses against ground truth, as the paper scores ACE0.

Registered images are those with more than `min_confidence` inliers, by default the
paper's 1000, and those whose pose `reconstruct --init colmap` held from COLMAP's start
(sfm.poses_file: the rule the exports of `reconstruct` use).
Their camera centres are aligned to ground truth by a robust similarity (eval.alignment);
then ATE is the RMSE of the aligned centres, RPE the RMSE of the relative motion between
consecutive registered images (translation in metres, rotation in degrees), and the
accuracy thresholds count every image, an unregistered one as a failure.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from scrpriors.atomic import write_text_atomically
from scrpriors.data.scene import Scene
from scrpriors.eval.alignment import Similarity, robust_similarity
from scrpriors.eval.metrics import threshold_label
from scrpriors.geometry import invert_pose, pose_errors, rotation_angle_deg
from scrpriors.sfm.poses_file import PAPER_MIN_CONFIDENCE, PoseEntry

THRESHOLDS = ((0.05, 5.0), (0.10, 10.0))


@dataclass(frozen=True)
class PoseEvaluation:
    images: int
    registered: int
    registration_percent: float
    alignment_inliers: int
    """Registered cameras within the alignment threshold of ground truth."""
    scale: float
    """Of the similarity that maps the estimate onto ground truth."""
    ate_rmse_m: float
    rpe_translation_rmse_m: float
    rpe_rotation_rmse_deg: float
    median_translation_m: float
    median_rotation_deg: float
    percent_within: dict[str, float]
    focal_error_percent: float
    """|f - f_gt| / f_gt of the median estimated focal; nan without one."""

    def table(self) -> str:
        columns = {
            "registered": f"{self.registered}/{self.images} ({self.registration_percent:.1f} %)",
            "ATE cm": f"{100 * self.ate_rmse_m:.1f}",
            "RPE cm / deg": f"{100 * self.rpe_translation_rmse_m:.1f} / {self.rpe_rotation_rmse_deg:.2f}",
            "median cm / deg": f"{100 * self.median_translation_m:.1f} / {self.median_rotation_deg:.2f}",
            **{k: f"{v:.1f}" for k, v in self.percent_within.items()},
            "focal error %": f"{self.focal_error_percent:.1f}",
        }
        return (
            "| " + " | ".join(columns) + " |\n" + "|---" * len(columns) + "|\n| " + " | ".join(columns.values()) + " |"
        )


def relative_pose_errors(
    estimated_cam_to_world: list[np.ndarray], true_cam_to_world: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Translation (metres) and rotation (degrees) errors of the motion between consecutive poses."""
    translations, rotations = [], []
    for i in range(len(estimated_cam_to_world) - 1):
        motion_est = invert_pose(estimated_cam_to_world[i]) @ estimated_cam_to_world[i + 1]
        motion_true = invert_pose(true_cam_to_world[i]) @ true_cam_to_world[i + 1]
        error = invert_pose(motion_true) @ motion_est
        translations.append(np.linalg.norm(error[:3, 3]))
        rotations.append(rotation_angle_deg(error[:3, :3]))
    return np.array(translations), np.array(rotations)


def align_registered(
    estimated_cam_to_world: list[np.ndarray], true_cam_to_world: list[np.ndarray], inlier_threshold_m: float
) -> tuple[Similarity, np.ndarray]:
    """The robust similarity from the estimated to the true frame, and its inlier cameras."""
    if len(estimated_cam_to_world) < 3:
        raise ValueError(
            f"{len(estimated_cam_to_world)} registered image(s): at least 3 are needed to align to ground truth"
        )
    estimated = np.stack(estimated_cam_to_world)
    true = np.stack(true_cam_to_world)
    return robust_similarity(
        estimated[:, :3, 3],
        true[:, :3, 3],
        inlier_threshold_m,
        source_axes=estimated[:, :3, :3],
        target_axes=true[:, :3, :3],
    )


def _rmse(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values**2))) if len(values) else float("nan")


def evaluate_poses(
    entries: list[PoseEntry],
    truth: Scene,
    min_confidence: int = PAPER_MIN_CONFIDENCE,
    inlier_threshold_m: float = 0.1,
) -> PoseEvaluation:
    if not truth.has_poses:
        missing = next(f.name for f in truth.frames if f.cam_to_world is None)
        raise ValueError(f"{truth.root}: ground truth needs a pose for every frame; {missing} has none")
    frames = {frame.name: frame for frame in truth.frames}
    unknown = [e.name for e in entries if e.name not in frames]
    if unknown:
        raise ValueError(
            f"{len(unknown)} image(s) of the pose file are not in {truth.root}, e.g. {unknown[0]}; "
            "give the ground-truth scene the reconstruction was made from"
        )
    registered = [e for e in entries if e.registered(min_confidence)]
    true_poses = [frames[e.name].cam_to_world for e in registered]
    similarity, inliers = align_registered([e.cam_to_world for e in registered], true_poses, inlier_threshold_m)
    aligned = [similarity.apply_pose(e.cam_to_world) for e in registered]
    errors = np.array([pose_errors(a, t) for a, t in zip(aligned, true_poses, strict=True)])
    rotation_deg, translation_m = errors[:, 0], errors[:, 1]
    rpe_t, rpe_r = relative_pose_errors(aligned, true_poses)
    within = {
        threshold_label(metres, degrees): 100.0
        * float(np.sum((translation_m < metres) & (rotation_deg < degrees)))
        / len(entries)
        for metres, degrees in THRESHOLDS
    }
    focal_error = float("nan")
    focals = np.array([e.focal for e in registered])
    if np.isfinite(focals).all() and truth.calibrated:
        true_focal = np.median([frames[e.name].intrinsics.fx for e in registered])
        focal_error = float(100 * abs(np.median(focals) - true_focal) / true_focal)
    return PoseEvaluation(
        images=len(entries),
        registered=len(registered),
        registration_percent=100.0 * len(registered) / len(entries),
        alignment_inliers=int(inliers.sum()),
        scale=similarity.scale,
        ate_rmse_m=_rmse(translation_m),
        rpe_translation_rmse_m=_rmse(rpe_t),
        rpe_rotation_rmse_deg=_rmse(rpe_r),
        median_translation_m=float(np.median(translation_m)),
        median_rotation_deg=float(np.median(rotation_deg)),
        percent_within=within,
        focal_error_percent=focal_error,
    )


def write_evaluation(path: Path, evaluation: PoseEvaluation) -> Path:
    return write_text_atomically(path, json.dumps(asdict(evaluation), indent=2) + "\n")
