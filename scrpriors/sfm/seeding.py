"""Choosing the seed: candidate images, each mapped alone at the identity pose with a depth
target, scored by how many images register against it (ACE0's seeding).

ACE0 takes its depth target from a monocular depth network downloaded at run time; here it
comes from measured depth (RGB-D input or --seed-depth) or, without depth, from the shipped
depth network ('network'), from the Laplace depth prior: every pixel is pulled to the
prior's location along its ray ('laplace'), or to ACE's initialisation point 10 m along it
('far').
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from scrpriors.mapping.priors import DSACRGBDPrior
from scrpriors.nets.head import Head
from scrpriors.sfm.config import ReconstructConfig
from scrpriors.sfm.features import NETWORK_DEPTH, SEED, FeatureCache
from scrpriors.sfm.inputs import ReconstructionInput
from scrpriors.sfm.registration import EncodedImages, Registration, register_images, with_focal_factor
from scrpriors.sfm.schedule import WarmupCooldown
from scrpriors.sfm.training import TrainingPlan, train_head

logger = logging.getLogger(__name__)

ROUND_TAU = 50.0
"""Fixed soft clamp (pixels) of ACE0's seeding and mapping rounds."""


@dataclass
class Seed:
    image: int
    head: Head
    registration: Registration
    """Of the scoring images against the seed's head."""
    scoring_images: list[int]
    rate: float
    """Fraction of the scoring images registered."""
    focal_factor: float = 1.0
    """Focal length the seed was mapped and scored at, relative to the initial one."""


def candidate_images(count: int, candidates: int, seed: int) -> list[int]:
    """`candidates` distinct images drawn uniformly, in draw order."""
    rng = np.random.default_rng(seed)
    return [int(i) for i in rng.choice(count, size=min(candidates, count), replace=False)]


def seed_depth(cache: FeatureCache, image: int, config: ReconstructConfig) -> torch.Tensor | float | None:
    """The depth target of a seed image's rows: measured when known, else the depth-free choice."""
    if cache.depth_n2 is not None:
        depth = cache.depth_n2[cache.rows_of([image]), SEED]
        if bool((depth > 0).any()):
            return depth
    if config.seed_without_depth == "network" and cache.network_n2 is not None:
        return cache.network_n2[cache.rows_of([image]), NETWORK_DEPTH]
    # An RGB-D image without valid depth falls back from the network (not loaded with depth) to the plane.
    if config.seed_without_depth in ("network", "laplace"):
        return float(config.laplace_mu)
    return None


def map_seed(image: int, inputs: ReconstructionInput, cache: FeatureCache, config: ReconstructConfig,
             device: torch.device, seed: int, focal_factor: float = 1.0) -> Head:
    torch.manual_seed(seed)
    head = Head(torch.zeros(3)).to(device)
    depth = seed_depth(cache, image, config)
    plan = TrainingPlan(
        images=[image],
        world_to_cam_m44=np.eye(4)[None],
        intrinsics=[with_focal_factor(inputs.frames[image].intrinsics, focal_factor)],
        schedule=WarmupCooldown(
            config.min_lr,
            config.max_lr,
            config.warmup_iterations,
            config.cooldown_iterations,
            config.seed_iterations,
            config.cooldown_inlier_ratio,
        ),
        structure="ace",
        prior=None if depth is None else DSACRGBDPrior(1.0),
        depth_m=depth,
        network_depth_m2=None,
        tau=ROUND_TAU,
        refine_poses=False,
        refine_focal=False,
        pose_wait=0,
        # One image has augmented_passes x samples_per_image rows (3,072 at the cpu preset): a larger
        # batch only draws them again, at its cost (docs/results.md, "Where `reconstruct`'s time goes
        # from ACE0's seed").
        batch_size=min(config.batch_size, len(cache.rows_of([image]))),
        refinement_lr=config.refinement_lr,
        seed=seed,
        desc=f"seed {inputs.frames[image].name}",
    )
    outcome = train_head(head, cache, plan, device)
    logger.info("seed candidate %s mapped in %d iterations (inlier ratio %.2f)", inputs.frames[image].name,
                outcome.iterations, outcome.inlier_ratio)
    return head


def choose_seed(
    inputs: ReconstructionInput,
    cache: FeatureCache,
    encoded: EncodedImages,
    config: ReconstructConfig,
    ransac,
    device: torch.device,
) -> Seed:
    """Map every candidate, register a shuffled subset of images against it, keep the best."""
    rng = np.random.default_rng(config.seed + 1)
    scoring = sorted(int(i) for i in rng.permutation(len(inputs))[: config.seed_scoring_images])
    best: Seed | None = None
    for number, image in enumerate(candidate_images(len(inputs), config.seed_candidates, config.seed)):
        seed = _scored_seed(image, scoring, 1.0, config.seed * 1000 + number, inputs, cache, encoded, config,
                            ransac, device)
        logger.info("seed candidate %s registers %.1f %% of %d images", inputs.frames[image].name, 100 * seed.rate,
                    len(scoring))
        if best is None or seed.rate > best.rate:
            best = seed
    return best


def _scored_seed(image: int, scoring: list[int], focal_factor: float, training_seed: int,
                 inputs: ReconstructionInput, cache: FeatureCache, encoded: EncodedImages, config: ReconstructConfig,
                 ransac, device: torch.device) -> Seed:
    """`image` mapped alone at `focal_factor` x the initial focal, and the scoring images registered at it.

    Inliers are counted at the same pixel threshold for every candidate. Scaling it with the
    focal length (the same angle) was tried and ranked longer focal lengths ever higher past
    the truth (docs/results.md, "What the focal search can tell")."""
    head = map_seed(image, inputs, cache, config, device, training_seed, focal_factor)
    registration = register_images(encoded, head, [inputs.frames[i] for i in scoring], focal_factor, ransac,
                                   desc=f"score {inputs.frames[image].name} at focal x{focal_factor:g}")
    rate = float(np.mean(registration.inliers_n > config.registration_confidence))
    return Seed(image, head, registration, scoring, rate, focal_factor)


def search_focal(
    seed: Seed,
    inputs: ReconstructionInput,
    cache: FeatureCache,
    encoded: EncodedImages,
    config: ReconstructConfig,
    ransac,
    device: torch.device,
) -> Seed:
    """Map the chosen seed image again at each factor of `config.focal_search` times the
    initial focal length, register the scoring images at that focal length, and keep the
    focal length under which they gather the most inliers (the initial one on a tie)."""
    best = seed
    for number, factor in enumerate(config.focal_search):
        if factor == 1.0:
            continue  # the seed itself was mapped and scored there
        candidate = _scored_seed(seed.image, seed.scoring_images, factor, config.seed * 1000 + 50 + number, inputs,
                                 cache, encoded, config, ransac, device)
        inliers = int(candidate.registration.inliers_n.sum())
        logger.info("focal %.1f px: %d inliers over the scoring images, %.1f %% registered",
                    inputs.frames[0].intrinsics.fx * factor, inliers, 100 * candidate.rate)
        if inliers > int(best.registration.inliers_n.sum()):
            best = candidate
    return best
