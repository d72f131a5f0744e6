"""Two stages of `reconstruct`, each timed old way and new way, round robin.

    python benchmarks/reconstruct_stages.py [--scene ../shared/data/7scenes-redkitchen]
        [--frames every:5] [--images 50] [--rounds 2] [--preset cpu] [--seed-iterations N]

A seed candidate's mapping (one image alone, the preset's seed iterations) at the full batch
(5,120 rows drawn from the image's augmented_passes x 1,024) and at the image's own rows
(`reconstruct` since commit b7cf4a3); and one registration of IMAGES images against that
seed's head, its encoder run on every image (as before) and its features kept from an
earlier registration (`EncodedImages`). Each pair runs ROUNDS times, alternating, so that a
slow spell of the machine falls on both alike (runs of `reconstruct` here differ by 25 %).
Prints seconds per stage (mean over rounds) and, per seed mapping, the fraction of the
images registered against it (more than 500 inliers), that a faster seed is not a worse one.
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
from scrpriors.mapping.config import MappingConfig
from scrpriors.nets.encoder import for_inference, load_encoder
from scrpriors.sfm import seeding
from scrpriors.sfm.config import PRESETS, config_from_preset
from scrpriors.sfm.features import build_feature_cache
from scrpriors.sfm.inputs import prepare_input
from scrpriors.sfm.reconstruct import registration_ransac
from scrpriors.sfm.registration import EncodedImages, register_images


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", type=Path, default=Path("../shared/data/7scenes-redkitchen"))
    parser.add_argument("--frames", default="every:5")
    parser.add_argument("--images", type=int, default=50, help="images registered (the first of --frames)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    parser.add_argument("--seed-iterations", type=int, help="iterations of a seed mapping (default: the preset's)")
    args = parser.parse_args()
    if min(args.images, args.rounds, args.seed_iterations or 1) < 1:
        parser.error("--images, --rounds and --seed-iterations take a positive count")
    scene = load_scene(args.scene, frames=args.frames)
    scene = scene.subset(list(range(min(args.images, len(scene.frames)))))
    inputs = prepare_input(scene)
    budget = {} if args.seed_iterations is None else {"seed_iterations": args.seed_iterations}
    config = config_from_preset(args.preset, device="cpu", **budget)
    device = torch.device("cpu")
    encoder = for_inference(load_encoder(config.encoder)[0], device)
    cache = build_feature_cache(inputs, encoder, MappingConfig(), config.augmented_passes, config.samples_per_image,
                                device, config.seed)
    ransac = registration_ransac(config)
    seconds: dict[str, list[float]] = {}
    rates: dict[str, list[float]] = {}
    kept = EncodedImages(encoder, device)
    full_batch = config.batch_size
    for number in range(args.rounds):
        for name, batch in (("seed mapping, full batch", full_batch), ("seed mapping, the image's rows", None)):
            start = time.perf_counter()
            head = _map_seed(inputs, cache, config, device, number, batch)
            seconds.setdefault(name, []).append(time.perf_counter() - start)
            registration = register_images(kept, head, list(inputs.frames), 1.0, ransac, desc="score")
            rates.setdefault(name, []).append(float(np.mean(registration.inliers_n > config.registration_confidence)))
        for name, encoded in (("registration, encoder on every image", EncodedImages(encoder, device, 0)),
                              ("registration, features kept", kept)):
            start = time.perf_counter()
            register_images(encoded, head, list(inputs.frames), 1.0, ransac, desc=name)
            seconds.setdefault(name, []).append(time.perf_counter() - start)
    print(f"\n{platform.processor() or platform.machine()}, torch {torch.__version__}, {date.today()}, "
          f"{len(inputs)} images of {args.scene.name} ({args.frames}), preset {args.preset}, {args.rounds} rounds\n")
    print("| stage | seconds (mean) | registered % against the seed |")
    print("|---|---|---|")
    for name, values in seconds.items():
        rate = f"{100 * np.mean(rates[name]):.1f}" if name in rates else "-"
        print(f"| {name} | {np.mean(values):.1f} | {rate} |")


def _map_seed(inputs, cache, config, device, number: int, batch: int | None):
    """The first image mapped as a seed candidate; at `batch` rows a step where given."""
    if batch is None:
        return seeding.map_seed(0, inputs, cache, config, device, config.seed * 1000 + number)
    train = seeding.train_head
    seeding.train_head = lambda head, cache, plan, device: train(head, cache, replace(plan, batch_size=batch), device)
    try:
        return seeding.map_seed(0, inputs, cache, config, device, config.seed * 1000 + number)
    finally:
        seeding.train_head = train


if __name__ == "__main__":
    main()
