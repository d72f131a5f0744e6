"""DDPM over point clouds: the noise schedule, the training loss, ancestral sampling, and
the score at a small timestep that the diffusion prior applies during mapping."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

STEPS = 200
BETA_START, BETA_END = 1e-4, 0.05
POINT_SCALE = 1 / 20
"""Scene coordinates (metres) are multiplied by this before they meet the model."""


class Diffusion(nn.Module):
    """Linear-beta DDPM with T = 200 that predicts the added noise."""

    def __init__(self, steps: int = STEPS) -> None:
        super().__init__()
        betas = torch.linspace(BETA_START, BETA_END, steps, dtype=torch.float64)
        alphas_cumprod = torch.cumprod(1 - betas, 0)
        self.steps = steps
        self.register_buffer("betas", betas.float(), persistent=False)
        self.register_buffer("alphas_cumprod", alphas_cumprod.float(), persistent=False)

    def add_noise(self, x0_b3n: torch.Tensor, t_b: torch.Tensor, noise_b3n: torch.Tensor) -> torch.Tensor:
        """x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps."""
        abar = self.alphas_cumprod[t_b].view(-1, 1, 1)
        return abar.sqrt() * x0_b3n + (1 - abar).sqrt() * noise_b3n

    def loss(self, model: nn.Module, x0_b3n: torch.Tensor, t_b: torch.Tensor | None = None) -> torch.Tensor:
        """Noise-prediction MSE at random (or given) timesteps."""
        if t_b is None:
            t_b = torch.randint(0, self.steps, (len(x0_b3n),), device=x0_b3n.device)
        noise = torch.randn_like(x0_b3n)
        predicted = model(self.add_noise(x0_b3n, t_b, noise), t_b)
        return F.mse_loss(predicted.float(), noise)

    def score(self, model: nn.Module, x_b3n: torch.Tensor, t: int) -> torch.Tensor:
        """grad log p_t(x) ~ -eps_hat(x, t) / sqrt(1 - abar_t), no gradient through the model."""
        with torch.no_grad():
            t_b = torch.full((len(x_b3n),), t, device=x_b3n.device, dtype=torch.long)
            eps = model(x_b3n, t_b).float()
        return -eps / (1 - self.alphas_cumprod[t]).sqrt()

    @torch.no_grad()
    def sample(self, model: nn.Module, shape: tuple[int, int, int], generator: torch.Generator | None = None):
        """(B, 3, N) clouds drawn by ancestral sampling from pure noise."""
        device = self.betas.device
        x = torch.randn(shape, generator=generator, device=device)
        for t in reversed(range(self.steps)):
            t_b = torch.full((shape[0],), t, device=device, dtype=torch.long)
            beta, abar = self.betas[t], self.alphas_cumprod[t]
            eps = model(x, t_b).float()
            mean = (x - beta / (1 - abar).sqrt() * eps) / (1 - beta).sqrt()
            if t > 0:
                variance = beta * (1 - self.alphas_cumprod[t - 1]) / (1 - abar)
                mean = mean + variance.sqrt() * torch.randn(shape, generator=generator, device=device)
            x = mean
        return x
