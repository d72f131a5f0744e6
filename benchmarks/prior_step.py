"""What the diffusion prior costs per mapping iteration on this machine: farthest point
sampling (the CPU's NumPy loop against the torch loop CUDA runs), the score of one
5120-point cloud laid out as mapping passes it, and a whole mapping step (head forward
and backward, ACE loss) with and without the prior's term.

    python benchmarks/prior_step.py [--repeats 20] [--prior rooms]

Steps with and without the prior alternate, so a change in the machine's speed during
the run touches both alike. Medians in milliseconds.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch
from diffusion_prior import ROOM

from scrpriors.mapping.batch import make_batch
from scrpriors.mapping.diffusion_prior import DiffusionPrior
from scrpriors.mapping.losses import mapping_loss
from scrpriors.mapping.priors import PRIORS
from scrpriors.nets.diffusion import POINT_SCALE
from scrpriors.nets.head import Head
from scrpriors.nets.point_ops import _farthest_point_sample_numpy, _farthest_point_sample_torch
from scrpriors.prior_models.diffusion_model import load_diffusion_model
from scrpriors.prior_models.point_clouds import load_centred
from scrpriors.runtime import autocast

POINTS = 5120
FEATURES = 512
ITERATIONS = 10_000
"""The `cpu` preset's length; the timed steps are ones where the prior runs."""


def median_ms(work: Callable[[], object], repeats: int) -> float:
    work()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return 1000 * float(np.median(times))


def mapping_step(head: Head, optimizer: torch.optim.Optimizer, prior: DiffusionPrior | None, iteration: int) -> None:
    generator = torch.Generator().manual_seed(iteration)
    features_bc = torch.randn(POINTS, FEATURES, generator=generator)
    poses_b34 = torch.eye(4)[:3].expand(POINTS, 3, 4)  # identity: the step's cost does not depend on them
    calibration_b33 = torch.tensor([[525.0, 0, 320], [0, 525, 240], [0, 0, 1]]).expand(POINTS, 3, 3)
    pixels_b2 = torch.rand(POINTS, 2, generator=generator) * torch.tensor([640.0, 480.0])
    with autocast(torch.device("cpu")):
        coords_world_b3 = head(features_bc)
    batch = make_batch(
        coords_world_b3.float(), poses_b34, poses_b34, calibration_b33, pixels_b2, None, iteration, ITERATIONS
    )
    loss = mapping_loss(batch, "ace", prior)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--prior", default="rooms")
    args = parser.parse_args()
    torch.manual_seed(0)
    model = load_diffusion_model(args.prior).model
    prior = DiffusionPrior(PRIORS["diffusion"].default_weight, model)
    rng = np.random.default_rng(0)
    room_n3 = load_centred(ROOM, rng)
    chosen = rng.choice(len(room_n3), POINTS, replace=False)
    cloud_n3 = torch.from_numpy(room_n3[chosen]) * POINT_SCALE
    cloud_13n = (cloud_n3 - cloud_n3.mean(0)).T[None]  # a transposed view, as mapping passes it

    def score() -> None:
        with autocast(torch.device("cpu")):
            prior.diffusion.score(model, cloud_13n, 5)

    rows = {
        "farthest point sampling 5120 -> 1024, torch loop": median_ms(
            lambda: _farthest_point_sample_torch(cloud_13n, 1024), args.repeats
        ),
        "farthest point sampling 5120 -> 1024, NumPy loop (CPU path)": median_ms(
            lambda: _farthest_point_sample_numpy(cloud_13n, 1024), args.repeats
        ),
        "score of 5120 points (bf16)": median_ms(score, args.repeats),
    }
    head = Head(torch.zeros(3), 1)
    optimizer = torch.optim.AdamW(head.parameters(), lr=1e-4)
    active = [it for it in range(ITERATIONS) if prior.timestep(it, ITERATIONS) is not None][: args.repeats]
    times: dict[bool, list[float]] = {False: [], True: []}
    mapping_step(head, optimizer, prior, active[0])
    for iteration in active:
        for with_prior in (False, True):
            begin = time.perf_counter()
            mapping_step(head, optimizer, prior if with_prior else None, iteration)
            times[with_prior].append(time.perf_counter() - begin)
    rows["mapping step without the prior"] = 1000 * float(np.median(times[False]))
    rows["mapping step with the prior (every 4th iteration)"] = 1000 * float(np.median(times[True]))
    print(f"\n{torch.get_num_threads()} threads, {POINTS} points, median of {args.repeats}\n")
    print("| what | ms |\n|---|---|")
    for name, ms in rows.items():
        print(f"| {name} | {ms:.1f} |")


if __name__ == "__main__":
    main()
