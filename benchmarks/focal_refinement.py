"""Does reconstruction's focal refinement find the focal length when the poses are exact?

    python benchmarks/focal_refinement.py [--every 5] [--iterations 4000] [--lrs 1e-3 1e-2]

Every EVERY-th RedKitchen frame is mapped the way `reconstruct`'s final refit maps it (a
fresh head, the one-cycle schedule, the cpu preset's feature buffer), but at the ground-truth
poses, held fixed, with the focal length started at ACE0's 0.7 x image diagonal (560 px; the
calibrated one is 525 px) and refined at each learning rate. If the focal stays near 560 px
even here, the refinement cannot pull it against a head that adapts to the wrong focal; if it
reaches 525 px, what pins it in a reconstruction is poses registered at the wrong focal.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from scrpriors.data import load_scene
from scrpriors.geometry import invert_pose
from scrpriors.mapping.config import MappingConfig
from scrpriors.nets.encoder import load_encoder
from scrpriors.nets.head import Head
from scrpriors.sfm.config import config_from_preset
from scrpriors.sfm.features import build_feature_cache
from scrpriors.sfm.inputs import prepare_input
from scrpriors.sfm.schedule import OneCycle
from scrpriors.sfm.training import TrainingPlan, train_head

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--every", type=int, default=5, help="map every K-th frame (default: 5)")
    parser.add_argument("--iterations", type=int, default=4000, help="iterations per run (default: 4000)")
    parser.add_argument("--lrs", type=float, nargs="+", default=[1e-3, 1e-2], help="focal learning rates")
    args = parser.parse_args()
    scene = load_scene(DATA, frames=f"every:{args.every}")
    true_focal = scene.frames[0].intrinsics.fx
    inputs = prepare_input(replace(scene, calibrated=False))
    config = config_from_preset("cpu")
    device = torch.device("cpu")
    encoder, _ = load_encoder(config.encoder)
    cache = build_feature_cache(inputs, encoder, MappingConfig(), config.augmented_passes,
                                config.samples_per_image, device, config.seed)
    world_to_cam_n44 = np.stack([invert_pose(f.cam_to_world) for f in scene.frames])
    centre = np.mean([f.cam_to_world[:3, 3] for f in scene.frames], axis=0)
    start_focal = inputs.frames[0].intrinsics.fx
    print(f"{len(scene)} frames; focal starts at {start_focal:.1f} px, calibrated {true_focal:.1f} px\n")
    print("| focal lr | iterations | end focal px | error % | inlier ratio | seconds |")
    print("|---|---|---|---|---|---|")
    for lr in args.lrs:
        torch.manual_seed(0)
        head = Head(torch.from_numpy(centre).float())
        plan = TrainingPlan(
            images=list(range(len(scene))),
            world_to_cam_m44=world_to_cam_n44,
            intrinsics=[f.intrinsics for f in inputs.frames],
            schedule=OneCycle(config.final_max_lr, args.iterations),
            structure="ace",
            prior=None,
            depth_m=None,
            tau=None,
            refine_poses=False,
            refine_focal=True,
            pose_wait=0,
            batch_size=config.batch_size,
            refinement_lr=lr,
            seed=0,
            desc=f"focal lr {lr:g}",
        )
        start = time.perf_counter()
        outcome = train_head(head, cache, plan, device)
        focal = start_focal * outcome.focal_factor
        print(
            f"| {lr:g} | {outcome.iterations} | {focal:.1f} | {100 * abs(focal - true_focal) / true_focal:.1f} "
            f"| {outcome.inlier_ratio:.2f} | {time.perf_counter() - start:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
