"""What the resumable training loops share: their clock, learning-rate shape and RNG state."""

from __future__ import annotations

import time

import torch


class RunClock:
    def __init__(self, seconds_before: float, checkpoint_minutes: float, max_minutes: float | None) -> None:
        self.seconds_before = seconds_before
        """Training seconds of earlier sessions of this run."""
        self.checkpoint_minutes = checkpoint_minutes
        self.max_minutes = max_minutes
        self.session_start = self.last_save = time.perf_counter()

    def checkpoint_due(self) -> bool:
        return (time.perf_counter() - self.last_save) / 60 >= self.checkpoint_minutes

    def out_of_time(self) -> bool:
        """This session has run for --max-minutes."""
        return self.max_minutes is not None and (time.perf_counter() - self.session_start) / 60 >= self.max_minutes

    def saved(self) -> float:
        """Mark a checkpoint; the run's total training seconds so far."""
        self.last_save = time.perf_counter()
        return self.seconds_before + self.last_save - self.session_start


def warmup_then_linear_decay(step: int, warmup_steps: int, steps: int) -> float:
    """Learning-rate factor: linear warm-up, then linear decay to 0 at `steps`."""
    return min(1.0, (step + 1) / warmup_steps) * max(0.0, 1.0 - step / steps)


def torch_rng_state() -> dict:
    """The CPU and (where present) CUDA generators, for a checkpoint."""
    return {
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
    }


def restore_torch_rng(state: dict) -> None:
    torch.set_rng_state(state["torch_rng"])
    if state.get("cuda_rng") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda_rng"])
