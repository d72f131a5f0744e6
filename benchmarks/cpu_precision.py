"""The CPU's compute type: bf16 against fp32 for the three networks' hot paths.

    python benchmarks/cpu_precision.py [--repeats 5]

Times, with SCRPRIORS_CPU_PRECISION set to each of bf16 and fp32 in turn: the encoder on
one 480x640 image as `localize` runs it (inference copy; fused layers where bf16 is native), one
mapping iteration (ACE's head on a 5,120-feature batch, forward, backward, AdamW step) and
one pre-training step's networks (the encoder forward and backward on six 240x320 views).
Prints the CPU's vector unit, whether it has bf16 in hardware, which type `auto` picks here, and the median ms of each.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from datetime import date

import torch

from scrpriors.nets.encoder import Encoder, for_inference
from scrpriors.nets.head import Head
from scrpriors.runtime import (
    CPU_PRECISION_VARIABLE,
    CPU_PRECISIONS,
    autocast,
    cpu_compute_dtype,
    cpu_has_native_bf16,
    inference_context,
)

CPU = torch.device("cpu")


def _median_ms(step: Callable[[], None], repeats: int) -> float:
    step()  # oneDNN picks and caches its kernels on the first call
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return 1000 * sorted(times)[len(times) // 2]


def _encoder_inference() -> Callable[[], None]:
    encoder = for_inference(Encoder(), CPU)
    image = torch.randn(1, 1, 480, 640).contiguous(memory_format=torch.channels_last)

    def step() -> None:
        with inference_context(CPU):
            encoder(image)

    return step


def _mapping_iteration() -> Callable[[], None]:
    head = Head(torch.zeros(3))
    optimizer = torch.optim.AdamW(head.parameters(), lr=1e-4)
    features = torch.randn(5120, 512).half()

    def step() -> None:
        with autocast(CPU):
            coords = head(features.float())
        loss = coords.float().square().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return step


def _pretraining_networks() -> Callable[[], None]:
    encoder = Encoder()
    views = torch.randn(6, 1, 240, 320)

    def step() -> None:
        with autocast(CPU):
            features = encoder(views)
        features.float().square().mean().backward()

    return step


CASES = {
    "encoder, one 480x640 image (localize)": _encoder_inference,
    "mapping iteration, 5,120 features": _mapping_iteration,
    "pre-training networks, 6 views of 240x320": _pretraining_networks,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    os.environ.pop(CPU_PRECISION_VARIABLE, None)
    auto = {dtype: name for name, dtype in CPU_PRECISIONS.items()}[cpu_compute_dtype()]
    print(
        f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads, torch {torch.__version__}, "
        f"{date.today()}; vector unit {torch.backends.cpu.get_cpu_capability()}, "
        f"bf16 in hardware: {cpu_has_native_bf16()}; auto picks {auto}\n"
    )
    times = {}
    for name in CPU_PRECISIONS:
        os.environ[CPU_PRECISION_VARIABLE] = name
        torch.manual_seed(0)
        times[name] = {case: _median_ms(make(), args.repeats) for case, make in CASES.items()}
    os.environ.pop(CPU_PRECISION_VARIABLE)
    print("| step | bf16 ms | fp32 ms | bf16 / fp32 |")
    print("|---|---|---|---|")
    for case in CASES:
        bf16, fp32 = times["bf16"][case], times["fp32"][case]
        print(f"| {case} | {bf16:.0f} | {fp32:.0f} | {bf16 / fp32:.2f} |")


if __name__ == "__main__":
    main()
