"""Pre-training on several processes with torch.distributed, as `torchrun` starts them:
gloo between CPU processes, NCCL between GPUs.

Each process draws its own pairs; before every optimizer step the gradients are averaged
over the processes, so that every process takes the same step and holds the same weights.
The averaging is done here rather than by DistributedDataParallel because a step uses only
the heads of the scenes it drew: DDP would all-reduce all heads (hundreds of MB) every step,
while this reduces the encoder and the drawn heads only, and leaves a head no process drew
without a gradient, as one process would.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class Processes:
    """This process's place among those training together."""

    rank: int = 0
    count: int = 1

    @property
    def is_main(self) -> bool:
        """The process that validates and writes the checkpoints."""
        return self.rank == 0


def join(device: torch.device) -> tuple[Processes, torch.device]:
    """Join the process group `torchrun` describes in the environment (WORLD_SIZE, RANK,
    LOCAL_RANK), on this process's GPU when training on CUDA; alone without it."""
    count = int(os.environ.get("WORLD_SIZE", "1"))
    if count == 1:
        return Processes(), device
    rank = int(os.environ["RANK"])
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return Processes(rank, count), device


def leave(processes: Processes) -> None:
    if processes.count > 1 and dist.is_initialized():
        dist.destroy_process_group()


def average_gradients(parameters: list[nn.Parameter], processes: Processes) -> None:
    """Replace each gradient by its mean over the processes (a process that did not use a
    parameter contributes zeros); parameters no process used keep no gradient."""
    if processes.count == 1:
        return
    device = parameters[0].device
    used = torch.tensor([p.grad is not None for p in parameters], dtype=torch.int32, device=device)
    dist.all_reduce(used)
    shared = [p for p, users in zip(parameters, used.tolist(), strict=True) if users]
    flat = torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).flatten() for p in shared])
    dist.all_reduce(flat)
    flat /= processes.count
    for parameter, gradient in zip(shared, flat.split([p.numel() for p in shared]), strict=True):
        parameter.grad = gradient.view_as(parameter)


def main_decides(flags: tuple[bool, ...], processes: Processes, device: torch.device) -> tuple[bool, ...]:
    """The main process's `flags` on every process, so that all save and stop together."""
    if processes.count == 1:
        return flags
    decided = torch.tensor(flags, dtype=torch.int32, device=device)
    dist.broadcast(decided, 0)
    return tuple(bool(flag) for flag in decided.tolist())


def every_value(value: float, processes: Processes, device: torch.device) -> list[float]:
    """Every process's `value`, in rank order, on every process: a sum of vectors that are
    zero but at each process's own place (NaN and inf survive the sum)."""
    if processes.count == 1:
        return [value]
    values = torch.zeros(processes.count, dtype=torch.float64, device=device)
    values[processes.rank] = value
    dist.all_reduce(values)
    return values.tolist()


def barrier(processes: Processes) -> None:
    """Wait until every process has come here."""
    if processes.count > 1:
        dist.barrier()


def gather(value: Any, processes: Processes) -> list[Any]:
    """Every process's `value`, in rank order (picklable values only)."""
    if processes.count == 1:
        return [value]
    values: list[Any] = [None] * processes.count
    dist.all_gather_object(values, value)
    return values
