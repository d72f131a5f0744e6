"""The reconstruction priors of the paper (Sec. 3.2-3.4), behind one interface.

A prior maps a batch to a scalar loss term, already weighted. A prior may also claim
samples that it supervises on its own (the DSAC* RGB-D loss does), which the loss
structure then leaves out of its reprojection and initialisation terms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from scrpriors.mapping.batch import ScrBatch
from scrpriors.mapping.prior_base import Prior
from scrpriors.settings import changed_settings, option_name

PAPER_LAPLACE_MU = 1.73
PAPER_LAPLACE_B = 0.6
RGBD_BANDWIDTH = 0.1
DSAC_RGBD_INLIER_DISTANCE = 0.1
"""Metres: samples this close to their depth-derived coordinate use the reprojection error."""


def laplace_nll(x: torch.Tensor, mu: torch.Tensor | float, b: torch.Tensor | float) -> torch.Tensor:
    """Per-element -log Laplace(x; mu, b)."""
    log_2b = torch.log(2.0 * b) if isinstance(b, torch.Tensor) else math.log(2.0 * b)
    return (x - mu).abs() / b + log_2b


def laplace_quantiles(count: int, mu: float, b: float, device: torch.device | None = None) -> torch.Tensor:
    """Inverse CDF of Laplace(mu, b) at `count` evenly spaced levels in [1e-6, 1 - 1e-6]."""
    p = torch.linspace(1e-6, 1.0 - 1e-6, count, device=device, dtype=torch.float64)
    centred = p - 0.5
    quantiles = mu - b * torch.sign(centred) * torch.log1p(-2.0 * centred.abs())
    return quantiles.float()


class LaplaceNLLPrior(Prior):
    """Negative log-likelihood of predicted camera depth under Laplace(mu, b)."""

    def __init__(self, weight: float, mu: float, b: float) -> None:
        super().__init__(weight)
        self.mu, self.b = mu, b

    def loss(self, batch: ScrBatch) -> torch.Tensor:
        return laplace_nll(batch.depth_b, self.mu, self.b).sum() / batch.size


class LaplaceWassersteinPrior(Prior):
    """1-Wasserstein distance between the batch's depths and Laplace(mu, b)."""

    def __init__(self, weight: float, mu: float, b: float) -> None:
        super().__init__(weight)
        self.mu, self.b = mu, b

    def loss(self, batch: ScrBatch) -> torch.Tensor:
        sorted_depth, _ = torch.sort(batch.depth_b)
        quantiles = laplace_quantiles(batch.size, self.mu, self.b, sorted_depth.device)
        return (sorted_depth - quantiles).abs().mean()


class RGBDLaplacePrior(Prior):
    """Laplace NLL of predicted depth centred at the measured depth (bandwidth b')."""

    needs_depth = True

    def __init__(self, weight: float, b: float = RGBD_BANDWIDTH) -> None:
        super().__init__(weight)
        self.b = b

    def loss(self, batch: ScrBatch) -> torch.Tensor:
        measured = batch.measured_depth_b
        has_depth = measured > 0
        nll = laplace_nll(batch.depth_b[has_depth], measured[has_depth], self.b)
        return nll.sum() / batch.size


class MonoLaplacePrior(Prior):
    """The RGB-D Laplace NLL without a sensor: predicted depth under Laplace(network depth,
    network scale), so that the network's confident pixels pull harder than its unsure ones."""

    needs_network_depth = True

    def loss(self, batch: ScrBatch) -> torch.Tensor:
        depth_b, scale_b = batch.network_depth_b2[:, 0], batch.network_depth_b2[:, 1]
        known = (depth_b > 0) & (scale_b > 0)
        nll = laplace_nll(batch.depth_b[known], depth_b[known], scale_b[known])
        return nll.sum() / batch.size


