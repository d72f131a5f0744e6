"""The depth network on RedKitchen's 1000 RGB-D frames, against the constant-depth plane.

Every frame of ../shared/data/7scenes-redkitchen (depth registered to RGB, f = 525) is
predicted at 240 px height; the metrics pool every 4th pixel (in both directions) with
measured depth. "median scaled": each image's prediction scaled so its median matches the
measured median (the protocol of monocular depth papers). The plane is ACE0's depth-free
seed here: every pixel at the Laplace prior's location, 1.73 m. Anchor from the field:
ZoeDepth (ACE0's seed network), Abs Rel 0.075 on NYU-v2. Targets of issue 32: Abs Rel at
most 0.15 median-scaled and 0.25 metric.

    python benchmarks/mono_depth.py [--network scrpriors | DEPTH.pt] [--every N] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from datetime import date
from pathlib import Path

import torch

from scrpriors.data import load_scene
from scrpriors.mapping.priors import PAPER_LAPLACE_MU
from scrpriors.monodepth.evaluation import compare_with_plane
from scrpriors.monodepth.network import load_depth_network
from scrpriors.nets.encoder import SHIPPED
from scrpriors.runtime import cpu_compute_dtype

REDKITCHEN = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
COLUMNS = ("abs_rel", "sq_rel", "rmse", "delta1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--network", default=SHIPPED, help="depth network: 'scrpriors' or a depth.pt")
    parser.add_argument("--every", type=int, default=1, help="every Nth frame (default: all 1000)")
    parser.add_argument("--json", type=Path, help="write the figures here as well")
    args = parser.parse_args()
    scene = load_scene(REDKITCHEN)
    frames = list(scene.frames[:: args.every])
    network = load_depth_network(args.network, torch.device("cpu"))
    start = time.perf_counter()
    comparison = compare_with_plane(network, frames, PAPER_LAPLACE_MU)
    seconds = time.perf_counter() - start
    print(f"RedKitchen, {comparison.frames} frames, {comparison.pixels} pixels; network {args.network}; "
          f"{1000 * seconds / len(frames):.0f} ms per frame ({platform.processor() or platform.machine()}, "
          f"{torch.get_num_threads()} threads, {str(cpu_compute_dtype()).removeprefix('torch.')}), {date.today()}")
    print("| depth | scaling | " + " | ".join(COLUMNS) + " |")
    print("|---|---|" + "---|" * len(COLUMNS))
    for scaling, table in (("metric", comparison.metric), ("median", comparison.median_scaled)):
        for name, metrics in table.items():
            label = f"plane {PAPER_LAPLACE_MU} m" if name == "plane" else "network"
            print(f"| {label} | {scaling} | " + " | ".join(f"{metrics[c]:.3f}" for c in COLUMNS) + " |")
    if args.json:
        args.json.write_text(json.dumps({"metric": comparison.metric, "median_scaled": comparison.median_scaled,
                                         "frames": comparison.frames, "network": args.network}, indent=2) + "\n")


if __name__ == "__main__":
    main()
