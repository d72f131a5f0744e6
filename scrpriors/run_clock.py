"""Wall time of a resumable training run: when to checkpoint and when to stop."""

from __future__ import annotations

import time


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
