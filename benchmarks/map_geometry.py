"""How close each map's scene coordinates are to the geometry measured by depth.

    python benchmarks/map_geometry.py SCENE MAP [MAP ...] [--frames every:10]

For the frames of SCENE (with depth): % of predicted coordinates within 10 cm and 50 cm of
the depth-measured point at the same pixel, the median distance, and the Abs Rel of the
predicted camera depth.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from scrpriors.data import load_scene
from scrpriors.eval.scene_coordinates import camera_depth, measured_coordinates
from scrpriors.localize.localizer import ScenePredictor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene", type=Path)
    parser.add_argument("maps", type=Path, nargs="+")
    parser.add_argument("--frames", default="every:10")
    args = parser.parse_args()
    scene = load_scene(args.scene, frames=args.frames)
    print(f"{len(scene)} frames of {args.scene}\n")
    print("| map | within 10 cm % | within 50 cm % | median error m | depth Abs Rel |")
    print("|---|---|---|---|---|")
    for map_path in args.maps:
        predictor = ScenePredictor(map_path, device="cpu")
        distances, abs_rel = [], []
        for frame in scene.frames:
            pixels, coords, intrinsics = predictor.predict(frame)
            measured, valid = measured_coordinates(frame, pixels, intrinsics)
            distances.append(np.linalg.norm(coords[valid] - measured[valid], axis=1))
            true_z = camera_depth(measured[valid], frame.cam_to_world)
            abs_rel.append(np.abs(camera_depth(coords[valid], frame.cam_to_world) - true_z) / true_z)
        d, a = np.concatenate(distances), np.concatenate(abs_rel)
        print(
            f"| {map_path.name} | {100 * np.mean(d < 0.1):.1f} | {100 * np.mean(d < 0.5):.1f} | "
            f"{np.median(d):.2f} | {np.mean(a):.3f} |"
        )


if __name__ == "__main__":
    main()
