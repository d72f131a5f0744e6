import math

import numpy as np
import pytest
import torch

from scrpriors.mapping.batch import make_batch
from scrpriors.mapping.losses import mapping_loss, soft_clamp_tau
from scrpriors.mapping.priors import (
    DSACRGBDPrior,
    LaplaceNLLPrior,
    LaplaceWassersteinPrior,
    RGBDLaplacePrior,
    laplace_quantiles,
)
from scrpriors.prior_models.depth_prior import fit_laplace

K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def batch_at_depths(depth_b, pixels_b2=None, measured=None, iteration=0, total=100):
    """Predictions straight ahead of an identity camera at the given depths."""
    n = depth_b.shape[0]
    pixels = torch.full((n, 2), 0.0) + torch.tensor([320.0, 240.0]) if pixels_b2 is None else pixels_b2
    ray = torch.stack([(pixels[:, 0] - 320) / 500, (pixels[:, 1] - 240) / 500, torch.ones(n)], 1)
    coords = (ray * depth_b[:, None]).clone().requires_grad_(True)
    identity = torch.eye(4)[:3].expand(n, 3, 4)
    batch = make_batch(coords, identity, identity, K.expand(n, 3, 3), pixels, measured, iteration, total)
    return batch, coords


def test_laplace_nll_gradient_is_sign_over_b():
    mu, b = 1.73, 0.6
    depth = torch.tensor([0.5, 1.0, 2.0, 3.0])
    batch, coords = batch_at_depths(depth)
    LaplaceNLLPrior(1.0, mu, b)(batch).backward()
    per_point_gradient = coords.grad[:, 2] * batch.size
    np.testing.assert_allclose(per_point_gradient.numpy(), (torch.sign(depth - mu) / b).numpy(), rtol=1e-5)


def test_laplace_nll_value_matches_closed_form():
    batch, _ = batch_at_depths(torch.tensor([1.0, 2.5]))
    expected = np.mean([abs(1.0 - 1.73) / 0.6 + np.log(1.2), abs(2.5 - 1.73) / 0.6 + np.log(1.2)])
    assert LaplaceNLLPrior(1.0, 1.73, 0.6)(batch).item() == pytest.approx(expected, rel=1e-5)


def test_wasserstein_of_laplace_quantiles_is_zero_and_positive_otherwise():
    quantiles = laplace_quantiles(5120, 1.73, 0.6)
    shuffled = quantiles[torch.randperm(5120)]
    batch, _ = batch_at_depths(shuffled)
    prior = LaplaceWassersteinPrior(1.0, 1.73, 0.6)
    assert prior(batch).item() < 1e-5
    shifted, _ = batch_at_depths(shuffled + 0.5)
    assert prior(shifted).item() == pytest.approx(0.5, abs=1e-4)


def test_laplace_quantiles_median_and_spread():
    q = laplace_quantiles(100001, 1.73, 0.6)
    assert float(q.median()) == pytest.approx(1.73, abs=1e-4)
    assert float((q - 1.73).abs().mean()) == pytest.approx(0.6, rel=2e-3)


def test_rgbd_laplace_ignores_pixels_without_measured_depth():
    depth = torch.tensor([1.0, 1.0])
    measured = torch.tensor([1.2, 0.0])
    batch, coords = batch_at_depths(depth, measured=measured)
    value = RGBDLaplacePrior(1.0)(batch)
    assert value.item() == pytest.approx((0.2 / 0.1 + np.log(0.2)) / 2, rel=1e-4)
    value.backward()
    assert coords.grad[1].abs().sum() == 0


def test_dsac_rgbd_claims_far_points_with_depth_only():
    prior = DSACRGBDPrior(1.0)
    near, _ = batch_at_depths(torch.tensor([2.0, 2.05]), measured=torch.tensor([2.0, 2.0]))
    assert prior.claimed_b(near).tolist() == [False, False]
    assert prior(near).item() == 0.0
    mixed, coords = batch_at_depths(torch.tensor([2.5, 2.0, 3.0]), measured=torch.tensor([2.0, 2.0, 0.0]))
    assert prior.claimed_b(mixed).tolist() == [True, False, False]
    value = prior(mixed)
    assert value.item() == pytest.approx(0.5 / 3, rel=1e-5)
    value.backward()
    assert coords.grad[2].abs().sum() == 0, "no depth, no distance term"


def test_dsac_rgbd_inside_the_loss_replaces_the_claimed_samples_terms_only():
    """A far point with depth leaves reprojection to the prior's distance; a near one keeps
    its reprojection term; one without depth and behind the camera keeps ACE's 10 m pull."""
    pixels = torch.tensor([[330.0, 240.0], [322.0, 240.0], [320.0, 240.0]])
    coords = torch.tensor([[0.1, 0.0, 2.5], [0.0, 0.0, 2.02], [0.0, 0.0, -1.0]], requires_grad=True)
    identity = torch.eye(4)[:3].expand(3, 3, 4)
    measured = torch.tensor([2.0, 2.0, 0.0])
    batch = make_batch(coords, identity, identity, K.expand(3, 3, 3), pixels, measured, 0, 100)
    prior = DSACRGBDPrior(1.0)
    assert prior.claimed_b(batch).tolist() == [True, False, False]
    tau = 50.0
    near_reprojection = tau * math.tanh(batch.reprojection_error_b[1].item() / tau)
    offset = coords[0].detach() - torch.tensor([0.04, 0.0, 2.0])  # its target: 2 m along its pixel's ray
    expected = (near_reprojection + 11.0 + float(offset.norm())) / 3
    assert near_reprojection > 1.0
    loss = mapping_loss(batch, "ace", prior, tau)
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    loss.backward()
    torch.testing.assert_close(coords.grad[0], offset / offset.norm() / 3, rtol=1e-4, atol=1e-6)


