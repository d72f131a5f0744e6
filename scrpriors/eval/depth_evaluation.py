"""`evaluate-depth`: the depth of a map's scene coordinates in each frame's camera,
compared with measured depth, and optionally written as 16-bit PNGs; beside it, the depth
network's depth at the same pixels."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from scrpriors.atomic import atomic_folder
from scrpriors.data.scene import DatasetError, Scene
from scrpriors.eval.depth_metrics import MAX_DEPTH_M, MIN_DEPTH_M, depth_metrics
from scrpriors.eval.scene_coordinates import camera_depth, measured_depth
from scrpriors.localize.localizer import ScenePredictor
from scrpriors.monodepth.network import DepthNetwork
from scrpriors.nets.features_contract import OUTPUT_STRIDE
from scrpriors.output_paths import check_new_folder
from scrpriors.progress import track


def _write_depth_png(path: Path, depth_hw: np.ndarray) -> None:
    depth_mm = np.round(np.clip(depth_hw, MIN_DEPTH_M, MAX_DEPTH_M) * 1000).astype(np.uint16)
    if not cv2.imwrite(str(path), depth_mm):
        raise OSError(f"{path}: could not write depth image")


def _png_name(frame_name: str) -> str:
    """'seq-01/frame-000000.color.png' -> 'seq-01_frame-000000.color'."""
    return str(Path(frame_name.replace("/", "_")).with_suffix(""))


@dataclass(frozen=True)
class DepthReport:
    map: dict[str, float]
    """Metrics of the map's predictions, pooled over all frames."""
    network: dict[str, float] | None
    """Metrics of the depth network's depth at the same pixels; None without a network."""


def evaluate_depth(
    map_path: Path,
    scene: Scene,
    depth_out: Path | None = None,
    device: str = "auto",
    depth_network: DepthNetwork | None = None,
) -> DepthReport:
    """Metrics over all frames' predictions (pooled); PNGs named after the frames in
    `depth_out`, one value per prediction: PNG pixel (i, j) is image pixel (8j + 4, 8i + 4)."""
    if not scene.has_depth:
        raise DatasetError(f"{scene.root}: evaluate-depth needs frames with measured depth")
    if any(frame.cam_to_world is None for frame in scene.frames):
        raise DatasetError(f"{scene.root}: evaluate-depth needs the frames' poses")
    if depth_out:
        check_new_folder(depth_out, "the depth maps")
    predictor = ScenePredictor(map_path, device=device)
    predicted, measured, network = [], [], []
    with atomic_folder(depth_out, "the depth maps") if depth_out else contextlib.nullcontext() as folder:
        for frame in track(scene.frames, desc="depth", unit="img"):
            pixels_n2, coords_n3, intrinsics = predictor.predict(frame)
            depth_n = camera_depth(coords_n3, frame.cam_to_world)
            predicted.append(depth_n)
            truth_n, original_n2 = measured_depth(frame, pixels_n2, intrinsics)
            measured.append(truth_n)
            if depth_network is not None:
                network.append(_network_depth_at(depth_network, frame, original_n2))
            if folder is not None:
                rows, cols = intrinsics.height // OUTPUT_STRIDE, intrinsics.width // OUTPUT_STRIDE
                _write_depth_png(folder / f"{_png_name(frame.name)}.png", depth_n.reshape(rows, cols))
    truth = np.concatenate(measured)
    return DepthReport(
        depth_metrics(np.concatenate(predicted), truth),
        depth_metrics(np.concatenate(network), truth) if network else None,
    )


def _network_depth_at(depth_network: DepthNetwork, frame, pixels_n2: np.ndarray) -> np.ndarray:
    """(N,) the network's depth at original-image pixels (nearest pixel)."""
    depth_hw = depth_network.predict(frame.load_rgb(), frame.intrinsics).depth_hw
    rows = np.clip(np.round(pixels_n2[:, 1]).astype(int), 0, depth_hw.shape[0] - 1)
    cols = np.clip(np.round(pixels_n2[:, 0]).astype(int), 0, depth_hw.shape[1] - 1)
    return depth_hw[rows, cols]
