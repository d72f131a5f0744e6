"""The figures a run reports in the sweep's table, taken from its stages' results."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scrpriors.data.scene import Scene
from scrpriors.eval.depth_evaluation import DepthReport
from scrpriors.eval.metrics import AccuracySummary
from scrpriors.eval.pose_evaluation import evaluate_poses
from scrpriors.sfm.poses_file import PAPER_MIN_CONFIDENCE, PoseEntry


@dataclass(frozen=True)
class Metric:
    key: str
    label: str
    """The column heading."""
    decimals: int


METRICS = (
    Metric("within_10cm5deg", "10cm/5deg %", 1),
    Metric("within_5cm5deg", "5cm/5deg %", 1),
    Metric("within_2cm2deg", "2cm/2deg %", 1),
    Metric("within_1cm1deg", "1cm/1deg %", 1),
    Metric("within_10cm10deg", "10cm/10deg %", 1),
    Metric("median_cm", "median cm", 1),
    Metric("median_deg", "median deg", 2),
    Metric("registered_percent", "registered %", 1),
    Metric("ate_cm", "ATE cm", 1),
    Metric("rpe_cm", "RPE cm", 1),
    Metric("focal_error_percent", "focal error %", 1),
    Metric("depth_abs_rel", "depth abs rel", 3),
    Metric("depth_delta1_percent", "depth delta1 %", 1),
)
"""Every figure of the table, in column order; a run reports those of its kind."""
ACCURACY = "within_5cm5deg"
"""The figure plotted: queries (relocalization) or images (reconstruction) within 5cm/5deg."""
ALIGNMENT_MIN_IMAGES = 3
"""Registered images the similarity to ground truth needs (eval.pose_evaluation)."""


def _key(label: str) -> str:
    """'5cm/5deg' -> 'within_5cm5deg'."""
    return "within_" + label.replace("/", "")


def relocalization_metrics(summary: AccuracySummary, depth: DepthReport | None) -> dict[str, float | None]:
    """Query accuracy of `localize`, and the mapping frames' depth error of `evaluate-depth` (None where not run)."""
    metrics: dict[str, float | None] = {_key(label): value for label, value in summary.percent_within.items()}
    metrics |= {"median_cm": 100 * summary.median_translation_m, "median_deg": summary.median_rotation_deg}
    metrics["depth_abs_rel"] = None if depth is None else depth.map["abs_rel"]
    metrics["depth_delta1_percent"] = None if depth is None else 100 * depth.map["delta1"]
    return {m.key: metrics[m.key] for m in METRICS if m.key in metrics}


def reconstruction_metrics(entries: list[PoseEntry], truth: Scene) -> dict[str, float | None]:
    """`evaluate-poses` of a reconstruction. With fewer registered images than the alignment
    needs, nothing can be scored against ground truth: every image counts as a failure."""
    registered = sum(e.registered() for e in entries)
    if registered < ALIGNMENT_MIN_IMAGES:
        return {
            "within_5cm5deg": 0.0,
            "within_10cm10deg": 0.0,
            "median_cm": None,
            "median_deg": None,
            "registered_percent": 100.0 * registered / len(entries),
            "ate_cm": None,
            "rpe_cm": None,
            "focal_error_percent": None,
        }
    evaluation = evaluate_poses(entries, truth, PAPER_MIN_CONFIDENCE)
    focal_error = evaluation.focal_error_percent
    return {
        "within_5cm5deg": evaluation.percent_within["5cm/5deg"],
        "within_10cm10deg": evaluation.percent_within["10cm/10deg"],
        "median_cm": 100 * evaluation.median_translation_m,
        "median_deg": evaluation.median_rotation_deg,
        "registered_percent": evaluation.registration_percent,
        "ate_cm": 100 * evaluation.ate_rmse_m,
        "rpe_cm": 100 * evaluation.rpe_translation_rmse_m,
        "focal_error_percent": None if np.isnan(focal_error) else focal_error,
    }
