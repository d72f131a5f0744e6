"""The point-cloud diffusion prior in mapping (Sec. 3.5): the DDPM's score at a small
timestep nudges the batch's scene coordinates toward plausible room layouts.

Its loss is a surrogate, -mean_i <score_i, x_i>, whose gradient is the (normalised) score
itself; the trainer treats it like any other prior. Unlike the reference, which feeds the
world coordinates as they are, the subsampled cloud is centred on its mean first: the
model's input features are the raw coordinates, it was trained on rooms centred within
~1 m of the origin, and a dataset's world origin can be metres away. A translation does
not change the score, so nothing is mapped back.
"""

from __future__ import annotations

import torch
from torch import nn

from scrpriors.mapping.batch import ScrBatch
from scrpriors.mapping.prior_base import Prior
from scrpriors.nets.diffusion import POINT_SCALE, Diffusion
from scrpriors.runtime import autocast

PAPER_ITERATIONS = 25_000
START_ITERATION = 5_000
WARMUP_ITERATIONS = 1_000
"""The paper's schedule, scaled to the run's length."""
EVERY = 4
POINTS = 5120
MIN_REPROJECTION_ERROR = 30.0
"""Pixels: only predictions reprojecting worse than this are pushed by the score."""
MAX_TAU = 0.05
"""Largest diffusion time, as a fraction of T, at the start of the prior's use."""


class DiffusionPrior(Prior):
    def __init__(self, weight: float, model: nn.Module, diffusion: Diffusion | None = None) -> None:
        super().__init__(weight)
        self.model = model
        self.diffusion = diffusion or Diffusion()

    def timestep(self, iteration: int, total: int) -> int | None:
        """The diffusion timestep for this iteration, or None when the prior rests."""
        start = round(START_ITERATION / PAPER_ITERATIONS * total)
        if iteration <= start or iteration % EVERY != 0:
            return None
        progress = (iteration - start) / max(1, total - start)
        tau = MAX_TAU * (1 - progress)
        return max(0, self.diffusion.steps - 1 - round((1 - tau) * self.diffusion.steps))

    def warmup(self, iteration: int, total: int) -> float:
        start = round(START_ITERATION / PAPER_ITERATIONS * total)
        length = max(1, round(WARMUP_ITERATIONS / PAPER_ITERATIONS * total))
        return min(1.0, (iteration - start) / length)

    def loss(self, batch: ScrBatch) -> torch.Tensor:
        t = self.timestep(batch.iteration, batch.total_iterations)
        coords = batch.coords_world_b3
        if t is None:
            return coords.sum() * 0.0
        self.model.to(coords.device)
        generator = torch.Generator().manual_seed(batch.iteration)  # a resumed run draws the same points
        chosen = torch.randperm(batch.size, generator=generator)[:POINTS].to(coords.device)
        points_n3 = coords[chosen].float() * POINT_SCALE
        centred_n3 = (points_n3 - points_n3.mean(0)).detach()
        with autocast(coords.device):  # the losses run in fp32, but the network is the prior's whole cost
            score_n3 = self.diffusion.to(coords.device).score(self.model, centred_n3.T[None], t)[0].T
        score_n3 = score_n3 / score_n3.norm().clamp(min=1e-12)
        pushed_n = (batch.reprojection_error_b[chosen] > MIN_REPROJECTION_ERROR).float()
        surrogate = -((score_n3 * points_n3).sum(1) * pushed_n).mean()
        return self.warmup(batch.iteration, batch.total_iterations) * surrogate
