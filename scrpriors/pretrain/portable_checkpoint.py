"""A pre-training checkpoint without the regression heads, small enough to carry a run from
one machine to the next (under 50 MB for the ACE encoder, where the full checkpoint of 64
heads with their AdamW moments is 1.7 GB).

It keeps the encoder in fp32 and the encoder's AdamW moments in bf16 (a rounding the moments,
running averages of noisy gradients, do not notice). A run resumed from it starts fresh
heads, and both learning rates warm up again, as at the start of a fine-tune."""

from __future__ import annotations

import torch
from torch import nn

FILE_NAME = "checkpoint-encoder.pt"


def encoder_moments(encoder: nn.Module, optimizer: torch.optim.Optimizer) -> dict[str, list[torch.Tensor]]:
    """The AdamW state of each encoder parameter, in the parameters' order; empty lists
    before the first step."""
    states = [optimizer.state.get(parameter) for parameter in encoder.parameters()]
    if not all(states):
        return {"step": [], "exp_avg": [], "exp_avg_sq": []}
    return {
        "step": [state["step"].detach().cpu().clone() for state in states],
        "exp_avg": [state["exp_avg"].detach().cpu().bfloat16() for state in states],
        "exp_avg_sq": [state["exp_avg_sq"].detach().cpu().bfloat16() for state in states],
    }


def restore_encoder_moments(
    encoder: nn.Module, optimizer: torch.optim.Optimizer, moments: dict[str, list[torch.Tensor]]
) -> None:
    """Give each encoder parameter its saved AdamW state; the heads' state starts empty."""
    parameters = list(encoder.parameters())
    if not moments["step"]:
        return
    if len(moments["step"]) != len(parameters):
        raise ValueError(
            f"{FILE_NAME}: holds optimizer moments of {len(moments['step'])} encoder tensors, this encoder has "
            f"{len(parameters)}; start in a new --out folder"
        )
    for parameter, step, exp_avg, exp_avg_sq in zip(
        parameters, moments["step"], moments["exp_avg"], moments["exp_avg_sq"], strict=True
    ):
        optimizer.state[parameter] = {
            "step": step.clone(),
            "exp_avg": exp_avg.to(parameter.device, torch.float32),
            "exp_avg_sq": exp_avg_sq.to(parameter.device, torch.float32),
        }
