"""An encoder's match precision on real RGB-D pairs at several image scales.

    python benchmarks/match_precision.py [--encoder scrpriors] [--scene runs/redkitchen-b100/mapping]
        [--short-sides 240 360 480] [--frames 20]

Pairs of consecutive frames among --frames evenly spaced ones of SCENE (with depth and
poses), resized to each short side: for every feature cell of the first view seen in the
second (depth and poses say where), is the second view's most similar cell within the
tolerance of the true match? Two tolerances: one cell (8 px) at that scale, and the same
angle at every scale (8 px at 240 px short side, 16 px at 480). A diagnostic for encoder
training (`pretrain-encoder` validates on rendered rooms); with 7-Scenes it reads evaluation
data, so it informs, it does not select.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch

from scrpriors.nets.encoder import load_encoder
from scrpriors.nets.image_input import normalise
from scrpriors.pretrain.config import PretrainConfig
from scrpriors.pretrain.losses import match_precision
from scrpriors.pretrain.pairs import cell_coordinates, project_visible
from scrpriors.pretrain.real_scenes import read_scans, select_scan_frames
from scrpriors.runtime import inference_context

REFERENCE_SIDE = 240
"""Short side at which both tolerances are one cell."""
MIN_SHARED_CELLS = 50


def _precisions(encoder: torch.nn.Module, scene: Path, frames: int, side: int) -> tuple[float, float, int]:
    config = PretrainConfig(width=side * 4 // 3 // 8 * 8, height=side, scene_frames=frames)
    with tempfile.TemporaryDirectory() as cache:
        (views,) = read_scans(select_scan_frames((str(scene),), config), Path(cache), config)
    same_cell, same_angle = [], []
    for a in range(len(views.gray) - 1):
        coords_a = cell_coordinates(views, a)
        pixels_b, seen = project_visible(
            coords_a, views.depth[a + 1], views.cam_to_world[a + 1], views.intrinsics(a + 1)
        )
        cells = np.flatnonzero(seen)
        if len(cells) < MIN_SHARED_CELLS:
            continue
        images = torch.cat([normalise(views.gray[i] / 255.0) for i in (a, a + 1)]).float()
        with inference_context(torch.device("cpu")):
            features = encoder(images).float()
        matches = features[0], features[1], torch.from_numpy(cells), torch.from_numpy(pixels_b[cells])
        same_cell.append(float(match_precision(*matches)))
        same_angle.append(float(match_precision(*matches, tolerance_px=8.0 * side / REFERENCE_SIDE)))
    return 100 * float(np.mean(same_cell)), 100 * float(np.mean(same_angle)), len(same_cell)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--encoder", default="scrpriors")
    parser.add_argument("--scene", type=Path, default=Path("runs/redkitchen-b100/mapping"))
    parser.add_argument("--short-sides", type=int, nargs="+", default=[240, 360, 480])
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args()
    encoder, identity = load_encoder(args.encoder)
    encoder.eval()
    print(f"encoder {identity.source}, {args.scene}, {args.frames} frames\n")
    print("| short side px | within 8 px % | within the angle of 8 px at 240 % | pairs |")
    print("|---|---|---|---|")
    for side in args.short_sides:
        same_cell, same_angle, pairs = _precisions(encoder, args.scene, args.frames, side)
        print(f"| {side} | {same_cell:.1f} | {same_angle:.1f} | {pairs} |")


if __name__ == "__main__":
    main()