class DSACRGBDPrior(Prior):
    """DSAC*'s RGB-D loss: Euclidean distance to the depth-derived scene coordinate.

    It claims every sample with measured depth that is invalid or farther than 10 cm from
    its target; the others (near ones, and those without depth) keep the loss structure's
    reprojection or initialisation terms.
    """

    needs_depth = True

    def _distance_b(self, batch: ScrBatch) -> torch.Tensor:
        target_cam_b3 = batch.rays_cam_b3() * batch.measured_depth_b[:, None]
        return (batch.coords_cam_b3 - target_cam_b3).norm(dim=1)

    def claimed_b(self, batch: ScrBatch) -> torch.Tensor:
        far = self._distance_b(batch).detach() > DSAC_RGBD_INLIER_DISTANCE
        return (batch.measured_depth_b > 0) & (far | ~batch.valid_b)

    def loss(self, batch: ScrBatch) -> torch.Tensor:
        return self._distance_b(batch)[self.claimed_b(batch)].sum() / batch.size


@dataclass(frozen=True)
class PriorSpec:
    """How a `--prior` name is built and what the paper uses with it."""

    default_weight: float
    default_structure: str
    """'ace' or 'probabilistic'."""
    description: str
    needs_depth: bool = False
    """Measured depth for every image."""
    needs_network_depth: bool = False
    """The depth network's prediction for every image."""
    settings: tuple[str, ...] = ("prior_weight",)
    """The config fields it reads (of PRIOR_SETTINGS)."""


LAPLACE_SETTINGS = ("prior_weight", "laplace_mu", "laplace_b", "depth_prior")
PRIORS: dict[str, PriorSpec] = {
    "none": PriorSpec(0.0, "ace", "no prior: ACE's loss alone", settings=()),
    "laplace-nll": PriorSpec(0.1, "probabilistic", "NLL of depth under Laplace(mu, b)", settings=LAPLACE_SETTINGS),
    "laplace-wd": PriorSpec(
        0.1, "probabilistic", "Wasserstein distance of depths to Laplace(mu, b)", settings=LAPLACE_SETTINGS
    ),
    "rgbd-laplace": PriorSpec(1.0, "probabilistic", "Laplace NLL centred at measured depth, b' = 0.1 m", True),
    "mono-laplace": PriorSpec(
        1.0, "probabilistic", "Laplace NLL centred at the depth network's depth, with its predicted scale",
        needs_network_depth=True, settings=("prior_weight", "depth_network"),
    ),
    "dsac-rgbd": PriorSpec(1.0, "ace", "DSAC* RGB-D baseline: distance to depth-derived coordinates", True),
    "diffusion": PriorSpec(
        4000.0, "ace", "score of a point-cloud DDPM (--diffusion-prior), from 20% of training",
        settings=("prior_weight", "diffusion_prior"),
    ),
}
PRIOR_SETTINGS = ("prior_weight", "laplace_mu", "laplace_b", "depth_prior", "diffusion_prior", "depth_network")
"""Config fields that only a prior reads."""


def check_prior_settings(config: Any, also_read: tuple[str, ...] = ()) -> None:
    """Refuse a prior's setting changed from its default that `config.prior` does not read
    (nor the rest of `config`'s command: `also_read`), naming the option and its priors."""
    spec = PRIORS[config.prior]
    for name in changed_settings(config, PRIOR_SETTINGS):
        if name not in spec.settings and name not in also_read:
            users = " or ".join(f"--prior {p}" for p, s in PRIORS.items() if name in s.settings)
            raise ValueError(f"{option_name(name)} does not apply to --prior {config.prior}; it is read by {users}")


def build_prior(name: str, weight: float | None, mu: float, b: float, diffusion_prior: str = "rooms") -> Prior | None:
    """The prior called `name` with `weight` (None: the paper's), Laplace (mu, b), and the
    diffusion model `diffusion_prior` (a shipped name or a file)."""
    if name not in PRIORS:
        raise ValueError(f"unknown prior {name!r}; choose one of {', '.join(PRIORS)}")
    weight = PRIORS[name].default_weight if weight is None else weight
    if name == "none":
        return None
    if name == "laplace-nll":
        return LaplaceNLLPrior(weight, mu, b)
    if name == "laplace-wd":
        return LaplaceWassersteinPrior(weight, mu, b)
    if name == "rgbd-laplace":
        return RGBDLaplacePrior(weight)
    if name == "mono-laplace":
        return MonoLaplacePrior(weight)
    if name == "diffusion":
        from scrpriors.mapping.diffusion_prior import DiffusionPrior
        from scrpriors.prior_models.diffusion_model import load_diffusion_model

        return DiffusionPrior(weight, load_diffusion_model(diffusion_prior).model)
    return DSACRGBDPrior(weight)
