"""Relocalization settings on one map: accuracy and time per stage, per solver setting.

    python benchmarks/relocalization.py MAP QUERY [--frames every:5] [--pose-list POSES]

Prints, for each setting, % at 5cm/5deg, 2cm/2deg and 1cm/1deg, median errors and the mean ms per
query of image loading, network (encoder + head) and pose solving. `--pose-list` scores against
other poses than the query folder's own (the SfM pseudo ground truth of `benchmarks/pseudo_gt.py`).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from scrpriors.data import load_scene
from scrpriors.eval.metrics import summarise
from scrpriors.geometry import pose_errors
from scrpriors.localize.localizer import ScenePredictor
from scrpriors.localize.ransac import RansacConfig, estimate_pose

SETTINGS = {
    "poselib 10000 its": replace(RansacConfig(), max_iterations=10_000),
    "poselib 4000 its (default)": RansacConfig(),
    "poselib 3000 its": replace(RansacConfig(), max_iterations=3000),
    "poselib 1000 its": replace(RansacConfig(), max_iterations=1000),
    "poselib 4000 its, 2000 scored": replace(RansacConfig(), scored_points=2000),
    "poselib 4000 its, 1000 scored": replace(RansacConfig(), scored_points=1000),
    "poselib 4000 its, 500 scored": replace(RansacConfig(), scored_points=500),
    "dsac 64 hyps": replace(RansacConfig(), solver="dsac"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("map", type=Path)
    parser.add_argument("query", type=Path)
    parser.add_argument("--frames", default="all")
    parser.add_argument("--pose-list", type=Path, help="ground-truth poses to score against (a pose list)")
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    args = parser.parse_args()
    scene = load_scene(args.query, frames=args.frames, pose_list=args.pose_list)
    predictor = ScenePredictor(args.map, device="cpu")
    predictions, load_ms, net_ms = [], [], []
    for frame in scene.frames:
        start = time.perf_counter()
        frame.load_rgb()
        load_ms.append(1000 * (time.perf_counter() - start))
        start = time.perf_counter()
        predictions.append(predictor.predict(frame))
        net_ms.append(1000 * (time.perf_counter() - start) - load_ms[-1])
    print(
        f"{len(scene)} queries; image loading {np.mean(load_ms):.1f} ms, network {np.mean(net_ms):.1f} ms per query\n"
    )
    print(
        "| setting | 5cm/5deg % | 2cm/2deg % | 1cm/1deg % | median cm / deg | solver ms mean | median | end-to-end ms |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in args.settings:
        errors, solver_ms = [], []
        for frame, (pixels, coords, intrinsics) in zip(scene.frames, predictions, strict=True):
            start = time.perf_counter()
            estimate = estimate_pose(pixels, coords, intrinsics, SETTINGS[name])
            solver_ms.append(1000 * (time.perf_counter() - start))
            errors.append(pose_errors(estimate.cam_to_world, frame.cam_to_world))
        r, t = np.array(errors).T
        s = summarise(r, t)
        total = np.mean(net_ms) + np.mean(solver_ms)
        print(
            f"| {name} | {s.percent_within['5cm/5deg']:.1f} | {s.percent_within['2cm/2deg']:.1f} | "
            f"{s.percent_within['1cm/1deg']:.1f} | "
            f"{s.median_translation_m * 100:.2f} / {s.median_rotation_deg:.2f} | "
            f"{np.mean(solver_ms):.0f} | {np.median(solver_ms):.0f} | {total:.0f} |"
        )


if __name__ == "__main__":
    main()
