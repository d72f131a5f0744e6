"""What the seed's depth buys: each seed candidate of `reconstruct` mapped alone with the
plane (every pixel at the Laplace location, 1.73 m) and with the depth network's depth,
then every image registered against it, as ACE0 scores a seed.

RedKitchen every EVERY-th frame, poses ignored, focal as `reconstruct` starts without one
(0.7 x the diagonal, 560 px) unless --known-focal; cpu preset's seed budget. Prints, per
candidate and seeding, the images with more than 500 and 1000 inliers and the mean count.

    python benchmarks/seed_depth.py [--every 50] [--candidates 1] [--known-focal] [--network FILE]
"""

from __future__ import annotations

import argparse
import platform
import time
from dataclasses import replace
from datetime import date
from pathlib import Path

import numpy as np
import torch

from scrpriors.data import load_scene
from scrpriors.localize.ransac import RansacConfig
from scrpriors.mapping.config import MappingConfig
from scrpriors.monodepth.network import load_depth_network
from scrpriors.nets.encoder import SHIPPED, for_inference, load_encoder
from scrpriors.runtime import cpu_compute_dtype
from scrpriors.sfm.config import config_from_preset
from scrpriors.sfm.features import build_feature_cache
from scrpriors.sfm.inputs import prepare_input
from scrpriors.sfm.registration import register_images
from scrpriors.sfm.seeding import candidate_images, map_seed

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--candidates", type=int, default=1, help="seed candidates, as reconstruct draws them")
    parser.add_argument("--known-focal", action="store_true", help="the calibrated 525 px instead of 560")
    parser.add_argument("--network", default=SHIPPED, help="depth network: 'scrpriors' or a depth.pt")
    args = parser.parse_args()
    device = torch.device("cpu")
    scene = load_scene(DATA, frames=f"every:{args.every}")
    inputs = prepare_input(scene if args.known_focal else replace(scene, calibrated=False))
    encoder = for_inference(load_encoder(SHIPPED)[0], device)
    network = load_depth_network(args.network, device)
    config = config_from_preset("cpu")
    cache = build_feature_cache(inputs, encoder, MappingConfig(), config.augmented_passes, config.samples_per_image,
                                device, config.seed, network)
    ransac = RansacConfig(max_iterations=config.registration_iterations, seed=config.seed)
    print(f"RedKitchen every {args.every}th frame ({len(inputs)} images), focal {inputs.frames[0].intrinsics.fx:.0f} "
          f"px, cpu preset seed ({config.seed_iterations} iterations); {platform.machine()}, "
          f"{torch.get_num_threads()} threads, {str(cpu_compute_dtype()).removeprefix('torch.')}, {date.today()}")
    print("| candidate | seed depth | > 500 inliers | > 1000 inliers | mean inliers | minutes |")
    print("|---|---|---|---|---|---|")
    for number, image in enumerate(candidate_images(len(inputs), args.candidates, config.seed)):
        for seeding in ("laplace", "network"):
            start = time.perf_counter()
            settings = replace(config, seed_without_depth=seeding)
            head = map_seed(image, inputs, cache, settings, device, config.seed * 1000 + number)
            registration = register_images(encoder, head, list(inputs.frames), 1.0, ransac, device)
            inliers = registration.inliers_n
            label = "plane 1.73 m" if seeding == "laplace" else "depth network"
            minutes = (time.perf_counter() - start) / 60
            print(f"| {inputs.frames[image].name} | {label} | {int((inliers > 500).sum())} | "
                  f"{int((inliers > 1000).sum())} | {np.mean(inliers):.0f} | {minutes:.1f} |", flush=True)


if __name__ == "__main__":
    main()
