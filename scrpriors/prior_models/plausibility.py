"""How plausible a diffusion prior finds point clouds: its denoising loss at small t,
paired across clouds so that differences between them are not sampling noise."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from scrpriors.nets.diffusion import Diffusion
from scrpriors.prior_models.point_clouds import training_sample
from scrpriors.runtime import inference_context


def paired_denoising_losses(
    model: nn.Module, clouds_n3: dict[str, np.ndarray], draws: int, max_t: int, points: int = 5120
) -> dict[str, np.ndarray]:
    """(draws,) denoising losses per cloud (lower: more plausible), at t = draw % max_t.

    Draw d gives every cloud the same subsample indices, rotation, scale, shift, timestep
    and noise, so loss[a][d] - loss[b][d] compares the clouds alone."""
    diffusion, device = Diffusion(), torch.device("cpu")
    losses = {name: [] for name in clouds_n3}
    for draw in range(draws):
        for name, cloud_n3 in clouds_n3.items():
            x0_13n = torch.from_numpy(training_sample(cloud_n3, points, np.random.default_rng(draw)))[None]
            torch.manual_seed(draw)
            with inference_context(device):
                losses[name].append(diffusion.loss(model, x0_13n, torch.tensor([draw % max_t])).item())
    return {name: np.array(values) for name, values in losses.items()}
