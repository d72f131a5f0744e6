"""What the resumable training loops share: the work folder an interrupted run leaves,
their clock, learning-rate shape, RNG state, and stopping on a loss that is no longer a
number."""

from __future__ import annotations

import logging
import math
import shutil
import time
from pathlib import Path

import torch

from scrpriors.atomic import write_atomically

logger = logging.getLogger(__name__)


def work_folder_of(output: Path) -> Path:
    """Where a run writing `output` keeps what an interrupted run leaves: OUTPUT.work beside it."""
    return output.with_name(output.name + ".work")


class WorkFolder:
    """OUTPUT.work beside an output: what an interrupted run leaves for the next run of the
    same command, recognised by a fingerprint of its inputs and settings."""

    def __init__(self, output: Path, fingerprint: str) -> None:
        self.folder = work_folder_of(output)
        if self.folder.exists() and not self.folder.is_dir():
            raise NotADirectoryError(
                f"{self.folder}: is a file, where this run keeps what an interrupted run needs to resume; "
                "move or delete it"
            )
        stamp = self.folder / "fingerprint.txt"
        if self.folder.exists() and (not stamp.is_file() or stamp.read_text() != fingerprint):
            logger.warning("%s: left by a run with other inputs or settings; starting afresh", self.folder)
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        stamp.write_text(fingerprint)
        # Temporary files of a run killed while writing them: never renamed into place.
        for stale in self.folder.glob(".*.tmp"):
            stale.unlink()

    def path(self, name: str) -> Path:
        return self.folder / name

    def save(self, name: str, payload: dict) -> None:
        write_atomically(self.path(name), lambda tmp: torch.save(payload, tmp))

    def load(self, name: str) -> dict | None:
        """The payload saved as `name`, or None; weights and plain values only."""
        path = self.path(name)
        return torch.load(path, map_location="cpu", weights_only=True) if path.is_file() else None

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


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


def warmup_then_linear_decay(step: int, warmup_steps: int, steps: int, warmup_from: int = 0) -> float:
    """Learning-rate factor: linear warm-up from step `warmup_from`, then linear decay to 0 at `steps`."""
    return min(1.0, (step - warmup_from + 1) / warmup_steps) * max(0.0, 1.0 - step / steps)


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


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite: the run stops, keeps its last checkpoint (written
    while the loss was finite), and writes no model from this state."""


def check_finite(loss: float, step: int, what: str, advice: str) -> None:
    """Stop `what` at `step` when `loss` is NaN or infinite, saying what to try."""
    if not math.isfinite(loss):
        raise TrainingDiverged(
            f"{what} diverged: the loss is {loss} at step {step}. Nothing was written from this state and "
            f"the last checkpoint, if any, is kept. Try {advice}."
        )
