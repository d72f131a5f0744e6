"""Mapping settings: one dataclass holds every default; presets override a few."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from scrpriors.global_features.descriptor import POOLED
from scrpriors.mapping.losses import LOSS_STRUCTURES
from scrpriors.mapping.priors import PRIORS, check_prior_settings
from scrpriors.nets.encoder import SHIPPED
from scrpriors.nets.features_contract import OUTPUT_STRIDE
from scrpriors.nets.global_input import GLOBAL_NOISE_STD
from scrpriors.nets.image_input import SHORT_SIDE
from scrpriors.runtime import cpu_compute_dtype
from scrpriors.settings import check_order, check_settings, config_with_preset, option_name, setting

DEFAULT_ENCODER = SHIPPED
"""Maps use the encoder weights shipped in the package unless told otherwise."""


HEADS = ("ace", "glace")
"""The head architectures `map --head` offers."""
MIN_AUGMENTED_CELLS = 4
"""Encoder cells the shorter side of the smallest rescaled mapping image must keep."""


@dataclass(frozen=True)
class MappingConfig:
    """How `map` trains a scene coordinate regression head. Defaults are ACE's."""

    encoder: str = setting(
        DEFAULT_ENCODER,
        "'scrpriors' (shipped weights; 'scrpriors-v1' the first ones), an encoder weights file such as ACE's, "
        "'random[:SEED]' or 'dense-sift'",
    )
    prior: str = setting("none", "reconstruction prior (see `scrpriors map --help`)", choices=tuple(PRIORS))
    prior_weight: float | None = setting(
        None, "weight of the prior term; default: the paper's for that prior", minimum=0
    )
    loss_structure: str = setting(
        "auto",
        "'ace', 'probabilistic', or 'auto' (the paper's choice for the prior)",
        choices=("auto", *LOSS_STRUCTURES),
    )
    depth_prior: str | None = setting(None, "Laplace depth prior file from fit-depth-prior; overrides --laplace-mu/-b")
    diffusion_prior: str = setting("rooms", "diffusion prior for --prior diffusion: a shipped name or a file")
    depth_network: str = setting(
        SHIPPED, "depth network for --prior mono-laplace: 'scrpriors' (shipped) or a depth.pt of train-depth-network"
    )
    laplace_mu: float = setting(1.73, "location of the Laplace depth prior, metres", above=0)
    laplace_b: float = setting(0.6, "scale of the Laplace depth prior, metres", above=0)
    buffer_size: int = setting(8_000_000, "encoder features in the training buffer", minimum=1)
    samples_per_image: int = setting(1024, "features drawn from each augmented image", minimum=1)
    batch_size: int = setting(5120, "features per training iteration", minimum=1)
    iterations: int = setting(25_000, "training iterations", minimum=1)
    max_lr: float = setting(0.005, "peak learning rate of the one-cycle schedule", above=0)
    cycle_beta1: bool = setting(
        False, "cycle AdamW's beta1 against the learning rate (PyTorch's one-cycle default; ACE keeps it at 0.9)"
    )
    short_side: int = setting(
        SHORT_SIDE,
        "images are resized to this many pixels on their shorter side (ACE: 480); the map keeps it",
        minimum=64,
    )
    aug_scale_min: float = setting(2 / 3, "smallest random image rescaling", above=0)
    aug_scale_max: float = setting(3 / 2, "largest random image rescaling", above=0)
    aug_rotation_deg: float = setting(15.0, "largest random in-plane rotation, degrees", minimum=0, maximum=180)
    aug_brightness: float = setting(0.1, "brightness jitter (factor in 1 +- this)", minimum=0, maximum=0.9)
    aug_contrast: float = setting(0.1, "contrast jitter (factor in 1 +- this)", minimum=0, maximum=0.9)
    num_head_blocks: int = setting(1, "extra residual blocks in the head", minimum=0)
    head: str = setting(
        "ace",
        "'ace', or 'glace': each image's global descriptor joins the local features (GLACE, 768-wide head)",
        choices=HEADS,
    )
    head_width: int = setting(
        0, "the head's hidden width; 0: the architecture's own (ACE 512, GLACE 768). Narrower is faster", minimum=0
    )
    global_features: str = setting(
        POOLED,
        "--head glace's descriptors: 'pooled' (our encoder's features, pooled; no download) "
        "or the mapping images' features.npy (one L2-normalised row per image, sorted order)",
    )
    global_noise: float = setting(
        GLOBAL_NOISE_STD, "per-dimension std of the training noise on GLACE's global descriptor", minimum=0
    )
    decoder_clusters: int = setting(
        1,
        "GLACE's position decoder: softmax over this many k-means centres of the cameras (1: the scene mean)",
        minimum=1,
    )
    clusters: int = setting(
        1,
        "an ensemble: one head per k-means cluster of the mapping cameras, each with this budget; "
        "localize keeps the pose with most inliers",
        minimum=1,
    )
    seed: int = setting(0, "seed of every random choice: same seed, same map", minimum=0)
    device: str = setting("auto", "'cpu', 'cuda', or 'auto' (CUDA when present)")
    checkpoint_seconds: float = setting(60.0, "seconds between resumable checkpoints (0: every iteration)", minimum=0)
    preset: str = setting("paper", "the preset these settings started from")

    def __post_init__(self) -> None:
        check_settings(self)
        check_order(self, "aug_scale_min", "aug_scale_max")
        check_order(self, "batch_size", "buffer_size")
        check_prior_settings(self)
        smallest_px = self.short_side * self.aug_scale_min
        if smallest_px < MIN_AUGMENTED_CELLS * OUTPUT_STRIDE:
            least = MIN_AUGMENTED_CELLS * OUTPUT_STRIDE / self.short_side
            raise ValueError(
                f"--aug-scale-min {self.aug_scale_min:g}: the smallest rescaled image would be {smallest_px:.1f} px "
                f"on its shorter side, fewer than {MIN_AUGMENTED_CELLS} of the encoder's {OUTPUT_STRIDE}-px cells; "
                f"choose at least {least:.3g} (or a larger --short-side)"
            )
        if self.head != "glace":
            for name, default in (
                ("global_features", POOLED),
                ("global_noise", GLOBAL_NOISE_STD),
                ("decoder_clusters", 1),
            ):
                if getattr(self, name) != default:
                    raise ValueError(f"{option_name(name)} applies to GLACE maps only; add --head glace")


PRESETS: dict[str, dict] = {
    "paper": {},
    "cpu": {"buffer_size": 1_000_000, "iterations": 10_000},
    "cpu-fp32": {"buffer_size": 1_000_000, "iterations": 2_000, "short_side": 360},
}
"""Overrides of MappingConfig's defaults. 'cpu' maps ~500 frames in 12-16 min on 2 cores that
multiply bf16 in hardware (AMX); 'cpu-fp32' is the budget of CPUs without it, where fp32 is 5-7x
slower: ~500 frames in ~20 min on 2 AVX2 cores (docs/results.md, "A budget for CPUs without bf16")."""


def default_preset(cuda_available: bool) -> str:
    """'paper' with CUDA; on the CPU, 'cpu' where it computes bf16 natively, else 'cpu-fp32'."""
    if cuda_available:
        return "paper"
    return "cpu" if cpu_compute_dtype() == torch.bfloat16 else "cpu-fp32"


def config_from_preset(preset: str, /, **overrides) -> MappingConfig:
    """The preset's settings with `overrides` (None values are ignored) on top."""
    return config_with_preset(MappingConfig, PRESETS, preset, **overrides)
