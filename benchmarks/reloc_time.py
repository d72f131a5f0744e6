"""Relocalization time per stage for several maps, measured round robin.

    python benchmarks/reloc_time.py MAP [MAP ...] [--query runs/redkitchen-b100/query] [--frames all]
        [--gate H [H ...]]

Each query is localized against every map in turn before the next query, so that a slow
spell of the machine falls on all maps alike (separate runs here differ by 15 % or more).
An ensemble map is localized once per --gate value (`localize --gate-heads`; 0: every head
runs), as if it were that many maps. Prints, per map (and gate), % at 5cm/5deg, the mean ms
per query end to end (as `localize` and benchmarks/redkitchen.py report it), the heads run
per query, and the median ms of each stage: image loading and encoder, the gate and the
heads (with the global descriptor), and RANSAC over the coordinates of every head that ran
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
from redkitchen import add_gate_options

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
    add_gate_options(parser)
    args = parser.parse_args()
    scene = load_scene(args.query, frames=args.frames)
    predictors = {path: ScenePredictor(path) for path in args.maps}
    # (map, gate_heads) pairs: a one-head map runs its head whatever the gate.
    runs = [
        (path, gate_heads)
        for path, predictor in predictors.items()
        for gate_heads in (args.gate if len(predictor.scene_map.heads) > 1 else [0])
    ]
    seconds = {run: {stage: [] for stage in STAGES} for run in runs}
    errors = {run: [] for run in runs}
    heads_run = {run: [] for run in runs}
    ransac = RansacConfig()
    for frame in scene.frames:
        for path, gate_heads in runs:
            predictor = predictors[path]
            start = time.perf_counter()
            features, pixels_n2, intrinsics = predictor.features(frame)
            encoded = time.perf_counter()
            heads = predictor.chosen_heads(features, gate_heads)
            coords = predictor.coordinates(features, heads=heads)
            predicted = time.perf_counter()
            estimate = most_inliers([estimate_pose(pixels_n2, coords_n3, intrinsics, ransac) for coords_n3 in coords])
            solved = time.perf_counter()
            marks = [start, encoded, predicted, solved]
            for index, stage in enumerate(STAGES):
                seconds[path, gate_heads][stage].append(marks[index + 1] - marks[index])
            errors[path, gate_heads].append(pose_errors(estimate.cam_to_world, frame.cam_to_world))
            heads_run[path, gate_heads].append(len(heads))
    print(
        f"\n{len(scene)} queries of {args.query}, {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} threads, {date.today()}\n"
    )
    print(
        "| map | heads | gate | heads run per query | 5cm/5deg % | ms per query (mean) | encoder ms | heads ms "
        "| RANSAC ms (mean) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for path, gate_heads in runs:
        count = len(predictors[path].scene_map.heads)
        summary = summarise(*np.array(errors[path, gate_heads]).T)
        stages = seconds[path, gate_heads]
        total_ms = 1000 * np.mean(np.sum([stages[stage] for stage in STAGES], axis=0))
        medians = " | ".join(f"{1000 * np.median(stages[stage]):.0f}" for stage in STAGES)
        medians += f" ({1000 * np.mean(stages['ransac']):.0f})"
        gate = "-" if count == 1 else "every head" if gate_heads == 0 else f"nearest {gate_heads} clusters"
        print(
            f"| {path.name} | {count} | {gate} | {np.mean(heads_run[path, gate_heads]):.2f} | "
            f"{summary.percent_within['5cm/5deg']:.1f} | {total_ms:.0f} | {medians} |"
        )


if __name__ == "__main__":
    main()
