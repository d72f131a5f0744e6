"""Relocalization time per stage for several maps, measured round robin.

    python benchmarks/reloc_time.py MAP [MAP ...] [--query runs/redkitchen-b100/query] [--frames all]

Each query is localized against every map in turn before the next query, so that a slow
spell of the machine falls on all maps alike (separate runs here differ by 15 % or more).
Prints, per map, % at 5cm/5deg, the mean ms per query end to end (as `localize` and
benchmarks/redkitchen.py report it) and the median ms of each stage: image loading and
encoder, the heads (with the global descriptor), and RANSAC over every head's coordinates
(and its mean: hard queries run RANSAC to its iteration cap).
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import date
from pathlib import Path

import numpy as np
import torch

from scrpriors.data import load_scene
from scrpriors.eval.metrics import summarise
from scrpriors.geometry import pose_errors
from scrpriors.localize.localizer import ScenePredictor, most_inliers
from scrpriors.localize.ransac import RansacConfig, estimate_pose

STAGES = ("encoder", "heads", "ransac")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("maps", type=Path, nargs="+")
    parser.add_argument("--query", type=Path, default=Path("runs/redkitchen-b100/query"))
    parser.add_argument("--frames", default="all", help="which queries, e.g. 'every:5'")
    args = parser.parse_args()
    scene = load_scene(args.query, frames=args.frames)
    predictors = [ScenePredictor(path) for path in args.maps]
    seconds = {path: {stage: [] for stage in STAGES} for path in args.maps}
    errors = {path: [] for path in args.maps}
    ransac = RansacConfig()
    for frame in scene.frames:
        for path, predictor in zip(args.maps, predictors, strict=True):
            start = time.perf_counter()
            features, pixels_n2, intrinsics = predictor.features(frame)
            encoded = time.perf_counter()
            coords = predictor.coordinates(features)
            predicted = time.perf_counter()
            estimate = most_inliers([estimate_pose(pixels_n2, coords_n3, intrinsics, ransac) for coords_n3 in coords])
            solved = time.perf_counter()
            marks = [start, encoded, predicted, solved]
            for index, stage in enumerate(STAGES):
                seconds[path][stage].append(marks[index + 1] - marks[index])
            errors[path].append(pose_errors(estimate.cam_to_world, frame.cam_to_world))
    print(
        f"\n{len(scene)} queries of {args.query}, {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} threads, {date.today()}\n"
    )
    print("| map | heads | 5cm/5deg % | ms per query (mean) | encoder ms | heads ms | RANSAC ms (mean) |")
    print("|---|---|---|---|---|---|---|")
    for path, predictor in zip(args.maps, predictors, strict=True):
        summary = summarise(*np.array(errors[path]).T)
        stages = seconds[path]
        total_ms = 1000 * np.mean(np.sum([stages[stage] for stage in STAGES], axis=0))
        medians = " | ".join(f"{1000 * np.median(stages[stage]):.0f}" for stage in STAGES)
        medians += f" ({1000 * np.mean(stages['ransac']):.0f})"
        print(
            f"| {path.name} | {len(predictor.scene_map.heads)} | {summary.percent_within['5cm/5deg']:.1f} | "
            f"{total_ms:.0f} | {medians} |"
        )


if __name__ == "__main__":
    main()
