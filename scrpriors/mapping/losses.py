"""ACE's reprojection loss and the two loss structures of the paper."""

from __future__ import annotations

import math

import torch

from scrpriors.mapping.batch import ScrBatch
from scrpriors.mapping.prior_base import Prior

TAU_MAX = 50.0
TAU_MIN = 1.0
INIT_DEPTH = 10.0
"""Invalid predictions are pulled towards the point this far (metres) along their ray."""
LOSS_STRUCTURES = ("ace", "probabilistic")


def soft_clamp_tau(iteration: int, total_iterations: int) -> float:
    """ACE's dynamic tanh threshold: 51 px at the start, shrinking on a circle to 1 px."""
    w = min(iteration / max(total_iterations, 1), 1.0)
    w_circle = 1.0 - math.sqrt(1.0 - w * w)
    return (1.0 - w_circle) * TAU_MAX + TAU_MIN


def soft_clamped(error_b: torch.Tensor, tau: float) -> torch.Tensor:
    return tau * torch.tanh(error_b / tau)


def mapping_loss(batch: ScrBatch, structure: str, prior: Prior | None, tau: float | None = None) -> torch.Tensor:
    """Scalar loss of a batch.

    'ace': soft-clamped reprojection error for valid predictions plus an L1 pull towards
    a point 10 m along the ray for invalid ones. 'probabilistic' (the paper's maximum
    likelihood view): soft-clamped reprojection error for all predictions. Either way the
    prior's weighted term is added; samples a prior claims are left to it. `tau` fixes the
    soft clamp (ACE0's rounds use 50 px); None shrinks it over the run as ACE does.
    """
    if tau is None:
        tau = soft_clamp_tau(batch.iteration, batch.total_iterations)
    claimed = prior.claimed_b(batch) if prior is not None else None
    unclaimed = torch.ones_like(batch.reprojection_error_b, dtype=torch.bool)
    if claimed is not None:
        unclaimed = ~claimed
    if structure == "probabilistic":
        total = soft_clamped(batch.reprojection_error_b[unclaimed], tau).sum()
    elif structure == "ace":
        valid = batch.valid_b
        reprojection = soft_clamped(batch.reprojection_error_b[valid & unclaimed], tau).sum()
        invalid = ~valid & unclaimed
        init_target_b3 = batch.rays_cam_b3()[invalid] * INIT_DEPTH
        init = (batch.coords_cam_b3[invalid] - init_target_b3).abs().sum()
        total = reprojection + init
    else:
        raise ValueError(f"unknown loss structure {structure!r}; choose {' or '.join(LOSS_STRUCTURES)}")
    loss = total / batch.size
    if prior is not None:
        loss = loss + prior(batch)
    return loss