def test_dynamic_tanh_threshold_schedule():
    assert soft_clamp_tau(0, 100) == pytest.approx(51.0)
    assert soft_clamp_tau(100, 100) == pytest.approx(1.0)
    assert soft_clamp_tau(50, 100) > 40


def test_ace_structure_pulls_points_behind_the_camera_to_10m_along_the_ray():
    batch, coords = batch_at_depths(torch.tensor([-1.0]))
    assert not bool(batch.valid_b[0])
    loss = mapping_loss(batch, "ace", None)
    assert loss.item() == pytest.approx(11.0)
    loss.backward()
    assert float(coords.grad[0, 2]) == pytest.approx(-1.0)


def test_structures_differ_on_invalid_predictions_and_both_add_the_weighted_prior():
    """One prediction 5 px off at 2 m, one behind the camera: 'probabilistic' soft-clamps both
    reprojection errors, 'ace' pulls the invalid one to 10 m along its ray (L1)."""
    pixels = torch.tensor([[330.0, 240.0], [320.0, 240.0]])
    coords = torch.tensor([[0.06, 0.0, 2.0], [0.0, 0.0, -1.0]])
    identity = torch.eye(4)[:3].expand(2, 3, 4)
    batch = make_batch(coords, identity, identity, K.expand(2, 3, 3), pixels, None, 0, 100)
    prior = LaplaceNLLPrior(0.1, 1.73, 0.6)
    tau = 50.0
    errors = batch.reprojection_error_b
    assert errors[0].item() == pytest.approx(5.0, abs=1e-4) and errors[1].item() > 1000
    clamp = lambda e: tau * math.tanh(e / tau)  # noqa: E731
    probabilistic = (clamp(errors[0].item()) + clamp(errors[1].item())) / 2 + prior(batch).item()
    ace = (clamp(errors[0].item()) + abs(-1.0 - 10.0)) / 2 + prior(batch).item()
    assert mapping_loss(batch, "probabilistic", prior, tau).item() == pytest.approx(probabilistic, rel=1e-5)
    assert mapping_loss(batch, "ace", prior, tau).item() == pytest.approx(ace, rel=1e-5)
    assert abs(probabilistic - ace) > 10


def test_fit_laplace_recovers_parameters():
    rng = np.random.default_rng(0)
    samples = rng.laplace(2.1, 0.7, size=200_000)
    mu, b = fit_laplace(samples)
    assert mu == pytest.approx(2.1, abs=0.01)
    assert b == pytest.approx(0.7, abs=0.01)


class NoiseIsThePoint(torch.nn.Module):
    """eps_hat = x: its score -x / sqrt(1 - abar) points to the origin."""

    def forward(self, x_b3n: torch.Tensor, t_b: torch.Tensor) -> torch.Tensor:
        return x_b3n


def test_diffusion_prior_schedule_follows_the_paper_scaled_to_the_run():
    from scrpriors.mapping.diffusion_prior import DiffusionPrior

    prior = DiffusionPrior(1.0, NoiseIsThePoint())
    assert prior.timestep(1000, 5000) is None  # starts after 20 % of the iterations
    assert prior.timestep(1002, 5000) is None  # and acts every 4th iteration
    steps = [prior.timestep(i, 5000) for i in range(1004, 5001, 4)]
    assert steps[0] == 9 and steps[-1] == 0 and steps == sorted(steps, reverse=True)
    assert prior.warmup(1100, 5000) == pytest.approx(0.5) and prior.warmup(2000, 5000) == 1.0


def test_diffusion_prior_moves_only_badly_reprojecting_points_along_the_score():
    from scrpriors.mapping.diffusion_prior import DiffusionPrior

    prior = DiffusionPrior(1.0, NoiseIsThePoint())
    depth = torch.linspace(2.0, 4.0, 200)
    pixels = torch.tensor([320.0, 240.0]).repeat(200, 1)
    batch, coords = batch_at_depths(depth, pixels, iteration=3000, total=5000)
    batch.reprojection_error_b = torch.where(torch.arange(200) % 2 == 0, 50.0, 5.0)
    prior(batch).backward()
    assert torch.all(coords.grad[1::2] == 0)
    # The score acts on the centred cloud: descent draws the far points in, the near ones out.
    assert torch.equal(torch.sign(coords.grad[::2, 2]), torch.sign(depth[::2] - depth.mean()))
