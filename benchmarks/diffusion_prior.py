"""Does the diffusion prior know a real room? Denoising loss at small timesteps on the
ScanNet room of ../shared/data, against the same room with its points replaced by
uniform noise in its bounding box, and with 20 % of its points displaced by N(0, 0.5 m).

    python benchmarks/diffusion_prior.py [--prior rooms] [--draws 16] [--max-t 10]

Lower is more plausible. Every variant sees the same subsamples, rotations, timesteps
and noise, so the differences to the real room are paired, draw by draw.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from scrpriors.prior_models.diffusion_model import load_diffusion_model
from scrpriors.prior_models.plausibility import paired_denoising_losses
from scrpriors.prior_models.point_clouds import load_centred

ROOM = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "scannet-scene0000_00" / "scene0000_00.bin"


def variants(room_n3: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    low, high = room_n3.min(0), room_n3.max(0)
    displaced = room_n3.copy()
    moved = rng.random(len(room_n3)) < 0.2
    displaced[moved] += rng.normal(0, 0.5, (int(moved.sum()), 3)).astype(np.float32)
    return {
        "real room": room_n3,
        "20% displaced N(0, 0.5 m)": displaced,
        "uniform in bounding box": rng.uniform(low, high, room_n3.shape).astype(np.float32),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--prior", default="rooms")
    parser.add_argument("--draws", type=int, default=16, help="subsamples (each with its own rotation and noise)")
    parser.add_argument("--max-t", type=int, default=10, help="timesteps 0 .. max-t - 1 are averaged")
    args = parser.parse_args()
    loaded = load_diffusion_model(args.prior)
    rng = np.random.default_rng(0)
    losses = paired_denoising_losses(loaded.model, variants(load_centred(ROOM, rng), rng), args.draws, args.max_t)
    print(
        f"prior {args.prior} ({loaded.record.get('steps')} steps), {ROOM.name}, {args.draws} draws, t < {args.max_t}\n"
    )
    real = losses["real room"]
    print("| cloud | denoising loss (mean +- s.e.) | minus the real room's, paired (mean +- s.e.) | draws above it |")
    print("|---|---|---|---|")
    for name, values in losses.items():
        difference = values - real
        cells = [f"{values.mean():.4f} +- {values.std() / np.sqrt(len(values)):.4f}"]
        if name == "real room":
            cells += ["", ""]
        else:
            cells += [f"{difference.mean():+.4f} +- {difference.std() / np.sqrt(len(values)):.4f}"]
            cells += [f"{int(np.sum(difference > 0))} of {len(values)}"]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
