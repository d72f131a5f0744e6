"""Reconstruction settings: one dataclass holds every default (ACE0's); presets override a few."""

from __future__ import annotations

import math
from dataclasses import dataclass

from scrpriors.mapping.priors import PRIORS, check_prior_settings
from scrpriors.nets.encoder import SHIPPED
from scrpriors.settings import check_order, check_settings, config_with_preset, setting

SEEDS_WITHOUT_DEPTH = ("laplace", "network", "far")
"""Seeding without measured depth: 'network' pulls the seed image's coordinates to the depth
network's prediction (ACE0 uses ZoeDepth there); 'laplace' to the Laplace depth prior's
location along each ray, a plane; 'far' to ACE's initialisation point 10 m along it."""

INITS = ("seed", "colmap")

ROUND_ONE_HEADS = ("seed", "fresh")
"""Round 1's head: warm-started from the seed's, or a fresh one as ACE0 starts it."""

ACE0_PRIOR_WEIGHTS = {"diffusion": 200.0}
"""Where the paper's ACE0 weight differs from its ACE relocalization weight (priors.PRIORS)."""


@dataclass(frozen=True)
class ReconstructConfig:
    """How `reconstruct` recovers poses, focal length and a map from unposed images."""

    encoder: str = setting(
        SHIPPED, "'scrpriors' (shipped weights; 'scrpriors-v1' the first ones), an encoder weights file such as ACE's"
    )
    prior: str = setting(
        "none", "reconstruction prior applied in every round (see `scrpriors map --help`)", choices=tuple(PRIORS)
    )
    prior_weight: float | None = setting(None, "weight of the prior term; default: the paper's ACE0 weight", minimum=0)
    laplace_mu: float = setting(
        1.73, "location of the Laplace depth prior, metres; also the depth of the 'laplace' seed's plane", above=0
    )
    laplace_b: float = setting(0.6, "scale of the Laplace depth prior, metres", above=0)
    diffusion_prior: str = setting("rooms", "diffusion prior for --prior diffusion: a shipped name or a file")
    focal: float | None = setting(
        None,
        "focal length in pixels of the original images; default: the scene's "
        "calibration, else 0.7 x the image diagonal",
        above=0,
    )
    refine_focal: bool | None = setting(None, "refine the focal length while mapping; default: only when not given")
    focal_search: tuple[float, ...] = setting(
        (0.8, 0.9, 1.1, 1.25),
        "where the focal length is refined, the seed image is mapped again at these multiples of the initial "
        "focal length, and the one under which the scoring images gather the most inliers is kept; 1 alone skips",
    )
    refine_poses: bool = setting(True, "refine the poses of the mapped images while mapping (ACE0's MLP)")
    seed_without_depth: str = setting(
        "laplace",
        "seeding without measured depth: 'laplace' (a plane at the prior's location), 'network' (the depth "
        "network's depth; registered fewer images than the plane on RedKitchen, docs/results.md) or 'far' "
        "(ACE's 10 m)",
        choices=SEEDS_WITHOUT_DEPTH,
    )
    depth_network: str = setting(
        SHIPPED, "depth network of the seed and of --prior mono-laplace: 'scrpriors' (shipped) or a depth.pt"
    )
    init: str = setting(
        "seed",
        "how the reconstruction starts: 'seed' (ACE0's: one image mapped alone) or 'colmap' (pycolmap's SIFT SfM "
        "registers what it can and its poses and focal are kept; the rounds add the images it left out)",
        choices=INITS,
    )
    release_held: bool = setting(
        True,
        "with --init colmap, release a pose held from COLMAP that RANSAC on the final map contradicts (more "
        "inliers, at least --release-held-inliers, at a pose --release-held-deg or --release-held-m away): it keeps "
        "RANSAC's pose and counts by its inliers like any other image",
    )
    release_held_inliers: int = setting(100, "least inliers of a RANSAC pose that contradicts a held pose", minimum=1)
    release_held_deg: float = setting(10.0, "rotation between RANSAC's and a held pose that contradicts it, degrees",
                                      above=0)
    release_held_m: float = setting(
        0.2, "distance between RANSAC's and a held pose's camera centres that contradicts it, metres (COLMAP's "
        "model is scaled to metres by the depth network's or the Laplace prior's depth, roughly)", above=0,
    )
    colmap_threads: int = setting(
        0,
        "threads of COLMAP's feature extraction and matching (--init colmap), 0 for all cores; 1 gives the same "
        "start from one process to the next (docs/results.md, \"Why pycolmap seeded varies\"), at about 1.5x "
        "COLMAP's time on 2 cores",
        minimum=0,
    )
    seed_candidates: int = setting(5, "candidate seed images, each mapped alone and scored", minimum=1)
    seed_scoring_images: int = setting(1000, "images registered to score a seed candidate", minimum=1)
    seed_iterations: int = setting(10_000, "most iterations to map a seed image", minimum=1)
    augmented_passes: int = setting(10, "augmented views of each image in the feature buffer", minimum=1)
    samples_per_image: int = setting(1024, "features drawn from each augmented view", minimum=1)
    batch_size: int = setting(5120, "features per training iteration", minimum=1)
    round_iterations: int = setting(25_000, "most iterations of a mapping round", minimum=1)
    warmup_iterations: int = setting(1000, "iterations of the learning-rate warm-up of a round", minimum=0)
    cooldown_iterations: int = setting(5000, "iterations of the learning-rate cool-down of a round", minimum=1)
    cooldown_inlier_ratio: float = setting(
        0.7,
        "the cool-down starts once the worst of the last 100 batches has this fraction of predictions within 10 px",
        minimum=0,
        maximum=1,
    )
    min_lr: float = setting(5e-4, "learning rate at the start of the warm-up and the end of the cool-down", above=0)
    max_lr: float = setting(3e-3, "learning rate between warm-up and cool-down", above=0)
    refinement_lr: float = setting(1e-3, "learning rate of the pose and focal refinement", above=0)
    registration_confidence: int = setting(
        500,
        "inliers (10 px) above which an image is mapped in the next round; a selection for training, not the "
        "registration criterion (more than 1000 inliers, the paper's)",
        minimum=0,
    )
    registration_iterations: int = setting(2000, "most RANSAC iterations to register an image", minimum=1)
    max_rounds: int = setting(100, "most mapping rounds", minimum=1)
    round_one_head: str = setting(
        "seed", "round 1's head: 'seed' (warm-started from the seed's head) or 'fresh' (ACE0's; later rounds always "
        "warm-start from the last); with --init colmap it is always fresh", choices=ROUND_ONE_HEADS,
    )
    final_iterations: int = setting(
        25_000, "iterations of the final refit of a fresh head on all registered images", minimum=1
    )
    final_max_lr: float = setting(0.005, "peak learning rate of the final refit's one-cycle schedule", above=0)
    final_pose_wait: int = setting(5000, "iterations of the final refit before poses are refined", minimum=0)
    point_cloud_error_px: float = setting(
        5.0, "reprojection error below which a prediction joins the point cloud", above=0
    )
    seed: int = setting(0, "seed of every random choice: same seed, same reconstruction", minimum=0)
    device: str = setting("auto", "'cpu', 'cuda', or 'auto' (CUDA when present)")
    preset: str = setting("paper", "the preset these settings started from")

    def __post_init__(self) -> None:
        check_settings(self)
        check_order(self, "min_lr", "max_lr")
        # The seed without measured depth reads these too, and COLMAP's metric scale the one it uses.
        network = self.seed_without_depth == "network"
        plane = self.seed_without_depth == "laplace" or self.init == "colmap"
        also_read = ("depth_network",) * network + ("laplace_mu",) * plane
        check_prior_settings(self, also_read=also_read)
        bad = [f for f in self.focal_search if not (math.isfinite(f) and f > 0)]
        if bad:
            raise ValueError(f"--focal-search takes positive multiples of the focal length; got {bad[0]!r}")


PRESETS: dict[str, dict] = {
    "paper": {},
    "cpu": {
        "seed_iterations": 800,
        "seed_scoring_images": 200,
        "augmented_passes": 3,
        "round_iterations": 2500,
        "warmup_iterations": 200,
        "cooldown_iterations": 600,
        "final_iterations": 4000,
        "final_pose_wait": 800,
        "registration_iterations": 1000,
    },
}
PRESETS["cpu-fp32"] = PRESETS["cpu"]
"""Overrides of ReconstructConfig's defaults; 'cpu' reconstructs 200 images at 640x480 in
under 30 minutes on 2 cores with bf16 in hardware. 'cpu-fp32' (the default where the CPU has
no bf16) is the same budget: no shorter one is measured for reconstruction yet."""


def config_from_preset(preset: str, /, **overrides) -> ReconstructConfig:
    return config_with_preset(ReconstructConfig, PRESETS, preset, **overrides)
