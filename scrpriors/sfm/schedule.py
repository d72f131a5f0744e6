"""Learning-rate schedules of reconstruction: ACE0's rounds and the final refit.

A schedule gives the learning rate of each iteration, may watch the batches' inlier
ratios, and says when training is over.
"""

from __future__ import annotations

import math
from collections import deque

INLIER_WINDOW = 100
"""Batches over which the worst inlier ratio must pass the cool-down trigger."""


class WarmupCooldown:
    """ACE0's '1cyclepoly': a linear warm-up from min_lr to max_lr, max_lr until the worst
    inlier ratio of the last 100 batches exceeds `trigger_ratio` (or until the cool-down
    must start to end by `max_iterations`), then a linear cool-down back to min_lr."""

    def __init__(
        self,
        min_lr: float,
        max_lr: float,
        warmup: int,
        cooldown: int,
        max_iterations: int,
        trigger_ratio: float,
    ) -> None:
        self.min_lr, self.max_lr = min_lr, max_lr
        self.warmup, self.cooldown = warmup, cooldown
        self.max_iterations = max_iterations
        self.trigger_ratio = trigger_ratio
        self.cooldown_start: int | None = None
        self.recent = deque(maxlen=INLIER_WINDOW)

    def observe(self, iteration: int, inlier_ratio: float) -> None:
        self.recent.append(inlier_ratio)
        if self.cooldown_start is not None or iteration < self.warmup:
            return
        full = len(self.recent) == INLIER_WINDOW
        if (full and min(self.recent) > self.trigger_ratio) or iteration >= self.max_iterations - self.cooldown:
            self.cooldown_start = iteration

    def lr(self, iteration: int) -> float:
        if iteration < self.warmup:
            return self.min_lr + (self.max_lr - self.min_lr) * iteration / self.warmup
        if self.cooldown_start is None:
            return self.max_lr
        progress = min(1.0, (iteration - self.cooldown_start) / max(1, self.cooldown))
        return self.max_lr + (self.min_lr - self.max_lr) * progress

    def finished(self, iteration: int) -> bool:
        if iteration >= self.max_iterations:
            return True
        return self.cooldown_start is not None and iteration >= self.cooldown_start + self.cooldown


class OneCycle:
    """PyTorch's OneCycleLR shape (as ACE trains): cosine from max_lr / 25 up to max_lr at
    30 % of the run, then cosine down to max_lr / 25e4."""

    PEAK = 0.3

    def __init__(self, max_lr: float, iterations: int) -> None:
        self.max_lr = max_lr
        self.iterations = iterations

    def observe(self, iteration: int, inlier_ratio: float) -> None:
        pass

    def lr(self, iteration: int) -> float:
        initial = self.max_lr / 25
        final = initial / 1e4
        peak = self.PEAK * self.iterations - 1
        if iteration <= peak:
            start, end, progress = initial, self.max_lr, iteration / max(peak, 1)
        else:
            start, end, progress = self.max_lr, final, (iteration - peak) / max(self.iterations - 1 - peak, 1)
        return end + (start - end) * (1 + math.cos(math.pi * min(progress, 1.0))) / 2

    def finished(self, iteration: int) -> bool:
        return iteration >= self.iterations
