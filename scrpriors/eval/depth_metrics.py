"""Depth error metrics of the paper's supplement (Eigen et al.): Abs Rel, Sq Rel, RMSE,
RMSE log and the share of depths within 1.25, 1.25^2, 1.25^3 of the truth."""

from __future__ import annotations

import numpy as np

MIN_DEPTH_M = 0.001
MAX_DEPTH_M = 65.535
"""Predicted depths are clamped to what a 16-bit millimetre PNG holds (1..65535 mm), so that
no prediction, not even one behind the camera, is left out."""
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3")


def depth_metrics(predicted_m: np.ndarray, measured_m: np.ndarray) -> dict[str, float]:
    """Metrics over pixels with measured depth > 0."""
    valid = measured_m > 0
    if not valid.any():
        raise ValueError("no pixel has measured depth: depth metrics need RGB-D frames")
    gt = measured_m[valid].astype(np.float64)
    pred = np.clip(predicted_m[valid].astype(np.float64), MIN_DEPTH_M, MAX_DEPTH_M)
    ratio = np.maximum(pred / gt, gt / pred)
    return {
        "abs_rel": float(np.mean(np.abs(pred - gt) / gt)),
        "sq_rel": float(np.mean((pred - gt) ** 2 / gt)),
        "rmse": float(np.sqrt(np.mean((pred - gt) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(pred) - np.log(gt)) ** 2))),
        "delta1": float(np.mean(ratio < 1.25)),
        "delta2": float(np.mean(ratio < 1.25**2)),
        "delta3": float(np.mean(ratio < 1.25**3)),
    }
