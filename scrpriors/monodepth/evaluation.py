"""The depth network against measured depth: Eigen's metrics, metric and after median
scaling, beside a constant-depth plane (what seeding without a depth network assumes)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scrpriors.data.scene import DatasetError, Frame
from scrpriors.eval.depth_metrics import depth_metrics
from scrpriors.monodepth.network import DepthNetwork
from scrpriors.progress import track


@dataclass(frozen=True)
class DepthComparison:
    """Metrics of each predictor over the frames' pixels with measured depth."""

    metric: dict[str, dict[str, float]]
    """Predictor name -> metrics of its depth as predicted."""
    median_scaled: dict[str, dict[str, float]]
    """Predictor name -> metrics after scaling each image's depth to the measured median."""
    frames: int
    pixels: int


def _median_scaled(predicted_n: np.ndarray, measured_n: np.ndarray) -> np.ndarray:
    return predicted_n * (np.median(measured_n) / max(float(np.median(predicted_n)), 1e-6))


def compare_with_plane(network: DepthNetwork, frames: list[Frame], plane_m: float,
                       pixel_step: int = 4) -> DepthComparison:
    """The network and a plane at `plane_m` on every `pixel_step`-th pixel (in both
    directions) of each frame that has measured depth."""
    if not frames or any(frame.depth is None for frame in frames):
        raise DatasetError("comparing depth needs frames with measured depth")
    predicted: dict[str, list[np.ndarray]] = {"network": [], "plane": []}
    scaled: dict[str, list[np.ndarray]] = {"network": [], "plane": []}
    measured = []
    for frame in track(frames, desc="depth", unit="img"):
        truth = frame.load_depth_m()[::pixel_step, ::pixel_step]
        valid = truth > 0
        if not valid.any():
            continue
        depth = network.predict(frame.load_rgb(), frame.intrinsics).depth_hw[::pixel_step, ::pixel_step][valid]
        plane = np.full_like(depth, plane_m)
        truth = truth[valid]
        measured.append(truth)
        for name, values in (("network", depth), ("plane", plane)):
            predicted[name].append(values)
            scaled[name].append(_median_scaled(values, truth))
    truth_n = np.concatenate(measured)
    return DepthComparison(
        {name: depth_metrics(np.concatenate(v), truth_n) for name, v in predicted.items()},
        {name: depth_metrics(np.concatenate(v), truth_n) for name, v in scaled.items()},
        len(measured),
        int(truth_n.size),
    )
